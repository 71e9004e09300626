"""The state EKF (estimation/state.py) against independent computations.

* a straight line at constant speed, where the filter is a linear Kalman filter written
  here by hand: the textbook linear single-track model (Rajamani, *Vehicle Dynamics and
  Control*, 2012, Sec. 2.3) linearised by hand and discretised by a matrix exponential,
  with the filter's documented noise model, and the steady state of its Riccati equation;
* consistency (NEES in a χ² band, NIS per dof ≈ 1) where the model is the truth: the
  nominal plant with the process noise the filter assumes, sensors with every error the
  filter models; and the overconfidence of a filter without the error states;
* the dual-track plant through a curve (error RMS per state below what each raw sensor
  gives) and over the whole envelope, from rest to 40 m/s, a stop, a hold and a restart
  (bounded, no divergence);
* late GNSS fixes applied at their epoch (equal to receiving them on time), heading
  wrap over several turns, seeding, the API's checks and the per-step cost.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are
from scipy.stats import chi2

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.estimation.sensors import Measurement, SensorConfig, Sensors
from platoonmpc.estimation.state import EstimatorConfig, StateEstimator
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.nominal import NominalModel
from platoonmpc.vehicle.plant import DualTrackPlant, NominalPlant

TS = 0.1
DEG = math.pi / 180.0
NO_ERRORS = dict(speed_scale_sigma=0.0, gyro_bias_sigma_dps=0.0, gyro_bias_walk_dps_rt_s=0.0)


def wrapped(e):
    e = np.array(e, dtype=float)
    e[..., 2] = np.remainder(e[..., 2] + math.pi, 2 * math.pi) - math.pi
    return e


def equilibrium_D(p, v):
    """D holding v̇_x = 0 on a straight line (eq. 1's drive law)."""
    return (p.Croll + p.Cd * v * v) / (p.Cm1 - p.Cm2 * v)


def scale(P):
    """√(P_ii P_jj): the size of each covariance entry's correlation."""
    d = np.sqrt(np.diag(P))
    return np.outer(d, d)


def noise_matrices(cfg, F, n=6):
    """The filter's documented process noise: G Q_w Gᵀ + Q_a, G = (T_s/2)(I + F) E."""
    E = np.zeros((n, 3))
    E[3, 0] = E[4, 1] = E[5, 2] = 1.0
    G = 0.5 * TS * (np.eye(n) + F) @ E
    qw = np.array([cfg.q_accel_x_mps2, cfg.q_accel_y_mps2, cfg.q_yaw_accel_radps2]) ** 2
    qa = np.zeros(n)
    qa[:3] = [cfg.q_pos_m ** 2, cfg.q_pos_m ** 2, cfg.q_heading_rad ** 2]
    return G, G @ np.diag(qw) @ G.T + np.diag(qa)


# ---------------------------------------------------------------------- linear case
def straight_line_A(p, v, D):
    """Continuous Jacobian of eq. (1) at φ = v_y = ω = δ = 0, v_x = v, by hand: the linear
    single-track model with linear tyres (C_f, C_r), plus the drive law's slope."""
    a, b, m, Iz, Cf, Cr = p.lf, p.lr, p.m, p.Iz, p.Cf, p.Cr
    A = np.zeros((6, 6))
    A[0, 3] = 1.0                               # Ẋ = v_x
    A[1, 2], A[1, 4] = v, 1.0                   # Ẏ = v φ + v_y
    A[2, 5] = 1.0                               # φ̇ = ω
    A[3, 3] = -(p.Cm2 * D + 2.0 * p.Cd * v) / m
    A[4, 4] = -(Cf + Cr) / (m * v)
    A[4, 5] = (Cr * b - Cf * a) / (m * v) - v
    A[5, 4] = (Cr * b - Cf * a) / (Iz * v)
    A[5, 5] = -(Cf * a * a + Cr * b * b) / (Iz * v)
    return A


@pytest.mark.parametrize("rate", [None, 5.0])
def test_straight_line_is_the_hand_written_linear_kalman_filter(rate):
    """At 15 m/s on a straight line the EKF (no error states, GNSS without latency at
    every step or at 5 Hz) is the linear KF of the hand-linearised model: the same
    covariance (to 0.5 % of each entry's correlation scale), the same estimate (to 2 % of
    its σ) and NIS, and the covariance converges to the Riccati steady state."""
    p, v = PAPER_CAR, 15.0
    D = equilibrium_D(p, v)
    scfg = SensorConfig(gnss_rate_hz=rate, gnss_latency_s=0.0, **NO_ERRORS)
    ecfg = EstimatorConfig()
    est = StateEstimator(p, TS, ecfg, scfg)
    assert est.layout.n == 6
    F = expm(straight_line_A(p, v, D) * TS)
    _, Q = noise_matrices(ecfg, F)
    sig = np.array(scfg.white_sigma())
    plant = NominalPlant(p, max_step=0.01)
    x0 = np.array([0.0, 0.0, 0.0, v, 0.0, 0.0])
    plant.reset(x0)
    sensors = Sensors(scfg, 4)
    P0 = np.diag([0.3, 0.3, 0.02, 0.3, 0.2, 0.02]) ** 2
    rng = np.random.default_rng(1)
    xh0 = x0 + rng.multivariate_normal(np.zeros(6), P0)
    est.reset(xh0, P0)
    xk, Pk = xh0.copy(), P0.copy()
    x_nom = x0.copy()
    u = np.array([D, 0.0])
    for k in range(1, 151):
        x = plant.step(u, TS)
        meas = sensors.measure(k * TS, x)
        xe = est.step(u, meas)
        # the hand-written KF, in deviations from the noise-free straight line
        x_prev, x_nom = x_nom, x_nom + np.array([v * TS, 0, 0, 0, 0, 0])
        xk = x_nom + F @ (xk - x_prev)
        Pk = F @ Pk @ F.T + Q
        rows = np.flatnonzero(meas.present)
        H = np.eye(6)[rows]
        S = H @ Pk @ H.T + np.diag(sig[rows] ** 2)
        K = Pk @ H.T @ np.linalg.inv(S)
        nu = meas.values[rows] - xk[rows]
        xk = xk + K @ nu
        Pk = (np.eye(6) - K @ H) @ Pk
        # the EKF linearises at its estimate, not on the line (v̂_x off by ~0.3 % moves
        # the lateral modes' rates by as much): entries compared on the scale of their
        # correlations
        assert np.max(np.abs(est.P_ - Pk) / scale(Pk)) < 5e-3, k
        assert np.all(np.abs(xe - xk) <= 0.02 * np.sqrt(np.diag(Pk))), k
        # the sequential scalar NIS is the stacked one
        assert est.nis_dof_ == rows.size
        assert est.nis_ == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=0.03, abs=0.05)
    if rate is None:
        Pm = solve_discrete_are(F.T, np.eye(6), Q, np.diag(sig ** 2))
        Pss = Pm - Pm @ np.linalg.inv(Pm + np.diag(sig ** 2)) @ Pm
        assert np.max(np.abs(est.P_ - Pss) / scale(Pss)) < 5e-3


