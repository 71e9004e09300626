"""DAQP back-end: dual active-set solver on the condensed QP, warm-started by shifting.

The QP is condensed (:mod:`platoonmpc.qp.condensed`; H ≻ 0 as DAQP requires) and handed
to one persistent ``daqp.Model`` in least-distance form: with the reverse-ordered
Cholesky factor ``H = Lᵀ L`` (``L`` lower triangular, so that a row of stage ``t`` keeps
its support on the inputs up to ``t``) and ``z = L w`` the QP reads
``min ½‖z‖² + (L⁻ᵀ f)ᵀ z`` s.t. ``lb ≤ L⁻¹ z ≤ ub``, ``lbA ≤ A L⁻¹ z ≤ ubA`` — the same rows
with the same bounds, only in other variables. DAQP gets ``H = I``, which it recognises
as diagonal: its ``update`` then merely scales the rows, instead of refactoring ``H``
and forming ``A R⁻¹`` itself (LAPACK does the factor here, ≈ 4× faster). ``setup`` on the
first call, ``update`` of ``f``, the rows and bounds afterwards (no re-allocation). Soft rows use DAQP's own soft constraints with per-row
weights, which reproduce the exact penalty ``ρ1 σ + ½ ρ2 σ²`` of the sparse form
(``w = ρ1``, ``rho = 1/ρ2``). Warm start: the active set of the previous solve, moved one
stage earlier (receding horizon), is the initial working set; should DAQP reject it,
the QP is solved again from a cold start, so a warm start only ever changes the time.
"""

from __future__ import annotations

import time

import daqp
import numpy as np
from scipy.linalg import lapack

from .base import QpSolver
from .condensed import CondensedQp, bounded_states, condense
from .ocp import OcpDims, OcpQp, QpSolution, QpStatus

_SOFT, _ACTIVE, _LOWER = 8, 1, 2
_ITERLIMIT = -4
_NONCONVEX = -5  # DAQP_EXIT_NONCONVEX: H not positive definite


