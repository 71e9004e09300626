"""One compiled, mapped CasADi call giving every stage's QP data (Section III-A/B).

For stage ``t`` the OCP state is ``ξ_t = [x_t; u_{t−1}]`` (7 + 3) and the stage input is
``Δu_t`` (3), with ``u_t = u_{t−1} + Δu_t``; so the decision vector per stage stacks
``x_t, u_{t−1}, Δu_t`` (the paper's ``χ_t`` with the rate bounds as plain input boxes),
and the initial ``ξ_0 = [x_meas; u_applied]`` is fully fixed. The QP is in *step form*
``δξ = ξ − ξ̄`` around the SQP trajectory and in scaled coordinates ``δξ = T_ξ ζ``,
``δΔu = T_Δu ω``.

Per stage, from the linearisation point and the path parameters, the function returns

* dynamics ``A_t, B_t, b_t`` (eq. after (8): ``x⁺ ≈ A x + B u + c``; in step form ``b_t`` is
  the defect ``g(x̄_t, ū_t) − x̄_{t+1}``);
* cost blocks of eq. (12): contouring/lag ``G_t^T Q_e G_t`` and ``2 G_t^T Q_e ē_t`` with
  the errors linearised around ``x̄_t``, heading error ``e_φ = ψ − Φ(s)`` likewise,
  progress ``q_S (s − s_ref)²``, yaw rate, input weight R on ``u_{t−1}``;
* general rows ``C_t ξ + D_t Δu`` in ``[lg, ug]``: the lane slab (III-B.2), the
  friction polygon (III-B.4) and the rear-end bound (III-B.3, eq. 13) on the car's own
  curvilinear position (:func:`ego_progress`), linearised like the others.

**GP mean.** Besides an optional symbolic ``residual`` (embedded and differentiated), every
stage adds the GP mean linearised at its point, B_d (μ̄_t + J̄_t (z − z̄_t)) with
z = [v_x, v_y, ω, D, δ, D_prev, δ_prev], from the parameter rows ``P_GP`` (zero = nominal):
that is exactly the value and first derivative of eq. (5) the linearisation needs
(eqs. 6–7), evaluated once per step with the variance by
:class:`~platoonmpc.mpc.gp_layer.GpLayer`, so the GP-on stage code is the nominal one.

**Friction rows** (III-B.4). The planar acceleration (a_x, a_y) of stage t must lie in
the polygon of ``friction_facets`` facets inscribed in the circle of radius μ g,
cos θ_j a_x + sin θ_j a_y ≤ μ g cos(π/n_f), linearised at the stage's point. With the GP
off, a_x = F_rx(v_x, D)/m (the traction law) and a_y = κ v_x², as in the paper. With the
GP on, a_x is that of the GP-corrected model (5), a_x + (μ̄_vx + J̄_vx (z − z̄))/T_s from the
same rows ``P_GP`` (the plant brakes up to 8.9 m/s² at D = −1 where the traction law
gives 6.7–7.2 m/s² between 30 and 15 m/s: the GP has learnt it), and each facet is shrunk by |cos θ_j| m_t, m_t = β_f σ_ax,t the
margin of row ``P_FRIC`` (σ_ax,t = √Σ_d,vx(z̄_t)/T_s from the layer's variance, capped;
:class:`~platoonmpc.mpc.gp_layer.Tightening`): h_j is linear in a_x with a_y fixed by
the path, so |cos θ_j| σ_ax is its standard deviation and each row holds with probability
Φ(β_f) under the GP. The rows take the GP's a_x correction with its derivatives in the
longitudinal entries of z only (v_x, D, D_prev): a_y is fixed by the path, and with the
lateral entries (v_y, ω, δ, δ_prev) of J̄ in the rows the QP could buy braking budget by
weaving, which the GP's linearisation (not the car) rewards — found in the reliability
campaign, where a follower planned full throttle, then a weave that "relieved" the braking
facet in the linearised rows, and left its lane. Their structure (and the condensing's
compiled code) still differs from the GP-off rows, which are exactly the paper's. The terminal node N has no GP rows (they are the stage maps'
t = 0 … N−1): its a_x is the traction law's.

The path near ``s̄_t`` is a local circular arc through the road's frame at ``s̄_t``
(position, heading, curvature): value and first derivatives of ``e_c, e_l, e_φ`` match
the road's exactly there (∂e_c/∂s = −κ e_l, ∂e_l/∂s = −1 + κ e_c), which is all the
first-order linearisation uses.

**Low speed.** The dynamics use ``cfg.low_speed`` (kinematic blend below the band, brakes
fading at standstill: :mod:`platoonmpc.vehicle.nominal`); the GP rows ``P_GP`` arrive
already faded by the layer. The friction rows' a_x is the traction law of eq. (1) without
the standstill fade (:func:`friction_accel`). Above the band the low-speed
model *is* eq. (1) (to rounding), but its terms still cost ≈ 25 % more instructions; so
the compiled map switches per stage (a CasADi ``Function.if_else``, only one branch
runs) to the same stage written with eq. (1) alone when the linearisation speed is at
least :func:`cruise_speed` (v_hi + 20 m/s² · T_s, so the whole step stays above the
band). The model is the same function; measured on the 21-stage map at cruise: eq. (1)
alone 17.8 µs, the low-speed stage 22.1 µs, the switch 19.6 µs (its MX call copies each
stage's outputs once).
"""

