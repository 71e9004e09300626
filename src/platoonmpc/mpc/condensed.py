"""Compiled condensing: stage parameters straight to the condensed QP in native code.

:class:`CondensedBuilder` composes the stage map of :class:`~platoonmpc.mpc.stage.StageData`
(built from the same augmented model, so a GP residual mean is included automatically)
with the elimination of the states (:mod:`platoonmpc.qp.condensed`) in one CasADi
function, compiled through :func:`platoonmpc.codegen.compiled`:

``(Y = stage outputs, P (NP × N+1), K = weights/boxes) -> H, f, lb, ub, Aᵀ, lbA, ubA, Γᵀ, x̂``

with ``H = Σ Γ_tᵀ Q_t Γ_t + blkdiag(R)`` (eq. 12 summed over the horizon, positive definite
since R = 2 diag(S) T_Δu² ≻ 0), ``f``, the rows ``C_t Γ_t + D_t E_t`` of the lane slab,
friction polygon and rear-end bound (III-B.2–4), the state boxes (III-B.1) as rows of
Γ and the increment boxes as simple bounds. The condensing runs by block recursions
(:meth:`CondensedBuilder._function`) of small per-stage kernels in which structural
zeros of the stage blocks are kept out of the code, looped in an MX graph: the
generated C is small (it compiles in seconds) and ≈ 110 k multiply-adds run. The outputs are written by CasADi's buffer interface
straight into the arrays of a :class:`~platoonmpc.qp.condensed.CondensedQp` (transposed
outputs give NumPy's row-major layout), so a step costs two native calls (stage map, condensing)
and no conversion.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..qp.condensed import CondensedQp
from . import stage as st
from .problem import MpccProblem


_COMPILED: dict = {}  # structure key -> (compiled condensing function, zero-row mask)


class _Kernels:
    """Small SX functions of one stage that the condensing loops over (module doc).

    ``ag(y, g) = A g`` and ``cg(y, g) = [C g; g[box]]`` act on one ``nx × nu`` column
    block of ``Γ_t``; ``wg(w, g) = w g`` gives one Hessian block; ``fwd`` and ``bwd`` are
    the per-stage parts of the forward (``x̂_{t+1}``, ``B_t``, ``D_t``, bounds) and
    backward (``P_t, p_t``, ``W_t = B_tᵀ P_{t+1}``, ``H_tt``, ``f_t``) recursions.
    Structural zeros of the stage blocks are kept out of their code.
    """

    def __init__(self, stage, dims, box: np.ndarray):
        nx, nu, nb, bl = dims.nx, dims.nu, len(box), box.tolist()
        self.nK = 15 + 3 * nb
        y, p, K = ca.SX.sym("y", stage.n_out), ca.SX.sym("p", st.NP), ca.SX.sym("K", self.nK)
        b = {}
        for key in ("A", "B", "b", "Q", "q", "C", "D", "lg", "ug"):
            sl, shape = stage.layout[key]
            v = y[sl]
            if len(shape) == 2:
                v = ca.reshape(v, shape[1], shape[0]).T  # blocks are stored row-major
                if key in "ABQCD":
                    v = ca.sparsify(v * ca.DM(dims.block_pattern(key).astype(float)))
            b[key] = v
        R, S2, du_lb, du_ub, T_du = (K[3 * i:3 * i + 3] for i in range(5))
        xi_lb, xi_ub, T_b = (K[15 + nb * i:15 + nb * (i + 1)] for i in range(3))
        g, xh = ca.SX.sym("g", nx, nu), ca.SX.sym("xh", nx)
        self.ag = ca.Function("cond_ag", [y, g], [b["A"] @ g])
        self.cg = ca.Function("cond_cg", [y, g], [ca.vertcat(b["C"] @ g, g[bl, :])])
        w = ca.SX.sym("w", nu, nx)
        self.wg = ca.Function("cond_wg", [w, g], [w @ g])
        g0, xi, dw = b["C"] @ xh, p[st.P_XI][bl], p[st.P_W]
        self.fwd = ca.Function("cond_fwd", [y, p, K, xh], [
            b["A"] @ xh + b["b"], b["B"], ca.vertcat(b["D"], ca.SX(nb, nu)),
            ca.vertcat(b["lg"] - g0, (xi_lb - xi) / T_b - xh[bl]),
            ca.vertcat(b["ug"] - g0, (xi_ub - xi) / T_b - xh[bl]),
            (du_lb - dw) / T_du, (du_ub - dw) / T_du])
        Pn, pn = ca.SX.sym("P", nx, nx), ca.SX.sym("pv", nx)
        W = b["B"].T @ Pn
        Hii = W @ b["B"] + ca.diag(R)
        M = b["A"].T @ Pn @ b["A"]
        self.bwd = ca.Function("cond_bwd", [y, p, K, Pn, pn, xh], [
            W, ca.tril(Hii) + ca.tril(Hii, False).T, b["B"].T @ pn + S2 * dw,
            b["Q"] + ca.tril(M) + ca.tril(M, False).T, b["Q"] @ xh + b["q"] + b["A"].T @ pn])
        self.term = ca.Function("cond_term", [y, xh], [ca.densify(b["Q"]), b["Q"] @ xh + b["q"]])

    @staticmethod
    def over_blocks(fn: ca.Function, k: int) -> ca.Function:
        """``fn`` looped over ``k`` column blocks of its second input (first one shared)."""
        return fn.map(f"{fn.name()}_{k}", "serial", k, [0], [])


class CondensedBuilder:
    """Condensed QP of the MPCC from compiled code (fast path of the controller).

    Parameters
    ----------
    problem : MpccProblem
        Supplies the stage map, the boxes, weights and scalings, and the stage
        parameter buffer (:meth:`MpccProblem.fill`).
    """

    def __init__(self, problem: MpccProblem):
        self.problem = problem
        dims = problem.dims
        N, nxi = dims.N, dims.nx
        box = np.flatnonzero(np.isfinite(problem.xi_lb) | np.isfinite(problem.xi_ub))
        self.qp = CondensedQp(dims, box)
        self.qp.rho1[:], self.qp.rho2[:] = problem.qp.rho1, problem.qp.rho2
        c = self.qp
        self._K = self._constants(problem, box)
        self._Y = np.zeros((N + 1, problem.stage.n_out))  # stage outputs, column-major
        key = (N, problem.stage.n_out, str(sorted(problem.stage.layout.items())), box.tobytes(),
               tuple((k, v.tobytes()) for k, v in sorted(dims.pattern.items())))
        if key not in _COMPILED:  # building and hashing the code takes seconds: once per process
            fn = self._function(problem, box)
            assert fn.size_out(4) == (c.n, c.m) and fn.size_out(7) == (c.n, (N + 1) * nxi)
            _COMPILED[key] = compiled(fn), self._zero_rows
        fn, zero_rows = _COMPILED[key]
        self.qp.zero_rows[:] = zero_rows
        # two native calls, linked by the stage-output buffer: the stage map (compiled
        # per model) and the condensing (compiled once per horizon and block pattern)
        self._sbuf, self._stage_eval = problem.stage.fn.buffer()
        self._sbuf.set_arg(0, memoryview(problem.P_rows))
        self._sbuf.set_res(0, memoryview(self._Y))
        self._buf, self._cond_eval = fn.buffer()
        for i, arr in enumerate((self._Y, problem.P_rows, self._K)):
            self._buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate((c.H, c.f, c.lb, c.ub, c.A, c.lbA, c.ubA, c.Gam, c.xhat)):
            self._buf.set_res(i, memoryview(arr))

    def _constants(self, problem: MpccProblem, box: np.ndarray) -> np.ndarray:
        """Constant data of the condensing function (kept out of its code, see ``_function``)."""
        return np.concatenate([np.diag(problem.qp.R[0]), problem._S2, problem.du_lb, problem.du_ub,
                               problem.T_du, problem.xi_lb[box], problem.xi_ub[box],
                               problem.T_xi[box]])

    def _function(self, problem: MpccProblem, box: np.ndarray) -> ca.Function:
        """Condensing of the stacked stage outputs ``Y`` given ``P`` and constants ``K``.

        Weights, boxes and scalings enter as data ``K`` so the generated code depends
        only on the horizon and the block patterns and is compiled once for all
        configurations that share them. Block recursions keep it O(N² nx² nu): the
        column blocks of ``Γ_{t+1}`` are ``A_t Γ_{t,j}`` and ``B_t``; the Hessian blocks
        are ``H_ij = B_iᵀ P_{i+1} Γ_{i+1,j}`` (i ≥ j) with ``P_t = Q_t + A_tᵀ P_{t+1} A_t``
        and the gradient is ``f_j = B_jᵀ p_{j+1}`` with
        ``p_t = Q_t x̂_t + q_t + A_tᵀ p_{t+1}`` (the sums of eq. (12) over the horizon,
        never forming ``Γᵀ Q Γ``). The MX graph loops small SX kernels (:class:`_Kernels`)
        over stages and column blocks, so the generated C is ~2·10⁴ lines of kernels,
        loops and copies: it builds in seconds (one straight-line SX function of the same
        work, 2.2·10⁵ operations, took the C compiler minutes) and runs as fast.
        """
        dims, stage = problem.dims, problem.stage
        N, nx, nu, ng, nb = dims.N, dims.nx, dims.nu, dims.ng, len(box)
        n = N * nu
        k = _Kernels(stage, dims, box)
        Y = ca.MX.sym("Y", stage.n_out, N + 1)
        P = ca.MX.sym("P", st.NP, N + 1)
        K = ca.MX.sym("K", k.nK)
        G, xh = ca.MX(nx, 0), ca.MX(nx, 1)
        Gs, xhs, rows, lo, hi, lb, ub = [], [], [], [], [], [], []
        for t in range(N + 1):
            y = Y[:, t]
            xn, B, D, lo_t, hi_t, lb_t, ub_t = k.fwd(y, P[:, t], K, xh)
            Gs.append(G)
            xhs.append(xh)
            blocks = [k.over_blocks(k.cg, t)(y, G)] if t > 0 else []
            if t < N:
                blocks.append(D)
                lb.append(lb_t)
                ub.append(ub_t)
            row = ca.horzcat(*blocks)
            rows.append(ca.horzcat(row, ca.MX(ng + nb, n - row.size2())))
            if t == 0:  # x_0 is fixed: no state box
                lo_t = ca.vertcat(lo_t[:ng], -ca.DM.inf(nb))
                hi_t = ca.vertcat(hi_t[:ng], ca.DM.inf(nb))
            lo.append(lo_t)
            hi.append(hi_t)
            if t < N:
                G = ca.horzcat(k.over_blocks(k.ag, t)(y, G), B) if t > 0 else B
                xh = xn
        Pt, pt = k.term(Y[:, N], xhs[N])
        Hoff, Hdiag, f = [None] * N, [None] * N, [None] * N
        for i in range(N - 1, -1, -1):
            W, Hdiag[i], f[i], Pt, pt = k.bwd(Y[:, i], P[:, i], K, Pt, pt, xhs[i])
            Hi = k.over_blocks(k.wg, i)(W, Gs[i + 1][:, :i * nu]) if i > 0 else ca.MX(nu, 0)
            Hoff[i] = ca.horzcat(Hi, ca.MX(nu, n - i * nu))
        Hl = ca.vertcat(*Hoff)  # strictly lower block triangle
        H = Hl + Hl.T + ca.diagcat(*Hdiag)
        A = ca.vertcat(*rows)
        self._zero_rows = np.diff(np.asarray(A.T.sparsity().colind())) == 0
        Gam = ca.vertcat(*[ca.horzcat(g, ca.MX(nx, n - g.size2())) for g in Gs])
        d = ca.densify
        outs = [d(H), d(ca.vertcat(*f)), d(ca.vertcat(*lb)), d(ca.vertcat(*ub)), d(A.T),
                d(ca.vertcat(*lo)), d(ca.vertcat(*hi)), d(Gam.T), d(ca.vertcat(*xhs))]
        return ca.Function(f"mpcc_condense_N{N}", [Y, P, K], outs)

    def build(self, xbar: np.ndarray, ubar: np.ndarray, u_prev: np.ndarray, frame,
              s_ref: np.ndarray, lane_margin: np.ndarray, s_max: np.ndarray) -> CondensedQp:
        """Condensed QP around ``(xbar, ubar)`` (arguments of :meth:`MpccProblem.build`)."""
        self.problem.fill(xbar, ubar, u_prev, frame, s_ref, lane_margin, s_max)
        self._stage_eval()
        self._cond_eval()
        return self.qp