# ---------------------------------------------------------------------- consistency
def smooth_input(t):
    """A smooth drive through alternating curves (|a_y| ≲ 2 m/s² at 15–20 m/s)."""
    return np.array([0.05 + 0.2 * math.sin(0.2 * t), 0.04 * math.sin(0.3 * t)])


def consistency_runs(scfg, n_runs=25, n_steps=150, filters=(EstimatorConfig(),)):
    """The truth is the filter's own model: the nominal plant (eq. 1 by the same RK4) plus
    the process noise the filter assumes, sensors with exactly the errors it models; the
    initial estimate is drawn from P0. Returns, per filter, the NEES (runs × steps) over
    all its states (with the true sensor errors) and over the six eq. (1) states, and the
    NIS sum and dof."""
    ests = [StateEstimator(PAPER_CAR, TS, c, scfg) for c in filters]
    model = ests[0].model
    ecfg = filters[0]
    out = [dict(full=np.zeros((n_runs, n_steps)), six=np.zeros((n_runs, n_steps)),
                nis=0.0, dof=0) for _ in ests]
    plant = NominalPlant(PAPER_CAR, max_step=0.01)       # = the filter's RK4, 10 sub-steps
    qw = np.array([ecfg.q_accel_x_mps2, ecfg.q_accel_y_mps2, ecfg.q_yaw_accel_radps2])
    q_floor = np.array([ecfg.q_pos_m, ecfg.q_pos_m, ecfg.q_heading_rad])
    for run in range(n_runs):
        rng = np.random.default_rng([run, 17])
        x = np.array([0.0, 0.0, 0.0, 15.0, 0.0, 0.0])
        plant.reset(x)
        sensors = Sensors(scfg, np.random.SeedSequence([run, 3]))
        meas = sensors.measure(0.0, x)
        for est in ests:
            est.reset(x)
            P0 = est.P_[:6, :6]
            est.reset(x + rng.multivariate_normal(np.zeros(6), P0), P0)
            est.step(None, meas)
        for k in range(1, n_steps + 1):
            u = smooth_input(k * TS)
            A = np.asarray(model.f_disc_jac(x, u)[1])
            G, _ = noise_matrices(ecfg, A)       # at the true state, not the estimate
            w = G @ (qw * rng.standard_normal(3))
            w[:3] += q_floor * rng.standard_normal(3)
            x = plant.step(u, TS) + w
            plant.reset(x)
            meas = sensors.measure(k * TS, x)
            for est, o in zip(ests, out):
                est.step(u, meas)
                o["full"][run, k - 1] = est.nees(x, sensors.biases)
                o["six"][run, k - 1] = est.nees(x)
                if est.nis_dof_:
                    o["nis"] += est.nis_
                    o["dof"] += est.nis_dof_
    return ests, out


