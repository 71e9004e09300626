"""Symbolic right-hand side of the dual-track plant and its compiled integrator.

Internal state ``z`` (10): the body ``[X, Y, phi, v_x, v_y, omega]`` of eq. (1), the
actuator positions ``[delta_a, D_a]`` and the lagged ground-force accelerations
``[a_x, a_y]`` that drive the load transfer. Input ``u = [D, delta]`` (commands), process
noise ``w = [w_ax, w_ay, w_omega]`` [m/s², m/s², rad/s²], step ``h`` [s]. Equations
(docs/plant.md gives them with their sources):

* actuators: δ̇_a = sat_{±r}((sat(δ) − δ_a)/τ_δ), Ḋ_a = (sat(D) − D_a)/τ_D;
* loads, wheel i ∈ {fl, fr, rl, rr} at (x_i, y_i), y > 0 left:
  F_z,i = F_z0,i ∓ m a_x h/(2L) ∓ χ_axle m a_y h / t;
* slip angles α_i = δ_i − atan(v_y,i / v_x,i) with the wheel-centre velocities, taken in
  the wheel's frame so that a wheel at rest has none (docs/plant.md);
* lateral force (Pacejka): F_y0 = D sin(C atan(Bα − E(Bα − atan Bα))), D = μ(F_z) F_z,
  μ(F_z) = μ (1 + p_Dy2 dfz), B = K_y(F_z)/(C D),
  K_y(F_z) ∝ sin(2 atan(F_z/(p_Ky2 F_z0))) with K_y(F_z0) = K_y0, dfz = F_z/F_z0 − 1;
* longitudinal: demanded drive/brake/rolling force clipped to ±η_i μ(F_z) F_z (η_i: ABS on
  the front wheels, EBD/TCS on the rear), lateral
  force scaled by the friction ellipse √(1 − (F_x/(μ F_z))²) (combined slip);
* body: Newton–Euler of the planar body with aerodynamic drag ½ρ c_D A u_r|u_r| on the
  longitudinal airspeed u_r and a crosswind side force at the centre of pressure.

Disturbance input ``e`` (:data:`NE` = 6, names in :data:`DISTURBANCE_NAMES`): the wind
velocity in the world frame [m/s] and the road's friction factor under each wheel
[-], held over a call like ``u`` and ``w``. Time-varying disturbances enter here, not
through :class:`PlantParams`, because the integrator is compiled once per parameter set;
:data:`CALM` (no wind, factor 1) gives the undisturbed plant exactly.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..codegen import compiled
from .plant_params import PlantParams, TireParams

NZ = 10
NW = 3
NE = 6
DISTURBANCE_NAMES = ("wind_X", "wind_Y", "mu_fl", "mu_fr", "mu_rl", "mu_rr")
CALM = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
CALM.setflags(write=False)
INTERNAL_NAMES = (
    "X", "Y", "phi", "vx", "vy", "omega", "delta_act", "D_act", "ax_ground", "ay_ground")
V_SIGN = 0.5  # m/s: width of the tanh sign of v_x for brakes and rolling resistance


def lateral_force(tire: TireParams, Fz0: float, alpha, Fz, road_mu=1.0):
    """Pure-slip Pacejka lateral force F_y0 [N] and peak friction μ(F_z) [-].

    Parameters
    ----------
    tire : TireParams
        Magic-formula coefficients of the axle.
    Fz0 : float
        Reference (static) load of the tire [N].
    alpha, Fz : casadi SX or float
        Slip angle [rad] and vertical load [N].
    road_mu : casadi SX or float
        Friction factor of the road under the tire [-] (1 = the dry asphalt the tire
        parameters describe). It scales the peak D_y, not K_y: the magic formula's
        friction scaling factor λ_μy (Pacejka 2012, Sec. 4.3.2).
    """
    dfz = Fz / Fz0 - 1.0
    # floor: an extreme load must not drive the degressive friction to zero
    mu = tire.mu * road_mu * ca.fmax(1.0 + tire.mu_load_sens * dfz, 0.2)
    # sin(2 atan(r)) = 2r / (1 + r²): Pacejka's degressive K_y(F_z) without trigonometry
    r0 = 1.0 / tire.ky_peak_load
    r = Fz / (tire.ky_peak_load * Fz0)
    Ky = tire.cornering_stiffness * (1.0 + r0**2) / r0 * r / (1.0 + r**2)
    Dy = mu * Fz
    B = Ky / (tire.C * Dy)
    Ba = B * alpha
    Fy0 = Dy * ca.sin(tire.C * ca.atan(Ba - tire.E * (Ba - ca.atan(Ba))))
    return Fy0, mu


def drive_brake_force(p: PlantParams, vx, D):
    """Total drive force on the rear axle and total brake force magnitude [N] at D_a."""
    d_pos = ca.fmax(D, 0.0)
    d_neg = ca.fmax(-D, 0.0)
    f_trac = ca.fmax(p.drive_force_max - p.drive_force_slope * vx, 0.0)
    drive = ca.fmin(d_pos * f_trac, p.drive_power_max / ca.fmax(vx, p.v_min_guard))
    brake = p.brake_gain * d_neg + (p.brake_force_max - p.brake_gain) * d_neg**2
    return drive, brake


def aero_forces(p: PlantParams, phi, vx, wind_X, wind_Y):
    """Aerodynamic drag, side force [N] and yaw moment [N m] on the body (body axes).

    With the wind (W_X, W_Y) [m/s] in the world frame and heading φ [rad], the wind in
    body axes is (w_x, w_y); the longitudinal airspeed u_r = v_x − w_x and the
    aerodynamic yaw angle β_a = atan2(w_y, u_r) give

        F_drag = ½ρ c_D A_f u_r |u_r|,     V_r = √(u_r² + w_y²),
        F_side = ½ρ A_f V_r² C_S' sin β_a = ½ρ A_f C_S' V_r w_y,     M_aero = x_cp F_side

    (C_S' = ``c_side_slope``, x_cp = ``cp_offset``; the forces act at CoG height). The
    car's own sideslip v_y is left out of the airflow: it adds a few newtons in normal
    driving, and leaving it out keeps a calm plant the calibrated plant unchanged.
    sin β_a makes C_S linear at small yaw angles and bounded at β_a = 90° (standstill).
    """
    cph, sph = ca.cos(phi), ca.sin(phi)
    w_x = wind_X * cph + wind_Y * sph
    w_y = wind_Y * cph - wind_X * sph
    u_r = vx - w_x
    f_drag = p.drag_coefficient * u_r * ca.fabs(u_r)
    f_side = (0.5 * p.rho_air * p.frontal_area * p.c_side_slope) * ca.sqrt(u_r**2 + w_y**2) * w_y
    return f_drag, f_side, p.cp_offset * f_side


def plant_rhs(p: PlantParams, z, u, w, e=CALM):
    """Time derivative of the internal plant state ``z`` (CasADi SX expression).

    ``w`` = process noise (:data:`NW`), ``e`` = disturbance input (:data:`NE`).
    """
    _, _, phi, vx, vy, om, delta, D, ax_g, ay_g = (z[i] for i in range(NZ))
    L, h, t2 = p.wheelbase_m, p.h_cg, p.track / 2.0
    Fz0f, Fz0r = p.static_loads
    sgn = ca.tanh(vx / V_SIGN)

    dz_long = p.m * ax_g * h / (2.0 * L)
    dz_lat_f = p.m * ay_g * h * p.roll_share_front / p.track
    dz_lat_r = p.m * ay_g * h * (1.0 - p.roll_share_front) / p.track
    drive, brake = drive_brake_force(p, vx, D)
    fx_front = -0.5 * brake * p.brake_front_share * sgn
    fx_rear = 0.5 * drive - 0.5 * brake * (1.0 - p.brake_front_share) * sgn

    cd, sd = ca.cos(delta), ca.sin(delta)
    # (x_i, y_i, steer, cos, sin, static load, ΔF_z, tire, demanded F_x, road μ, F_x cap):
    # fl, fr, rl, rr
    wheels = (
        (p.lf, t2, delta, cd, sd, Fz0f, -dz_long - dz_lat_f, p.front, fx_front, e[2],
         p.long_usage_max),
        (p.lf, -t2, delta, cd, sd, Fz0f, -dz_long + dz_lat_f, p.front, fx_front, e[3],
         p.long_usage_max),
        (-p.lr, t2, 0.0, 1.0, 0.0, Fz0r, dz_long - dz_lat_r, p.rear, fx_rear, e[4],
         p.rear_usage_max),
        (-p.lr, -t2, 0.0, 1.0, 0.0, Fz0r, dz_long + dz_lat_r, p.rear, fx_rear, e[5],
         p.rear_usage_max),
    )
    Fx_b = Fy_b = Mz = 0.0
    for xi, yi, steer, cs, sn, Fz0, dFz, tire, fx_dem, road_mu, usage in wheels:
        Fz = ca.fmax(Fz0 + dFz, 0.05 * Fz0)
        # slip angle in the wheel's own frame: α = −atan(v_wy / max(v_wx, guard)); equal to
        # δ − atan(v_y,w / v_x,w) whenever the wheel rolls faster than the guard, and 0 for
        # a wheel at rest however it is steered (no force from a turned wheel at standstill)
        u_w, v_w = vx - om * yi, vy + om * xi
        alpha = -ca.atan((v_w * cs - u_w * sn) / ca.fmax(u_w * cs + v_w * sn, p.v_min_guard))
        Fy0, mu = lateral_force(tire, Fz0, alpha, Fz, road_mu)
        f_max = mu * Fz
        fx_cap = usage * f_max
        Fx = ca.fmin(ca.fmax(fx_dem - p.f_roll * Fz * sgn, -fx_cap), fx_cap)
        Fy = Fy0 * ca.sqrt(1.0 - (Fx / f_max) ** 2)
        fxb = Fx * cs - Fy * sn
        fyb = Fx * sn + Fy * cs
        Fx_b, Fy_b = Fx_b + fxb, Fy_b + fyb
        Mz = Mz + xi * fyb - yi * fxb

    f_aero, f_side, m_aero = aero_forces(p, phi, vx, e[0], e[1])
    d_cmd = ca.fmin(ca.fmax(u[0], -1.0), 1.0)
    s_cmd = ca.fmin(ca.fmax(u[1], -p.steer_max), p.steer_max)
    s_rate = ca.fmin(ca.fmax((s_cmd - delta) / p.tau_steer, -p.steer_rate_max), p.steer_rate_max)
    return ca.vertcat(
        vx * ca.cos(phi) - vy * ca.sin(phi),
        vx * ca.sin(phi) + vy * ca.cos(phi),
        om,
        (Fx_b - f_aero) / p.m + vy * om + w[0],
        (Fy_b + f_side) / p.m - vx * om + w[1],
        (Mz + m_aero) / p.Iz + w[2],
        s_rate,
        (d_cmd - D) / p.tau_drive,
        # the loads follow the tire (ground) forces alone: the aerodynamic forces act at
        # CoG height and the tires balance them, which is the transfer m a_g h
        (Fx_b / p.m - ax_g) / p.load_tau,
        (Fy_b / p.m - ay_g) / p.load_tau,
    )


RK4_RESOLVED = 1.0
"""Bound on ρ h, ρ the plant's fastest rate [1/s] and h the RK4 step: at ρ h = 1 the
classical RK4 map of the fastest mode is within 2 % of e^{−ρh} for a real mode (0.375
against 0.368) and within 0.7 % in modulus for an oscillatory one, and 2.8× inside the
method's stability limit (ρ h ≈ 2.79 on the real axis, 2.83 on the imaginary)."""


@lru_cache(maxsize=64)
def fastest_rate(p: PlantParams) -> float:
    """Largest eigenvalue modulus ρ [1/s] of ∂ż/∂z of :func:`plant_rhs` over the states
    that make the plant stiffest.

    The stiff modes are the lateral and yaw ones at low wheel speed (the slip angles
    divide by ``max(v_x, v_min_guard)``, so ∂F_y/∂v_y ≈ K_y / v_min_guard there), the
    load-transfer, actuator and brake-sign lags: the Jacobian is evaluated at rest, at
    the guard speed and above (to 40 m/s), straight and at the steering stop, with the
    loads shifted by ±μ g in either direction and the pedal at −1, 0, 1 (calm air, full
    friction, no process noise).
    """
    z, u = ca.SX.sym("z", NZ), ca.SX.sym("u", 2)
    jac = ca.Function("plant_jac", [z, u],
                      [ca.jacobian(plant_rhs(p, z, u, np.zeros(NW), CALM), z)])
    g = 9.81 * max(p.front.mu, p.rear.mu)
    rho = 0.0
    for vx in (0.0, p.v_min_guard, 2.0 * p.v_min_guard, 10.0, 40.0):
        for delta in (0.0, p.steer_max):
            for ax, ay in ((0.0, 0.0), (g, 0.0), (-g, 0.0), (0.0, g), (0.0, -g)):
                for pedal in (-1.0, 0.0, 1.0):
                    zk = [0.0, 0.0, 0.0, vx, 0.0, 0.0, delta, pedal, ax, ay]
                    J = np.array(jac(zk, [pedal, delta]))
                    rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(J)))))
    return rho


