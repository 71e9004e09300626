"""OSQP back-end (ADMM) on the condensed QP, for comparison with the active-set path.

The condensed QP (:mod:`platoonmpc.qp.condensed`) gets one slack ``σ ≥ 0`` per soft row
(exact penalty ``ρ1 σ + ½ ρ2 σ²``) and is set up once with a fixed sparsity pattern
(the block-lower-triangular structure of the condensed rows). Every later solve is an
``update`` of the values (which refactors OSQP's KKT matrix) and a solve warm-started
from the previous primal-dual pair; solutions are polished.
"""

from __future__ import annotations

import ctypes
import signal
import time
import warnings
from typing import Callable

import numpy as np
import osqp
from scipy import sparse

from .base import QpSolver
from .condensed import CondensedQp, bounded_states, condense
from .ocp import OcpDims, OcpQp, QpSolution, QpStatus

_STATUS = {osqp.SolverStatus.OSQP_SOLVED: QpStatus.SOLVED,
           osqp.SolverStatus.OSQP_SOLVED_INACCURATE: QpStatus.INACCURATE,
           osqp.SolverStatus.OSQP_MAX_ITER_REACHED: QpStatus.INACCURATE}


def _interrupt_flag() -> Callable[[], int] | None:
    """OSQP's record of a Ctrl-C during its last solve (``osqp_is_interrupted``), or None.

    OSQP's C library installs its own SIGINT handler for the length of every solve and
    keeps what it saw in a flag that the next solve resets; the Python module does not
    expose it, but its extension exports the C function.
    """
    try:
        from osqp import ext_builtin

        flag = ctypes.CDLL(ext_builtin.__file__).osqp_is_interrupted
    except (ImportError, OSError, AttributeError):
        return None
    flag.restype, flag.argtypes = ctypes.c_int, []
    return flag


_FLAG = _interrupt_flag()
_warned = False


def solve_heeding_sigint(prob: osqp.OSQP):
    """``prob.solve()`` that hands a Ctrl-C OSQP consumed on to the process's handler.

    OSQP listens for SIGINT during a solve and swallows it: inside its ADMM loop it stops
    with status ``OSQP_SIGINT``; in its set-up of the iteration, its last termination
    check or its polishing it finishes the solve with an ordinary status and the signal
    is simply lost (a Ctrl-C to ``bench`` was then ignored and the command exited 0).
    So the solve is finished (repeated after an interrupted ADMM loop) and SIGINT is
    raised again once OSQP's handler is gone: a closed loop then stops at its next step
    (:mod:`platoonmpc.interrupt`), anything else gets :class:`KeyboardInterrupt`.
    """
    global _warned
    res = prob.solve(raise_error=False)
    if _FLAG is None:  # an OSQP build without the exported flag: only the status tells
        if not _warned:
            _warned = True
            warnings.warn("OSQP's interrupt flag is not exported by this osqp build: a "
                          "Ctrl-C during an OSQP solve outside its ADMM loop is lost",
                          RuntimeWarning, stacklevel=2)
        seen = res.info.status_val == osqp.SolverStatus.OSQP_SIGINT
    else:
        seen = bool(_FLAG())
    if seen:
        while res.info.status_val == osqp.SolverStatus.OSQP_SIGINT:
            res = prob.solve(raise_error=False)  # (a further Ctrl-C here: solved again)
        signal.raise_signal(signal.SIGINT)
    return res


