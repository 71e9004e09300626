"""The GP trust test (mpc/gp_trust.py): χ² statistics on synthetic innovations, the state
machine on a stub layer, the layer's probe and friction margin against the GP itself."""

import logging
import math

import numpy as np
import pytest
from scipy import stats

from platoonmpc.errors import ConfigError
from platoonmpc.mpc.controller import Context, MpccController
from platoonmpc.mpc.gp_trust import (DriftTest, GpTrust, NisWindow, chi2_quantile, nis, nis3,
                                      window_bounds)
from platoonmpc.mpc.settings import default_config
from platoonmpc.road.files import load_road
from platoonmpc.vehicle import PAPER_CAR, NominalModel


def _spd(rng, scale=1.0):
    A = rng.normal(size=(3, 3))
    return scale * (A @ A.T + 0.5 * np.eye(3))


def test_chi2_quantiles_and_window_bounds_match_scipy():
    for p in (0.5, 0.95, 0.99, 0.999):
        for dof in (1, 3, 7, 60, 300):
            assert chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-10)
    b = window_bounds(0.01, 20)
    np.testing.assert_allclose(b, [stats.chi2.ppf(0.99, 3 * n) / n for n in range(1, 21)],
                               rtol=1e-10)


def test_nis3_is_the_quadratic_form():
    rng = np.random.default_rng(0)
    for _ in range(200):
        S, e = _spd(rng, 10.0 ** rng.uniform(-8, 2)), rng.normal(size=3)
        assert nis3(e.tolist(), S.tolist()) == pytest.approx(nis(e, S), rel=1e-9)
        assert nis(e, S) == pytest.approx(e @ np.linalg.inv(S) @ e, rel=1e-8)
    assert math.isnan(nis3([1.0, 0.0, 0.0], [[1, 2, 0], [2, 1, 0], [0, 0, 1]]))  # indefinite


