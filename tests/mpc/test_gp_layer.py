"""The in-controller GP layer: eqs. (6)–(8), (13) and the III-B margins, independently checked."""

import hashlib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from platoonmpc.mpc.controller import Context, MpccController
from platoonmpc.mpc.gp_layer import B_D6, GpLayer, load_gp
from platoonmpc.mpc.settings import default_config
from platoonmpc.mpc.uncertainty import (CovariancePropagator, lane_slab, lqr_gain,
                                        progress_std, rotate_gain)
from platoonmpc.road.files import load_road
from platoonmpc.vehicle import PAPER_CAR, NominalModel

CFG = default_config(gp={"enabled": True, "initial_std": [0.05, 0.05, 0.01, 0.05, 0.02, 0.01]})


@pytest.fixture(scope="module")
def setup():
    """A controller on the curve of the bundled road after a few closed-loop steps."""
    ref = load_road("gra_a90").lane_reference(1)
    ctrl = MpccController(PAPER_CAR, CFG)
    fr = ref.frame(np.array([760.0]))
    x = np.array([fr.xy[0, 0], fr.xy[0, 1], fr.heading[0], 25.0, 0.0, 0.0])
    nom = NominalModel(PAPER_CAR, CFG.Ts, CFG.n_sub)
    horizon = np.arange(CFG.N + 1) * CFG.Ts
    for k in range(5):
        res = ctrl.step(x, k * CFG.Ts, Context(reference=ref, s_ref=760 + 25 * (k * CFG.Ts + horizon)))
        x = np.asarray(nom.f_disc(x, res.command)).ravel()
    xbar, ubar = ctrl.xbar.copy(), ctrl.ubar.copy()
    u_prev = ubar[0] + np.array([0.05, -0.01, 0.0])     # a command change at stage 0
    tight = ctrl.gp_layer(xbar, ubar, ref.frame(xbar[:, 6]), u_prev)
    return ctrl, ref, nom, xbar, ubar, u_prev, tight


def _prev_inputs(ubar, u_prev):
    """u_prev,t of every stage: the applied command, then the plan shifted by one."""
    return np.vstack([u_prev, ubar[:-1]])[:, :2]


def test_the_shipped_gp_takes_the_lagged_regressor(setup):
    ctrl, *_ = setup
    assert ctrl.gp_layer.gp.regressor == "lagged" and ctrl.gp_layer.lagged
    with pytest.raises(ValueError, match="u_prev"):
        ctrl.gp_layer(ctrl.xbar, ctrl.ubar, None)


def test_jacobians_are_eqs_6_7_of_the_gp_corrected_model(setup):
    ctrl, _, nom, xbar, ubar, u_prev, tight = setup
    gp = ctrl.gp_layer.gp
    x, u, p = ca.SX.sym("x", 6), ca.SX.sym("u", 2), ca.SX.sym("p", 2)
    xn = nom.f_disc(x, u) + ca.DM(B_D6) @ gp.mean_expr(ca.vertcat(x[3:], u, p))   # eq. (5)
    g = ca.Function("g", [ca.vertcat(x, u, p)], [xn])
    jac = ca.Function("jac_g", [x, u, p], [ca.jacobian(xn, x), ca.jacobian(xn, u),
                                           ca.jacobian(xn, p)])
    prev = _prev_inputs(ubar, u_prev)
    # μ_GP = Σ α_m k_m sums large terms of both signs: its round-off (~1e-12) rules out
    # tiny difference steps
    h = 1e-4
    for t in (0, 7, CFG.N - 1):
        v0 = np.r_[xbar[t, :6], ubar[t, :2], prev[t]]
        fd = np.column_stack([(np.asarray(g(v0 + h * e)) - np.asarray(g(v0 - h * e))).ravel()
                              / (2 * h) for e in np.eye(10)])
        # the layer's closed-form J against AD of mean_expr (exact) and finite differences
        ad = [np.asarray(m) for m in jac(v0[:6], v0[6:8], v0[8:])]
        for got, want, cols in zip((tight.A_x[t], tight.A_u[t], tight.A_p[t]), ad,
                                   (slice(0, 6), slice(6, 8), slice(8, 10))):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(got, fd[:, cols], rtol=1e-4, atol=1e-6)
    assert np.abs(tight.A_p).max() > 1e-3      # the lag matters: x⁺ sees u_prev


