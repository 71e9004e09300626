"""The GP uncertainty layer of the controller: eqs. (6)–(8), (13) and III-B 2–3 per step.

Along the scheduling trajectory (x̄_t, ū_t) — the shifted plan, before the QP, as in the
paper — :class:`GpLayer` computes

1. the Jacobians of the GP-corrected predictor (5), A_x,t = ∂f_nom/∂x + B_d J_t S_x,
   A_u,t = ∂f_nom/∂u + B_d J_t S_u (eqs. 6–7) and, for the ``"lagged"`` regressor,
   A_p,t = B_d J_t S_p (J_t = ∂μ_GP/∂z in closed form, S_· selecting z's entries);
2. the GP latent variance Σ_d^GP(z̄_t) at the regressor z̄_t of the model's kind;
3. the covariance (eq. 8) of the augmented deviation ξ = [x − x̄; u_prev − ū_prev]
   (the OCP state of :mod:`~platoonmpc.mpc.stage` without the virtual s, v_θ): with the
   ancillary law u_t = ū_t − K_t (x_t − x̄_t) and u_prev,t+1 = u_t,

       ξ_t+1 = A_cl,t ξ_t + [B_d; 0] w_t,   A_cl,t = [[A_x,t − A_u,t K_t, A_p,t], [−K_t, 0]],
       Σ_ξ,t+1 = A_cl,t Σ_ξ,t A_cl,tᵀ + [B_d; 0] (Σ_d^GP(z̄_t) + Σ_ν) [B_d; 0]ᵀ,

   so the u_prev block is K_t Σ_x,t K_tᵀ and its cross term −K_t Σ_x,t (docs/gp.md);
   Σ_ξ,0 = blkdiag(Σ_0, 0) (the last command is known). With the paper's z, A_p = 0 and
   the x block is exactly eq. (8): Σ_x,t+1 = (A_x − A_u K) Σ_x (A_x − A_u K)ᵀ + B_d Σ_d B_dᵀ;
4. the lane margin Δ_lat,t = min(β_lane σ_n,t, Δ_lat^max) [m] (III-B 2; the QP builder
   takes metres, its slab rows are normalised) and the ego progress standard deviation
   σ_s,t of eq. (13) with the denominator clamped (III-B 3).

Covariances are of the six vehicle states [X, Y, ψ, v_x, v_y, ω] and the inputs (D, δ):
the progress s and v_θ of the MPCC are virtual and carry no uncertainty; the ego progress
spread is (13).

**Ancillary gain K.** u = ū − K_t (x − x̄_t). K is the infinite-horizon discrete LQR gain
(:func:`~platoonmpc.mpc.uncertainty.lqr_gain`) of the nominal model linearised on a
straight line at heading 0 and cruise (drag-balancing D) for each speed of
``gp.lqr_speeds_mps``, weights ``gp.lqr_q`` (X and Y weighted equally, so the cost is
rotation invariant) and ``gp.lqr_r``. At stage t the gain is interpolated linearly in v̄_x,t
between those designs and rotated to the heading ψ̄_t, K_t = K(v̄_x) T(ψ̄_t)ᵀ
(:func:`~platoonmpc.mpc.uncertainty.rotate_gain`).

**Cost.** The GP is evaluated once per step, here: (i) one compiled map over the stages
gives, from one set of kernel vectors per stage, μ_GP(z̄_t) and its closed-form J_t — the
stage parameters ``P_GP`` of :mod:`~platoonmpc.mpc.stage`, so the QP's dynamics need no GP
code of their own — the kernel vectors k_j(z̄_t), A_x, A_u, A_p and K_t; (ii) Σ_d^GP(z̄_t)
= y²_scale (σ²_f − ‖k_jᵀ R_j‖²) with the Cholesky factor W_j = R_j R_jᵀ as one batched
(N × M)(M × M) BLAS product per output in NumPy (in generated scalar code the same
triangular product costs ~6× more and triples the code); (iii) a compiled call for the
recursion (8) and the margins. Further SQP passes re-linearise the mean only
(:meth:`GpLayer.mean_rows`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..gp.data import nominal_fingerprint
from ..gp.defaults import default_model_path
from ..gp.files import GPModelError
from ..gp.sparse import SparseGP
from ..gp.symbolic import jacobian_expr, kernel_vectors, mean_expr
from ..vehicle.nominal import NominalModel, dynamics_expr, rk4_expr
from ..vehicle.params import VehicleParams
from .model import regressor
from .settings import GpSettings, MpccConfig
from .uncertainty import lqr_gain

NV, NI, ND = 6, 2, 3  # vehicle states, physical inputs, GP outputs
NA = NV + NI          # augmented deviation ξ = [x − x̄; u_prev − ū_prev]
B_D6 = np.vstack([np.zeros((3, 3)), np.eye(3)])


class Tightening(NamedTuple):
    """Outcome of the layer at nodes t = 0 … N (node 0: the measured state).

    Attributes
    ----------
    Sigma : ndarray (N+1, 6, 6)
        Predicted covariance Σ_x,t of [X, Y, ψ, v_x, v_y, ω] (eq. 8): the x block of
        ``Sigma_xi``.
    lane_margin_m : ndarray (N+1,)
        Δ_lat,t [m] (III-B 2).
    sigma_s : ndarray (N+1,)
        σ_s,ego,t [m] (eq. 13).
    var_d : ndarray (N, 3)
        Σ_d^GP(z̄_t) + Σ_ν (diagonal), (m/s)², (m/s)², (rad/s)² per step.
    A_x, A_u, K : ndarray (N, 6, 6), (N, 6, 2), (N, 2, 6)
        GP-corrected Jacobians (6)–(7) and the ancillary gains at t = 0 … N−1.
    A_p : ndarray (N, 6, 2)
        ∂x⁺/∂u_prev = B_d J_t S_p (zero for the paper's regressor).
    Sigma_xi : ndarray (N+1, 8, 8)
        Covariance of the augmented deviation [x − x̄; u_prev − ū_prev] (module notes).
    gp_rows : ndarray (N, 24)
        [μ_GP(z̄_t); J_t row-major, 3 × 7 in the lagged z's columns] per stage: the
        ``P_GP`` rows of :mod:`~platoonmpc.mpc.stage`.
    """

    Sigma: np.ndarray
    lane_margin_m: np.ndarray
    sigma_s: np.ndarray
    var_d: np.ndarray
    A_x: np.ndarray
    A_u: np.ndarray
    K: np.ndarray
    A_p: np.ndarray
    Sigma_xi: np.ndarray
    gp_rows: np.ndarray


def model_file(gs: GpSettings) -> dict[str, str]:
    """Path and SHA-256 of the GP file of ``gs.model`` ("default" = the shipped model).

    Raises
    ------
    GPModelError
        If the file does not exist.
    """
    path = default_model_path() if gs.model == "default" else Path(gs.model)
    if not path.is_file():
        raise GPModelError(f"GP model file not found: {path}")
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def load_gp(gs: GpSettings, model: NominalModel) -> tuple[SparseGP, dict[str, str]]:
    """The GP of ``gs.model`` checked against the nominal ``model``, and :func:`model_file`.

    Raises
    ------
    GPModelError
        Missing or invalid file, or a model trained for a different nominal model.
    """
    info = model_file(gs)
    return SparseGP.load(info["path"], expect=nominal_fingerprint(model)), info


def lqr_schedule(params: VehicleParams, cfg: MpccConfig) -> np.ndarray:
    """LQR gains K(v) (n_v, 2, 6) at heading 0 for the speeds ``cfg.gp.lqr_speeds_mps``."""
    gs = cfg.gp
    nom = NominalModel(params, cfg.Ts, cfg.n_sub)
    q = gs.lqr_q
    Q = np.diag([q[0], q[0], q[1], q[2], q[3], q[4]])
    R = np.diag(gs.lqr_r)
    gains = []
    for v in gs.lqr_speeds_mps:
        D = (params.Croll + params.Cd * v**2) / (params.Cm1 - params.Cm2 * v)
        u = [float(np.clip(D, params.D_min, params.D_max)), 0.0]
        _, A, B = nom.f_disc_jac([0.0, 0.0, 0.0, v, 0.0, 0.0], u)
        gains.append(lqr_gain(np.asarray(A), np.asarray(B), Q, R))
    return np.array(gains)


def _scheduled_gain(K_grid: np.ndarray, speeds, v, psi):
    """K_t = K(v) T(ψ)ᵀ: piecewise-linear in v (clamped to the grid), rotated to ψ (SX)."""
    vs = np.asarray(speeds, float)
    order = np.argsort(vs)
    vs, Kg = vs[order], K_grid[order]
    K = ca.DM(Kg[0])
    for i in range(len(vs) - 1):
        ramp = ca.fmin(ca.fmax((v - vs[i]) / (vs[i + 1] - vs[i]), 0.0), 1.0)
        K = K + ramp * ca.DM(Kg[i + 1] - Kg[i])
    c, s = ca.cos(psi), ca.sin(psi)
    kx, ky = K[:, 0], K[:, 1]
    return ca.horzcat(c * kx - s * ky, s * kx + c * ky, K[:, 2:])


class GpLayer:
    """Compiled eq. (6)–(8), (13) and lane/rear-end margins along the scheduling trajectory.

    Parameters
    ----------
    params : VehicleParams
        Nominal parameters of the car (eq. 1).
    cfg : MpccConfig
        Horizon, T_s, n_sub and the ``gp`` section (margins, Σ_ν, Σ_0, LQR weights).
    gp : SparseGP
        Trained residual model for ``NominalModel(params, cfg.Ts, cfg.n_sub)``.

    Attributes
    ----------
    K_grid : ndarray (n_v, 2, 6)
        LQR designs at ``cfg.gp.lqr_speeds_mps``.
    """

    def __init__(self, params: VehicleParams, cfg: MpccConfig, gp: SparseGP):
        gs, N = cfg.gp, cfg.N
        self.N, self.gp, self.cfg = N, gp, cfg
        self.K_grid = lqr_schedule(params, cfg)
        if gs.process_noise_std == "gp":
            self.var_nu = gp.noise_var_ * gp.y_scale_**2
        else:
            self.var_nu = np.asarray(gs.process_noise_std, float) ** 2
        x, u, up = ca.SX.sym("x", 7), ca.SX.sym("u", 3), ca.SX.sym("u_prev", 3)
        self.lagged = gp.regressor == "lagged"
        z = regressor(x, u, up, gp.regressor)
        f = rk4_expr(lambda a, b: dynamics_expr(params, a, b), x[:NV], u[:NI], cfg.Ts, cfg.n_sub)
        kvec, zs = kernel_vectors(gp, z)
        mu, J = mean_expr(gp, z, kvec), jacobian_expr(gp, z, kvec, zs)
        if not self.lagged:                                   # the stage's z has 7 columns
            J = ca.horzcat(J, ca.SX.zeros(ND, NI))
        rows = ca.vertcat(mu, ca.vec(J.T))                    # P_GP of the stage
        BJ = ca.DM(B_D6) @ J                                  # B_d J_t
        A_x = ca.jacobian(f, x[:NV]) + BJ[:, :3] @ ca.DM(B_D6).T   # eq. (6)
        A_u = ca.jacobian(f, u[:NI]) + BJ[:, 3:5]                  # eq. (7)
        A_p = BJ[:, 5:]
        K = _scheduled_gain(self.K_grid, gs.lqr_speeds_mps, x[3], x[2])
        col = ca.vertcat(x, u, up)
        lin = ca.Function("gp_lin", [col], [ca.vertcat(rows, ca.vec(A_x), ca.vec(A_u),
                                                       ca.vec(A_p), ca.vec(K), *kvec)])
        self._R = np.array([Rt.T for Rt in gp.variance_factors()])     # lower R_j
        self._M = gp.inducing_.shape[0]
        self._lin = _Buffered(compiled(lin.map(N)), [(N, 13)])
        self._mean = None
        if cfg.sqp_passes > 1:   # later passes re-linearise the mean at the new iterate
            mean = ca.Function("gp_mean_rows", [col], [rows])    # no variance in its graph
            self._mean = _Buffered(compiled(mean.map(N)), [(N, 13)])
        # (iii) recursion (8) and margins at every node
        self._prop = _Buffered(compiled(self._propagation(gs, N)),
                               [(N, NV * NV), (N, NV * NI), (N, NV * NI), (N, NI * NV), (N, ND),
                                (N + 1, 10)])
        self._P = np.zeros((N, 13))

    @staticmethod
    def _propagation(gs: GpSettings, N: int) -> ca.Function:
        Ax, Au = ca.SX.sym("Ax", NV * NV, N), ca.SX.sym("Au", NV * NI, N)
        Ap, K = ca.SX.sym("Ap", NV * NI, N), ca.SX.sym("K", NI * NV, N)
        var = ca.SX.sym("var", ND, N)
        F = ca.SX.sym("F", 10, N + 1)        # p_L (2), p_R (2), r (2), Φ, κ, p̄ (2)
        Bd = ca.DM(np.vstack([B_D6, np.zeros((NI, ND))]))
        S = ca.DM(np.diag(np.r_[np.square(gs.initial_std), 0.0, 0.0]))
        sig, lane, sig_s = [], [], []
        for t in range(N + 1):
            if t > 0:
                Kt = ca.reshape(K[:, t - 1], NI, NV)
                A = ca.vertcat(ca.horzcat(ca.reshape(Ax[:, t - 1], NV, NV)
                                          - ca.reshape(Au[:, t - 1], NV, NI) @ Kt,
                                          ca.reshape(Ap[:, t - 1], NV, NI)),
                               ca.horzcat(-Kt, ca.SX.zeros(NI, NI)))
                S = A @ S @ A.T + Bd @ ca.diag(var[:, t - 1]) @ Bd.T      # eq. (8), augmented
            f = F[:, t]
            d = f[2:4] - f[0:2]
            width = ca.norm_2(d)
            n_hat = d / width
            sigma_n = ca.sqrt(ca.fmax(ca.bilin(S[:2, :2], n_hat, n_hat), 0.0))
            lane.append(ca.fmin(ca.fmin(gs.beta_lane * sigma_n, gs.delta_lat_max_m),
                                0.5 * width))                                # III-B 2
            tau = ca.vertcat(ca.cos(f[6]), ca.sin(f[6]))
            nrm = ca.vertcat(-ca.sin(f[6]), ca.cos(f[6]))
            e_c = ca.dot(nrm, f[8:10] - f[4:6])
            den = ca.fmax(1 - f[7] * e_c, gs.min_denominator)
            sig_s.append(ca.sqrt(ca.fmax(ca.bilin(S[:2, :2], tau, tau), 0.0)) / den)  # (13)
            sig.append(ca.vec(S))
        return ca.Function(f"gp_prop_{N}", [Ax, Au, Ap, K, var, F],
                           [ca.horzcat(*sig), ca.horzcat(*lane), ca.horzcat(*sig_s)])

    def __call__(self, xbar: np.ndarray, ubar: np.ndarray, frame,
                 u_prev: np.ndarray | None = None) -> Tightening:
        """Covariances and margins along the scheduling trajectory (one step; not re-entrant).

        Parameters
        ----------
        xbar : ndarray (N+1, 7)
            Scheduling states ``[X, Y, ψ, v_x, v_y, ω, s]``; ``xbar[0]`` is measured.
        ubar : ndarray (N, 3)
            Scheduling inputs ``[D, δ, v_θ]``.
        frame : PathFrame
            Road frame at ``xbar[:, 6]`` (border points, position, heading, curvature).
        u_prev : ndarray (3,), optional
            The input applied over the last step (ξ_0's u_prev); needed by a ``"lagged"``
            GP, whose stage t sees u_prev,t = ū_t−1.
        """
        N = self.N
        (out,) = self._lin(self._points(xbar, ubar, u_prev))
        i = np.cumsum([0, 24, NV * NV, NV * NI, NV * NI, NI * NV])
        rows, A_x, A_u, A_p, K = (out[:, i[k]:i[k + 1]] for k in range(5))
        kv = out[:, i[5]:].reshape(N, ND, self._M).transpose(1, 0, 2)
        gp = self.gp
        quad = np.square(kv @ self._R).sum(axis=-1)                        # k_jᵀ W_j k_j
        var_d = (gp.y_scale_[:, None] ** 2 * np.maximum(gp.signal_var_[:, None] - quad, 0.0)).T
        var_d += self.var_nu
        Fm = np.column_stack([frame.p_left, frame.p_right, frame.xy, frame.heading, frame.kappa,
                              xbar[:, :2]])
        S, lane, sig_s = self._prop(A_x, A_u, A_p, K, var_d, Fm)

        def mat(a, r, c):  # column-major stage blocks -> (N, r, c)
            return a.reshape(-1, c, r).transpose(0, 2, 1).copy()
        S_xi = mat(S, NA, NA)
        return Tightening(S_xi[:, :NV, :NV].copy(), lane.ravel().copy(), sig_s.ravel().copy(),
                          var_d, mat(A_x, NV, NV), mat(A_u, NV, NI), mat(K, NI, NV),
                          mat(A_p, NV, NI), S_xi, rows)

    def mean_rows(self, xbar: np.ndarray, ubar: np.ndarray,
                  u_prev: np.ndarray | None = None) -> np.ndarray:
        """``Tightening.gp_rows`` at another trajectory (SQP passes after the first).

        Needs ``cfg.sqp_passes > 1`` at construction. Returns a view of an internal
        buffer, (N, 24).
        """
        if self._mean is None:
            raise RuntimeError("GpLayer was built for one SQP pass; mean_rows is not compiled")
        return self._mean(self._points(xbar, ubar, u_prev))[0]

    def _points(self, xbar, ubar, u_prev) -> np.ndarray:
        """Stage columns [x̄_t; ū_t; ū_t−1] of the compiled maps."""
        P, N = self._P, self.N
        P[:, :7], P[:, 7:10] = xbar[:N], ubar
        if self.lagged:
            if u_prev is None:
                raise ValueError("a GP with the 'lagged' regressor needs u_prev")
            P[0, 10:], P[1:, 10:] = u_prev, ubar[:-1]
        return P


class _Buffered:
    """A compiled function called through persistent column-major NumPy buffers.

    NumPy ↔ DM conversion costs more than these small evaluations; each input is given as
    an array of shape ``(n_col, n_row)`` (C order = the function's column-major layout).
    """

    def __init__(self, fn: ca.Function, in_shapes):
        self._in = [np.zeros(shape) for shape in in_shapes]
        self._out = [np.zeros((fn.size2_out(i), fn.size1_out(i))) for i in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for i, arr in enumerate(self._in):
            self._buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self._out):
            self._buf.set_res(i, memoryview(arr))

    def __call__(self, *args):
        for dst, src in zip(self._in, args):
            dst[...] = src
        self._eval()
        return self._out