from __future__ import annotations

from collections import OrderedDict

import casadi as ca
import numpy as np

from ..codegen import compiled
from ..qp.ocp import OcpDims
from ..vehicle.params import G, VehicleParams
from .model import B_D, NU, NX, Residual, augmented_step_expr, longitudinal_accel_expr
from .settings import MpccConfig

NXI = NX + NU  # OCP state ξ = [x; u_prev]
# parameter rows of one stage column
P_XI, P_W, P_XN = slice(0, 10), slice(10, 13), slice(13, 20)
P_S0, P_R0, P_PHI0, P_KAP, P_PL, P_PR = 20, slice(21, 23), 23, 24, slice(25, 27), slice(27, 29)
P_SREF, P_MARGIN, P_SMAX, P_WF = 29, 30, 31, 32
P_FRAME = slice(P_S0, P_PR.stop)  # the road frame's rows, in PathFrame.columns() order
assert (P_R0.start, P_PHI0, P_KAP, P_PL.start, P_PR.start) == tuple(P_S0 + k for k in (1, 3, 4, 5, 7))
P_GP = slice(33, 57)  # linearised GP mean at the stage's point: μ̄ (3), J̄ (3×7, row major)
P_FRIC = 57           # GP on: friction margin β σ_ax,t of the stage [m/s²] (module notes)
NP = 58


def path_errors(p, s, s0, r0, phi0, kappa):
    """MPCC errors ``(e_c, e_l, e_φ)`` of position ``p`` at progress ``s`` on the local arc.

    The arc has heading ``Φ(s) = Φ0 + κ (s − s0)`` and passes through ``r0`` at ``s0``
    (second-order position model), so ``e_c = n(s)·(p − r(s))``, ``e_l = t(s)·(p − r(s))``.
    """
    ds = s - s0
    t0 = ca.vertcat(ca.cos(phi0), ca.sin(phi0))
    n0 = ca.vertcat(-ca.sin(phi0), ca.cos(phi0))
    phi = phi0 + kappa * ds
    t = ca.vertcat(ca.cos(phi), ca.sin(phi))
    n = ca.vertcat(-ca.sin(phi), ca.cos(phi))
    r = r0 + t0 * ds + 0.5 * kappa * n0 * ds**2
    d = p - r
    return ca.dot(n, d), ca.dot(t, d), phi


def ego_progress(s, e_c, e_l, kappa, min_denominator: float):
    """Curvilinear position of the car itself, ``s + e_l / (1 − κ e_c)`` [m] (III-B.3).

    The projection onto the path of the position ``p`` whose lag to the progress state
    ``s`` is ``e_l`` (to first order on the local arc: ∂/∂p = τ / (1 − κ e_c), ∂/∂s = 0 at
    e_l = 0), the denominator clamped at ``min_denominator`` as in eq. (13), whose
    σ²_s,ego = τᵀ Σ^xy τ / (1 − κ e_c)² is the variance of exactly this quantity. It is
    μ_s,ego of the rear-end chance constraint: the bound holds the car, not the virtual
    progress ``s``. On ``s`` alone the row let a car whose braking was saturated keep ``s``
    at the bound while its position ran ahead of it, the violation paid as lag error
    ``q_l e_l²``, which the QP then bought back by steering — lengthening the car's path
    and braking with the front tyres' side force — to the lane edge (reliability campaign,
    tests/sim/test_reliability_cases.py).
    """
    return s + e_l / ca.fmax(1 - kappa * e_c, min_denominator)