def test_gp_rows_are_the_mean_and_jacobian_for_the_stage(setup):
    """One GP evaluation feeds the QP: rows [μ; J (3×7, row major)] equal predict()."""
    ctrl, _, _, xbar, ubar, u_prev, tight = setup
    z = np.column_stack([xbar[:-1, 3:6], ubar[:, :2], _prev_inputs(ubar, u_prev)])
    mu, _, J = ctrl.gp_layer.gp.predict(z, return_jacobian=True)
    # μ sums kernel terms of both signs: absolute round-off ~1e-12
    np.testing.assert_allclose(tight.gp_rows[:, :3], mu, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(tight.gp_rows[:, 3:].reshape(-1, 3, 7), J, rtol=1e-9, atol=1e-10)
    two = GpLayer(PAPER_CAR, CFG.replace(sqp_passes=2), ctrl.gp_layer.gp)
    np.testing.assert_allclose(two.mean_rows(xbar, ubar, u_prev), tight.gp_rows, rtol=1e-9,
                               atol=1e-11)   # another compiled graph: round-off only
    with pytest.raises(RuntimeError, match="one SQP pass"):
        ctrl.gp_layer.mean_rows(xbar, ubar, u_prev)


def test_variance_and_gain_per_stage(setup):
    ctrl, _, _, xbar, ubar, u_prev, tight = setup
    layer, gp = ctrl.gp_layer, ctrl.gp_layer.gp
    z = np.column_stack([xbar[:-1, 3:6], ubar[:, :2], _prev_inputs(ubar, u_prev)])
    _, var = gp.predict(z)
    np.testing.assert_allclose(tight.var_d, var + gp.noise_var_ * gp.y_scale_**2, rtol=1e-6,
                               atol=1e-7 * float(np.max(gp.signal_var_ * gp.y_scale_**2)))
    # a design speed of the schedule: K_t is that LQR gain rotated to ψ̄_t
    lay = GpLayer(PAPER_CAR, CFG.replace(gp={"lqr_speeds_mps": [25.0]}), gp)
    q, r = CFG.gp.lqr_q, CFG.gp.lqr_r
    nom = NominalModel(PAPER_CAR, CFG.Ts, CFG.n_sub)
    D = (PAPER_CAR.Croll + PAPER_CAR.Cd * 625) / (PAPER_CAR.Cm1 - PAPER_CAR.Cm2 * 25)
    _, A, B = nom.f_disc_jac([0, 0, 0, 25.0, 0, 0], [D, 0])
    K0 = lqr_gain(np.asarray(A), np.asarray(B), np.diag([q[0], q[0], *q[1:]]), np.diag(r))
    ref = load_road("gra_a90").lane_reference(1)
    got = lay(xbar, ubar, ref.frame(xbar[:, 6]), u_prev).K
    np.testing.assert_allclose(got, rotate_gain(K0, xbar[:-1, 2]), rtol=1e-9, atol=1e-12)
    assert layer.K_grid.shape == (len(CFG.gp.lqr_speeds_mps), 2, 6)


def test_covariance_matches_monte_carlo_of_the_linearised_closed_loop(setup):
    """Sample the deviations of x and of the previous command through the lagged model."""
    *_, tight = setup
    rng = np.random.default_rng(0)
    n = 40000
    S0 = np.diag(np.square(CFG.gp.initial_std))
    np.testing.assert_allclose(tight.Sigma_xi[0], np.pad(S0, (0, 2)), atol=1e-15)
    np.testing.assert_array_equal(tight.Sigma, tight.Sigma_xi[:, :6, :6])
    dx = rng.multivariate_normal(np.zeros(6), S0, size=n)
    dp = np.zeros((n, 2))                                          # u_prev,0 is known
    for t in range(CFG.N):
        du = -dx @ tight.K[t].T                                    # u = ū − K (x − x̄)
        w = rng.standard_normal((n, 3)) * np.sqrt(tight.var_d[t])
        dx = dx @ tight.A_x[t].T + du @ tight.A_u[t].T + dp @ tight.A_p[t].T + w @ B_D6.T
        dp = du                                                    # u_prev,t+1 = u_t
        if t in (4, CFG.N - 1):
            emp, S = np.cov(np.hstack([dx, dp]).T), tight.Sigma_xi[t + 1]
            scale = np.sqrt(np.outer(np.diag(S), np.diag(S)))
            assert np.max(np.abs(emp - S) / scale) < 0.03      # ≈ 5 sampling std at n = 4e4


def test_augmented_recursion_is_eq_8_of_the_augmented_linear_system(setup):
    """Against the generic eq. (8) propagator on ξ = [x; u_prev] with input u and gain [K 0]."""
    *_, tight = setup
    N, z = CFG.N, np.zeros
    Ahat = np.block([[tight.A_x, tight.A_p], [z((N, 2, 6)), z((N, 2, 2))]])
    Bhat = np.concatenate([tight.A_u, np.broadcast_to(np.eye(2), (N, 2, 2))], axis=1)
    Khat = np.concatenate([tight.K, z((N, 2, 2))], axis=2)
    Bd = np.vstack([B_D6, z((2, 3))])
    S = CovariancePropagator(N, 8, 2)(Ahat, Bhat, Khat, Bd, tight.var_d, z(3),
                                      tight.Sigma_xi[0])
    np.testing.assert_allclose(tight.Sigma_xi, S, rtol=1e-9, atol=1e-14)
    # u_prev,t+1 = ū_t − K_t δx_t: its block is K Σ_x Kᵀ
    KSK = tight.K @ tight.Sigma[:-1] @ np.swapaxes(tight.K, 1, 2)
    np.testing.assert_allclose(tight.Sigma_xi[1:, 6:, 6:], KSK, rtol=1e-9, atol=1e-14)


def test_margins_equal_the_numpy_formulas_along_the_horizon(setup):
    _, ref, _, xbar, _, _, tight = setup
    fr = ref.frame(xbar[:, 6])
    Sxy = tight.Sigma[:, :2, :2]
    gs = CFG.gp
    slab = lane_slab(fr.p_left, fr.p_right, Sxy, gs.beta_lane, gs.delta_lat_max_m)
    np.testing.assert_allclose(tight.lane_margin_m, slab.delta_lat, rtol=1e-9, atol=1e-12)
    e_c = np.einsum("ni,ni->n", fr.normal, xbar[:, :2] - fr.xy)
    sig = progress_std(Sxy, fr.tangent, fr.kappa, e_c, gs.min_denominator)
    np.testing.assert_allclose(tight.sigma_s, sig, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("sig_y, kappa, e_c, lane_want, den", [
    (0.1, 0.01, 0.5, 1.645 * 0.1, 0.995),      # β σ_n below the cap; 1 − κ e_c = 0.995
    (0.5, 0.5, 1.9, 0.5, 0.5),                  # capped at Δ_lat^max; denominator clamped
])
def test_tightening_hand_computed(sig_y, kappa, e_c, lane_want, den):
    """Straight lane along X, 3.6 m wide, A = I, K = 0: Σ^xy stays diag(σ_X², σ_Y²)."""
    N, sig_x = 3, 0.3
    gs = CFG.gp.replace(initial_std=[sig_x, sig_y, 0, 0, 0, 0])
    f = GpLayer._propagation(gs, N)
    Ax = np.tile(np.eye(6).ravel(order="F")[:, None], (1, N))
    F = np.tile(np.array([[5, 1.8, 5, -1.8, 5, 0, 0, kappa, 5, e_c]]).T, (1, N + 1))
    S, lane, sig_s = f(Ax, np.zeros((12, N)), np.zeros((12, N)), np.zeros((12, N)),
                       0.01 * np.ones((3, N)), F)
    np.testing.assert_allclose(np.asarray(lane).ravel(), lane_want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(sig_s).ravel(), sig_x / den, rtol=1e-12)
    S_N = np.asarray(S)[:, -1].reshape(8, 8, order="F")
    np.testing.assert_allclose(np.diag(S_N), [sig_x**2, sig_y**2, 0, 0.03, 0.03, 0.03, 0, 0],
                               atol=1e-15)


def test_model_file_is_found_by_path_and_checked(tmp_path):
    nom = NominalModel(PAPER_CAR, CFG.Ts, CFG.n_sub)
    gp, info = load_gp(CFG.gp, nom)
    copy = tmp_path / "m.npz"
    copy.write_bytes(Path(info["path"]).read_bytes())
    gp2, info2 = load_gp(CFG.gp.replace(model=str(copy)), nom)
    assert info2 == {"path": str(copy), "sha256": hashlib.sha256(copy.read_bytes()).hexdigest()}
    assert info2["sha256"] == info["sha256"]
    np.testing.assert_array_equal(gp2.alpha_, gp.alpha_)
    from platoonmpc.gp.files import GPModelError
    with pytest.raises(GPModelError, match="n_sub"):
        load_gp(CFG.gp, NominalModel(PAPER_CAR, CFG.Ts, n_sub=3))
    with pytest.raises(GPModelError, match="not found"):
        load_gp(CFG.gp.replace(model=str(tmp_path / "missing.npz")), nom)


def test_tightening_is_a_snapshot_and_sigma_is_exactly_symmetric(setup):
    """The fields are views of the call's own copy: a later call does not change them."""
    ctrl, ref, _, xbar, ubar, u_prev, tight = setup
    before = {k: np.array(getattr(tight, k)) for k in tight._fields}
    xb = xbar.copy()
    xb[:, 3] += 1.0
    other = ctrl.gp_layer(xb, ubar, ref.frame(xb[:, 6]), u_prev)
    assert not np.allclose(other.gp_rows, tight.gp_rows)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(tight, k), v)
    np.testing.assert_array_equal(tight.Sigma_xi, np.swapaxes(tight.Sigma_xi, 1, 2))
    assert tight.Sigma.shape == (CFG.N + 1, 6, 6) and tight.gp_rows.shape == (CFG.N, 24)


def test_paper_regressor_layer_against_numpy():
    """A GP on eq. (4)'s z (no u_prev): rows = predict (zero u_prev columns), A_p = 0, var_d
    = predict + Σ_ν, and Σ_ξ against the generic propagator."""
    from platoonmpc.gp.sparse import SparseGP
    rng = np.random.default_rng(7)
    Z = rng.uniform(-1, 1, (400, 5)) * [8, 0.5, 0.3, 0.8, 0.1] + [22, 0, 0, 0.1, 0]
    Y = np.column_stack([0.02 * np.sin(Z[:, 0] / 4) + 0.01 * Z[:, 3], 0.05 * Z[:, 1] * Z[:, 4],
                         0.01 * np.cos(Z[:, 2])]) + 1e-3 * rng.standard_normal((400, 3))
    gp = SparseGP(n_inducing=30, n_hyper=200, regressor="paper").fit(Z, Y)
    layer = GpLayer(PAPER_CAR, CFG, gp)
    assert not layer.lagged
    ref = load_road("gra_a90").lane_reference(1)
    N = CFG.N
    xbar = np.zeros((N + 1, 7))
    xbar[:, 6] = 760 + 2.2 * np.arange(N + 1)
    fr = ref.frame(xbar[:, 6])
    xbar[:, :3] = np.column_stack([fr.xy, fr.heading])
    xbar[:, 3:6] = [22.0, 0.05, 0.01]
    ubar = np.tile([0.12, 0.01, 22.0], (N, 1)) + 0.01 * rng.standard_normal((N, 3))
    tight = layer(xbar, ubar, fr, None)
    mu, var, J = gp.predict(np.column_stack([xbar[:-1, 3:6], ubar[:, :2]]), return_jacobian=True)
    np.testing.assert_allclose(tight.gp_rows[:, :3], mu, rtol=1e-9, atol=1e-12)
    rows_J = tight.gp_rows[:, 3:].reshape(N, 3, 7)
    np.testing.assert_allclose(rows_J[:, :, :5], J, rtol=1e-9, atol=1e-12)
    assert np.all(rows_J[:, :, 5:] == 0) and np.all(tight.A_p == 0)
    np.testing.assert_allclose(tight.var_d, var + gp.noise_var_ * gp.y_scale_**2, rtol=1e-6,
                               atol=1e-7 * float(np.max(gp.signal_var_ * gp.y_scale_**2)))
    nom = NominalModel(PAPER_CAR, CFG.Ts, CFG.n_sub)
    for t in (0, N - 1):
        _, A, B = nom.f_disc_jac(xbar[t, :6], ubar[t, :2])
        np.testing.assert_allclose(tight.A_x[t], np.asarray(A) + B_D6 @ J[t][:, :3] @ B_D6.T,
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(tight.A_u[t], np.asarray(B) + B_D6 @ J[t][:, 3:5],
                                   rtol=1e-9, atol=1e-12)
    z = np.zeros
    Ahat = np.block([[tight.A_x, tight.A_p], [z((N, 2, 6)), z((N, 2, 2))]])
    Bhat = np.concatenate([tight.A_u, np.broadcast_to(np.eye(2), (N, 2, 2))], axis=1)
    Khat = np.concatenate([tight.K, z((N, 2, 2))], axis=2)
    S = CovariancePropagator(N, 8, 2)(Ahat, Bhat, Khat, np.vstack([B_D6, z((2, 3))]),
                                      tight.var_d, z(3), tight.Sigma_xi[0])
    np.testing.assert_allclose(tight.Sigma_xi, S, rtol=1e-9, atol=1e-14)