def band(dof, n_runs, p=0.95):
    """Two-sided χ² band of the NEES averaged over ``n_runs`` runs."""
    return (chi2.ppf((1 - p) / 2, dof * n_runs) / n_runs,
            chi2.ppf((1 + p) / 2, dof * n_runs) / n_runs)


@pytest.mark.parametrize("scfg", [
    SensorConfig(heading_bias_sigma_deg=0.3),                       # RTK, 10 Hz, 50 ms
    SensorConfig.standard_gnss(gnss_rate_hz=5.0, gnss_latency_s=0.15, gnss_bias_tau_s=30.0),
], ids=["rtk-10Hz-latency", "standard-gnss-5Hz"])
def test_nees_is_in_the_chi2_band_when_the_model_is_the_truth(scfg):
    """25 runs × 15 s: the run-averaged NEES over every state lies in its 95 % χ² band at
    ≥ 85 % of the steps (95 % expected; neighbouring steps are correlated), its mean
    within 10 % of the dof; the six-state NEES likewise; NIS per dof ≈ 1."""
    (est,), (o,) = consistency_runs(scfg)
    n = est.layout.n
    assert n == (9 if scfg.gnss_bias_sigma_m == 0 else 10)   # every modelled error a state
    for key, dof in (("full", n), ("six", 6)):
        anees = o[key].mean(0)
        lo, hi = band(dof, o[key].shape[0])
        inside = np.mean((anees >= lo) & (anees <= hi))
        print(f"{key}: dof {dof}, mean NEES {anees.mean():.2f}, in band {inside:.0%}")
        assert inside >= 0.85
        assert anees.mean() == pytest.approx(dof, rel=0.1)
    assert o["nis"] / o["dof"] == pytest.approx(1.0, abs=0.08)


def test_filter_without_error_states_is_overconfident():
    """The same truth, a filter that treats the gyro bias, speed scale and heading bias as
    white noise (R inflated by their variance): its six-state NEES leaves the χ² band
    from above, the augmented filter's does not (why the errors are states)."""
    scfg = SensorConfig(heading_bias_sigma_deg=0.3)
    plain = EstimatorConfig(estimate_gyro_bias=False, estimate_speed_scale=False,
                            estimate_heading_bias=False)
    (aug, flat), (oa, of) = consistency_runs(scfg, n_runs=15, filters=(EstimatorConfig(), plain))
    assert flat.layout.n == 6
    lo, hi = band(6, 15)
    print(f"six-state mean NEES: augmented {oa['six'].mean():.2f}, white {of['six'].mean():.2f},"
          f" band [{lo:.2f}, {hi:.2f}]")
    assert of["six"].mean() > hi
    assert lo < oa["six"].mean() < hi