@pytest.mark.parametrize("alpha", [0.01, 0.05])
def test_false_alarm_rate_is_the_chi2_level(alpha):
    """Innovations drawn from the claimed S (a different S each step): one window's test
    fails with probability α, in full windows and in windows with gaps."""
    rng = np.random.default_rng(42)
    W, n_windows = 20, 6000
    win = NisWindow(W, alpha, min_samples=10)
    fails = decided = 0
    gaps = fails_gap = decided_gap = 0
    for k in range(n_windows * W):
        S = _spd(rng)
        e = np.linalg.cholesky(S) @ rng.normal(size=3)
        # the second half of the run leaves out every 4th step (no prediction)
        row = None if (k >= n_windows * W // 2 and k % 4 == 0) else (nis(e, S),) + (0.0,) * 6
        gaps += row is None
        res = win.push(row)
        if (k + 1) % W == 0 and res is not None:   # non-overlapping windows: independent
            if k < n_windows * W // 2:
                decided, fails = decided + 1, fails + (not res)
            else:
                decided_gap, fails_gap = decided_gap + 1, fails_gap + (not res)
    for f, n in ((fails, decided), (fails_gap, decided_gap)):
        sd = math.sqrt(alpha * (1 - alpha) / n)
        assert abs(f / n - alpha) < 4 * sd, (f, n)
    assert gaps > 0 and win.n == 15


def test_the_test_detects_a_sigma_three_times_too_small():
    rng = np.random.default_rng(5)
    win = NisWindow(20, 0.01, 10)
    results = []
    for _ in range(400):
        S = _spd(rng)
        e = 3.0 * np.linalg.cholesky(S) @ rng.normal(size=3)
        results.append(win.push((nis(e, S),) + (0.0,) * 6))
    assert results[:9] == [None] * 9 and not any(results[9:])


# the velocity block of Ā_0 on the runs (single-lap at 22 m/s): v_x ≈ 1, fast lateral modes
# 0.52 ± 0.18i per step (T_s ∂f/∂y is not small)
PHI_22 = np.array([[0.9986, -0.0047, -0.0019], [0.0014, 0.4445, -0.8311], [-0.0001, 0.0457, 0.5959]])


def _segments(rng, n_seg, L, bias=np.zeros(3), rho=0.0):
    """Residuals of ``n_seg`` independent runs of ``L`` steps from an estimator whose error
    e_k ~ N(0, P_k) (independent; or AR(1) with correlation ``rho`` and a stationary P), a
    GP whose error is persistent (σ_f,k ⊙ ξ, one ξ ~ N(0, I) per run) plus white Σ_ν, and
    Φ_k near PHI_22: ε_k = e_k − Φ_k−1 e_k−1 + σ_f,k ⊙ ξ + ν_k + bias. Yields (k, (ε,
    Ā_0 of the step before (6 × 6), P_k−1, P_k, σ_f, Σ_ν)) for k = 0 … L − 1 of each run."""
    var_e = np.square([0.046, 0.034, 0.0013])              # RTK-class estimate (v_x, v_y, ω)
    for _ in range(n_seg):
        xi = rng.normal(size=3)
        P_prev = np.diag(var_e * rng.uniform(0.5, 1.5, 3))
        e_prev = np.linalg.cholesky(P_prev) @ rng.normal(size=3)
        A_prev = np.eye(6)
        A_prev[3:6, 3:6] = PHI_22 + 0.05 * rng.normal(size=(3, 3))
        for k in range(L):
            if rho > 0:
                P_now = P_prev
                e = rho * e_prev + math.sqrt(1 - rho * rho) * (np.linalg.cholesky(P_now) @ rng.normal(size=3))
            else:
                P_now = np.diag(var_e * rng.uniform(0.5, 1.5, 3))
                e = np.linalg.cholesky(P_now) @ rng.normal(size=3)
            sd_f = np.array([0.004, 0.002, 0.001]) * rng.uniform(0.2, 2.0, 3)
            eps = (e - A_prev[3:6, 3:6] @ e_prev + sd_f * xi
                   + np.sqrt(NU) * rng.normal(size=3) + bias)
            yield k, (eps, A_prev.copy(), P_prev, P_now, sd_f, NU)
            A_prev[3:6, 3:6] = PHI_22 + 0.05 * rng.normal(size=(3, 3))
            e_prev, P_prev = e, P_now


NU = np.square([0.008, 2e-5, 7e-6])


def _p6(P):
    out = np.diag(np.square([0.03, 0.03, 0.003, 0.0, 0.0, 0.0]))
    out[3:6, 3:6] = P
    return out


def _push(test, eps, A, Pp, Pn, sd, nu):
    """DriftTest.push with the layer's inputs: ε and the probe's Σ_d^GP + Σ_ν, 6 × 6 P."""
    return test.push((*eps, *(sd * sd + nu)), A, _p6(Pp), _p6(Pn))


def _drift_run(rng, n_seg, L, alpha, **kw):
    """The last step's decision and statistic of each run (the test restarted per run)."""
    test = DriftTest(20, alpha, min_samples=10, kappa=1.0, var_nu=NU)
    res, stat = [], []
    for k, sample in _segments(rng, n_seg, L, **kw):
        if k == 0:
            test.push(None, None, None, None)
        out = _push(test, *sample)
        if k == L - 1:
            res.append(out)
            stat.append(test.stat)
    return np.array(res, bool), np.array(stat)


@pytest.mark.parametrize("alpha", [0.01, 0.05])
def test_drift_false_alarm_rate_is_alpha(alpha):
    """Under the claim (estimate errors with the P given, persistent GP errors of σ_f, white
    Σ_ν; fast lateral modes in Φ), D_kᵀ C_k⁻¹ D_k is χ²_3: the statistic's distribution
    (Kolmogorov–Smirnov) and the false-alarm rate of one decision against α."""
    passed, stat = _drift_run(np.random.default_rng(7), 3000, 30, alpha)
    assert stats.kstest(stat, stats.chi2(3).cdf).pvalue > 1e-3
    rate, sd = 1 - passed.mean(), math.sqrt(alpha * (1 - alpha) / passed.size)
    assert abs(rate - alpha) < 4 * sd, rate


def test_drift_is_not_overconfident_for_correlated_estimate_errors():
    """A filter's errors are positively correlated from step to step (ρ = 0.9 here, which
    C, built for independent errors, does not know): they partly cancel in D, so the
    false-alarm rate does not exceed α."""
    passed, _ = _drift_run(np.random.default_rng(8), 1500, 30, 0.05, rho=0.9)
    assert 1 - passed.mean() < 0.05 + 3 * math.sqrt(0.05 * 0.95 / passed.size)


@pytest.mark.parametrize("bias", [(0.03, 0.0, 0.0), (0.0, 0.06, 0.0), (0.0, 0.0, 0.006)])
def test_drift_detects_a_bias_with_the_noncentral_chi2_power(bias):
    """A constant one-step bias b adds the mean m = Σ λ^(k−j) Ψ_k←j b to D (the same
    recursion on b alone); the rate of failing decisions is then the non-central χ²_3
    tail beyond the bound at mᵀ C⁻¹ m, computed here independently per run."""
    rng, alpha, L = np.random.default_rng(11), 0.01, 30
    test = DriftTest(20, alpha, 10, 1.0, NU)
    bound = chi2_quantile(1 - alpha, 3)
    fails, power = [], []
    lam, b = 1 - 1 / 20, np.asarray(bias)
    for k, (eps, A, Pp, Pn, sd, nu) in _segments(rng, 1500, L, bias=b):
        if k == 0:
            test.push(None, None, None, None)
            m, G, U = b.copy(), np.diag(sd), A[3:6, 3:6] @ Pp @ A[3:6, 3:6].T + np.diag(nu)
        else:
            F = A[3:6, 3:6]
            m, G = lam * F @ m + b, lam * F @ G + np.diag(sd)
            U = F @ (lam ** 2 * U + (1 - lam) ** 2 * Pp) @ F.T + np.diag(nu)
        out = _push(test, eps, A, Pp, Pn, sd, nu)
        if k == L - 1:
            C = Pn + U + G @ G.T
            fails.append(not out)
            power.append(stats.ncx2.sf(bound, 3, m @ np.linalg.solve(C, m)))
    want = float(np.mean(power))
    assert want > 0.5                                  # the bias is visible
    assert abs(np.mean(fails) - want) < 4 * math.sqrt(want * (1 - want) / len(fails)) + 0.01


def test_drift_restarts_after_a_gap_and_decides_after_min_samples():
    nu = np.full(3, 1e-6)
    test = DriftTest(20, 0.01, 10, 3.0, nu)
    A, P = np.eye(6), np.eye(6) * 1e-3
    ev = (0.0, 0.0, 0.0, 2e-6, 2e-6, 2e-6)          # probe variance: σ_f² = Σ_ν = 1e-6
    out = [test.push(ev, A, P, P) for _ in range(12)]
    assert out[:9] == [None] * 9 and out[9:] == [True] * 3
    assert test.push(None, None, None, None) is None and test.n == 0
    assert math.isnan(test.stat)
    # after the restart the start estimate's P enters once: D = ε, C = P + Φ P Φᵀ + κ²(Σ_ν + σ_f²)
    test.push((0.05,) + ev[1:], A, P, P)
    assert test.stat == pytest.approx(0.05 ** 2 / (2e-3 + 9 * (1e-6 + 1e-6)), rel=1e-9)


class _Layer:
    """The parts of GpLayer the trust test uses (rows0: zero GP linearisation, no Σ_ν)."""

    def __init__(self):
        self.mean_enabled, self.var_scale, self.var_nu = True, np.ones(3), np.zeros(3)
        self.rows0, self.u0_lin = np.zeros(24), np.zeros(2)
        self.probe_u = None

    def set_probe(self, u):
        self.probe_u = np.array(u[:2])


class _Tight:
    """A layer outcome: the probe's μ and variance, the velocity dynamics Φ (Ā_0's block)."""

    def __init__(self, mu, var, phi=np.eye(3)):
        self.trust_block = list(mu) + list(var) + [0.0] * 9
        self.A_x = np.eye(6)[None].repeat(1, 0)
        self.A_x[0, 3:6, 3:6] = phi


def _drive(trust, layer, rng, steps, sd, bias, mu=(0.0, 0.0, 0.0)):
    """Measured y = prediction + bias + N(0, sd²); the GP's claimed σ is `sd0`."""
    var = np.square([0.01, 0.002, 0.001])
    flags = []
    y_plan = np.array([20.0, 0.0, 0.0])
    for _ in range(steps):
        nominal = y_plan - (np.array(mu) if layer.mean_enabled else 0.0)   # what rows0 says: 0
        y = nominal + np.array(mu) + np.asarray(bias) + sd * np.sqrt(var) * rng.normal(size=3)
        flags.append(trust.update(0.0, y, _Tight(mu, var), y_plan, np.zeros(2), 20.0))
    return np.array(flags)


def test_state_machine_distrusts_logs_once_matches_the_variance_and_recovers(caplog):
    cfg = default_config(gp={"enabled": True})
    layer, rng = _Layer(), np.random.default_rng(3)
    trust = GpTrust(cfg, layer, mean_switchable=True)
    W = trust.window.W
    assert W == 20
    with caplog.at_level(logging.INFO, logger="platoonmpc.mpc.gp_trust"):
        quiet = _drive(trust, layer, rng, 300, sd=1.0, bias=0.0)
        assert not quiet.any() and trust.trusted and layer.mean_enabled
        # the car stops matching the GP: v_y off by 10 σ every step
        bad = _drive(trust, layer, rng, 60, sd=1.0, bias=(0.0, 0.02, 0.0))
        assert bad.any() and not trust.trusted and trust.episodes == 1
        first = int(np.argmax(bad))
        assert first <= 12                                    # within ~half a window
        assert not layer.mean_enabled                          # "nominal": GP mean off
        # variance matched to the (here: nominal = GP, rows0 zero) innovations: v_y by
        # ≈ 1 + 10² over the window, the other outputs not inflated below 1
        assert 60 < layer.var_scale[1] < 160 and np.all(layer.var_scale >= 1.0)
        good = _drive(trust, layer, rng, 200, sd=1.0, bias=0.0)
        back = int(np.argmin(good))                            # first step trusted again
        assert trust.trusted and layer.mean_enabled and np.all(layer.var_scale == 1.0)
        assert W <= back <= 2 * W + 2                           # a whole window of passes
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    infos = [r for r in caplog.records if "trusted again" in r.getMessage()]
    assert len(warnings) == 1 and "distrusted" in warnings[0].getMessage() and len(infos) == 1
    assert trust.distrust_steps == int(bad.sum() + good.sum())


def test_no_sample_below_the_gp_band_or_after_a_fallback():
    cfg = default_config(gp={"enabled": True})
    layer = _Layer()
    trust = GpTrust(cfg, layer, mean_switchable=True)
    tight = _Tight((0, 0, 0), (1e-4, 1e-6, 1e-6))
    y = np.array([4.0, 1.0, 1.0])                             # wildly off, but v_x = 4 m/s
    for _ in range(50):
        trust.update(0.0, y, tight, np.zeros(3), np.zeros(2), 4.0)
        trust.update(0.0, y, tight, None, np.zeros(2), 20.0)   # a failed step: no plan
    assert trust.window.n == 0 and trust.trusted


def test_inflate_keeps_the_mean_and_embedded_gps_cannot_switch():
    for action, switchable, mean_kept in (("inflate", True, True), ("nominal", False, True),
                                          ("nominal", True, False)):
        cfg = default_config(gp={"enabled": True, "trust": {"action": action}})
        layer = _Layer()
        trust = GpTrust(cfg, layer, mean_switchable=switchable)
        _drive(trust, layer, np.random.default_rng(1), 40, sd=1.0, bias=(0.05, 0.0, 0.0))
        assert not trust.trusted and layer.mean_enabled == mean_kept
        assert layer.var_scale[0] > 10


def test_trust_settings_errors_name_the_field():
    for change, field in (({"window_s": 0.05}, "window_s"), ({"alpha": 0.0}, "alpha"),
                          ({"sigma_factor": 0.5}, "sigma_factor"), ({"action": "x"}, "action"),
                          ({"min_fraction": 0}, "min_fraction")):
        with pytest.raises(ConfigError, match=field):
            default_config(gp={"trust": change})
    with pytest.raises(ConfigError, match="friction_margin_max_mps2"):
        default_config(gp={"friction_margin_max_mps2": -1.0})


@pytest.fixture(scope="module")
def layer_setup():
    cfg = default_config(gp={"enabled": True})
    ref = load_road("gra_a90").lane_reference(1)
    ctrl = MpccController(PAPER_CAR, cfg)
    fr = ref.frame(np.array([760.0]))
    x = np.array([fr.xy[0, 0], fr.xy[0, 1], fr.heading[0], 25.0, 0.0, 0.0])
    nom = NominalModel(PAPER_CAR, cfg.Ts, cfg.n_sub)
    horizon = np.arange(cfg.N + 1) * cfg.Ts
    for k in range(4):
        res = ctrl.step(x, k * cfg.Ts, Context(reference=ref, s_ref=760 + 25 * (k * cfg.Ts + horizon)))
        x = np.asarray(nom.f_disc(x, res.command)).ravel()
    return cfg, ctrl, ref


def test_probe_is_the_gp_at_the_step_taken(layer_setup):
    cfg, ctrl, ref = layer_setup
    lay, gp = ctrl.gp_layer, ctrl.gp_layer.gp
    xbar, ubar, up = ctrl.xbar.copy(), ctrl.ubar.copy(), ctrl.u_prev.copy()
    lay(xbar, ubar, ref.frame(xbar[:, 6]), up)
    u_applied = ubar[0, :2] + np.array([-0.2, 0.003])
    lay.set_probe(u_applied)
    tight = lay(xbar, ubar, ref.frame(xbar[:, 6]), up)
    mu, var = gp.predict(np.r_[xbar[0, 3:6], u_applied, up[:2]][None])
    np.testing.assert_allclose(tight.probe_mu, mu[0], rtol=1e-8, atol=1e-11)
    noise = gp.noise_var_ * gp.y_scale_**2
    # Σ_d = σ²_f − kᵀWk cancels: the layer's batched form agrees to ≈ 4e-4 (docs/gp.md)
    np.testing.assert_allclose(tight.probe_var, var[0] + noise, rtol=5e-4)
    b = np.array(tight.trust_block)
    S1 = tight.Sigma[1, 3:6, 3:6] - np.diag(tight.var_d[0])
    np.testing.assert_allclose(b[6:].reshape(3, 3), S1, atol=1e-15)


def test_friction_margin_is_beta_sigma_of_the_mean_acceleration(layer_setup):
    cfg, ctrl, ref = layer_setup
    lay = ctrl.gp_layer
    xbar, ubar, up = ctrl.xbar.copy(), ctrl.ubar.copy(), ctrl.u_prev.copy()
    for scale in (1.0, 1e4):                              # 1e4: the cap takes over
        lay.var_scale[:] = [scale, 1.0, 1.0]
        tight = lay(xbar, ubar, ref.frame(xbar[:, 6]), up)
        want = np.minimum(cfg.gp.beta_friction * np.sqrt(tight.var_d[:, 0]) / cfg.Ts,
                          cfg.gp.friction_margin_max_mps2)
        np.testing.assert_allclose(tight.friction_margin, np.r_[want, want[-1]], rtol=1e-12)
    lay.var_scale[:] = 1.0
    assert np.all(tight.friction_margin == cfg.gp.friction_margin_max_mps2)
    lay.mean_enabled = False
    off = lay(xbar, ubar, ref.frame(xbar[:, 6]), up)
    lay.mean_enabled = True
    assert np.all(off.gp_rows == 0) and np.any(lay.rows0 != 0)
