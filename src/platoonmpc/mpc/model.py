"""Augmented prediction model of the MPCC, paper eqs. (3), (9), (10).

State ``x = [X, Y, ψ, v_x, v_y, ω, s]`` (m, m, rad, m/s, m/s, rad/s, m), input
``u = [D, δ, v_θ]`` (–, rad, m/s). The vehicle part is the RK4 discretisation of eq. (1)
(:mod:`platoonmpc.vehicle.nominal`), the progress is ``s⁺ = s + T_s v_θ``. An optional
residual-mean builder adds the GP correction of eq. (3)/(5): ``x⁺ = f_nom(x, u) +
B_d μ(z)`` with ``z = [v_x, v_y, ω, D, δ]`` (eq. 4) and ``B_d`` selecting
``(v_x, v_y, ω)``.
"""

from __future__ import annotations

from typing import Callable

import casadi as ca
import numpy as np

from ..vehicle.nominal import dynamics_expr, rk4_expr
from ..vehicle.params import VehicleParams

NX = 7
NU = 3
STATE_NAMES = ("X", "Y", "psi", "vx", "vy", "omega", "s")
INPUT_NAMES = ("D", "delta", "v_theta")
B_D = np.zeros((NX, 3))
B_D[3:6, :] = np.eye(3)

Residual = Callable[[ca.SX], ca.SX]
"""``residual(z) -> 3×1 SX``: mean correction of (v_x, v_y, ω) over one step, eq. (5)."""


def regressor(x, u):
    """GP regressor ``z = [v_x, v_y, ω, D, δ]`` of eq. (4)."""
    return ca.vertcat(x[3], x[4], x[5], u[0], u[1])


def augmented_step_expr(params: VehicleParams, x, u, Ts: float, n_sub: int,
                        residual: Residual | None = None):
    """Discrete augmented map ``g(x, u)`` (eqs. 3, 9, 10) as a CasADi expression."""
    veh = rk4_expr(lambda a, b: dynamics_expr(params, a, b), x[:6], u[:2], Ts, n_sub)
    xn = ca.vertcat(veh, x[6] + Ts * u[2])
    if residual is not None:
        xn = xn + ca.DM(B_D) @ residual(regressor(x, u))
    return xn


def augmented_step(params: VehicleParams, Ts: float, n_sub: int,
                   residual: Residual | None = None) -> ca.Function:
    """CasADi ``Function`` ``g(x[7], u[3]) -> x⁺[7]``."""
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    return ca.Function("g_aug", [x, u], [augmented_step_expr(params, x, u, Ts, n_sub, residual)],
                       ["x", "u"], ["x_next"])


def longitudinal_accel_expr(params: VehicleParams, vx, D):
    """a_x [m/s²] of the traction model, F_rx / m (Section II, III-B.4)."""
    return ((params.Cm1 - params.Cm2 * vx) * D - params.Croll - params.Cd * vx**2) / params.m