# ---------------------------------------------------------------------- dual-track plant
def raw_sensor_rms(scfg, v):
    """RMS error of each raw reading alone (white noise and its biases) at speed v."""
    s = np.array(scfg.white_sigma())
    return np.sqrt(s ** 2 + np.array([
        scfg.gnss_bias_sigma_m ** 2, scfg.gnss_bias_sigma_m ** 2,
        (scfg.heading_bias_sigma_deg * DEG) ** 2, (scfg.speed_scale_sigma * v) ** 2, 0.0,
        (scfg.gyro_bias_sigma_dps * DEG) ** 2]))


def drive(plant, est, sensors, inputs, x0):
    """Closed simulation loop of the world: plant, sensors, estimator (truth recorded)."""
    plant.reset(x0)
    est.reset(x0)
    est.step(None, sensors.measure(0.0, x0))
    X, XH, N6 = [], [], []
    for k, u in enumerate(inputs, start=1):
        x = plant.step(u, TS)
        XH.append(est.step(u, sensors.measure(k * TS, x)))
        X.append(x)
        N6.append(est.nees(x))
    return np.array(X), np.array(XH), np.array(N6)


def test_dual_track_curve_beats_every_raw_sensor():
    """60 s of alternating curves at 14–17 m/s on the dual-track plant (model mismatch:
    tyres, load transfer, actuator lags): the error RMS of every state is below what the
    raw sensor of that state alone gives, and the mismatch is covered by Q (six-state NEES
    mean below twice its dof)."""
    scfg = SensorConfig()
    est = StateEstimator(PAPER_CAR, TS, None, scfg)
    inputs = [smooth_input(k * TS) for k in range(1, 601)]
    X, XH, N6 = drive(DualTrackPlant(seed=0), est, Sensors(scfg, 1), inputs,
                      np.array([0.0, 0.0, 0.0, 15.0, 0.0, 0.0]))
    e = wrapped(XH - X)[50:]
    rms = np.sqrt(np.mean(e ** 2, 0))
    raw = raw_sensor_rms(scfg, 17.0)
    print("dual-track curve RMS", np.array2string(rms, precision=4),
          "raw", np.array2string(raw, precision=4), "max", np.abs(e).max(0).round(3),
          f"NEES6 {N6[50:].mean():.2f}")
    assert np.all(rms < raw)
    assert N6[50:].mean() < 12.0


def envelope_inputs(plant_speed):
    """Rest → 40 m/s → brake to a stop → hold 6 s → drive off to 15 m/s, by a P-law on the
    plant's speed (the world's driver), rate-limited like the controller's commands."""
    def v_ref(t):
        return float(np.interp(t, [0, 28, 38, 53, 59, 69, 75], [0, 40, 40, 0, 0, 15, 15]))
    u = np.zeros(2)

    def law(t):
        nonlocal u
        v = plant_speed()
        D = np.clip(0.4 * (v_ref(t + 1.0) - v) + 0.1 * (v_ref(t) > 0.5), -1.0, 1.0)
        amp = min(0.1, 2.0 * PAPER_CAR.wheelbase_m / max(v, 1.0) ** 2)   # a_y ≲ 2 m/s²
        if v_ref(t) < 0.01 and v < 0.5:
            D, amp = -0.3, 0.0            # hold the car with the brake, wheel centred
        target = np.array([D, amp * math.sin(0.25 * t)])
        u = u + np.clip(target - u, [-0.3, -0.06], [0.3, 0.06])
        return u.copy()
    return law


def low_speed_model():
    nominal = pytest.importorskip("platoonmpc.vehicle.nominal")
    if not hasattr(nominal, "LowSpeedModel"):
        pytest.skip("no low-speed prediction model in vehicle/nominal.py")
    return NominalModel(PAPER_CAR, TS, 2, nominal.LowSpeedModel())


