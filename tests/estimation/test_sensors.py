"""The car's motion sensors (estimation/sensors.py): noise statistics over many seeded
draws against the configured σ, bias behaviour against its stochastic model (random
constants, random walk, Gauss–Markov), fix rates and latency, wrapping, seeding."""

import math

import numpy as np
import pytest

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.estimation.sensors import SLOTS, SensorConfig, Sensors, wrap_angle

DEG = math.pi / 180.0
TRUTH = np.array([12.0, -3.0, 0.4, 20.0, 0.3, 0.05])
# white noise only: no biases, every channel at every call, no latency
WHITE = SensorConfig(gnss_rate_hz=None, gnss_latency_s=0.0, speed_scale_sigma=0.0,
                     gyro_bias_sigma_dps=0.0, gyro_bias_walk_dps_rt_s=0.0)
EXACT = WHITE.replace(gnss_sigma_m=0.0, heading_sigma_deg=0.0, speed_sigma_mps=0.0,
                      lateral_speed_sigma_mps=0.0, yaw_rate_sigma_dps=0.0)


def readings(cfg, seed, n, state=TRUTH, dt=0.1):
    s = Sensors(cfg, seed)
    return s, [s.measure(k * dt, state) for k in range(n)]


# ---------------------------------------------------------------------- configuration
@pytest.mark.parametrize("field, value", [
    ("gnss_sigma_m", -0.1), ("gnss_sigma_m", 20.0), ("gnss_rate_hz", 0.0),
    ("gnss_latency_s", 2.0), ("heading_sigma_deg", 30.0), ("speed_scale_sigma", 0.5),
    ("gyro_bias_walk_dps_rt_s", -1.0), ("gnss_bias_tau_s", 0.0)])
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"SensorConfig.{field}"):
        build(SensorConfig, {field: value})


def test_unknown_key_is_rejected_and_json_example_builds():
    with pytest.raises(ConfigError, match="gnss_sgima_m"):
        build(SensorConfig, {"gnss_sgima_m": 0.1})
    cfg = build(SensorConfig, {"gnss_sigma_m": 0.03, "gnss_rate_hz": 10,
                               "gnss_latency_s": 0.05, "heading_sigma_deg": 0.2})
    assert cfg == SensorConfig()


def test_standard_gnss_preset():
    cfg = SensorConfig.standard_gnss()
    assert cfg.gnss_sigma_m == 0.3 and cfg.gnss_bias_sigma_m == 1.5
    assert not cfg.heading_with_gnss
    assert SensorConfig.standard_gnss(gnss_bias_sigma_m=3.0).gnss_bias_sigma_m == 3.0


# ---------------------------------------------------------------------- white noise
def test_white_noise_mean_and_sigma_per_channel():
    """4000 readings of a fixed state: per channel the mean error is within 4 standard
    errors of 0 and the sample σ within 5 % of the configured one (σ̂/σ has a standard
    deviation of 1/√(2n) = 1.1 %)."""
    n = 4000
    _, ms = readings(WHITE, 7, n)
    err = np.array([m.values for m in ms]) - TRUTH
    err[:, 2] = np.remainder(err[:, 2] + math.pi, 2 * math.pi) - math.pi
    sig = np.array(WHITE.white_sigma())
    assert np.all(np.abs(err.mean(0)) < 4 * sig / math.sqrt(n))
    np.testing.assert_allclose(err.std(0, ddof=1), sig, rtol=0.05)
    np.testing.assert_array_equal(ms[0].sigma, sig)
    # channels are independent
    corr = np.corrcoef(err.T)
    assert np.all(np.abs(corr[np.triu_indices(6, 1)]) < 0.06)


def test_exact_sensors_read_the_truth():
    _, ms = readings(EXACT, 0, 3)
    for m in ms:
        np.testing.assert_allclose(m.values, TRUTH, atol=1e-15)
        np.testing.assert_array_equal(m.age_s, np.zeros(6))