def cruise_speed(cfg: MpccConfig) -> float:
    """v_x [m/s] from which a stage is computed by eq. (1)'s code (module notes):
    v_hi of the low-speed model plus 20 m/s² · T_s, more than any speed change within a
    step, so every RK4 stage of the step is above the band, where the models coincide."""
    return cfg.low_speed.v_blend[1] + 20.0 * cfg.Ts


def n_rows(cfg: MpccConfig) -> int:
    """General rows per stage: 1 lane slab + friction facets + 1 rear-end."""
    return 2 + cfg.limits.friction_facets


def friction_accel(params: VehicleParams, cfg: MpccConfig, x, u, dz, P):
    """Planar acceleration ``(a_x, a_y)`` [m/s²] of the friction rows (III-B.4, module notes).

    a_x is the traction law F_rx(v_x, D)/m of eq. (1), without the low-speed model's fade of
    the brakes below ``v_stop``: the fade only lowers the braking force (so the rows stay a
    bound on it), and linearised at its foot (≈ 18 m/s² per m/s at 0.13 m/s) it made the
    braking facet of a plan's stopped tail forbid that tail to speed up again (v_N ≤ 0.5 m/s
    whatever the rest of the plan did: in the reliability campaign a car, its plan braked
    to a stop once, planned full throttle now to make up for the stop it could not undo).
    With ``cfg.gp.enabled`` plus the GP's mean
    correction of v_x over the step per T_s, linearised at the stage's point from the rows
    ``P_GP`` (μ̄_vx + J̄_vx (z − z̄)) / T_s (eq. 5; ``dz`` = z − z̄), J̄_vx restricted to
    z's longitudinal entries v_x, D, D_prev (module notes). a_y = κ v_x²: the lateral
    acceleration the path demands.
    """
    ax = longitudinal_accel_expr(params, x[3], u[0])
    if cfg.gp.enabled:
        gp = P[P_GP]
        lon = (0, 3, 5)  # ∂μ_vx/∂(v_x, D, D_prev): the row's a_y is fixed by the path
        ax = ax + (gp[0] + sum(gp[3 + k] * dz[k] for k in lon)) / cfg.Ts
    return ax, P[P_KAP] * x[3] ** 2


def _rowmajor(M):
    return ca.reshape(ca.densify(M).T, -1, 1)