@pytest.mark.parametrize("which", ["eq1-10-substeps", "controller-low-speed"])
def test_dual_track_envelope_with_a_stop_stays_bounded(which):
    """75 s over the whole envelope on the dual-track plant: from rest to 40 m/s, braking to
    a stop, holding, driving off. The errors stay bounded (no divergence) at every speed,
    the estimate at standstill stays in 0 ≤ v̂_x < 3 σ_v (RMS below σ_v of the speed
    sensor), the covariance stays small."""
    model = None if which.startswith("eq1") else low_speed_model()
    scfg = SensorConfig()
    est = StateEstimator(PAPER_CAR, TS, None, scfg, model=model)
    plant, sensors = DualTrackPlant(seed=2), Sensors(scfg, 5)
    x0 = np.zeros(6)
    plant.reset(x0)
    est.reset(x0)
    est.step(None, sensors.measure(0.0, x0))
    law = envelope_inputs(lambda: plant.state[3])
    X, XH, SIG = [], [], []
    for k in range(1, 751):
        t = k * TS
        u = law(t)
        x = plant.step(u, TS)
        XH.append(est.step(u, sensors.measure(t, x)))
        X.append(x)
        SIG.append(np.sqrt(np.diag(est.P_)[:6]))
    X, XH, SIG = np.array(X), np.array(XH), np.array(SIG)
    e = wrapped(XH - X)
    print(f"{which}: v max {X[:, 3].max():.1f} m/s; max |e|", np.abs(e).max(0).round(4),
          "RMS", np.sqrt(np.mean(e ** 2, 0)).round(4))
    assert X[:, 3].max() > 38.0                                 # the envelope is covered
    stopped = X[:, 3] < 0.01
    assert stopped.sum() >= 40 and X[-1, 3] > 13.0              # a real stop and restart
    assert np.all(np.isfinite(XH)) and np.all(np.isfinite(SIG))
    assert np.all(np.abs(e).max(0) < [0.1, 0.1, 0.01, 0.25, 0.15, 0.01])
    sv = scfg.speed_sigma_mps   # at rest v̂_x is the speed sensor's noise, clipped at 0
    assert np.all((XH[stopped, 3] >= 0.0) & (XH[stopped, 3] < 3 * sv))
    assert np.sqrt(np.mean(XH[stopped, 3] ** 2)) < sv
    assert SIG[:, :2].max() < 0.05 and SIG[:, 3].max() < 0.2


# ---------------------------------------------------------------------- late fixes
def late_streams(d, rate, n):
    """A fresh-reading stream (latency 0) and the same readings with the GNSS fix (X, Y,
    φ) delivered ``d`` steps late; the fresh one loses the last ``d`` fixes, so both hold
    the same information after step n."""
    scfg = SensorConfig(gnss_rate_hz=rate, gnss_latency_s=0.0, speed_scale_sigma=0.0)
    plant = DualTrackPlant(seed=0)
    x = np.array([0.0, 0.0, 0.3, 12.0, 0.0, 0.0])
    plant.reset(x)
    sensors = Sensors(scfg, 3)
    fresh, inputs = [sensors.measure(0.0, x)], []
    for k in range(1, n + 1):
        u = smooth_input(k * TS)
        inputs.append(u)
        fresh.append(sensors.measure(k * TS, plant.step(u, TS)))
    late = []
    for k, m in enumerate(fresh):
        v, a = m.values.copy(), m.age_s.copy()
        v[:3], a[:3] = math.nan, math.nan
        if k >= d:
            v[:3], a[:3] = fresh[k - d].values[:3], fresh[k - d].age_s[:3] + d * TS
        late.append(Measurement(m.t, v, m.sigma, a))
    cut = []
    for k, m in enumerate(fresh):
        v = m.values.copy()
        if k > n - d:
            v[:3] = math.nan
        cut.append(Measurement(m.t, v, m.sigma, m.age_s))
    return scfg, inputs, cut, late


@pytest.mark.parametrize("d, rate", [(1, 10.0), (3, 10.0), (2, 5.0)])
def test_a_late_fix_is_applied_at_its_epoch(d, rate):
    """Receiving every fix d steps late gives, step for step once the information is the
    same, the estimate of receiving them on time (to rounding: all h linear here)."""
    scfg, inputs, cut, late = late_streams(d, rate, 80)
    a, b = StateEstimator(PAPER_CAR, TS, None, scfg), StateEstimator(PAPER_CAR, TS, None, scfg)
    x0 = np.array([0.0, 0.0, 0.3, 12.0, 0.0, 0.0])
    for est, stream in ((a, cut), (b, late)):
        est.reset(x0)
        est.step(None, stream[0])
        for u, m in zip(inputs, stream[1:]):
            est.step(u, m)
    np.testing.assert_allclose(b.x_, a.x_, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.P_, a.P_, rtol=1e-7, atol=1e-15)
    assert b.dropped_late == 0