class DaqpSolver(QpSolver):
    """Condensed QP solved by DAQP.

    Parameters
    ----------
    dims : OcpDims
    tol : float
        Primal feasibility tolerance of DAQP (its dual tolerance stays at the default).
    max_iter : int
        Active-set iteration limit.
    warm_start : bool
        Start from the shifted active set of the previous solve.
    """

    name = "daqp"
    condensed = True

    def __init__(self, dims: OcpDims, tol: float = 1e-6, max_iter: int = 200, warm_start: bool = True):
        super().__init__(dims, tol, max_iter)
        self.warm_start = bool(warm_start)
        self._model: daqp.Model | None = None
        self._cqp: CondensedQp | None = None
        self._lam: np.ndarray | None = None
        self._weights: tuple | None = None

    def solve(self, qp: OcpQp) -> QpSolution:
        """Condense ``qp`` (NumPy) and solve it; see :class:`~platoonmpc.qp.base.QpSolver`."""
        t0 = time.perf_counter()
        if self._cqp is None or not np.all(np.isin(bounded_states(qp), self._cqp.box)):
            self._cqp = CondensedQp(qp.dims, bounded_states(qp))
        sol = self.solve_condensed(condense(qp, self._cqp))
        sol.solve_ms = 1e3 * (time.perf_counter() - t0)
        return sol

    def _buffers(self, c: CondensedQp) -> None:
        n, m = c.n, c.m
        self._bu, self._bl = np.empty(n + m), np.empty(n + m)
        self._Hrev = np.empty((n, n))
        self._M = np.empty((n + m, n))  # rows [L⁻¹; A L⁻¹] of the least-distance form
        self._Linv, self._fz = self._M[:n], np.empty(n)
        self._M[n:] = 0.0  # beyond a stage's inputs the rows stay zero (see _least_distance)
        N, nu = self.dims.N, self.dims.nu
        self._stage_rows = [(slice(t * c.row, (t + 1) * c.row), min((t + 1) * nu, n))
                            for t in range(N + 1)]
        sense = np.zeros(n + m, dtype=np.intc)
        sense[n:][c.soft] = _SOFT
        self._sense0 = sense
        # [inputs; rows] moved one stage earlier, the last stage repeated (receding horizon)
        self._shift = np.concatenate([c.shift_inputs(np.arange(n)), n + c.shift_rows(np.arange(m))])

    def _set_weights(self, c: CondensedQp) -> None:
        key = (c.rho1.tobytes(), c.rho2.tobytes())
        if key == self._weights:
            return
        n = c.n
        rho, w = np.full(n + c.m, 1e-6), np.zeros(n + c.m)
        sel = n + np.flatnonzero(c.soft)
        soft = self.dims.soft
        rho[sel] = 1.0 / c.rho2[:, soft].ravel()
        w[sel] = c.rho1[:, soft].ravel()
        self._model.soft_weights(rho_l=rho, rho_u=rho, w_l=w, w_u=w)
        self._weights = key

    def _least_distance(self, c: CondensedQp) -> bool:
        """Write ``L⁻¹``, the rows ``[L⁻¹; A L⁻¹]`` and ``L⁻ᵀ f``; False if H is not ≻ 0."""
        n = c.n
        self._Hrev[:] = c.H[::-1, ::-1]  # H = J C Cᵀ J with J the reversal: L = J Cᵀ J
        C, info = lapack.dpotrf(self._Hrev, lower=1, clean=1)
        if info != 0:
            return False
        Cinv, info = lapack.dtrtri(C, lower=1)
        if info != 0:
            return False
        Li = self._Linv
        Li[:] = Cinv.T[::-1, ::-1]
        # rows of stage t only reach the inputs up to t (and so do their images under
        # the lower-triangular L⁻¹): one small product per stage, half the flops of
        # A L⁻¹ and below BLAS's threading threshold (threads stall on a busy machine)
        for rows, k in self._stage_rows:
            np.matmul(c.A[rows, :k], Li[:k, :k], out=self._M[n:][rows, :k])
        np.matmul(c.f, Li, out=self._fz)
        return True

    def _sense(self) -> np.ndarray:
        if not self.warm_start or self._lam is None:
            return self._sense0
        lam = self._lam.take(self._shift)
        sense = self._sense0 | np.where(lam != 0.0, _ACTIVE, 0).astype(np.intc)
        sense |= np.where(lam < 0.0, _LOWER, 0).astype(np.intc)
        return sense

    def solve_condensed(self, c: CondensedQp) -> QpSolution:
        """Solve a condensed QP (fast path: the caller built ``c`` in place)."""
        t0 = time.perf_counter()
        n, N, nu = c.n, self.dims.N, self.dims.nu
        first = self._model is None
        if first:
            self._buffers(c)
        bu, bl = self._bu, self._bl
        bu[:n], bl[:n] = c.ub, c.lb
        bu[n:], bl[n:] = c.ubA, c.lbA
        bu[n:][c.zero_rows], bl[n:][c.zero_rows] = np.inf, -np.inf
        warm = not first and self.warm_start and self._lam is not None
        sense = self._sense() if warm else self._sense0
        t1 = time.perf_counter()
        if not self._least_distance(c):
            flag = _NONCONVEX
        elif first:
            self._model = daqp.Model()
            self._model.settings = {"iter_limit": self.max_iter, "primal_tol": self.tol, "eps_prox": 0.0}
            flag, _ = self._model.setup(np.eye(n), self._fz, self._M, bu, bl, sense)
        else:
            flag = self._model.update(f=self._fz, A=self._M, bupper=bu, blower=bl, sense=sense)
        if flag >= 0:
            self._set_weights(c)
            z, _, exitflag, info = self._model.solve()
            if warm and exitflag < 0 and exitflag != _ITERLIMIT:  # rejected warm start
                self._model.update(sense=self._sense0)
                z, _, exitflag, info = self._model.solve()
            w = self._Linv @ z
        else:
            w, exitflag, info = np.full(n, np.nan), flag, {"iterations": -1, "solve_time": 0.0}
        t2 = time.perf_counter()
        status = (QpStatus.SOLVED if exitflag > 0 else
                  QpStatus.INACCURATE if exitflag == _ITERLIMIT else QpStatus.FAILED)
        if not np.all(np.isfinite(w)):
            status = QpStatus.FAILED
        self._lam = info["lam"] if status == QpStatus.SOLVED else None
        x = c.states(w)
        sol = QpSolution(x, w.reshape(N, nu), c.slack(w), status, int(info["iterations"]),
                         1e3 * (time.perf_counter() - t0),
                         {"exitflag": int(exitflag), "solver_ms": 1e3 * float(info["solve_time"]),
                          "native_ms": 1e3 * (t2 - t1), "warm": warm})
        return sol