def resolved_step(p: PlantParams) -> float:
    """Largest RK4 step [s] that resolves the plant's fastest mode:
    :data:`RK4_RESOLVED` / :func:`fastest_rate` (≈ 5.9 ms for the default car)."""
    return RK4_RESOLVED / fastest_rate(p)


@lru_cache(maxsize=64)
def rk4_step(p: PlantParams) -> ca.Function:
    """One classical RK4 step ``(z, u, w, e, h) -> z⁺`` of :func:`plant_rhs`, compiled to C.

    Falls back to CasADi's interpreted SX function (warned once) without a C compiler;
    the shared library is cached on disk by :func:`platoonmpc.codegen.compiled`.
    """
    return compiled(rk4_step_symbolic(p))


def rk4_step_symbolic(p: PlantParams) -> ca.Function:
    """:func:`rk4_step` before compilation: the SX function ``plant_rk4`` (callers that
    compile a larger function around it, e.g. the period loop of
    :func:`platoonmpc.vehicle.plant.period_integrator`, start from this)."""
    z = ca.SX.sym("z", NZ)
    u = ca.SX.sym("u", 2)
    w = ca.SX.sym("w", NW)
    e = ca.SX.sym("e", NE)
    h = ca.SX.sym("h")
    k1 = plant_rhs(p, z, u, w, e)
    k2 = plant_rhs(p, z + h / 2 * k1, u, w, e)
    k3 = plant_rhs(p, z + h / 2 * k2, u, w, e)
    k4 = plant_rhs(p, z + h * k3, u, w, e)
    zn = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_rk4", [z, u, w, e, h], [zn], ["z", "u", "w", "e", "h"],
                       ["z_next"])


@lru_cache(maxsize=64)
def plant_integrator(p: PlantParams, n_sub: int) -> ca.Function:
    """``F(z, u, w, e, h) -> z⁺``: ``n_sub`` RK4 steps of size ``h`` [s], ``u, w, e`` held.

    ``mapaccum`` chains the (compiled) RK4 step ``n_sub`` times inside one CasADi
    function, so a whole control period costs one call from Python.
    """
    step = rk4_step(p)
    if n_sub == 1:
        return step
    chain = step.mapaccum("plant_chain", n_sub)
    # SX symbols inline an interpreted step (faster VM); MX keeps a compiled one external
    sym = ca.SX.sym if step.class_name() == "SXFunction" else ca.MX.sym
    z, u, w, e, h = sym("z", NZ), sym("u", 2), sym("w", NW), sym("e", NE), sym("h")
    zs = chain(z, ca.repmat(u, 1, n_sub), ca.repmat(w, 1, n_sub), ca.repmat(e, 1, n_sub),
               ca.repmat(h, 1, n_sub))
    return ca.Function("plant_period", [z, u, w, e, h], [zs[:, -1]])