def test_a_reading_without_sigma_uses_the_configured_one():
    """A present slot whose σ is NaN is weighed with the sensor configuration's σ: the
    same estimate, covariance and NIS as the reading carrying that σ."""
    scfg = SensorConfig()
    a, b = StateEstimator(PAPER_CAR, TS, None, scfg), StateEstimator(PAPER_CAR, TS, None, scfg)
    plant, sensors = DualTrackPlant(seed=0), Sensors(scfg, 2)
    x = np.array([0.0, 0.0, 0.2, 14.0, 0.0, 0.0])
    plant.reset(x)
    for est in (a, b):
        est.reset(x)
    for k in range(1, 41):
        u = smooth_input(k * TS)
        m = sensors.measure(k * TS, plant.step(u, TS))
        blank = m.sigma.copy()
        blank[[0, 4]] = math.nan                 # X and v_y without their σ
        a.step(u, m)
        b.step(u, Measurement(m.t, m.values, blank, m.age_s))
        assert np.all(np.isfinite(b.x_))
        np.testing.assert_allclose(b.x_, a.x_, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.P_, a.P_, rtol=1e-12, atol=1e-18)
        assert b.nis_ == pytest.approx(a.nis_, rel=1e-12)


def test_fix_is_applied_the_same_in_one_call_and_by_re_running():
    """A fix one step late is applied, with the step's prediction, in one call; the same
    reading split in two (the late slots first, as a prediction-free update of the
    previous posterior at that epoch, then the fresh ones with the prediction) gives the
    same posterior: the same algebra by the general path."""
    scfg = SensorConfig()
    one, two = StateEstimator(PAPER_CAR, TS, None, scfg), StateEstimator(PAPER_CAR, TS, None, scfg)
    plant, sensors = DualTrackPlant(seed=1), Sensors(scfg, 6)
    x = np.array([0.0, 0.0, -0.4, 18.0, 0.0, 0.0])
    plant.reset(x)
    first = sensors.measure(0.0, x)
    for est in (one, two):
        est.reset(x)
        est.step(None, first)
    nan3 = np.full(3, math.nan)
    for k in range(1, 61):
        u = smooth_input(k * TS)
        m = sensors.measure(k * TS, plant.step(u, TS))
        one.step(u, m)
        late = np.isfinite(m.age_s) & (m.age_s > 0.5 * TS)
        assert late[:3].all() and not late[3:].any()          # the RTK fix, 1 step late
        # the late slots alone, at the previous epoch (no time passes) ...
        v_l, a_l = m.values.copy(), m.age_s.copy()
        v_l[3:], a_l[3:] = nan3, nan3
        a_l[:3] = 0.0
        two.step(None, Measurement(two.t_, v_l, m.sigma, a_l))
        # ... then the fresh ones with the prediction
        v_f, a_f = m.values.copy(), m.age_s.copy()
        v_f[:3], a_f[:3] = nan3, nan3
        two.step(u, Measurement(m.t, v_f, m.sigma, a_f))
        np.testing.assert_allclose(two.x_, one.x_, rtol=0, atol=1e-10)
        np.testing.assert_allclose(two.P_, one.P_, rtol=1e-9, atol=1e-16)


def test_fixes_older_than_the_history_are_dropped():
    scfg, inputs, cut, late = late_streams(3, 10.0, 30)
    est = StateEstimator(PAPER_CAR, TS, EstimatorConfig(max_delay_steps=2), scfg)
    blind = StateEstimator(PAPER_CAR, TS, EstimatorConfig(max_delay_steps=2), scfg)
    x0 = np.array([0.0, 0.0, 0.3, 12.0, 0.0, 0.0])
    for e in (est, blind):
        e.reset(x0)
    for k, (u, m) in enumerate(zip([None] + inputs, late)):
        est.step(u, m)
        v = m.values.copy()
        v[:3] = math.nan
        blind.step(u, Measurement(m.t, v, m.sigma, m.age_s))
    assert est.dropped_late == 3 * 28          # every fix from step 3 on, 3 slots each
    np.testing.assert_array_equal(est.x_, blind.x_)


