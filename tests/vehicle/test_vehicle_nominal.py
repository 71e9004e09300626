"""Nominal model (eq. 1): Jacobians, straight-line terminal speed, steady cornering."""

import numpy as np
import pytest

from platoonmpc import config
from platoonmpc.errors import ConfigError
from platoonmpc.vehicle import PAPER_CAR, NominalModel, VehicleParams

X0 = np.array([3.0, -2.0, 0.4, 17.0, 0.6, 0.25])
U0 = np.array([0.3, 0.05])


def central_jacobian(f, x, eps=1e-6):
    """Central finite differences of a vector function, column by column."""
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps * max(1.0, abs(x[i]))
        cols.append((f(x + dx) - f(x - dx)) / (2 * dx[i]))
    return np.column_stack(cols)


@pytest.mark.parametrize("which", ["f_disc_jac", "f_cont_jac"])
def test_jacobians_match_central_differences(which):
    model = NominalModel(PAPER_CAR)
    fun = getattr(model, which)
    base = model.f_disc if which == "f_disc_jac" else model.f_cont
    for x, u in [(X0, U0), (X0 * [1, 1, -2, 1.5, -1, -1], -U0)]:
        _, A, B = (np.asarray(m) for m in fun(x, u))
        A_fd = central_jacobian(lambda xx: np.asarray(base(xx, u)).ravel(), x)
        B_fd = central_jacobian(lambda uu: np.asarray(base(x, uu)).ravel(), u)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("D", [0.05, 0.2, 0.6])
def test_terminal_speed_matches_closed_form(D):
    p = PAPER_CAR
    # F_rx = 0:  C_d v² + C_m2 D v − (C_m1 D − C_roll) = 0, positive root
    b, c = p.Cm2 * D, -(p.Cm1 * D - p.Croll)
    v_star = (-b + np.sqrt(b * b - 4 * p.Cd * c)) / (2 * p.Cd)
    model = NominalModel(p, Ts=1.0, n_sub=10)
    x = np.array([0.0, 0.0, 0.0, 5.0, 0.0, 0.0])
    for _ in range(1500):
        x = model.step(x, [D, 0.0])
    assert x[3] == pytest.approx(v_star, rel=1e-6)
    assert abs(x[1]) < 1e-9 and abs(x[4]) < 1e-12


def hold_speed_cornering(step, v_ref, delta, seconds=20.0, dt=0.1):
    """Drive at ``v_ref`` with constant steering; a P-controller on D holds the speed."""
    p = PAPER_CAR
    D = (p.Croll + p.Cd * v_ref**2) / (p.Cm1 - p.Cm2 * v_ref)
    x = np.array([0.0, 0.0, 0.0, v_ref, 0.0, 0.0])
    for _ in range(int(seconds / dt)):
        x = step(x, [D + 0.3 * (v_ref - x[3]), delta])
    return x


@pytest.mark.parametrize("v,delta", [(10.0, 0.02), (20.0, 0.01), (30.0, 0.005)])
def test_steady_yaw_rate_matches_linear_bicycle(v, delta):
    model = NominalModel(PAPER_CAR)
    x = hold_speed_cornering(model.step, v, delta)
    L, K = PAPER_CAR.wheelbase_m, PAPER_CAR.understeer_gradient
    omega_bicycle = x[3] * delta / (L + K * x[3] ** 2)
    assert x[5] == pytest.approx(omega_bicycle, rel=0.01)


def test_understeer_gradient_positive_for_paper_car():
    # C_r l_r > C_f l_f: understeer, critical speed infinite
    assert PAPER_CAR.understeer_gradient > 0


@pytest.mark.parametrize("field,value", [("m", 10.0), ("lf", -1.0), ("Cd", -0.1),
                                         ("delta_max", 2.0)])
def test_bad_vehicle_params_name_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"VehicleParams\.{field}"):
        config.build(VehicleParams, {field: value})


def test_inverted_drive_range_rejected():
    with pytest.raises(ConfigError, match="D_min"):
        config.build(VehicleParams, {"D_min": 0.0, "D_max": 0.0})
