"""Compiled stage linearisation vs finite differences of the nonlinear maps."""

import casadi as ca
import numpy as np
import pytest

from platoonmpc.mpc import stage as st
from platoonmpc.mpc.model import augmented_step
from platoonmpc.mpc.problem import MpccProblem
from platoonmpc.mpc.settings import default_config
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.params import G

CFG = default_config(N=4)


def fd(f, x, h=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def lagged_residual(z):
    """A smooth stand-in for a GP on the lagged regressor: it sees D_prev and δ_prev."""
    return ca.vertcat(0.3 * (z[3] - z[5]) * z[0] / 20, 2.0 * ca.sin(z[4] - z[6]) + 0.01 * z[1],
                      0.5 * (z[4] - z[6]) * z[0] / 20 + 0.02 * z[2] * z[5])


lagged_residual.regressor = "lagged"


def _setup(residual=None):
    th = np.linspace(0, np.pi / 2, 40)
    ref = Centerline(np.c_[250 * np.sin(th), 250 * (1 - np.cos(th))], left_width=1.8, right_width=1.8)
    prob = MpccProblem(PAPER_CAR, CFG, residual)
    rng = np.random.default_rng(3)
    N = CFG.N
    s = 40.0 + 2.3 * np.arange(N + 1)
    fr = ref.frame(s)
    x = np.zeros((N + 1, 7))
    x[:, :2] = fr.xy + 0.3 * rng.normal(size=(N + 1, 2))
    x[:, 2] = fr.heading + 0.02 * rng.normal(size=N + 1)
    x[:, 3], x[:, 4], x[:, 5], x[:, 6] = 23.0, 0.1, 0.08, s
    u = np.c_[0.1 + 0.05 * rng.normal(size=N), 0.01 + 0.005 * rng.normal(size=N), np.full(N, 23.0)]
    u_prev = np.array([0.08, 0.012, 22.5])
    qp = prob.build(x, u, u_prev, fr, s + 1.0, np.full(N + 1, 0.2), np.full(N + 1, np.inf))
    return ref, prob, qp, x, u, u_prev, fr


@pytest.fixture(scope="module")
def setup():
    return _setup()


@pytest.mark.parametrize("residual", [None, lagged_residual], ids=["nominal", "lagged-residual"])
def test_dynamics_blocks_match_finite_differences(setup, residual):
    """A lagged residual makes x⁺ depend on u_prev itself, not only through u = u_prev + Δu."""
    _, prob, qp, x, u, u_prev, _ = setup if residual is None else _setup(residual)
    g0 = augmented_step(PAPER_CAR, CFG.Ts, CFG.n_sub, residual)

    def g(x_, u_, up_):
        return g0(x_, u_) if residual is None else g0(x_, u_, up_)
    T, Tw = prob.T_xi, prob.T_du
    uext = np.vstack([u_prev, u])
    for t in range(CFG.N):
        A = T[:, None] * qp.A[t] / T[None, :]  # unscale: Â = T A_s T⁻¹
        B = T[:, None] * qp.B[t] / Tw[None, :]
        xi = np.r_[x[t], uext[t]]
        dw = uext[t + 1] - uext[t]

        def step_xi(z):
            return np.r_[np.asarray(g(z[:7], z[7:] + dw, z[7:])).ravel(), z[7:] + dw]

        def step_w(w):
            return np.r_[np.asarray(g(x[t], uext[t] + w, uext[t])).ravel(), uext[t] + w]

        np.testing.assert_allclose(A, fd(step_xi, xi), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(B, fd(step_w, dw), rtol=1e-5, atol=1e-6)
        defect = np.asarray(g(x[t], uext[t + 1], uext[t])).ravel() - x[t + 1]
        np.testing.assert_allclose(T[:7] * qp.b[t][:7], defect, atol=1e-9)


def test_error_map_matches_road_errors_and_fd():
    th = np.linspace(0, np.pi / 2, 40)
    ref = Centerline(np.c_[300 * np.sin(th), 300 * (1 - np.cos(th))])
    p, s, s0 = ca.SX.sym("p", 2), ca.SX.sym("s"), ca.SX.sym("s0")
    r0, phi0, kap = ca.SX.sym("r0", 2), ca.SX.sym("phi0"), ca.SX.sym("k")
    ec, el, phi = st.path_errors(p, s, s0, r0, phi0, kap)
    e = ca.vertcat(ec, el)
    f = ca.Function("f", [p, s, s0, r0, phi0, kap], [e, ca.jacobian(e, ca.vertcat(p, s))])
    for sv in (30.0, 200.0):
        fr = ref.frame(np.array([sv]))
        xy = fr.xy[0] + np.array([1.2, -0.7])
        val, jac = f(xy, sv, sv, fr.xy[0], fr.heading[0], fr.kappa[0])
        ecr, elr = ref.errors(xy[None], np.array([sv]))
        np.testing.assert_allclose(np.asarray(val).ravel(), [ecr[0], elr[0]], atol=1e-9)

        def road(z):
            a, b = ref.errors(z[None, :2], np.array([z[2]]))
            return np.r_[a, b]

        np.testing.assert_allclose(np.asarray(jac), fd(road, np.r_[xy, sv], 1e-4), atol=1e-5)


def test_lane_and_friction_rows(setup):
    ref, prob, qp, x, u, u_prev, fr = setup
    T, Tw = prob.T_xi, prob.T_du
    t = 2
    # lane row: unit normal across the corridor, bounds = borders minus margins
    C0 = qp.C[t, 0] / T
    a = (fr.p_left[t] - fr.p_right[t]) / np.linalg.norm(fr.p_left[t] - fr.p_right[t])
    np.testing.assert_allclose(C0[:2], a, atol=1e-12)
    m = 0.2 + CFG.limits.body_margin_m
    np.testing.assert_allclose(qp.ug[t, 0], a @ fr.p_left[t] - m - a @ x[t, :2], atol=1e-9)
    np.testing.assert_allclose(qp.lg[t, 0], a @ fr.p_right[t] + m - a @ x[t, :2], atol=1e-9)
    # friction rows vs FD of cosθ a_x(v_x, D) + sinθ κ v_x²
    p = PAPER_CAR
    nf = CFG.limits.friction_facets
    D = u[t, 0]
    for j in (0, 3, 5):
        th = 2 * np.pi * j / nf

        def h(z):  # z = (v_x, D)
            ax = ((p.Cm1 - p.Cm2 * z[0]) * z[1] - p.Croll - p.Cd * z[0] ** 2) / p.m
            return np.cos(th) * ax + np.sin(th) * fr.kappa[t] * z[0] ** 2

        grad = fd(h, np.array([x[t, 3], D]))
        np.testing.assert_allclose(qp.C[t, 1 + j, 3] / T[3], grad[0], rtol=1e-6)
        np.testing.assert_allclose(qp.D[t, 1 + j, 0] / Tw[0], grad[1], rtol=1e-6)
        a_lim = CFG.limits.mu * G * np.cos(np.pi / nf)
        np.testing.assert_allclose(qp.ug[t, 1 + j], a_lim - h(np.array([x[t, 3], D])), atol=1e-9)
    # rear-end row inactive without a front car; it bounds the car's own curvilinear
    # position (eq. 13's μ_s,ego): the gradient of the road projection of (X, Y), none on s
    assert np.isinf(qp.ug[t, -1])
    for k in range(CFG.N + 1):
        C = qp.C[k, -1] / T
        proj = fd(lambda p: ref.project_point(p[0], p[1], x[k, 6])[0], x[k, :2])
        np.testing.assert_allclose(C[:2], proj, rtol=1e-4)
        assert abs(C[6]) < 1e-4
        np.testing.assert_array_equal(np.delete(C, [0, 1, 6]), 0.0)


def test_gp_rows_give_the_embedded_residual_linearisation():
    """Stage rows P_GP = [μ̄; J̄] at the point reproduce the blocks of the embedded residual."""
    _, emb, qe, x, u, u_prev, fr = _setup(lagged_residual)
    ref, prob, _, *_ = _setup()
    z = ca.SX.sym("z", 7)
    mu_J = ca.Function("r", [z], [lagged_residual(z), ca.jacobian(lagged_residual(z), z)])
    uext = np.vstack([u_prev, u])
    for t in range(CFG.N):
        mu, J = (np.asarray(m) for m in mu_J(np.r_[x[t, 3:6], uext[t + 1, :2], uext[t, :2]]))
        prob.P_rows[t, st.P_GP] = np.r_[mu.ravel(), J.ravel()]
    N = CFG.N
    qg = prob.build(x, u, u_prev, fr, x[:, 6] + 1.0, np.full(N + 1, 0.2), np.full(N + 1, np.inf))
    for key in ("A", "B", "b"):
        np.testing.assert_allclose(getattr(qg, key), getattr(qe, key), rtol=1e-12, atol=1e-12)