# ---------------------------------------------------------------------- heading, seeds
def test_heading_estimate_stays_continuous_over_several_turns():
    """A steady circle at 12 m/s for 40 s (φ to ≈ 13 rad): the readings are wrapped to
    (−π, π], the estimate follows the continuous heading without a 2π jump."""
    scfg = SensorConfig()
    est = StateEstimator(PAPER_CAR, TS, None, scfg)
    D = equilibrium_D(PAPER_CAR, 12.0) + 0.01
    X, XH, _ = drive(NominalPlant(PAPER_CAR, 0.01), est, Sensors(scfg, 0),
                     [np.array([D, 0.08])] * 400, np.array([0.0, 0.0, 3.0, 12.0, 0.0, 0.0]))
    assert X[-1, 2] > 4 * math.pi
    err = np.abs(XH[:, 2] - X[:, 2])            # not wrapped: a 2π jump would show
    assert err.max() < 0.05 and err[10:].max() < 0.01


def test_same_seeds_reproduce_exactly():
    def run(sensor_seed):
        scfg = SensorConfig()
        est = StateEstimator(PAPER_CAR, TS, None, scfg)
        return drive(DualTrackPlant(seed=4), est, Sensors(scfg, sensor_seed),
                     [smooth_input(k * TS) for k in range(1, 101)],
                     np.array([0.0, 0.0, 0.0, 15.0, 0.0, 0.0]))[1]
    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


# ---------------------------------------------------------------------- API
def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="EstimatorConfig.q_accel_x_mps2"):
        build(EstimatorConfig, {"q_accel_x_mps2": -1.0})
    with pytest.raises(ConfigError, match="EstimatorConfig.max_delay_steps"):
        build(EstimatorConfig, {"max_delay_steps": 1000})
    with pytest.raises(ConfigError, match="EstimatorConfig.n_sub"):
        build(EstimatorConfig, {"n_sub": 0})


def test_models_and_arguments_are_checked():
    with pytest.raises(ValueError, match="grows perturbations"):
        StateEstimator(PAPER_CAR, TS, model=NominalModel(PAPER_CAR, TS, 2))   # eq. 1, RK4/2
    with pytest.raises(ValueError, match="model.Ts"):
        StateEstimator(PAPER_CAR, TS, model=NominalModel(PAPER_CAR, 0.05, 10))
    est = StateEstimator(PAPER_CAR, TS)
    with pytest.raises(ValueError, match="x0"):
        est.reset(np.zeros(5))
    with pytest.raises(ValueError, match="P0"):
        est.reset(np.zeros(6), -np.ones(6))
    with pytest.raises(ValueError, match="P0 must have shape"):
        est.reset(np.zeros(6), np.eye(4))
    est.reset(np.zeros(6), t0=2.0)
    m = Sensors(SensorConfig(), 0).measure(2.05, np.zeros(6))
    with pytest.raises(ValueError, match="expected 2.1"):
        est.step([0.0, 0.0], m)


def test_layout_follows_the_sensors_errors():
    assert StateEstimator(PAPER_CAR, TS).layout == (8, 6, 7, -1, -1)
    std = StateEstimator(PAPER_CAR, TS, None, SensorConfig.standard_gnss(
        heading_bias_sigma_deg=0.5))
    assert std.layout == (11, 6, 7, 8, 9)
    assert StateEstimator(PAPER_CAR, TS, None, SensorConfig(**NO_ERRORS)).layout.n == 6
    err = StateEstimator(PAPER_CAR, TS, None, SensorConfig(**NO_ERRORS)).sensor_errors_
    assert all(math.isnan(v) for v in (err.gyro_radps, err.speed_scale, err.heading_rad))


def test_update_only_and_predict_only_steps():
    scfg = SensorConfig(gnss_latency_s=0.0)
    est = StateEstimator(PAPER_CAR, TS, None, scfg)
    x0 = np.array([5.0, 1.0, 0.2, 10.0, 0.0, 0.0])
    est.reset(x0, t0=1.0)
    P_before = est.P_
    est.step(None, Sensors(scfg, 0).measure(1.0, x0))       # first reading, no time passes
    assert est.t_ == 1.0 and est.nis_dof_ == 6
    assert np.all(np.diag(est.P_) < np.diag(P_before))
    P1 = est.P_
    est.step([0.1, 0.0], None)                               # prediction only
    assert est.t_ == pytest.approx(1.1) and math.isnan(est.nis_) and est.nis_dof_ == 0
    assert np.trace(est.P_[:6, :6]) > np.trace(P1[:6, :6])
