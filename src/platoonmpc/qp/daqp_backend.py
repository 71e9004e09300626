"""DAQP back-end: dual active-set solver on the condensed QP, warm-started by shifting.

The QP is condensed (:mod:`platoonmpc.qp.condensed`; H ≻ 0 as DAQP requires) and handed
to one persistent ``daqp.Model`` in least-distance form: with the Cholesky factor
``H = C Cᵀ`` and ``z = Cᵀ w`` the QP reads ``min ½‖z‖² + (C⁻¹ f)ᵀ z`` s.t.
``lb ≤ C⁻ᵀ z ≤ ub``, ``lbA ≤ A C⁻ᵀ z ≤ ubA`` — the same rows with the same bounds, only in
other variables; a row ``a`` becomes ``C⁻¹ a`` (one triangular solve for all working rows).
DAQP gets ``H = I``, which it recognises as diagonal: its ``update`` then merely scales
the rows (its own factorisation of a dense H costs ≈ 5× LAPACK's).

**Working rows (constraint generation).** Of the ``n + m`` = 522 rows of the MPCC
(input-increment boxes, lane slab, 16 friction facets, rear-end bound and state boxes
per stage) only a few dozen are ever near their bounds; transforming and normalising all
of them costs ~20× the solve. With ``screen`` on (default), DAQP sees a *working set* of
rows: those active at the previous solve (moved one stage earlier), those violated at
the linearisation point ``w = 0`` and at the unconstrained minimiser ``w = −H⁻¹ f``.
After each solve every row left out is checked at the solution; violated ones (beyond
``tol``) join the working set and DAQP solves again, warm-started from its active set.
When no row is violated the working-set solution is the solution of the full QP (it is
feasible for it, and optimal for a relaxation with the same cost: the left-out rows only
add constraints — or, for soft rows, penalties that are zero there). After
``max_rounds`` rounds the remaining rows are all added, so the result never depends on
the screening, only the time. ``screen=False`` hands all rows to DAQP every time.

**Guessed active set (no DAQP call).** Before DAQP, the QP is solved with the active set
of the previous solution taken as exact — as it is (a constraint that binds from the same
stage on at every step: the rear-end gap held while following a car) and moved one stage
on (a constraint fixed in space), the guess that came true last time first: one
``k × k`` Cholesky solve for the multipliers of the ``k`` guessed rows
(:meth:`DaqpSolver._on_active_set`). The result is kept only if it satisfies the KKT
conditions of the whole QP — multipliers of the right signs (and at most ``ρ1`` on soft
rows: no slack), the guessed rows at their bounds and every row within its bounds, to
``tol`` — so it is the QP's unique solution; otherwise DAQP solves as below. The
unconstrained minimiser is the guess of an empty active set. Following a car (≈ 15 active
rear-end rows, ``benchmarks/bench_following.py``) the NumPy guess is the solution on 361 of
395 steps and replaces DAQP's 18 iterations and its data transfer (back-end call ≈ 170 →
120 µs inside the closed loop).

**Native kernels.** The Cholesky factor, the guess, the unconstrained minimiser with its
row check and the solution's states and slacks run as one compiled C call each
(:mod:`platoonmpc.qp._native`; ``native``), since NumPy's per-call cost, not arithmetic,
dominated them (following a car: back-end call ≈ 90 → 42 µs in a replay with the plant
between calls, QP numerical part 0.09 → 0.04 ms in the loop). The native guess also holds
soft rows beyond their bounds (slack, ``|λ| > ρ1``) and corrects a wrong guess a few times
(rows of negative multiplier leave, violated rows join, soft rows change state; every
result KKT-checked as above): following a car 394 of 395 steps, and 590 of 595 behind a
car that varies its speed (53 steps with slack), need no DAQP call. A step with no active
row to guess (nothing active at the last solve, or no warm start) is one native call
(``pmpc_factor_free``: factor, unconstrained minimiser, its row check and, if it holds, its
states and slacks; :meth:`DaqpSolver._factor_free`), the back-end's whole numerical part in
a platoon cruising (5-car ``plf-speed-change``: every QP). Without a C compiler
the computations run in NumPy/LAPACK, the guess there without slack and corrections.

``setup`` on the first call, ``update`` of ``f``, the rows, bounds and sense afterwards (a
fixed row capacity, grown when needed; unused rows are zero with infinite bounds). Soft
rows use DAQP's own soft constraints with per-row weights, which reproduce the exact
penalty ``ρ1 σ + ½ ρ2 σ²`` of the sparse form (``w = ρ1``, ``rho = 1/ρ2``). Warm start: the
active set of the previous solve, moved one stage earlier on the first QP of a control
step (:meth:`~platoonmpc.qp.base.QpSolver.advance`; kept as is on further SQP passes), is
the initial working set; should DAQP reject it, the QP is solved again from a cold start, so
a warm start only ever changes the time.
"""

