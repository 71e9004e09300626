"""Nominal single-track (bicycle) model, paper eq. (1), written once in CasADi.

State ``x = [X, Y, phi, v_x, v_y, omega]`` (m, m, rad, m/s, m/s, rad/s), input
``u = [D, delta]`` (normalised drive/brake in [-1, 1], front steering angle in rad).
Lateral tire forces are linear in the paper's slip angles,

    alpha_f = delta − atan((omega l_f + v_y)/v_x),   alpha_r = atan((omega l_r − v_y)/v_x),

and the rear longitudinal force is F_rx = (C_m1 − C_m2 v_x) D − C_roll − C_d v_x², the
front wheel is undriven (F_fx = 0), F_fy = C_f alpha_f, F_ry = C_r alpha_r.

**Low-speed guard.** The slip angles divide by v_x. They use ``max(v_x, v_min_guard)``
(1 m/s by default) in the denominator: exact above the guard, bounded below it. Eq. (1)
alone is meant for v_x well above the guard.

**Low-speed model** (:class:`LowSpeedModel`, the controller's prediction model
``MpccConfig.low_speed``; None is eq. (1) exactly). Eq. (1) is stiff at low speed: its
lateral/yaw modes decay at ≈ (C_f + C_r)/(m v_x) and (C_f l_f² + C_r l_r²)/(I_z v_x)
(≈ 55 1/s at 3 m/s for the paper's car), beyond what RK4 with h = T_s/n_sub = 0.05 s keeps
stable (|R(hλ)| ≤ 1 needs hλ ≲ 2.8; measured one-step growth 20 at 3 m/s, 116 at 2 m/s,
5·10⁴ at 1 m/s), and at v_x → 0 its slip angles are ill-posed (a turned wheel of a car at
rest would carry C_f δ). The MPCC racing literature blends into a kinematic bicycle
there (Kabzan et al., "Learning-based model predictive control for autonomous racing",
RA-L 2019: ẋ = λ f_dyn + (1 − λ) f_kin). Here the same limit comes from the tyres
themselves, which costs a fraction of the blend's instructions in the SQP linearisation
and keeps one set of equations: the slip angles use a reference speed ν(v_x) ≥ v_x,

    α_f = atan(tan δ · v_x/ν) − atan((ω l_f + v_y)/ν),   α_r = atan((ω l_r − v_y)/ν),
    ν(v_x) = max(v_x, v_c + (clip(v_x, v_lo, v_hi) − v_lo)² / (2 (v_hi − v_lo))),  v_c = (v_lo + v_hi)/2,

a C¹ soft maximum of v_x and v_c, equal to v_x from v_hi on, where α is eq. (1)'s
(atan(tan δ) = δ), with [v_lo, v_hi] = ``v_blend`` (3.5–5.5 m/s by default). Below v_hi

* the modes decay at most as fast as eq. (1)'s at v_c = 4.5 m/s, which RK4 keeps stable
  (tests/vehicle/test_vehicle_low_speed.py: the spectral radius of the one-step Jacobian
  is that of a fine integration of the same model, within 10⁻³, ≤ 1.01, at 0 … 40 m/s);
* for small angles F_y = C (v_x tan δ − (ω l_f + v_y))/ν: the tyre force is proportional
  to the lateral *slip velocity* of the contact patch (the usual low-speed tyre
  regularisation), so a car at rest carries no force, whatever its steering;
* zero slip is exactly the kinematic bicycle, ω = v_x tan δ / L, v_y = l_r ω; the
  forces the turn needs, m v_x ω, vanish with v_x², so as v_x → 0 the steady state is the
  kinematic one (at 1 m/s and δ = 0.3 the yaw rate is within 2 % of it).

The GP learnt for eq. (1) (data above ≈ 3 m/s) is faded with λ(v_x) = S((v_x − v_lo)/
(v_hi − v_lo)), S(t) = 3t² − 2t³ clipped to [0, 1] (C¹; :func:`blend_weight`), in
:mod:`platoonmpc.mpc.model` and :mod:`platoonmpc.mpc.gp_layer`.

**Traction at standstill.** The brakes and the rolling resistance of eq. (1) would drive
a car at rest backwards. With the low-speed model

    F_rx = (C_m1 − C_m2 v_x) D̃ − φ C_roll − C_d v_x²,   D̃ = b(D) + φ (D − b(D)),   φ = S(v_x / v_stop),
    b(D) = D (D ≥ 0),   D (1 + D/ε)² (−ε < D < 0),   0 (D ≤ −ε),

so braking (D ≤ −ε) fades to no force as v_x → 0 (the real brake only holds the car;
v_stop = 0.5 m/s), driving is unchanged, and the law is C¹ in (v_x, D); between −ε and 0
a car at rest keeps a backward force of at most (4/27) ε C_m1 (ε = ``brake_epsilon`` =
0.05: 74 N). From v_stop (≤ v_lo) on the law is eq. (1)'s, so from v_hi on the whole model
is eq. (1) (to rounding: φ = v_x/ν = 1 exactly).

The continuous map, the RK4 discrete map (``n_sub`` sub-steps per ``T_s``) and their
Jacobians come from the same symbolic expression; every map is a CasADi ``Function`` and
also callable in batch on NumPy arrays (columns = samples) through ``Function.map``.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
from pydantic import Field, model_validator

from ..config import Frozen
from .params import VehicleParams

NX = 6
NU = 2
STATE_NAMES = ("X", "Y", "phi", "vx", "vy", "omega")
INPUT_NAMES = ("D", "delta")


class LowSpeedModel(Frozen):
    """Low-speed part of the prediction model (module notes): tyre slip and traction.

    Units: m/s; ``brake_epsilon`` in units of D.
    """

    v_blend: tuple[float, float] = Field(
        (3.5, 5.5), description="[v_lo, v_hi]: slip reference speed ν(v_x) constant "
        "(v_lo + v_hi)/2 below v_lo, = v_x (eq. 1) above v_hi; also the GP fade λ [m/s]")
    v_stop: float = Field(0.5, gt=0, le=5.0, description="speed below which brakes and "
                          "rolling resistance fade to zero [m/s]")
    brake_epsilon: float = Field(0.05, gt=0, le=0.5, description="width ε of the smooth "
                                 "brake cut at standstill [-]")

    @model_validator(mode="after")
    def _check(self) -> "LowSpeedModel":
        lo, hi = self.v_blend
        if not 0 < lo < hi <= 20:
            raise ValueError(f"v_blend must satisfy 0 < v_lo < v_hi <= 20 m/s, got {self.v_blend}")
        if self.v_stop > lo:
            raise ValueError(f"v_stop ({self.v_stop}) must not exceed v_blend[0] ({lo})")
        return self


def smoothstep(v, lo: float, hi: float):
    """C¹ ramp S((v − lo)/(hi − lo)), S(t) = 3t² − 2t³ on [0, 1]; exactly 0 / 1 outside."""
    t = ca.fmin(ca.fmax((v - lo) / (hi - lo), 0.0), 1.0)
    return t * t * (3.0 - 2.0 * t)


def slip_speed(vx, lo: float, hi: float):
    """ν(v_x) = max(v_x, (lo + hi)/2 + (clip(v_x, lo, hi) − lo)²/(2 (hi − lo))) [m/s].

    A C¹ soft maximum of v_x and (lo + hi)/2: constant below ``lo``, exactly v_x from
    ``hi`` on (the quadratic meets v_x there with slope 1).
    """
    w = hi - lo
    m = ca.fmin(ca.fmax(vx, lo), hi) - lo
    return ca.fmax(vx, 0.5 * (lo + hi) + m * m / (2.0 * w))


def blend_weight(low: LowSpeedModel | None, vx):
    """λ(v_x) = S((v_x − v_lo)/(v_hi − v_lo)): weight of a correction learnt for eq. (1)
    (the GP mean, :mod:`platoonmpc.mpc.model`); 1 without a low-speed model."""
    return 1.0 if low is None else smoothstep(vx, *low.v_blend)


def brake_cut(D, eps: float):
    """b(D) of the module notes: D for D ≥ 0, D (1 + D/ε)² on (−ε, 0), 0 for D ≤ −ε (C¹)."""
    n = ca.fmin(ca.fmax(D, -eps), 0.0)
    return ca.fmax(D, 0.0) + n * (1.0 + n / eps) ** 2


def drive_force(p: VehicleParams, vx, D, low: LowSpeedModel | None = None):
    """Rear longitudinal force F_rx [N] of the motor/drag law (Section II).

    With ``low`` the brake and rolling terms fade out at standstill (module notes).
    """
    if low is None:
        return (p.Cm1 - p.Cm2 * vx) * D - p.Croll - p.Cd * vx**2
    phi = smoothstep(vx, 0.0, low.v_stop)
    b = brake_cut(D, low.brake_epsilon)
    D_eff = b + phi * (D - b)
    return (p.Cm1 - p.Cm2 * vx) * D_eff - phi * p.Croll - p.Cd * vx**2


def dynamics_expr(p: VehicleParams, x, u, low: LowSpeedModel | None = None):
    """Right-hand side of eq. (1) as a CasADi expression (works on SX and MX).

    With ``low`` the slip angles use the reference speed ν(v_x) and the traction law
    fades at standstill (module notes); from ``low.v_blend[1]`` on it is eq. (1).
    """
    _, _, phi, vx, vy, om = (x[i] for i in range(NX))
    D, delta = u[0], u[1]
    if low is None:
        vx_g, steer = ca.fmax(vx, p.v_min_guard), delta
    else:
        vx_g = slip_speed(vx, *low.v_blend)
        steer = ca.atan(ca.tan(delta) * (vx / vx_g))   # = δ where ν = v_x
    alpha_f = steer - ca.atan((om * p.lf + vy) / vx_g)
    alpha_r = ca.atan((om * p.lr - vy) / vx_g)
    Ffy = p.Cf * alpha_f
    Fry = p.Cr * alpha_r
    Frx = drive_force(p, vx, D, low)
    Ffx = 0.0
    return ca.vertcat(
        vx * ca.cos(phi) - vy * ca.sin(phi),
        vx * ca.sin(phi) + vy * ca.cos(phi),
        om,
        (Frx + Ffx * ca.cos(delta) - Ffy * ca.sin(delta) + p.m * vy * om) / p.m,
        (Fry + Ffx * ca.sin(delta) + Ffy * ca.cos(delta) - p.m * vx * om) / p.m,
        (Ffx * p.lf * ca.sin(delta) + Ffy * p.lf * ca.cos(delta) - Fry * p.lr) / p.Iz,
    )


def rk4_expr(rhs, x, u, dt: float, n_sub: int):
    """``n_sub`` classical RK4 steps of ``rhs(x, u)`` over ``dt`` with ``u`` held."""
    h = dt / n_sub
    for _ in range(n_sub):
        k1 = rhs(x, u)
        k2 = rhs(x + h / 2 * k1, u)
        k3 = rhs(x + h / 2 * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@functools.lru_cache(maxsize=32)
def _model_functions(params: VehicleParams, Ts: float, n_sub: int,
                     low_speed: LowSpeedModel | None) -> tuple[ca.Function, ...]:
    """:class:`NominalModel`'s ``f_cont, f_disc, f_disc_jac, f_cont_jac``, built once per
    process for each (frozen, hashable) configuration: CasADi functions are immutable, so
    the cars of a platoon and the runs of a campaign worker that build the same model
    share them (building them, Jacobians included, took ≈ 0.1 s per car)."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    fc = dynamics_expr(params, x, u, low_speed)
    f_cont = ca.Function("f_cont", [x, u], [fc], ["x", "u"], ["xdot"])
    xn = rk4_expr(lambda a, b: dynamics_expr(params, a, b, low_speed), x, u, Ts, n_sub)
    f_disc = ca.Function("f_disc", [x, u], [xn], ["x", "u"], ["x_next"])
    f_disc_jac = ca.Function("f_disc_jac", [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
                             ["x", "u"], ["x_next", "A", "B"])
    f_cont_jac = ca.Function("f_cont_jac", [x, u], [fc, ca.jacobian(fc, x), ca.jacobian(fc, u)],
                             ["x", "u"], ["xdot", "A", "B"])
    return f_cont, f_disc, f_disc_jac, f_cont_jac


class NominalModel:
    """The controller's prediction model of one car (eq. 1), continuous and discrete.

    Parameters
    ----------
    params : VehicleParams
        This car's parameters (cars may differ).
    Ts : float
        Sampling time of the discrete map [s] (0.1 s in the paper).
    n_sub : int
        RK4 sub-steps per ``Ts``.
    low_speed : LowSpeedModel, optional
        Kinematic blend and standstill traction (module notes); None = eq. (1) alone.
    """

    def __init__(self, params: VehicleParams, Ts: float = 0.1, n_sub: int = 2,
                 low_speed: LowSpeedModel | None = None):
        if not (0 < Ts <= 1.0):
            raise ValueError(f"Ts must be in (0, 1] s, got {Ts}")
        if not (1 <= n_sub <= 50):
            raise ValueError(f"n_sub must be in [1, 50], got {n_sub}")
        self.params = params
        self.Ts = float(Ts)
        self.n_sub = int(n_sub)
        self.low_speed = low_speed
        self.f_cont, self.f_disc, self.f_disc_jac, self.f_cont_jac = _model_functions(
            params, self.Ts, self.n_sub, low_speed)
        self._maps: dict[int, ca.Function] = {}

    # -- NumPy conveniences -------------------------------------------------------------
    def xdot(self, x, u) -> np.ndarray:
        """Continuous right-hand side for one state/input pair (NumPy)."""
        return np.asarray(self.f_cont(x, u)).ravel()

    def step(self, x, u) -> np.ndarray:
        """Discrete map x⁺ = f_nom(x, u) over ``Ts`` (NumPy, one sample)."""
        return np.asarray(self.f_disc(x, u)).ravel()

    def step_batch(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Discrete map on many samples at once: X (NX, n), U (NU, n) -> (NX, n)."""
        n = X.shape[1]
        fm = self._maps.get(n)
        if fm is None:
            fm = self._maps[n] = self.f_disc.map(n)
        return np.asarray(fm(X, U))