# ---------------------------------------------------------------------- biases
def test_speed_scale_is_a_random_constant_of_the_configured_sigma():
    """Across 2000 seeds k has σ = speed_scale_sigma; within one car every reading is
    (1 + k) v with the same k."""
    cfg = EXACT.replace(speed_scale_sigma=0.01)
    ks = np.array([Sensors(cfg, s).biases.speed_scale for s in range(2000)])
    assert abs(ks.mean()) < 4 * 0.01 / math.sqrt(2000)
    assert ks.std(ddof=1) == pytest.approx(0.01, rel=0.06)
    s, ms = readings(cfg, 3, 50)
    k = s.biases.speed_scale
    for m in ms:
        assert m.values[3] == pytest.approx((1 + k) * TRUTH[3], abs=1e-12)
        assert m.values[4] == pytest.approx((1 + k) * TRUTH[4], abs=1e-12)


def test_gyro_turn_on_bias_and_random_walk_statistics():
    """b(0) ~ N(0, σ_b²) across cars; b(t) − b(0) is a random walk: variance q t, and
    increments over disjoint intervals uncorrelated. 1000 cars, 100 readings each."""
    sb, q = 0.2, 0.01   # deg/s, deg/s/√s
    cfg = EXACT.replace(gyro_bias_sigma_dps=sb, gyro_bias_walk_dps_rt_s=q)
    b0, b5, b10 = [], [], []
    for seed in range(1000):
        s = Sensors(cfg, seed)
        for k in range(101):
            m = s.measure(0.1 * k, TRUTH)
            if k in (0, 50, 100):
                (b0 if k == 0 else b5 if k == 50 else b10).append(m.values[5] - TRUTH[5])
            assert m.values[5] - TRUTH[5] == pytest.approx(s.biases.gyro_radps, abs=1e-15)
    b0, b5, b10 = (np.array(v) / DEG for v in (b0, b5, b10))
    assert b0.std(ddof=1) == pytest.approx(sb, rel=0.1)
    assert np.var(b10 - b0, ddof=1) == pytest.approx(q * q * 10.0, rel=0.15)
    assert np.var(b5 - b0, ddof=1) == pytest.approx(q * q * 5.0, rel=0.15)
    assert abs(np.corrcoef(b5 - b0, b10 - b5)[0, 1]) < 0.1


def test_gnss_gauss_markov_error_is_stationary_with_its_correlation_time():
    """σ stays σ_g at every time and the lag-τ correlation is exp(−lag/τ)."""
    cfg = EXACT.replace(gnss_bias_sigma_m=1.5, gnss_bias_tau_s=5.0)
    e = []
    for seed in range(600):
        s = Sensors(cfg, seed)
        e.append([s.measure(0.1 * k, TRUTH).values[0] - TRUTH[0] for k in range(0, 51)])
    e = np.array(e)
    for k in (0, 25, 50):
        assert e[:, k].std(ddof=1) == pytest.approx(1.5, rel=0.1)
    for lag in (10, 50):   # 1 s and 5 s
        assert np.corrcoef(e[:, 0], e[:, lag])[0, 1] == pytest.approx(
            math.exp(-0.1 * lag / 5.0), abs=0.07)


def test_heading_bias_is_constant():
    cfg = EXACT.replace(heading_bias_sigma_deg=1.0)
    s, ms = readings(cfg, 11, 20)
    bias = s.biases.heading_rad
    assert bias != 0.0
    for m in ms:
        assert m.values[2] == pytest.approx(TRUTH[2] + bias, abs=1e-12)


# ---------------------------------------------------------------------- rates, latency
@pytest.mark.parametrize("rate, expected", [(10.0, 100), (5.0, 50), (3.0, 30), (None, 100)])
def test_gnss_fix_rate(rate, expected):
    """10 s of 10 Hz readings: a fix at every multiple of 1/rate (3 Hz: irregularly on the
    10 Hz grid, 30 in all); heading from the dual antenna only with the fix."""
    cfg = SensorConfig(gnss_rate_hz=rate, gnss_latency_s=0.0)
    s, ms = readings(cfg, 0, 100)
    with_fix = [m for m in ms if m.position is not None]
    assert len(with_fix) == expected == s.fixes == s.fixes_delivered
    assert all((m.heading is None) == (m.position is None) for m in ms)
    assert all(m.yaw_rate is not None and m.body_velocity is not None for m in ms)
    if rate == 5.0:
        assert [m.position is not None for m in ms[:4]] == [True, False, True, False]


def test_ins_heading_comes_at_every_reading():
    cfg = SensorConfig(gnss_rate_hz=5.0, heading_with_gnss=False)
    _, ms = readings(cfg, 0, 10)
    assert all(m.heading is not None and m.age_s[2] == 0.0 for m in ms)


