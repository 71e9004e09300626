"""Compiled condensing: stage parameters straight to the condensed QP in native code.

:class:`CondensedBuilder` composes the stage map of :class:`~platoonmpc.mpc.stage.StageData`
(built from the same augmented model, so a GP residual mean is included automatically)
with the elimination of the states (:mod:`platoonmpc.qp.condensed`) in one CasADi
function, compiled through :func:`platoonmpc.codegen.compiled`:

``(Y = stage outputs, P (NP × N+1), K = weights/boxes) -> f, lb, ub, lbA, ubA, x̂,``
``rows of A, Γ and H`` (``Γ`` = the states' input map, ``x = Γ w + x̂``)

with ``H = Σ Γ_tᵀ Q_t Γ_t + blkdiag(R)`` (eq. 12 summed over the horizon, positive definite
since R = 2 diag(S) T_Δu² ≻ 0), ``f``, the rows ``C_t Γ_t + D_t E_t`` of the lane slab,
friction polygon and rear-end bound (III-B.2–4), the state boxes (III-B.1) as rows of
Γ and the increment boxes as simple bounds.

**Structure.** The work is organised by *rows of the outputs*, which is NumPy's
row-major layout of :class:`~platoonmpc.qp.condensed.CondensedQp`: every row of ``Γ_{t+1}``
is a short linear combination of rows of ``Γ_t`` (``Γ_{t+1}[i] = Σ_k A_t[i,k] Γ_t[k] +
B_t[i] E_t``), every general row of ``A`` one of rows of ``Γ_t`` (the lane row uses
``X, Y``, each of the 16 friction rows ``v_x, D_prev`` plus ``D_t[r]``, the rear row
``X, Y, s``), a state-box row *is* a row of ``Γ_t``, and the Hessian rows below the
diagonal are ``H[3i+l, :3i] = W_i[l] Γ_{i+1}[:, :3i]`` with ``W_i = B_iᵀ P_{i+1}``,
``P_i = Q_i + A_iᵀ P_{i+1} A_i`` (backward recursion, never forming ``Γᵀ Q Γ``). Each such
row is one call of a small SX *row kernel* specialised to its stage (width ``3t``) and to
the structural sparsity of the rows it combines, which is exact: block patterns
(``dims.block_pattern``) restricted to the entries the stage function does not fix at
zero, propagated through the recursion (a column of ``Δu_t`` for ``v_s`` only reaches
``s`` and ``v_s,prev``; the ``u_prev`` rows of ``A_t`` are diagonal). Rows of the same kind
share a kernel (e.g. 16 friction rows, Γ rows 3–5): 220 row kernels, 676 kernel calls,
≈ 4.8·10⁴ multiplications and 3.4·10⁴ additions per call; the generated C has
≈ 5.8·10⁴ lines (≈ 0.6 MB of machine code) and compiles in ≈ 17–20 s (cold cache). Per
stage one generic kernel gathers the row coefficients and gives ``x̂_{t+1}`` and the
bounds; one generic backward kernel gives ``P_i, p_i``, the rows ``[W_i[l], H_ii[l]]``
and ``f_i``; a last kernel copies the lower Hessian rows into the upper parts of the
rows (symmetry, exact).

**Output.** Every row of ``A``, ``Γ`` and ``H`` is its own output of the compiled function
(a row of ``H`` as two: up to the diagonal block, and after it), only up to its last
structural nonzero, written straight into the row of the
:class:`~platoonmpc.qp.condensed.CondensedQp` array: the generated C is called through
ctypes with its kernels writing the outputs in place (:func:`~platoonmpc.codegen.direct_outputs`:
no copy out of the work vector) and one work vector per thread shared by all controllers
(:class:`~platoonmpc.codegen.CompiledCall`; 0.3 MB that stay in the caches instead of one
copy per car; hot 26 → 24 µs, with evicted caches 41 → 37 µs); without a compiler CasADi's
buffer interface evaluates the same function into the same places. The structural zeros after it (and
whole zero rows) are never written, they stay the zeros the arrays were created with
(nothing else writes into them). So a step costs two native calls (stage map, condensing) and no conversion. Measured
(``benchmarks/bench_condensing.py``, load ≈ 1.3): the condensing call ≈ 23 µs median when
hot (was ≈ 160 µs with per-block kernels looped in an MX graph and densified/transposed
outputs), ≈ 105 µs with all caches evicted; inside the closed loop
(``benchmarks/profile_step.py``, caches shared with the rest of the step) ≈ 66 µs (was
≈ 180 µs): there the time is mostly fetching the code and the output rows, not flops.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..codegen import compiled, compiled_call
from ..qp.condensed import CondensedQp
from . import stage as st
from .problem import MpccProblem


_COMPILED: dict = {}  # structure key -> (compiled condensing, zero-row mask, outputs)


def live_patterns(stage, dims) -> dict[str, np.ndarray]:
    """Block patterns of ``dims`` restricted to entries the stage function does not fix at 0."""
    e = stage.stage_fn(ca.SX.sym("P", st.NP))
    live = np.array([not e[k].is_zero() for k in range(stage.n_out)])
    out = {}
    for key in "ABQCD":
        sl, shape = stage.layout[key]
        out[key] = dims.block_pattern(key) & live[sl].reshape(shape)
    return out


def _prefix(v: np.ndarray) -> int:
    """Length of ``v`` up to its last True entry."""
    nz = np.flatnonzero(v)
    return int(nz[-1]) + 1 if nz.size else 0


class _Graph:
    """Builds the condensing as an MX graph of SX kernels (module doc)."""

    def __init__(self, problem: MpccProblem, box: np.ndarray):
        dims, stage = problem.dims, problem.stage
        self.N, self.nx, self.nu, self.ng, self.nb = dims.N, dims.nx, dims.nu, dims.ng, len(box)
        self.n, self.box, self.stage = dims.N * dims.nu, box, stage
        self.pat = live_patterns(stage, dims)
        self.nK = 15 + 3 * self.nb
        self._rows: dict = {}
        self._memo: dict = {}

    def _once(self, key, build):
        """One Function object per key (the code generator shares the code of identical objects)."""
        if key not in self._memo:
            self._memo[key] = build()
        return self._memo[key]

    # ---------------------------------------------------------------- kernels
    def row_kernel(self, pats: tuple, extra: tuple, L: int) -> ca.Function:
        """``out[c] = Σ_k coef_k g_k[c] + Σ_e coef_{K+e} [c = extra_e]`` for ``c < L``.

        ``pats[k]`` is the structural pattern of the input row ``g_k`` (its length is that
        of ``g_k``); entries outside it are never read.
        """
        key = (tuple(p.tobytes() for p in pats), extra, L)
        if key not in self._rows:
            K = len(pats)
            coef = ca.SX.sym("c", K + len(extra))
            gs = [ca.SX.sym(f"g{k}", p.size) for k, p in enumerate(pats)]
            out = []
            for c in range(L):
                terms = [coef[k] * gs[k][c] for k, p in enumerate(pats) if c < p.size and p[c]]
                terms += [coef[K + e] for e, ce in enumerate(extra) if ce == c]
                acc = ca.SX(0)
                for i, term in enumerate(terms):
                    acc = term if i == 0 else acc + term
                out.append(acc)
            self._rows[key] = ca.Function(f"cond_row{len(self._rows)}", [coef, *gs],
                                          [ca.densify(ca.vertcat(*out)) if L else ca.DM(0, 1)])
        return self._rows[key]

    def _blocks(self, y):
        b = {}
        for key in ("A", "B", "b", "Q", "q", "C", "D", "lg", "ug"):
            sl, shape = self.stage.layout[key]
            v = y[sl]
            if len(shape) == 2:
                v = ca.reshape(v, shape[1], shape[0]).T  # blocks are stored row-major
                if key in self.pat:
                    v = ca.sparsify(v * ca.DM(self.pat[key].astype(float)))
            b[key] = v
        return b

    def stage_kernel(self, first: bool, last: bool) -> ca.Function:
        """Per stage: row coefficients, ``x̂_{t+1}``, row bounds, increment bounds."""
        return self._once(("stage", first, last), lambda: self._stage_kernel(first, last))

    def _stage_kernel(self, first: bool, last: bool) -> ca.Function:
        nb, bl = self.nb, self.box.tolist()
        y, p, K = ca.SX.sym("y", self.stage.n_out), ca.SX.sym("p", st.NP), ca.SX.sym("K", self.nK)
        xh = ca.SX(self.nx, 1) if first else ca.SX.sym("xh", self.nx)
        b = self._blocks(y)
        du_lb, du_ub, T_du = K[6:9], K[9:12], K[12:15]
        xi_lb, xi_ub, T_b = (K[15 + nb * i:15 + nb * (i + 1)] for i in range(3))
        outs = []
        if not last:
            for i in range(self.nx):
                v = ca.vertcat(*[b["A"][i, k] for k in np.flatnonzero(self.pat["A"][i])],
                               *[b["B"][i, j] for j in np.flatnonzero(self.pat["B"][i])])
                outs.append(ca.densify(v))
        for r in range(self.ng):
            v = [b["C"][r, k] for k in np.flatnonzero(self.pat["C"][r])]
            if not last:
                v += [b["D"][r, j] for j in np.flatnonzero(self.pat["D"][r])]
            outs.append(ca.densify(ca.vertcat(*v)))
        g0 = b["C"] @ xh
        if first:  # x_0 is fixed: no state box
            lo = ca.vertcat(b["lg"] - g0, -ca.DM.inf(nb))
            hi = ca.vertcat(b["ug"] - g0, ca.DM.inf(nb))
        else:
            xi = p[st.P_XI][bl]
            lo = ca.vertcat(b["lg"] - g0, (xi_lb - xi) / T_b - xh[bl])
            hi = ca.vertcat(b["ug"] - g0, (xi_ub - xi) / T_b - xh[bl])
        outs += [ca.densify(lo), ca.densify(hi)]
        if first:
            outs.append(ca.DM.zeros(self.nx))  # x̂_0
        if not last:
            dw = p[st.P_W]
            outs += [ca.densify(b["A"] @ xh + b["b"]), (du_lb - dw) / T_du, (du_ub - dw) / T_du]
        ins = [y, p, K] + ([] if first else [xh])
        return ca.Function(f"cond_stage{int(first)}{int(last)}", ins, outs)

    def backward_kernel(self, first: bool, term: bool = False) -> ca.Function:
        """Rows ``[W_i[l], H_ii[l]]``, ``f_i``, ``P_i``, ``p_i`` (``term``: ``P_N, p_N``)."""
        return self._once(("bwd", first, term), lambda: self._backward_kernel(first, term))

    def _backward_kernel(self, first: bool, term: bool) -> ca.Function:
        nx, nu = self.nx, self.nu
        y, p, K = ca.SX.sym("y", self.stage.n_out), ca.SX.sym("p", st.NP), ca.SX.sym("K", self.nK)
        xh = ca.SX(nx, 1) if first else ca.SX.sym("xh", nx)
        b = self._blocks(y)
        if term:
            return ca.Function("cond_term", [y, xh], [ca.densify(b["Q"]),
                                                      ca.densify(b["Q"] @ xh + b["q"])])
        Pn, pn = ca.SX.sym("Pn", nx, nx), ca.SX.sym("pn", nx)
        R, S2, dw = K[0:3], K[3:6], p[st.P_W]
        W = b["B"].T @ Pn
        Hii = W @ b["B"] + ca.diag(R)
        Hii = ca.densify(ca.tril(Hii) + ca.tril(Hii, False).T)
        outs = [ca.densify(ca.vertcat(W[l, :].T, Hii[l, :].T)) for l in range(nu)]
        outs += [ca.densify(b["B"].T @ pn + S2 * dw)]
        if not first:
            M = b["A"].T @ Pn @ b["A"]
            outs += [ca.densify(b["Q"] + ca.tril(M) + ca.tril(M, False).T),
                     ca.densify(b["Q"] @ xh + b["q"] + b["A"].T @ pn)]
        ins = [y, p, K, Pn, pn] + ([] if first else [xh])
        return ca.Function(f"cond_bwd{int(first)}", ins, outs)

    def mirror_kernel(self) -> ca.Function:
        """Upper parts ``H[r, r_blk+nu:]`` of the rows from the lower rows (symmetry)."""
        N, nu, n = self.N, self.nu, self.n
        low = [ca.SX.sym(f"h{r}", nu * (r // nu + 1)) for r in range(n)]
        up = [ca.vertcat(*[low[c][r] for c in range(nu * (r // nu + 1), n)]) for r in range(n)]
        return ca.Function("cond_mirror", low, [ca.densify(u) for u in up])

    # ---------------------------------------------------------------- graph
    def function(self) -> tuple[ca.Function, np.ndarray, list]:
        """The condensing function, its zero-row mask and its output targets."""
        N, nx, nu, ng, nb, n = self.N, self.nx, self.nu, self.ng, self.nb, self.n
        row = ng + nb
        Ap, Bp, Cp, Dp = (self.pat[k] for k in "ABCD")
        Y = ca.MX.sym("Y", self.stage.n_out, N + 1)
        P = ca.MX.sym("P", st.NP, N + 1)
        K = ca.MX.sym("K", self.nK)
        gpat = np.zeros((nx, n), dtype=bool)  # structural pattern of Γ_t
        G = [ca.MX(0, 1)] * nx  # rows of Γ_t, each up to its last structural nonzero
        pieces, zero_rows = [], np.zeros(((N + 1), row), dtype=bool)
        f, lb, ub, lo, hi, xhs, Gs, gpats = [], [], [], [], [], [], [], []
        ys = [Y[:, t] for t in range(N + 1)]
        xh = None
        for t in range(N + 1):
            first, last = t == 0, t == N
            Ls = [_prefix(gpat[k]) for k in range(nx)]
            Gs.append(G)
            gpats.append(gpat)
            for k in range(nx):
                if Ls[k]:
                    pieces.append(("Gam", (t * nx + k) * n, G[k]))
            o = self.stage_kernel(first, last)(ys[t], P[:, t], K, *([] if first else [xh]))
            o = list(o)
            dyn = [] if last else [o.pop(0) for _ in range(nx)]
            crow = [o.pop(0) for _ in range(ng)]
            lo.append(o.pop(0))
            hi.append(o.pop(0))
            if first:
                xhs.append(o.pop(0))
            # general rows C_t Γ_t + D_t E_t
            for r in range(ng):
                refs = np.flatnonzero(Cp[r])
                extra = () if last else tuple(int(nu * t + j) for j in np.flatnonzero(Dp[r]))
                rp = np.zeros(n, dtype=bool)
                for k in refs:
                    rp |= gpat[k]
                rp[list(extra)] = True
                L = _prefix(rp)
                if L == 0:
                    zero_rows[t, r] = True
                    continue
                fn = self.row_kernel(tuple(gpat[k][:Ls[k]] for k in refs), extra, L)
                pieces.append(("A", (t * row + r) * n, fn(crow[r], *[G[k] for k in refs])))
            for j, k in enumerate(self.box):  # state-box rows are rows of Γ_t
                if Ls[k]:
                    pieces.append(("A", (t * row + ng + j) * n, G[k]))
                else:
                    zero_rows[t, ng + j] = True
            if last:
                break
            xh = o.pop(0)
            xhs.append(xh)
            lb.append(o.pop(0))
            ub.append(o.pop(0))
            # Γ_{t+1}[i] = Σ_k A_t[i,k] Γ_t[k] + B_t[i] E_t
            npat = np.zeros_like(gpat)
            for i in range(nx):
                refs = np.flatnonzero(Ap[i])
                extra = tuple(int(nu * t + j) for j in np.flatnonzero(Bp[i]))
                for k in refs:
                    npat[i] |= gpat[k]
                npat[i, list(extra)] = True
            NG = []
            for i in range(nx):
                refs = np.flatnonzero(Ap[i])
                extra = tuple(int(nu * t + j) for j in np.flatnonzero(Bp[i]))
                L = _prefix(npat[i])
                if L == 0:
                    NG.append(ca.MX(0, 1))
                    continue
                fn = self.row_kernel(tuple(gpat[k][:Ls[k]] for k in refs), extra, L)
                NG.append(fn(dyn[i], *[G[k] for k in refs]))
            G, gpat = NG, npat
        # backward recursion
        Pt, pt = self.backward_kernel(False, term=True)(ys[N], xhs[N])
        low = [None] * N
        f = [None] * N
        for i in range(N - 1, -1, -1):
            first = i == 0
            o = list(self.backward_kernel(first)(ys[i], P[:, i], K, Pt, pt,
                                                  *([] if first else [xhs[i]])))
            w = [o.pop(0) for _ in range(nu)]
            f[i] = o.pop(0)
            if not first:
                Pt, pt = o.pop(0), o.pop(0)
            # H[nu i + l, :nu (i+1)] = [W_i[l] Γ_{i+1}[:, :nu i], H_ii[l]]
            gp, Gn = gpats[i + 1], Gs[i + 1]
            Ls = [_prefix(gp[k]) for k in range(nx)]
            used = [gp[k][:Ls[k]].copy() for k in range(nx)]
            for u in used:  # Γ_{i+1}[:, nu i:] = B_i is in H_ii already
                u[nu * i:] = False
            fn = self.row_kernel(tuple(used), tuple(range(nu * i, nu * (i + 1))), nu * (i + 1))
            low[i] = [fn(w[l], *Gn) for l in range(nu)]
        low = [v for i in range(N) for v in low[i]]
        up = self.mirror_kernel()(*low)
        for r in range(n):  # row r of H: the lower part with the diagonal block, the upper part
            pieces.append(("H", r * n, low[r]))
            if up[r].numel():
                pieces.append(("H", r * n + nu * (r // nu + 1), up[r]))
        outs = [ca.vertcat(*f), ca.vertcat(*lb), ca.vertcat(*ub), ca.vertcat(*lo),
                ca.vertcat(*hi), ca.vertcat(*xhs)] + [e for _, _, e in pieces]
        targets = [("f", 0), ("lb", 0), ("ub", 0), ("lbA", 0), ("ubA", 0),
                   ("xhat", 0)] + [(a, off) for a, off, _ in pieces]
        fn = ca.Function(f"mpcc_condense_N{N}", [Y, P, K], outs)
        return fn, zero_rows.ravel(), targets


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
        N = dims.N
        box = np.flatnonzero(np.isfinite(problem.xi_lb) | np.isfinite(problem.xi_ub))
        self.qp = CondensedQp(dims, box)
        self.qp.rho1[:], self.qp.rho2[:] = problem.qp.rho1, problem.qp.rho2
        self._K = self._constants(problem, box)
        self._Y = np.zeros((N + 1, problem.stage.n_out))  # stage outputs, column-major
        pat = live_patterns(problem.stage, dims)
        key = (N, problem.stage.n_out, str(sorted(problem.stage.layout.items())), box.tobytes(),
               tuple((k, v.tobytes()) for k, v in sorted(pat.items())))
        if key not in _COMPILED:  # building and hashing the code takes seconds: once per process
            fn, zero_rows, targets = self._function(problem, box)
            direct = compiled_call(fn)
            nnz = [fn.nnz_out(i) for i in range(fn.n_out())]  # (each a SWIG call: once)
            _COMPILED[key] = (direct if direct is not None else compiled(fn), zero_rows,
                              [(name, off, n) for (name, off), n in zip(targets, nnz)])
        self._key = key
        self.qp.zero_rows[:] = _COMPILED[key][1]
        # two native calls, linked by the stage-output buffer: the stage map (compiled
        # per model) and the condensing (compiled once per horizon and block pattern)
        self._sbuf, self._stage_eval = problem.stage.fn.buffer()
        self._sbuf.set_arg(0, memoryview(problem.P_rows))
        self._sbuf.set_res(0, memoryview(self._Y))
        self._bind(self.qp)

    def _bind(self, c: CondensedQp) -> None:
        """The condensing's outputs into the arrays of ``c``."""
        fn, _, targets = _COMPILED[self._key]
        inputs = (self._Y, self.problem.P_rows, self._K)
        c.row_len[:] = c.gam_len[:] = 0  # rows never written are zero
        outputs = []
        for name, off, nnz in targets:  # each output into its place, in place
            outputs.append(getattr(c, name).reshape(-1)[off:off + nnz])
            if name in ("A", "Gam"):  # structural row lengths (solvers skip the rest)
                (c.row_len if name == "A" else c.gam_len)[off // c.n] = nnz
        if hasattr(fn, "bind"):  # the generated C through ctypes, a work vector per thread
            self._cond_eval = fn.bind(list(inputs), outputs)
        else:  # without a C compiler: CasADi's own evaluation (same buffers)
            self._buf, self._cond_eval = fn.buffer()
            for i, arr in enumerate(inputs):
                self._buf.set_arg(i, memoryview(arr))
            for i, arr in enumerate(outputs):
                self._buf.set_res(i, memoryview(arr))

    def share(self, other: "CondensedBuilder") -> bool:
        """Build into ``other``'s QP arrays from now on, if it condenses the same structure
        with the same soft-row weights (then every array a step writes, and every
        structural zero it leaves, is the same for both); whether it does.

        Only for builders whose QPs are never needed at the same time: a QP is read by
        the solve after its build, so two controllers may share when each one's build
        and solve are done before the other's build (:func:`share_lockstep_buffers`).
        Nothing else changes: a step writes all the QP it reads.
        """
        if other is self or other._key != self._key or not (
                np.array_equal(other.qp.rho1, self.qp.rho1)
                and np.array_equal(other.qp.rho2, self.qp.rho2)
                and np.array_equal(other.qp.box, self.qp.box)):
            return other is self
        self.qp = other.qp
        self._bind(other.qp)
        return True

    def _constants(self, problem: MpccProblem, box: np.ndarray) -> np.ndarray:
        """Constant data of the condensing function (kept out of its code, see ``_function``)."""
        return np.concatenate([np.diag(problem.qp.R[0]), problem._S2, problem.du_lb, problem.du_ub,
                               problem.T_du, problem.xi_lb[box], problem.xi_ub[box],
                               problem.T_xi[box]])

    def _function(self, problem: MpccProblem, box: np.ndarray):
        """Condensing of the stacked stage outputs ``Y`` given ``P`` and constants ``K``.

        Returns the function, the mask of rows of ``A`` that do not depend on ``w`` and,
        per output, the ``CondensedQp`` array and flat offset it is written to. Weights,
        boxes and scalings enter as data ``K`` so the generated code depends only on the
        horizon and the block patterns and is compiled once for all configurations that
        share them (module doc for the structure).
        """
        return _Graph(problem, box).function()

    def build(self, xbar: np.ndarray, ubar: np.ndarray, u_prev: np.ndarray, frame,
              s_ref: np.ndarray, lane_margin: np.ndarray, s_max: np.ndarray) -> CondensedQp:
        """Condensed QP around ``(xbar, ubar)`` (arguments of :meth:`MpccProblem.build`)."""
        self.problem.fill(xbar, ubar, u_prev, frame, s_ref, lane_margin, s_max)
        self._stage_eval()
        self._cond_eval()
        return self.qp


def share_lockstep_buffers(controllers, group: int) -> int:
    """Let the controllers at the same position of their groups of ``group`` (the groups
    of :func:`~platoonmpc.mpc.horizon.run_lockstep`, in this order) build their QPs into
    one set of arrays (:meth:`CondensedBuilder.share`): a group's phases all end before
    the next group's begin, so each QP is still read only after its own build. At 100
    cars the QPs' ≈ 0.35 MB each otherwise leave the caches every step; ``group`` sets
    stay there. Controllers without a condensing builder are left alone; returns how
    many now share."""
    first: dict[int, CondensedBuilder] = {}
    shared = 0
    for k, ctrl in enumerate(controllers):
        b = getattr(ctrl, "condenser", None)
        if not isinstance(b, CondensedBuilder):
            continue
        slot = k % group
        if slot not in first:
            first[slot] = b
        elif b.share(first[slot]):
            shared += 1
    return shared