class OsqpSolver(QpSolver):
    """Condensed QP with explicit slacks, solved by OSQP's native API.

    Parameters
    ----------
    dims : OcpDims
    tol : float
        ``eps_abs = eps_rel``.
    max_iter : int
        ADMM iteration limit.
    warm_start : bool
        Start from the previous primal-dual solution.
    """

    name = "osqp"
    condensed = True

    def __init__(self, dims: OcpDims, tol: float = 1e-6, max_iter: int = 1000, warm_start: bool = True):
        super().__init__(dims, tol, max_iter)
        self.warm_start = bool(warm_start)
        self._prob = None
        self._Asrc: np.ndarray | None = None  # pattern built on the first condensed QP
        self._cqp: CondensedQp | None = None

    def solve(self, qp: OcpQp) -> QpSolution:
        """Condense ``qp`` (NumPy) and solve it; see :class:`~platoonmpc.qp.base.QpSolver`."""
        t0 = time.perf_counter()
        if self._cqp is None or not np.all(np.isin(bounded_states(qp), self._cqp.box)):
            self._cqp = CondensedQp(qp.dims, bounded_states(qp))
            self._prob = self._Asrc = None
        sol = self.solve_condensed(condense(qp, self._cqp))
        sol.solve_ms = 1e3 * (time.perf_counter() - t0)
        return sol

    def _structure(self, c: CondensedQp) -> None:
        """Fixed pattern of P and Ā, and where each non-zero comes from."""
        n, nu, N = c.n, self.dims.nu, self.dims.N
        soft = np.flatnonzero(c.soft)
        hard = np.flatnonzero(~c.soft & ~c.zero_rows)
        ns = soft.size
        stage = np.arange(c.m) // c.row
        ncols = np.minimum(nu * (stage + 1), n)  # rows of stage t depend on u_0..u_t
        iu, ju = np.triu_indices(n)
        rows, cols, src = [], [], []  # src: index into [A.ravel(), +1, -1]
        one, mone = c.m * n, c.m * n + 1

        def block(r0, sel):
            for k, i in enumerate(sel):
                j = np.arange(ncols[i])
                rows.append(np.full(j.size, r0 + k))
                cols.append(j)
                src.append(i * n + j)

        r = n
        block(r, hard)
        r += hard.size
        for sign in (1, -1):
            block(r, soft)
            rows.append(r + np.arange(ns))
            cols.append(n + np.arange(ns))
            src.append(np.full(ns, one if sign > 0 else mone))
            r += ns
        rows += [np.arange(n), r + np.arange(ns)]
        cols += [np.arange(n), n + np.arange(ns)]
        src += [np.full(n, one), np.full(ns, one)]
        r += ns
        rows, cols, src = (np.concatenate(v) for v in (rows, cols, src))
        order = np.lexsort((rows, cols))  # CSC order
        self._Asrc = src[order]
        self._Abuf = np.zeros(c.m * n + 2)
        self._Abuf[one], self._Abuf[mone] = 1.0, -1.0
        Abar = sparse.csc_matrix((self._Abuf[self._Asrc], (rows[order], cols[order])), shape=(r, n + ns))
        Pp = sparse.csc_matrix((np.ones(iu.size + ns),
                                (np.r_[iu, n + np.arange(ns)], np.r_[ju, n + np.arange(ns)])),
                               shape=(n + ns, n + ns))
        Pp.sort_indices()
        coo = Pp.tocoo()
        self._Pi, self._Pj = coo.row, coo.col  # CSC order is preserved by tocoo()
        self._Pnz_H = self._Pi < n
        self._soft, self._hard, self._ns, self._nrow = soft, hard, ns, r
        self._q = np.zeros(n + ns)
        self._l, self._u = np.empty(r), np.empty(r)
        self._Pshape, self._Abar = Pp, Abar

    def _values(self, c: CondensedQp) -> tuple[np.ndarray, np.ndarray]:
        n, ns, soft, hard = c.n, self._ns, self._soft, self._hard
        rho1 = c.rho1.ravel()[self._softcols(c)]
        rho2 = c.rho2.ravel()[self._softcols(c)]
        Px = np.empty(self._Pi.size)
        h = self._Pnz_H
        Px[h] = c.H[self._Pi[h], self._Pj[h]]
        Px[~h] = rho2
        self._Abuf[:c.m * n] = c.A.ravel()
        Ax = self._Abuf[self._Asrc]
        q, l, u = self._q, self._l, self._u
        q[:n], q[n:] = c.f, rho1
        nh = hard.size
        l[:n], u[:n] = c.lb, c.ub
        l[n:n + nh], u[n:n + nh] = c.lbA[hard], c.ubA[hard]
        k = n + nh
        l[k:k + ns], u[k:k + ns] = c.lbA[soft], np.inf
        l[k + ns:k + 2 * ns], u[k + ns:k + 2 * ns] = -np.inf, c.ubA[soft]
        l[k + 2 * ns:], u[k + 2 * ns:] = 0.0, np.inf
        return Px, Ax

    def _softcols(self, c: CondensedQp) -> np.ndarray:
        """Position of each soft row in the (N+1, ng) penalty arrays."""
        t, i = np.divmod(self._soft, c.row)
        return t * self.dims.ng + i

    def solve_condensed(self, c: CondensedQp) -> QpSolution:
        """Solve a condensed QP (fast path: the caller built ``c`` in place)."""
        t0 = time.perf_counter()
        N, nu = self.dims.N, self.dims.nu
        if self._Asrc is None:
            self._structure(c)
        Px, Ax = self._values(c)
        t1 = time.perf_counter()
        try:
            res = self._run(Px, Ax)
            status = _STATUS.get(res.info.status_val, QpStatus.FAILED)
            z, iters = np.asarray(res.x, dtype=float), int(res.info.iter)
            info = {"status": str(res.info.status), "solver_ms": 1e3 * res.info.solve_time}
        except (osqp.OSQPException, ValueError) as err:  # e.g. lb > ub: invalid data
            self._prob = None
            status, z, iters, info = QpStatus.FAILED, None, -1, {"error": repr(err)}
        t2 = time.perf_counter()
        if z is None or z.shape != (c.n + self._ns,) or not np.all(np.isfinite(z)):
            status, z = QpStatus.FAILED, np.full(c.n + self._ns, np.nan)
        info["native_ms"] = 1e3 * (t2 - t1)
        w = z[:c.n]
        return QpSolution(c.states(w), w.reshape(N, nu), c.slack(w), status, iters,
                          1e3 * (time.perf_counter() - t0), info)

    def _run(self, Px: np.ndarray, Ax: np.ndarray):
        """Set up on the first call (or after invalid data), update values otherwise; solve."""
        if self._prob is None:
            P = self._Pshape.copy()
            P.data[:] = Px
            A = self._Abar.copy()
            A.data[:] = Ax
            prob = osqp.OSQP()
            prob.setup(P, self._q, A, self._l, self._u, verbose=False, eps_abs=self.tol,
                       eps_rel=self.tol, max_iter=self.max_iter, polishing=True, delta=1e-10,
                       polish_refine_iter=10, warm_starting=self.warm_start, adaptive_rho=True)
            self._prob = prob
        else:
            self._prob.update(q=self._q, l=self._l, u=self._u, Px=Px, Ax=Ax)
        return solve_heeding_sigint(self._prob)
