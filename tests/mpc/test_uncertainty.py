"""Covariance propagation (eq. 8) and tightening (Section III-B) against independent checks."""

import numpy as np
import pytest
from scipy.stats import norm

from platoonmpc.mpc.uncertainty import (CovariancePropagator, collision_beta, lane_slab,
                                        lqr_gain, progress_std, rear_end_margin, rotate_gain)
from platoonmpc.vehicle import PAPER_CAR, NominalModel

NX, NU, ND, N = 6, 2, 3, 20
BD = np.vstack([np.zeros((3, 3)), np.eye(3)])


def _random_system(rng):
    A = np.eye(NX) + 0.1 * rng.standard_normal((N, NX, NX))
    B = 0.3 * rng.standard_normal((N, NX, NU))
    K = 0.2 * rng.standard_normal((N, NU, NX))
    var_gp = rng.uniform(0.001, 0.01, (N, ND))
    var_nu = np.array([0.002, 0.001, 0.003])
    S0 = np.diag(rng.uniform(0.0, 0.02, NX))
    return A, B, K, var_gp, var_nu, S0


def test_matches_the_full_form_of_eq8():
    rng = np.random.default_rng(0)
    A, B, K, var_gp, var_nu, S0 = _random_system(rng)
    Sig = CovariancePropagator(N, NX, NU)(A, B, K, BD, var_gp, var_nu, S0)
    S = S0
    for t in range(N):
        Su, Sxu = K[t] @ S @ K[t].T, -S @ K[t].T     # ancillary law u = ū − K (x − x̄)
        S = (A[t] @ S @ A[t].T + A[t] @ Sxu @ B[t].T + B[t] @ Sxu.T @ A[t].T
             + B[t] @ Su @ B[t].T + BD @ np.diag(var_gp[t] + var_nu) @ BD.T)
        np.testing.assert_allclose(Sig[t + 1], S, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(Sig[0], S0)


def test_matches_monte_carlo_of_the_linearised_closed_loop():
    rng = np.random.default_rng(1)
    A, B, K, var_gp, var_nu, S0 = _random_system(rng)
    n = 40000
    x = rng.multivariate_normal(np.zeros(NX), S0, size=n)
    Sig = CovariancePropagator(N, NX, NU)(A, B, K, BD, var_gp, var_nu, S0)
    for t in range(N):
        u = -x @ K[t].T
        w = rng.standard_normal((n, ND)) * np.sqrt(var_gp[t] + var_nu)
        x = x @ A[t].T + u @ B[t].T + w @ BD.T
    emp = np.cov(x.T)
    scale = np.sqrt(np.outer(np.diag(Sig[N]), np.diag(Sig[N])))
    assert np.max(np.abs(emp - Sig[N]) / scale) < 0.03   # ≈ 5 sampling std at n = 4e4


def test_single_gain_is_broadcast_and_shapes_are_checked():
    rng = np.random.default_rng(2)
    A, B, K, var_gp, var_nu, _ = _random_system(rng)
    prop = CovariancePropagator(N, NX, NU)
    np.testing.assert_allclose(prop(A, B, K[0], BD, var_gp, var_nu),
                               prop(A, B, np.repeat(K[:1], N, 0), BD, var_gp, var_nu))
    with pytest.raises(ValueError, match="expected A_x"):
        prop(A[:5], B, K, BD, var_gp, var_nu)


def _cruise(model, v, psi):
    x = np.array([0.0, 0.0, psi, v, 0.0, 0.0])
    _, A, B = model.f_disc_jac(x, [0.05, 0.0])
    return np.asarray(A), np.asarray(B)


def _rotation(psi):
    T = np.eye(NX)
    T[:2, :2] = [[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]]
    return T


def test_lqr_gain_is_the_riccati_fixed_point_and_rotates_with_heading():
    model = NominalModel(PAPER_CAR, Ts=0.1)
    Q = np.diag([1.0, 1.0, 5.0, 1.0, 0.1, 0.1])
    R = np.diag([1.0, 10.0])
    A0, B0 = _cruise(model, 20.0, 0.0)
    K0 = lqr_gain(A0, B0, Q, R)
    P = Q.copy()                                   # value iteration, independent of the DARE
    for _ in range(3000):
        P = Q + A0.T @ P @ A0 - A0.T @ P @ B0 @ np.linalg.solve(R + B0.T @ P @ B0, B0.T @ P @ A0)
    np.testing.assert_allclose(K0, np.linalg.solve(R + B0.T @ P @ B0, B0.T @ P @ A0),
                               rtol=1e-6, atol=1e-9)
    psi = np.array([0.7, -2.0, 3.0])
    K_rot = rotate_gain(K0, psi)
    for p, Kp in zip(psi, K_rot):
        A, B = _cruise(model, 20.0, p)
        T = _rotation(p)
        np.testing.assert_allclose(A, T @ A0 @ T.T, atol=1e-10)
        np.testing.assert_allclose(Kp, lqr_gain(A, B, Q, R), rtol=1e-6, atol=1e-9)


def test_lqr_gain_rejects_unstabilisable_pairs():
    with pytest.raises(ValueError, match="no stabilising solution|not stable"):
        lqr_gain(np.diag([1.2, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))


def test_lane_slab_hand_computed():
    # straight road along +X, borders at y = ±1.8 m
    pL = np.array([[0.0, 1.8], [5.0, 1.8], [9.0, 1.8]])
    pR = np.array([[0.0, -1.8], [5.0, -1.8], [9.0, -1.8]])
    S = np.array([np.diag([0.04, 0.09]), np.diag([0.04, 0.01]), np.diag([1.0, 100.0])])
    slab = lane_slab(pL, pR, S, beta_lane=2.0, delta_lat_max=0.5)
    np.testing.assert_allclose(slab.a, [[0, 3.6]] * 3)
    np.testing.assert_allclose(slab.sigma_n, [0.3, 0.1, 10.0])
    np.testing.assert_allclose(slab.delta_lat, [0.5, 0.2, 0.5])      # capped, 2σ, capped
    # a·p = 3.6 y, so the bounds are 3.6 (±1.8 ∓ Δ_lat)
    np.testing.assert_allclose(slab.ug, 3.6 * (1.8 - np.array([0.5, 0.2, 0.5])))
    np.testing.assert_allclose(slab.lg, -3.6 * (1.8 - np.array([0.5, 0.2, 0.5])))


def test_lane_slab_rotated_and_never_inverted():
    th = 0.6
    t, n = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    c = np.array([10.0, -3.0])
    pL, pR = (c + 1.0 * n)[None], (c - 2.0 * n)[None]            # 3 m wide, off-centre
    S = (np.outer(n, n) * 0.25 + np.outer(t, t) * 4.0)[None]      # σ along the normal = 0.5
    slab = lane_slab(pL, pR, S, beta_lane=1.5, delta_lat_max=1.0)
    assert slab.sigma_n[0] == pytest.approx(0.5)
    # the admissible offsets along n are [−2 + 0.75, 1 − 0.75]
    for off, inside in ((0.24, True), (0.26, False), (-1.24, True), (-1.26, False)):
        v = slab.a[0] @ (c + off * n)
        assert (slab.lg[0] <= v <= slab.ug[0]) == inside
    narrow = lane_slab(pL, pR, S, beta_lane=10.0, delta_lat_max=5.0)
    assert narrow.delta_lat[0] == pytest.approx(1.5) and narrow.lg[0] == pytest.approx(narrow.ug[0])


def test_progress_std_eq13_and_clamp():
    S = np.array([np.diag([0.25, 1.0]), np.diag([0.25, 1.0]), np.diag([0.25, 1.0])])
    tau = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    sig = progress_std(S, tau, kappa=np.array([0.01, 0.5, 0.0]), e_c=np.array([2.0, 1.9, 3.0]))
    np.testing.assert_allclose(sig, [0.5 / 0.98, 0.5 / 0.5, 1.0])   # 1 − 0.95 clamps to 0.5
    with pytest.raises(ValueError, match="min_denominator"):
        progress_std(S, tau, np.zeros(3), np.zeros(3), min_denominator=0.0)


def test_rear_end_margin_hand_computed():
    assert collision_beta(0.95) == pytest.approx(1.6448536269514722)
    assert collision_beta(0.5) == pytest.approx(0.0, abs=1e-15)
    m = rear_end_margin(np.array([0.3, 0.0]), np.array([0.4, 0.0]),
                        beta=collision_beta(0.99), d_safe=8.0)
    np.testing.assert_allclose(m, [8.0 + norm.ppf(0.99) * 0.5, 8.0])
    with pytest.raises(ValueError, match="p_coll"):
        collision_beta(1.0)
