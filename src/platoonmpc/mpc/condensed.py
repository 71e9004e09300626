"""Compiled condensing: stage parameters straight to the condensed QP in native code.

:class:`CondensedBuilder` composes the stage map of :class:`~platoonmpc.mpc.stage.StageData`
(built from the same augmented model, so a GP residual mean is included automatically)
with the elimination of the states (:mod:`platoonmpc.qp.condensed`) in one CasADi
function, compiled through :func:`platoonmpc.codegen.compiled`:

``(Y = stage outputs, P (NP × N+1), K = weights/boxes) -> H, f, lb, ub, Aᵀ, lbA, ubA, Γᵀ, x̂``

with ``H = Σ Γ_tᵀ Q_t Γ_t + blkdiag(R)`` (eq. 12 summed over the horizon, positive definite
since R = 2 diag(S) T_Δu² ≻ 0), ``f``, the rows ``C_t Γ_t + D_t E_t`` of the lane slab,
friction polygon and rear-end bound (III-B.2–4), the state boxes (III-B.1) as rows of
Γ and the increment boxes as simple bounds. Structural zeros of the stage blocks are
kept out of the generated code. The outputs are written by CasADi's buffer interface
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


def _block(Y, P_pattern, layout, key, t):
    """Stage ``t`` block ``key`` of the stacked stage outputs, structural zeros removed."""
    sl, shape = layout[key]
    v = Y[sl, t]
    if len(shape) == 1:
        return v
    rows, cols = shape
    M = ca.reshape(v, cols, rows).T  # blocks are stored row-major
    if P_pattern is not None:
        M = M * ca.DM(P_pattern.astype(float))
    return ca.sparsify(M)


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
        """SX condensing of the stacked stage outputs ``Y`` given ``P`` and constants ``K``.

        Weights, boxes and scalings enter as data ``K`` so the generated code depends
        only on the horizon and the block patterns and is compiled once for all
        configurations that share them. Block recursions keep it O(N² nx² nu): the
        columns of ``Γ_{t+1}`` are ``A_t Γ_t`` and ``B_t``; the Hessian blocks are
        ``H_ij = B_iᵀ P_{i+1} Γ_{i+1,j}`` (i ≥ j) with ``P_t = Q_t + A_tᵀ P_{t+1} A_t``
        and the gradient ``f_j = B_jᵀ p_{j+1}`` with ``p_t = Q_t x̂_t + q_t + A_tᵀ p_{t+1}``
        (the sums of eq. (12) over the horizon, never forming ``Γᵀ Q Γ``).
        """
        dims, stage = problem.dims, problem.stage
        N, nxi, nu = dims.N, dims.nx, dims.nu
        n, nb, bl = N * nu, len(box), box.tolist()
        Y = ca.SX.sym("Y", stage.n_out, N + 1)
        P = ca.SX.sym("P", st.NP, N + 1)
        K = ca.SX.sym("K", 15 + 3 * nb)
        R, S2, du_lb, du_ub, T_du = (K[3 * i:3 * i + 3] for i in range(5))
        xi_lb, xi_ub, T_b = (K[15 + nb * i:15 + nb * (i + 1)] for i in range(3))
        pat = {k: dims.block_pattern(k) for k in "ABQCD"}
        blk = {k: [_block(Y, pat.get(k), stage.layout, k, t) for t in range(N + 1)]
               for k in ("A", "B", "b", "Q", "q", "C", "D", "lg", "ug")}
        A, B, Q = blk["A"], blk["B"], blk["Q"]
        # forward: Γ_t column blocks G[t][j] (j < t) and the free response x̂_t
        G, xh = [[]], [ca.SX(nxi, 1)]
        for t in range(N):
            G.append([ca.sparsify(A[t] @ g) for g in G[t]] + [B[t]])
            xh.append(A[t] @ xh[t] + blk["b"][t])
        Gam = [ca.horzcat(*G[t], ca.SX(nxi, n - t * nu)) for t in range(N + 1)]
        # backward: cost-to-go Hessian P_{t+1} and gradient p_{t+1} of the states
        Hb = [[None] * N for _ in range(N)]  # lower-triangular blocks H_ij, i >= j
        f = [None] * N
        Pt, pt = Q[N], Q[N] @ xh[N] + blk["q"][N]
        for i in range(N - 1, -1, -1):
            W = B[i].T @ Pt
            for j in range(i + 1):
                Hb[i][j] = W @ G[i + 1][j]
            Hb[i][i] = Hb[i][i] + ca.diag(R)
            f[i] = B[i].T @ pt + S2 * P[st.P_W, i]
            if i > 0:
                M = A[i].T @ Pt @ A[i]
                Pt = Q[i] + ca.tril(M) + ca.tril(M, False).T
                pt = Q[i] @ xh[i] + blk["q"][i] + A[i].T @ pt
        Hl = ca.blockcat([[Hb[i][j] if j <= i else ca.SX(nu, nu) for j in range(N)] for i in range(N)])
        lb, ub, rows, lo, hi = [], [], [], [], []
        inf = ca.DM.inf(nb)
        for t in range(N + 1):
            CG = blk["C"][t] @ Gam[t]
            if t < N:
                cols = slice(t * nu, (t + 1) * nu)
                CG[:, cols] = CG[:, cols] + blk["D"][t]
                dw = P[st.P_W, t]
                lb.append((du_lb - dw) / T_du)
                ub.append((du_ub - dw) / T_du)
            g0 = blk["C"][t] @ xh[t]
            rows += [CG, Gam[t][bl, :]]
            lo.append(blk["lg"][t] - g0)
            hi.append(blk["ug"][t] - g0)
            if t == 0:  # x_0 is fixed
                lo.append(-inf)
                hi.append(inf)
            else:
                xi = P[st.P_XI, t][bl]
                lo.append((xi_lb - xi) / T_b - xh[t][bl])
                hi.append((xi_ub - xi) / T_b - xh[t][bl])
        Arows = ca.vertcat(*rows)
        self._zero_rows = np.diff(np.asarray(Arows.T.sparsity().colind())) == 0
        Hs = ca.tril(Hl) + ca.tril(Hl, False).T
        d = ca.densify
        outs = [d(Hs), d(ca.vertcat(*f)), d(ca.vertcat(*lb)), d(ca.vertcat(*ub)), d(Arows.T),
                d(ca.vertcat(*lo)), d(ca.vertcat(*hi)), d(ca.vertcat(*Gam).T), d(ca.vertcat(*xh))]
        return ca.Function(f"mpcc_condense_N{N}", [Y, P, K], outs)

    def build(self, xbar: np.ndarray, ubar: np.ndarray, u_prev: np.ndarray, frame,
              s_ref: np.ndarray, lane_margin: np.ndarray, s_max: np.ndarray) -> CondensedQp:
        """Condensed QP around ``(xbar, ubar)`` (arguments of :meth:`MpccProblem.build`)."""
        self.problem.fill(xbar, ubar, u_prev, frame, s_ref, lane_margin, s_max)
        self._stage_eval()
        self._cond_eval()
        return self.qp
