"""Nominal single-track (bicycle) model, paper eq. (1), written once in CasADi.

State ``x = [X, Y, phi, v_x, v_y, omega]`` (m, m, rad, m/s, m/s, rad/s), input
``u = [D, delta]`` (normalised drive/brake in [-1, 1], front steering angle in rad).
Lateral tire forces are linear in the paper's slip angles,

    alpha_f = delta − atan((omega l_f + v_y)/v_x),   alpha_r = atan((omega l_r − v_y)/v_x),

and the rear longitudinal force is F_rx = (C_m1 − C_m2 v_x) D − C_roll − C_d v_x², the
front wheel is undriven (F_fx = 0), F_fy = C_f alpha_f, F_ry = C_r alpha_r.

**Low-speed guard.** The slip angles divide by v_x. They use ``max(v_x, v_min_guard)``
(1 m/s by default) in the denominator: exact above the guard, bounded below it. The
model is meant for v_x well above the guard; the controller's state box keeps v_x ≥ 0.

The continuous map, the RK4 discrete map (``n_sub`` sub-steps per ``T_s``) and their
Jacobians come from the same symbolic expression; every map is a CasADi ``Function`` and
also callable in batch on NumPy arrays (columns = samples) through ``Function.map``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .params import VehicleParams

NX = 6
NU = 2
STATE_NAMES = ("X", "Y", "phi", "vx", "vy", "omega")
INPUT_NAMES = ("D", "delta")


def drive_force(p: VehicleParams, vx, D):
    """Rear longitudinal force F_rx [N] of the algebraic motor/drag law (Section II)."""
    return (p.Cm1 - p.Cm2 * vx) * D - p.Croll - p.Cd * vx**2


def dynamics_expr(p: VehicleParams, x, u):
    """Right-hand side of eq. (1) as a CasADi expression (works on SX and MX)."""
    _, _, phi, vx, vy, om = (x[i] for i in range(NX))
    D, delta = u[0], u[1]
    vx_g = ca.fmax(vx, p.v_min_guard)
    alpha_f = delta - ca.atan((om * p.lf + vy) / vx_g)
    alpha_r = ca.atan((om * p.lr - vy) / vx_g)
    Ffy = p.Cf * alpha_f
    Fry = p.Cr * alpha_r
    Frx = drive_force(p, vx, D)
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
    """

    def __init__(self, params: VehicleParams, Ts: float = 0.1, n_sub: int = 2):
        if not (0 < Ts <= 1.0):
            raise ValueError(f"Ts must be in (0, 1] s, got {Ts}")
        if not (1 <= n_sub <= 50):
            raise ValueError(f"n_sub must be in [1, 50], got {n_sub}")
        self.params = params
        self.Ts = float(Ts)
        self.n_sub = int(n_sub)
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        fc = dynamics_expr(params, x, u)
        self.f_cont = ca.Function("f_cont", [x, u], [fc], ["x", "u"], ["xdot"])
        xn = rk4_expr(lambda a, b: dynamics_expr(params, a, b), x, u, self.Ts, self.n_sub)
        self.f_disc = ca.Function("f_disc", [x, u], [xn], ["x", "u"], ["x_next"])
        self.f_disc_jac = ca.Function(
            "f_disc_jac", [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
            ["x", "u"], ["x_next", "A", "B"],
        )
        self._maps: dict[int, ca.Function] = {}
        self.f_cont_jac = ca.Function(
            "f_cont_jac", [x, u], [fc, ca.jacobian(fc, x), ca.jacobian(fc, u)],
            ["x", "u"], ["xdot", "A", "B"],
        )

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