class StageData:
    """Compiled map over the N+1 stages producing scaled step-form QP data.

    Parameters
    ----------
    params : VehicleParams
    cfg : MpccConfig
    residual : callable, optional
        GP residual-mean builder ``residual(z) -> 3×1 SX`` (eq. 3; z of
        :func:`~platoonmpc.mpc.model.residual_kind`, u_prev from ξ); None = nominal.

    Attributes
    ----------
    fn : casadi.Function
        ``fn(P) -> out`` with ``P`` of shape (NP, N+1) and ``out`` (n_out, N+1).
    stage_fn : casadi.Function
        The (SX, not compiled) single-stage function ``fn`` maps, for composition.
    layout : dict[str, tuple[slice, tuple]]
        Output rows and the row-major shape of each block.
    dims : OcpDims
        OCP structure with the structural sparsity of the blocks.
    """

    def __init__(self, params: VehicleParams, cfg: MpccConfig, residual: Residual | None = None):
        P = ca.SX.sym("P", NP)
        outs = self._blocks(P, params, cfg, residual, cfg.low_speed)
        self.layout, flat, off = {}, [], 0
        for key, M in outs.items():
            v = _rowmajor(M)
            shape = (M.size1(), M.size2()) if M.size2() > 1 else (M.size1(),)
            self.layout[key] = (slice(off, off + v.size1()), shape)
            off += v.size1()
            flat.append(v)
        self.n_out = off
        # common subexpressions (the RK4 stages' sin/cos, the AD sweeps) shared: a third
        # fewer instructions, stage map ≈ 31 → 18 µs
        self.stage_fn = ca.Function("mpcc_stage", [P], [ca.cse(ca.vertcat(*flat))])
        self.fn = compiled(self._dispatch(P, params, cfg, residual).map(cfg.N + 1))
        ng = n_rows(cfg)
        pat = {k: np.asarray(ca.DM(outs[k].sparsity(), 1)) > 0 for k in ("A", "B", "Q", "C", "D")}
        pat["Q"] = pat["Q"] | np.eye(NXI, dtype=bool)
        pat["R"] = np.eye(NU, dtype=bool)
        pat["S"] = np.zeros((NU, NXI), dtype=bool)
        self.dims = OcpDims(N=cfg.N, nx=NXI, nu=NU, ng=ng, soft=np.ones(ng, dtype=bool), pattern=pat)

    def _dispatch(self, P, params, cfg, residual) -> ca.Function:
        """``stage_fn``, or with a low-speed model a switch to the same stage on eq. (1)'s
        code where the two coincide (module notes): v̄_x ≥ :func:`cruise_speed`."""
        if cfg.low_speed is None:
            return self.stage_fn
        outs = self._blocks(P, params, cfg, residual, None)
        flat = [_rowmajor(M) for M in outs.values()]
        eq1 = ca.Function("mpcc_stage_eq1", [P], [ca.cse(ca.vertcat(*flat))])
        switch = ca.Function.if_else("mpcc_stage_switch", eq1, self.stage_fn)
        Pm = ca.MX.sym("P", NP)
        return ca.Function("mpcc_stage_d", [Pm], [switch(Pm[3] >= cruise_speed(cfg), Pm)])

    @staticmethod
    def _blocks(P, params: VehicleParams, cfg: MpccConfig, residual: Residual | None,
                low) -> dict:
        """The stage's blocks (module notes) as SX expressions of its parameters ``P``,
        with the prediction model's low-speed part ``low`` (None: eq. 1)."""
        w, lim = cfg.weights, cfg.limits
        xi, dw, xn = P[P_XI], P[P_W], P[P_XN]
        x, up = xi[:NX], xi[NX:]
        wf = P[P_WF]
        Tx = ca.DM(list(cfg.scaling.T_x) + list(cfg.scaling.T_u))
        Tw = ca.DM(cfg.scaling.T_du)
        Txi, Tdu = ca.diag(Tx), ca.diag(Tw)
        # symbolic step variables for the Jacobians (evaluated at zero step)
        dxi, ddw = ca.SX.sym("dxi", NXI), ca.SX.sym("ddw", NU)
        xs, xs_prev = x + dxi[:NX], up + dxi[NX:]
        us = xs_prev + dw + ddw

        def at0(e):
            return ca.substitute(e, ca.vertcat(dxi, ddw), ca.DM.zeros(NXI + NU))

        # dynamics, step form: δx⁺ = A δξ + B δΔu + (g(x̄, ū) − x̄⁺), u = u_prev + Δu; a
        # "lagged" residual also sees u_prev directly, so ∂g/∂u_prev ≠ ∂g/∂u
        g = augmented_step_expr(params, xs, us, cfg.Ts, cfg.n_sub, residual, xs_prev, low)
        gp = P[P_GP]
        dz = ca.vertcat(dxi[3:6], dxi[NX:NX + 2] + ddw[:2], dxi[NX:NX + 2])    # z − z̄
        g = g + ca.DM(B_D) @ (gp[:3] + ca.reshape(gp[3:], 7, 3).T @ dz)
        Jxi, Ju = ca.jacobian(g, dxi), ca.jacobian(g, ddw)
        A_hat = ca.vertcat(Jxi, ca.horzcat(ca.SX.zeros(NU, NX), ca.SX.eye(NU)))
        B_hat = ca.vertcat(Ju, ca.SX.eye(NU))
        b_hat = ca.vertcat(g - xn, ca.SX.zeros(NU))
        A_s = ca.diag(1 / Tx) @ at0(A_hat) @ Txi
        B_s = ca.diag(1 / Tx) @ at0(B_hat) @ Tdu
        b_s = at0(b_hat) / Tx
        # cost, eq. (12), Hessian convention ½ δᵀ H δ + hᵀ δ
        e_c, e_l, phi = path_errors(xs[:2], xs[6], P[P_S0], P[P_R0], P[P_PHI0], P[P_KAP])
        e = ca.vertcat(e_c, e_l, xs[2] - phi)
        G_e = at0(ca.jacobian(e, dxi))
        e_bar = at0(e)
        Qe = ca.diag(ca.vertcat(w.q_c, w.q_l, w.q_phi)) * wf
        H = 2 * G_e.T @ Qe @ G_e
        h = 2 * G_e.T @ Qe @ e_bar
        sel = np.zeros((NXI, NXI))
        sel[5, 5], sel[6, 6] = w.q_omega, w.q_s
        sel = ca.DM(sel) * wf
        sel[NX:, NX:] = ca.diag(ca.DM(w.R))
        H = H + 2 * sel
        track = ca.vertcat(x[:5], x[5], x[6] - P[P_SREF], up)
        h = h + 2 * sel @ track
        Q_s, q_s = Txi @ H @ Txi, Tx * h
        # constraints in (δξ, δΔu)
        rows, lo, hi = [], [], []
        pl, pr = P[P_PL], P[P_PR]
        a = (pl - pr) / ca.norm_2(pl - pr)
        m = P[P_MARGIN] + lim.body_margin_m
        lb, ub = ca.dot(a, pr) + m, ca.dot(a, pl) - m
        mid = 0.5 * (lb + ub)
        pa = ca.dot(a, x[:2])
        rows.append(ca.dot(a, xs[:2]))
        lo.append(ca.fmin(lb, mid) - pa)
        hi.append(ca.fmax(ub, mid) - pa)
        ax, ay = friction_accel(params, cfg, xs, us, dz, P)
        nf = lim.friction_facets
        a_lim = lim.mu * G * np.cos(np.pi / nf)
        fm = P[P_FRIC] if cfg.gp.enabled else 0.0
        for j in range(nf):
            th = 2 * np.pi * j / nf
            hj = np.cos(th) * ax + np.sin(th) * ay
            rows.append(hj)
            lo.append(-ca.inf)
            hi.append(a_lim - abs(np.cos(th)) * fm - at0(hj))
        s_ego = ego_progress(xs[6], e_c, e_l, P[P_KAP], cfg.gp.min_denominator)
        rows.append(s_ego)
        lo.append(-ca.inf)
        hi.append(P[P_SMAX] - at0(s_ego))
        gexp = ca.vertcat(*rows)
        C_s = at0(ca.jacobian(gexp, dxi)) @ Txi
        D_s = at0(ca.jacobian(gexp, ddw)) @ Tdu
        return {"A": A_s, "B": B_s, "b": b_s, "Q": Q_s, "q": q_s, "C": C_s, "D": D_s,
                "lg": ca.vertcat(*lo), "ug": ca.vertcat(*hi), "err": e_bar}

    def evaluate(self, P: np.ndarray) -> dict[str, np.ndarray]:
        """Evaluate all stages; returns blocks shaped (N+1, *block_shape) (views)."""
        out = np.asarray(self.fn(P))
        n = out.shape[1]
        return {k: out[sl].T.reshape((n,) + shape) for k, (sl, shape) in self.layout.items()}


_STAGE_CACHE: "OrderedDict[tuple[str, str], StageData]" = OrderedDict()
_STAGE_CACHE_SIZE = 16


def stage_data(params: VehicleParams, cfg: MpccConfig,
               residual: Residual | None = None) -> StageData:
    """The :class:`StageData` of ``(params, cfg)``, built once per process and shared.

    Building it (the symbolic stage, its common subexpressions, the compiled map's cache
    key) costs ≈ 0.35 s, most of a controller's construction; a platoon of N cars with the
    same car and configuration, or a campaign worker's thousand runs, build it once. It is
    immutable once built (its functions allocate their outputs), so controllers can share
    it. With a symbolic ``residual`` (a closure, not comparable) it is built anew.
    """
    if residual is not None:
        return StageData(params, cfg, residual)
    key = (params.model_dump_json(), cfg.model_dump_json())
    data = _STAGE_CACHE.get(key)
    if data is None:
        data = _STAGE_CACHE[key] = StageData(params, cfg)
        while len(_STAGE_CACHE) > _STAGE_CACHE_SIZE:
            _STAGE_CACHE.popitem(last=False)
    else:
        _STAGE_CACHE.move_to_end(key)
    return data