@pytest.mark.parametrize("latency, age", [(0.0, 0.0), (0.05, 0.1), (0.1, 0.1), (0.25, 0.3)])
def test_gnss_latency_delivers_the_state_of_the_fix_epoch(latency, age):
    """A fix is delivered at the first reading at or after t_fix + latency and reads the
    state of its epoch (here a car moving at 20 m/s along X)."""
    cfg = EXACT.replace(gnss_rate_hz=10.0, gnss_latency_s=latency)
    s = Sensors(cfg, 0)
    for k in range(20):
        t = 0.1 * k
        m = s.measure(t, [20.0 * t, 1.0, 0.2, 20.0, 0.0, 0.0])
        if t < age - 1e-9:
            assert m.position is None
            continue
        assert m.gnss_age_s == pytest.approx(age, abs=1e-9)
        assert m.position[0] == pytest.approx(20.0 * (t - age), abs=1e-9)
        assert m.age_s[2] == pytest.approx(age, abs=1e-9)
    assert s.fixes_superseded == 0


def test_a_newer_due_fix_supersedes_an_older_one():
    """Irregular reading times: two fixes due at once, the newer is delivered."""
    s = Sensors(EXACT.replace(gnss_rate_hz=10.0, gnss_latency_s=0.15), 0)
    for t in (0.0, 0.1, 0.2):
        s.measure(t, TRUTH)
    m = s.measure(1.0, TRUTH)
    assert m.gnss_age_s == pytest.approx(0.8)
    assert s.fixes_superseded == 1


def test_time_must_not_go_backwards():
    s = Sensors(SensorConfig(), 0)
    s.measure(1.0, TRUTH)
    with pytest.raises(ValueError, match="backwards"):
        s.measure(0.9, TRUTH)


# ---------------------------------------------------------------------- channels
def test_absent_sensors_leave_nan_slots():
    cfg = SensorConfig(heading_sigma_deg=None, lateral_speed_sigma_mps=None,
                       yaw_rate_sigma_dps=None, gnss_latency_s=0.0)
    m = Sensors(cfg, 0).measure(0.0, TRUTH)
    assert list(m.present) == [True, True, False, True, False, False]
    assert m.heading is None and m.yaw_rate is None
    assert m.body_velocity[1] is None
    assert np.isnan(m.sigma[2]) and np.isnan(m.age_s[5])
    assert SLOTS == ("X", "Y", "phi", "vx", "vy", "omega")


def test_heading_is_wrapped():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi)
    state = TRUTH.copy()
    for phi in (7.0, -7.0, 3.14159, -3.14159, 100.0):
        state[2] = phi
        h = Sensors(WHITE, 1).measure(0.0, state).heading
        assert -math.pi < h <= math.pi
        assert abs(math.remainder(h - phi, 2 * math.pi)) < 5 * WHITE.heading_sigma_deg * DEG


# ---------------------------------------------------------------------- seeding, cost
def test_same_seed_reproduces_and_seed_kinds_agree():
    cfg = SensorConfig()
    a = [m.values for m in readings(cfg, 5, 30)[1]]
    b = [m.values for m in readings(cfg, 5, 30)[1]]
    c = [m.values for m in readings(cfg, 6, 30)[1]]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    assert not np.allclose(np.nan_to_num(np.array(a)), np.nan_to_num(np.array(c)))
    ss = [m.values for m in readings(cfg, np.random.SeedSequence(5), 30)[1]]
    np.testing.assert_array_equal(np.array(a), np.array(ss))
    gen = Sensors(cfg, np.random.default_rng(5)).measure(0.0, TRUTH)
    np.testing.assert_array_equal(gen.values, a[0])


def test_noise_of_a_reading_does_not_depend_on_the_fix_rate():
    """A fixed number of draws per call: the speed readings of a 5 Hz and a 10 Hz GNSS
    car with the same seed are identical."""
    a = [m.values[3:] for m in readings(SensorConfig(gnss_rate_hz=10.0), 9, 40)[1]]
    b = [m.values[3:] for m in readings(SensorConfig(gnss_rate_hz=5.0), 9, 40)[1]]
    np.testing.assert_array_equal(np.array(a), np.array(b))