from __future__ import annotations

import math
import time

import daqp
import numpy as np
from scipy.linalg import blas, lapack
from threadpoolctl import threadpool_info

from . import _native
from .base import QpSolver
from .condensed import CondensedQp, bounded_states, condense
from .ocp import OcpDims, OcpQp, QpSolution, QpStatus

_SOFT, _ACTIVE, _LOWER = 8, 1, 2
_ITERLIMIT = -4
_NONCONVEX = -5  # DAQP_EXIT_NONCONVEX: H not positive definite
_MIN_CAPACITY = 32
_SOLVES = (4, 2)  # native guesses: solves allowed from the first and the second guess


class DaqpSolver(QpSolver):
    """Condensed QP solved by DAQP.

    Parameters
    ----------
    dims : OcpDims
    tol : float
        Primal feasibility tolerance of DAQP (its dual tolerance stays at the default);
        also the violation above which a left-out row joins the working set.
    max_iter : int
        Active-set iteration limit (per DAQP solve).
    warm_start : bool
        Start from the shifted active set of the previous solve.
    screen : bool
        Solve on a working set of rows (module doc); False: all rows every time.
    max_rounds : int
        Working-set rounds before all remaining rows are added.
    native : bool
        Factor, guess and unconstrained row check in compiled C
        (:mod:`platoonmpc.qp._native`; where no C compiler is found, and with False, the
        same computations in NumPy/LAPACK).

    Attributes
    ----------
    last_rounds, last_rows : int
        DAQP solves and working-set rows (or guessed active rows) of the last call.
    last_guesses : int
        Active sets guessed in the last call (module doc; 0: none tried).
    """

    name = "daqp"
    condensed = True

    def __init__(self, dims: OcpDims, tol: float = 1e-6, max_iter: int = 200,
                 warm_start: bool = True, screen: bool = True, max_rounds: int = 4,
                 native: bool = True):
        super().__init__(dims, tol, max_iter)
        self.native = bool(native)
        self.warm_start = bool(warm_start)
        self.screen = bool(screen)
        self.max_rounds = int(max_rounds)
        self._model: daqp.Model | None = None
        self._cqp: CondensedQp | None = None
        self._act = self._act_lam = None  # active rows of the last solution, multipliers
        self._act_data = None  # their _guess_data, once computed
        self._prefer_shift = True  # which guess of the active set came true last (_guess)
        self._nrow = 0  # rows n + m; 0 until the first QP
        self._source: CondensedQp | None = None  # the QP the row data were built for
        self.last_rounds = self.last_rows = self.last_guesses = 0
        self._g_at = self._finished = None  # the w that self._g / the native states are of
        self._stepped = False  # advance() is in use: shift only on a step's first QP
        self._new_step = True
        # one multi-right-hand-side triangular solve for the working rows only when BLAS
        # runs one thread (a controller's default, ``MpccConfig.blas_threads``): threaded,
        # OpenBLAS's solve stalled for milliseconds on a busy 2-core machine
        self._multi_rhs = all(i["num_threads"] == 1 for i in threadpool_info()
                              if i["user_api"] == "blas")

    def advance(self) -> None:
        """See :meth:`QpSolver.advance`: the next warm start is moved one stage earlier."""
        self._stepped = self._new_step = True

    def solve(self, qp: OcpQp) -> QpSolution:
        """Condense ``qp`` (NumPy) and solve it; see :class:`~platoonmpc.qp.base.QpSolver`."""
        t0 = time.perf_counter()
        if self._cqp is None or not np.all(np.isin(bounded_states(qp), self._cqp.box)):
            self._cqp = CondensedQp(qp.dims, bounded_states(qp))
        c = condense(qp, self._cqp)
        if self._nrow and (c.rho1.tobytes(), c.rho2.tobytes()) != self._weights:
            self._source = None  # new soft-row weights: rebuild the row data
        sol = self.solve_condensed(c)
        sol.solve_ms = 1e3 * (time.perf_counter() - t0)
        return sol

    # -- structure ---------------------------------------------------------------------

    def _buffers(self, c: CondensedQp) -> None:
        n, m = c.n, c.m
        self._nrow = n + m
        self._b = np.empty((2, n + m))  # DAQP's bounds of [w; A w]: w-independent rows free
        self._bflat = c.bounds.reshape(-1)  # [ub, ubA, lb, lbA] (a view)
        self._g = np.empty(n + m)       # [w; A w] at a point
        self._bt = np.empty((2, n + m))  # bounds widened by tol (violation test)
        self._hit, self._low = np.empty(n + m, dtype=bool), np.empty(n + m, dtype=bool)
        self._zero = n + np.flatnonzero(c.zero_rows)
        self._unbounded = np.array([[np.inf], [-np.inf]])
        self._no_solution = np.full(n, np.nan)
        self._no_solution.setflags(write=False)
        # widening of the bounds in the violation test: ±tol, ±∞ on rows that do not depend
        # on w (never violated: they only add a constant)
        self._tol = np.empty((2, n + m))
        self._tol[0], self._tol[1] = self.tol, -self.tol
        self._tol[:, self._zero] = self._unbounded
        self._soft = np.zeros(n + m, dtype=np.intc)
        self._soft[n:][c.soft] = _SOFT
        rho, wts = np.full(n + m, 1e-6), np.zeros(n + m)
        sel = n + np.flatnonzero(c.soft)
        rho[sel] = 1.0 / c.rho2[:, self.dims.soft].ravel()
        wts[sel] = c.rho1[:, self.dims.soft].ravel()
        self._rho, self._wts = rho, wts
        self._rho1 = np.full(n + m, np.inf)  # largest multiplier of a row without slack
        self._rho1[sel] = wts[sel]
        self._inv_rho2 = np.zeros(n + m)  # 1/ρ2 of its slack penalty
        self._inv_rho2[sel] = rho[sel]
        self._Y = np.empty((_MIN_CAPACITY, n))  # guessed active rows (_on_active_set)
        self._weights = (c.rho1.tobytes(), c.rho2.tobytes())
        # [inputs; rows] moved one stage earlier, the last stage repeated (receding horizon);
        # rows that do not depend on w take entry n + m of the multipliers (always 0)
        shift = np.concatenate([c.shift_inputs(np.arange(n)), n + c.shift_rows(np.arange(m))])
        shift[self._zero] = n + m
        self._shift = shift
        # the same map inverted: the rows that take row a's multiplier once moved on
        order = np.argsort(shift, kind="stable")
        starts = np.searchsorted(shift[order], np.arange(n + m + 1))
        self._moved_to = [order[starts[a]:starts[a + 1]].tolist() for a in range(n + m)]
        self._no_rows, self._no_lams = np.zeros(0, dtype=np.intp), np.zeros(0)
        self._no_rows.setflags(write=False)
        self._no_lams.setflags(write=False)
        self._lam_full = np.zeros(n + m + 1)
        lib = _native.load() if self.native else None
        self._ws = None if lib is None else _native.Workspace(
            lib, c, self._tol, self._rho1, self._inv_rho2, self.tol, self._g)
        if self._ws is not None:
            self._bt = self._ws.bt
        self._capacity(c, _MIN_CAPACITY if self.screen else n + m)

    def _capacity(self, c: CondensedQp, k: int) -> None:
        """(Re)allocate the working-row arrays for ``k`` rows; the model is set up anew."""
        k = min(max(k, _MIN_CAPACITY), self._nrow)
        self._cap = k
        self._M = np.zeros((k, c.n))
        self._mb = np.empty((2, k))
        self._mb[0], self._mb[1] = np.inf, -np.inf
        self._msense = np.zeros(k, dtype=np.intc)
        self._mrho, self._mw = np.full(k, 1e-6), np.zeros(k)
        self._rows = np.zeros(0, dtype=int)  # rows of the last solution's working set
        self._loaded = 0                      # rows written into the model's arrays
        self._loaded_rows = self._rows
        # set up now (≈ 0.3 ms: allocation), not at the first step that needs a solver call
        self._model = daqp.Model()
        self._model.settings = {"iter_limit": self.max_iter, "primal_tol": self.tol,
                                "eps_prox": 0.0}
        # every array handed to setup lives as long as the model (DAQP may keep pointers);
        # all rows soft at setup: DAQP sizes its soft-constraint data then, and a row set
        # up hard cannot take soft weights later (measured: corrupted memory)
        self._I, self._f = np.eye(c.n), np.zeros(c.n)
        self._msense[:] = _SOFT
        flag, _ = self._model.setup(self._I, self._f, self._M, self._mb[0], self._mb[1],
                                    self._msense)
        if flag < 0:
            raise RuntimeError(f"DAQP rejected an empty problem of {c.n} variables (flag {flag})")
        self._model.soft_weights(rho_l=self._mrho, rho_u=self._mrho, w_l=self._mw, w_u=self._mw)
        self._msense[:] = 0

    # -- one QP ------------------------------------------------------------------------

    def _factor(self, c: CondensedQp) -> bool:
        """Cholesky factor ``C`` of ``H`` (``C⁻¹ f`` follows on demand) and the widened
        bounds of the row check; False if ``H`` is not ≻ 0."""
        if self._ws is not None:
            ok = self._ws.factor()
            self._C, self._fz = self._ws.C, self._ws.fz
            return ok
        np.add(c.bounds, self._tol, out=self._bt)
        C, info = lapack.dpotrf(c.H, lower=1, clean=0)
        self._C, self._fz = C, None
        return info == 0

    def _linear_term(self, c: CondensedQp) -> np.ndarray:
        """``C⁻¹ f``, the linear term of the least-distance form."""
        if self._fz is None:
            self._fz = lapack.dtrtrs(self._C, c.f, lower=1)[0]
        return self._fz

    def _primal(self, z: np.ndarray) -> np.ndarray:
        """``w = C⁻ᵀ z``."""
        return lapack.dtrtrs(self._C, z, lower=1, trans=1)[0]

    def _moved_active_set(self) -> tuple[np.ndarray, np.ndarray]:
        """The rows and multipliers of :meth:`_warm_lam` ``(True)`` that are nonzero
        (``np.flatnonzero`` and ``take`` of it, from the few active rows instead of all)."""
        rows, lams = [], []
        moved_to = self._moved_to
        for a, la in zip(self._act.tolist(), self._act_lam.tolist()):
            if la != 0.0:
                for r in moved_to[a]:
                    rows.append(r)
                    lams.append(la)
        if not rows:
            return self._no_rows, self._no_lams
        P, lam = np.array(rows, dtype=np.intp), np.array(lams)
        if any(b <= a for a, b in zip(rows, rows[1:])):  # mostly in order already
            order = P.argsort(kind="stable")
            P, lam = P[order], lam[order]
        return P, lam

    def _warm_lam(self, shift: bool) -> np.ndarray:
        """Multipliers of the last solution on all rows, moved one stage on if ``shift``."""
        lam = self._lam_full
        lam[:] = 0.0
        lam[self._act] = self._act_lam
        return lam.take(self._shift) if shift else lam[:-1].copy()

    def _guess(self, c: CondensedQp, warm: bool, shift: bool):
        """The QP's solution from a guessed active set, without DAQP; None if not found.

        Guesses: the last solution's active set as it is (a constraint that binds from the
        same stage on at every step, e.g. a rear-end gap held in steady following) and
        moved one stage on (a constraint fixed in space, approached), the one that came
        true last time first; without a warm start, or when the last active set was empty,
        the unconstrained minimiser. Returns ``w``; the active set is then ``self._act``.
        """
        if not warm:
            self._act, self._act_lam, self._act_data = np.zeros(0, dtype=int), np.zeros(0), None
        tried = None
        order = ((True, False) if self._prefer_shift else (False, True)) if shift else (False,)
        for attempt, moved in enumerate(order):
            if moved:
                guess = self._moved_active_set()
            else:
                guess = (self._act, self._act_lam)
                if self._act_data is None and self._act.size and self._ws is None:
                    self._act_data = self._guess_data(*guess)
            if tried is not None and np.array_equal(guess[0], tried):
                continue
            tried = guess[0]
            self.last_guesses += 1
            data = None
            if guess[0].size == 0:
                w = self._free(c)
            elif self._ws is not None:  # with corrections: the active set may change
                if guess[0].size > self.dims.N * self.dims.nu:
                    continue
                found = self._ws.guess(*guess, _SOLVES[attempt])
                if found is not None:
                    w, P, self._act_lam, solves = found
                    if solves == 1:  # this guess was exact
                        self._prefer_shift = moved
                    elif moved:  # corrected: was it the unmoved set?
                        self._prefer_shift = not np.array_equal(P, self._act)
                    self._act = P
                    self._g_at = w  # self._g holds [w; A w]
                    return w
                continue
            else:
                data = self._guess_data(*guess) if moved else self._act_data
                w = self._on_active_set(c, guess[0], *data)
            if w is not None:
                self._prefer_shift = moved
                if moved:
                    self._act, self._act_lam = guess
                    self._act_data = data
                return w
        return None

    def _factor_free(self, warm: bool, shift: bool) -> tuple[bool, np.ndarray | None]:
        """:meth:`_factor` and :meth:`_guess` where the only guess is the empty active set
        (no warm start, or none active last time): the unconstrained minimiser, with its
        states and slacks, in one native call; the same outcome and state as those two.
        Returns (``H`` ≻ 0, ``w`` or None)."""
        ws = self._ws
        nv = ws.factor_free()
        self._C, self._fz = ws.C, ws.fz
        if nv < 0:
            return False, None
        if not warm:
            self._act, self._act_lam, self._act_data = np.zeros(0, dtype=int), np.zeros(0), None
        self.last_guesses = 1  # the moved and the unmoved set are the same: one guess
        if nv:
            return True, None
        moved = shift and self._prefer_shift  # the guess _guess tries first
        self._prefer_shift = moved
        if moved:
            self._act, self._act_lam, self._act_data = self._no_rows, self._no_lams, None
        w = ws.w.copy()
        self._g_at = self._finished = w  # self._g holds [w; A w], ws the states and slacks
        return True, w

    def _free(self, c: CondensedQp) -> np.ndarray | None:
        """The unconstrained minimiser ``w = −H⁻¹ f`` if it violates no row, else None."""
        if self._ws is not None:
            if self._ws.free():
                return None
            w = self._ws.w.copy()
            self._g_at = w  # self._g holds [w; A w]
            return w
        w = lapack.dpotrs(self._C, c.f, lower=1)[0]
        np.negative(w, out=w)
        return None if self._violated(c, w).size else w

    def _guess_data(self, P: np.ndarray, lp: np.ndarray):
        """For rows ``P`` held on the sides of ``lp``: flat indices of those bounds in
        ``CondensedQp.bounds``, ``−sign(lp)`` and the smallest ``ρ1`` (multiplier cap)."""
        lower = lp < 0.0
        return (P + self._nrow * lower,
                np.where(lower, 1.0, -1.0), float(self._rho1.take(P).min()))

    def _on_active_set(self, c: CondensedQp, P: np.ndarray, side: np.ndarray,
                       sfac: np.ndarray, cap: float):
        """Minimiser with the rows ``P`` held at the bounds ``bounds.flat[side]``, returned
        only if it solves the whole QP (else None). ``sfac = −sign(λ)`` of the guess,
        ``cap`` the smallest ``ρ1`` of the rows; ``P`` sorted.

        In the least-distance variables, with ``Y = A_P C⁻ᵀ`` and ``β`` those bounds:
        ``Y Yᵀ λ = −(β + Y C⁻¹ f)``, ``z = −C⁻¹ f − Yᵀ λ`` (equality-constrained QP). It
        is the QP's unique solution iff the KKT conditions hold: ``λ`` has the guessed
        signs and stays below ``ρ1`` on soft rows (so their slack is zero), the rows of
        ``P`` are at their bounds and every row within its bounds, to ``tol``. (A
        multiplier above the smallest ``ρ1`` of the guess rejects it: DAQP then decides.)
        Input rows ``P < n`` are unit vectors.
        """
        k, n = P.size, c.n
        if k > n:
            return None
        if self._Y.shape[0] < k:
            self._Y = np.empty((2 * k, n))
        Y = self._Y[:k]
        if P[0] < n:
            nb = int(np.searchsorted(P, n))
            Y[:nb] = 0.0
            Y[np.arange(nb), P[:nb]] = 1.0
            np.take(c.A, P[nb:] - n, axis=0, out=Y[nb:], mode="clip")
        else:
            np.take(c.A, P - n, axis=0, out=Y, mode="clip")
        Yt = Y.T  # Fortran order (n, k): BLAS reads it without a copy
        if self._multi_rhs:
            blas.dtrsm(1.0, self._C, Yt, lower=1, overwrite_b=1)
        else:  # see __init__: one vector at a time
            for i in range(k):
                Y[i] = lapack.dtrtrs(self._C, Y[i], lower=1)[0]
        fz = self._linear_term(c)
        beta = self._bflat.take(side)
        rhs = blas.dgemv(1.0, Yt, fz, 1.0, beta, trans=1)  # Y C⁻¹ f + β
        S = blas.dsyrk(1.0, Yt, trans=1)  # Y Yᵀ (upper triangle)
        _, nlam, info = lapack.dposv(S, rhs, lower=0, overwrite_a=1, overwrite_b=1)
        if info != 0:
            return None
        mu = nlam * sfac  # sign(λ) λ with λ = −nlam
        if not (mu.min() >= 0.0 and mu.max() <= cap):
            return None  # a row leaves the active set, or a soft row needs slack
        z = blas.dgemv(1.0, Yt, nlam, -1.0, fz)  # z = −C⁻¹ f − Yᵀ λ
        w = lapack.dtrtrs(self._C, z, lower=1, trans=1, overwrite_b=1)[0]
        if self._violated(c, w).size or not np.abs(self._g.take(P) - beta).max() <= self.tol:
            return None
        return w

    def _violated(self, c: CondensedQp, w: np.ndarray, skip: np.ndarray | None = None) -> np.ndarray:
        """Indices of rows (inputs first, then ``A``) violated by more than ``tol`` at ``w``,
        except the rows ``skip`` (rows that do not depend on ``w`` never are)."""
        g, bt, hit, low = self._g, self._bt, self._hit, self._low
        self._g_at = w
        g[:c.n] = w
        np.matmul(c.A, w, out=g[c.n:])
        np.greater(g, bt[0], out=hit)
        np.less(g, bt[1], out=low)
        hit |= low
        if skip is not None:
            hit[skip] = False
        return np.flatnonzero(hit)

    def _load(self, c: CondensedQp, rows: np.ndarray, lam: np.ndarray | None) -> int:
        """Write the working ``rows`` into the model (set up or updated); DAQP's flag.

        ``lam`` (all rows) gives the initial active set; None = cold start.
        """
        k, n = rows.size, c.n
        if k > self._cap:
            self._capacity(c, 2 * k)
        M, old = self._M, self._loaded  # rows in the model now (the rest are zero)
        same = k == old and np.array_equal(rows, self._loaded_rows)  # weights unchanged
        if k:
            nb = int(np.searchsorted(rows, n))  # input rows first (indices sorted)
            a = np.zeros((k, n))
            a[np.arange(nb), rows[:nb]] = 1.0
            a[nb:] = c.A.take(rows[nb:] - n, axis=0)
            if self._multi_rhs and k > 2:  # rows a C⁻ᵀ in one solve
                M[:k] = lapack.dtrtrs(self._C, a.T, lower=1)[0].T
            else:  # one vector solve per row: a threaded OpenBLAS stalls (ms) on multi-RHS
                for i in range(k):
                    M[i] = lapack.dtrtrs(self._C, a[i], lower=1)[0]
            self._mb[:, :k] = self._b[:, rows]
            sense = self._soft.take(rows)
            if lam is not None:
                lr = lam.take(rows)
                sense[lr != 0.0] |= _ACTIVE
                sense[lr < 0.0] |= _LOWER
            self._msense[:k] = sense
            self._mrho[:k], self._mw[:k] = self._rho.take(rows), self._wts.take(rows)
        if old > k:
            M[k:old] = 0.0
            self._mb[0, k:old], self._mb[1, k:old], self._msense[k:old] = np.inf, -np.inf, 0
            self._mrho[k:old], self._mw[k:old] = 1e-6, 0.0
        self._rows, self._loaded, self._loaded_rows = rows, k, rows
        flag = self._model.update(f=self._linear_term(c), A=M, bupper=self._mb[0],
                                  blower=self._mb[1], sense=self._msense)
        if flag >= 0 and (k or old) and not same:
            self._model.soft_weights(rho_l=self._mrho, rho_u=self._mrho, w_l=self._mw, w_u=self._mw)
        return flag

    def _working_set(self, c: CondensedQp, lam: np.ndarray | None):
        """DAQP on working sets of rows (module doc); ``(w, exitflag, rounds, iters, s, λ)``
        with ``λ`` the multipliers of ``self._rows`` and ``s`` the solver's own time."""
        b = self._b  # DAQP's bounds: rows that do not depend on w unbounded
        np.copyto(b, c.bounds)
        b[:, self._zero] = self._unbounded
        solver_s, iters, rounds = 0.0, 0, 0
        w, exitflag, info = self._no_solution, _NONCONVEX, {"lam": np.zeros(0)}
        if not self.screen:
            rows = np.arange(self._nrow)
        else:  # violated at w = 0 (the linearisation point) or active last time
            mask = (b[0] < 0.0) | (b[1] > 0.0)
            if lam is not None:
                mask |= lam != 0.0
            rows = np.flatnonzero(mask)
        while True:
            if rows.size == 0:  # unconstrained minimiser w = −H⁻¹ f: no DAQP call
                exitflag, info = 1, {"lam": np.zeros(0)}
                self._rows = rows
                if self._ws is not None:
                    nv = self._ws.free()
                    w = self._ws.w.copy()
                    self._g_at = w
                    new = self._ws.viol[:nv].copy()
                else:
                    w = lapack.dpotrs(self._C, c.f, lower=1)[0]
                    np.negative(w, out=w)
                    new = self._violated(c, w)
                if new.size == 0:
                    break
                rows = new
            rounds += 1
            flag = self._load(c, rows, lam)
            if flag < 0:
                exitflag = flag
                break
            z, _, exitflag, info = self._model.solve()
            solver_s += float(info["solve_time"])
            iters += int(info["iterations"])
            if lam is not None and exitflag < 0 and exitflag != _ITERLIMIT:
                self._model.update(sense=self._msense & _SOFT)  # rejected warm start
                z, _, exitflag, info = self._model.solve()
                solver_s += float(info["solve_time"])
                iters += int(info["iterations"])
            if exitflag > 0 or exitflag == _ITERLIMIT:
                w = self._primal(z)
            if exitflag <= 0 or rows.size == self._nrow:
                break
            new = self._violated(c, w, skip=rows)
            if new.size == 0:
                break
            rows = np.arange(self._nrow) if rounds >= self.max_rounds else np.union1d(rows, new)
            lam = np.zeros(self._nrow)
            lam[self._rows] = info["lam"][:self._rows.size]
        return w, exitflag, rounds, iters, solver_s, info["lam"][:self._rows.size]

    def solve_condensed(self, c: CondensedQp) -> QpSolution:
        """Solve a condensed QP (fast path: the caller built ``c`` in place).

        The soft-row weights (``c.rho1``, ``c.rho2``) and the row structure are read when a
        QP object is first seen (a builder refills one object with fixed weights); a QP of
        changed weights must come as another object or through :meth:`solve`.
        """
        t0 = time.perf_counter()
        n, N, nu = c.n, self.dims.N, self.dims.nu
        if c is not self._source:  # a builder's QP keeps its weights; solve() re-checks
            self._buffers(c)
            self._source = c
        warm = self.warm_start and self._act is not None
        shift = self._new_step or not self._stepped
        self._new_step = False
        solver_s, iters, rounds, exitflag = 0.0, 0, 0, _NONCONVEX
        w, act = self._no_solution, None
        self._g_at = self._finished = None
        self.last_guesses = 0
        t1 = time.perf_counter()
        if self._ws is not None and self.screen and not (warm and self._act.size):
            factored, found = self._factor_free(warm, shift)  # the only guess: no active row
        else:
            factored = self._factor(c)
            found = self._guess(c, warm, shift) if factored and self.screen else None
        if found is not None:  # no DAQP call
            w, act, exitflag = found, self._act, 1
            self._rows = act
        elif factored:
            w, exitflag, rounds, iters, solver_s, lam_rows = self._working_set(
                c, self._warm_lam(shift) if warm else None)
        t2 = time.perf_counter()
        status = (QpStatus.SOLVED if exitflag > 0 else
                  QpStatus.INACCURATE if exitflag == _ITERLIMIT else QpStatus.FAILED)
        if not math.isfinite(w @ w):
            status = QpStatus.FAILED
        if status != QpStatus.SOLVED:
            self._act = self._act_lam = None
        elif act is None:  # DAQP's (or the unconstrained) solution
            on = lam_rows != 0.0
            self._act, self._act_lam, self._act_data = self._rows[on], lam_rows[on], None
        self.last_rounds, self.last_rows = rounds, int(self._rows.size)
        if w is self._no_solution:
            w = w.copy()
        if self._finished is w:  # the states and slacks came with w (_factor_free)
            x, slack = self._ws.solution()
        elif self._ws is not None and self._g_at is w:  # self._g holds [w; A w]
            self._ws.w[:] = w
            x, slack = self._ws.finish()
        else:
            x, slack = c.states(w), c.slack(w, self._g[n:] if self._g_at is w else None)
        return QpSolution(x, w.reshape(N, nu), slack, status, iters,
                          1e3 * (time.perf_counter() - t0),
                          {"exitflag": int(exitflag), "solver_ms": 1e3 * solver_s,
                           "native_ms": 1e3 * (t2 - t1), "warm": warm, "rounds": rounds,
                           "guesses": self.last_guesses, "rows": int(self._rows.size)})
