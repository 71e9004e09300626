"""The predecessor Kalman filter (paper Section IV-B, feeding eq. 13): a hand-computed
step, NEES/NIS consistency against a matching random-acceleration truth seen through the
radar, coasting, the V2V correction and its gate, track resets."""

import math
from statistics import NormalDist

import numpy as np
import pytest

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.estimation import (PredecessorConfig, PredecessorEstimator, Radar,
                                   RadarConfig, RadarReturn, Target, path_speed,
                                   v2v_measurement)

L = 4.75
RADAR = RadarConfig()                       # σ_r = 0.1 m, σ_ṙ = 0.1 m/s
CFG = PredecessorConfig()                   # q = 1 m²/s³


def kf(cfg=CFG, radar=RADAR):
    return PredecessorEstimator(cfg, radar, ego_length_m=L)


def cwna(q, T):
    F = np.array([[1.0, T], [0.0, 1.0]])
    Q = q * np.array([[T**3 / 3, T**2 / 2], [T**2 / 2, T]])
    return F, Q


# ---------------------------------------------------------------------- one step by hand
def test_one_predict_update_step_against_hand_computation():
    """q = 1, R = diag(0.01, 0.01), P0 = R, both cars 4.75 m long.

    t = 0:   s_ego = 100, v_ego = 20, range 20, rate −1  →  x = (124.75, 19), P = R.
    t = 0.1: predict: x⁻ = (126.65, 19),
             P⁻ = [[0.01 + 0.1²·0.01 + 0.1³/3, 0.1·0.01 + 0.1²/2], [·, 0.01 + 0.1]]
                = [[313/30000, 3/500], [3/500, 11/100]];
             s_ego = 102, v_ego = 20, range 19.8, rate −0.8  →  y = (126.55, 19.2),
             ν = (−0.1, 0.2), S = P⁻ + R = [[613/30000, 3/500], [3/500, 3/25]],
             det S = 151/62500, NIS = νᵀS⁻¹ν = 1693/1812,
             K = P⁻S⁻¹ = [[0.50331126, 0.02483444], [0.02483444, 0.91542494]],
             x⁺ = x⁻ + Kν = (126.60463576, 19.18060155), P⁺ = (I − K)P⁻.
    """
    f = kf()
    assert f.step(0.0, 100.0, 20.0, RadarReturn(20.0, -1.0, 0.0))
    np.testing.assert_allclose(f.x_, [124.75, 19.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P_, np.diag([0.01, 0.01]), rtol=0, atol=1e-15)
    assert math.isnan(f.nis_)
    f.step(0.1, 102.0, 20.0, RadarReturn(19.8, -0.8, 0.0))
    np.testing.assert_allclose(f.x_, [126.6046357615894, 19.180601545253865],
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(
        f.P_, [[0.005033112582781457, 0.00024834437086092715],
               [0.00024834437086092715, 0.00915424944812362]], rtol=1e-10, atol=0)
    assert f.nis_ == pytest.approx(1693 / 1812, rel=1e-12)
    assert f.track_age_s == 0.0


# ---------------------------------------------------------------------- consistency
def chi2_band(dof_total, n, p=0.95):
    """Band of the average of n χ²(dof_total/n) draws (Wilson–Hilferty quantiles)."""
    z = NormalDist().inv_cdf(0.5 + p / 2)
    k = dof_total

    def q(zz):
        return k * (1 - 2 / (9 * k) + zz * math.sqrt(2 / (9 * k))) ** 3
    return q(-z) / n, q(z) / n


def test_nees_and_nis_inside_their_chi2_bands():
    """Truth: x_{k+1} = F x_k + w_k, w_k ~ N(0, Q) with the filter's q (a random
    acceleration, discretised exactly); seen through the Radar on a straight (noise σ_r,
    σ_ṙ), the ego moving on its own. Over M runs the run-averaged NEES of [s_p, v_p] and
    the NIS (both 2 dof) must lie in their 95 % χ² bands at ≥ 85 % of the steps (95 %
    expected), and their grand means in the band of M runs."""
    M, K, Ts, q = 200, 50, 0.1, CFG.q_m2_s3
    F, Q = cwna(q, Ts)
    Lq = np.linalg.cholesky(Q)
    rng = np.random.default_rng(2024)
    nees = np.zeros((M, K))
    nis = np.zeros((M, K))
    for m in range(M):
        radar = Radar(RADAR, seed=1000 + m, ego_length_m=L)
        f = kf()
        x = np.array([30.0, 20.0])           # predecessor CoG progress, speed
        for k in range(K):
            t = k * Ts
            if k:
                x = F @ x + Lq @ rng.standard_normal(2)
            s_e = x[0] - 25.0 - 3.0 * math.sin(0.7 * t) if k == 0 else s_e + v_e * Ts
            v_e = x[1] + 2.0 * math.cos(0.7 * t)
            ego = (s_e, 0.0, 0.0, v_e, 0.0, 0.0)
            ret = radar.measure(ego, [Target((x[0], 0.0, 0.0, x[1], 0.0, 0.0), L, 1.8)])
            f.step(t, s_e, v_e, ret)
            e = f.x_ - x
            nees[m, k] = e @ np.linalg.solve(f.P_, e)
            nis[m, k] = f.nis_
        assert f.resets == 0
    lo, hi = chi2_band(2 * M, M)
    for name, arr in (("NEES", nees), ("NIS", nis[:, 1:])):
        avg = arr.mean(axis=0)
        inside = np.mean((avg >= lo) & (avg <= hi))
        assert inside >= 0.85, (name, inside, avg)
        assert lo <= arr.mean() <= hi, (name, arr.mean())


# ---------------------------------------------------------------------- coasting
def test_coasting_covariance_follows_the_closed_form():
    """Without returns the filter predicts only: after T = 2.5 s in 25 steps
    P = F(T) P0 F(T)ᵀ + Q(T), the mean moves at constant speed, track_age_s = T."""
    f = kf()
    f.step(0.0, 0.0, 20.0, RadarReturn(20.0, -2.0, 0.0))
    x0, P0 = f.x_, f.P_
    for k in range(1, 26):
        assert not f.step(0.1 * k, 0.0, 0.0, None)
    F, Q = cwna(CFG.q_m2_s3, 2.5)
    np.testing.assert_allclose(f.P_, F @ P0 @ F.T + Q, rtol=1e-12)
    np.testing.assert_allclose(f.x_, F @ x0, rtol=1e-12)
    assert f.track_age_s == pytest.approx(2.5)
    assert math.isnan(f.nis_)


def test_horizon_prediction_mean_and_growing_sigma():
    f = kf()
    f.step(0.0, 50.0, 20.0, RadarReturn(18.0, 1.0, 0.0))
    f.step(0.1, 52.0, 20.0, RadarReturn(18.1, 1.0, 0.0))
    (s0, v0), P = f.x_, f.P_
    s, sig = f.predict_horizon(21, 0.1)
    tau = 0.1 * np.arange(21)
    assert s.shape == sig.shape == (21,)
    np.testing.assert_allclose(s, s0 + v0 * tau, rtol=0, atol=1e-12)
    var = P[0, 0] + 2 * tau * P[0, 1] + tau**2 * P[1, 1] + CFG.q_m2_s3 * tau**3 / 3
    np.testing.assert_allclose(sig, np.sqrt(var), rtol=1e-12)
    assert np.all(np.diff(sig) > 0)
    # the prediction at τ is what coasting to τ would give (one model, two uses)
    for k in range(1, 21):
        f.step(0.1 + 0.1 * k, 0.0, 0.0, None)
    assert f.x_[0] == pytest.approx(s[-1], abs=1e-9)
    assert math.sqrt(f.P_[0, 0]) == pytest.approx(sig[-1], rel=1e-10)


def test_no_track_before_the_first_return():
    f = kf()
    assert not f.step(0.0, 0.0, 20.0, None)
    assert not f.initialised and f.track_age_s == math.inf
    with pytest.raises(RuntimeError, match="no predecessor track"):
        f.predict_horizon(21, 0.1)
    assert not f.correct_v2v(30.0, 0.1, 20.0, 0.5)
    assert f.v2v_no_track == 1 and not f.initialised


def test_time_must_not_go_backwards():
    f = kf()
    f.step(1.0, 0.0, 20.0, RadarReturn(20.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="backwards"):
        f.step(0.9, 0.0, 20.0, None)


# ---------------------------------------------------------------------- track resets
def test_a_range_jump_restarts_the_track():
    f = kf()
    for k in range(10):                     # steady predecessor, 20 m ahead
        f.step(0.1 * k, 20.0 * 0.1 * k, 20.0, RadarReturn(20.0, 0.0, 0.0))
    f.step(1.0, 20.0, 20.0, RadarReturn(21.0, 0.0, 0.0))   # 1 m: same car
    assert f.resets == 0
    f.step(1.1, 22.0, 20.0, RadarReturn(9.0, -3.0, 0.0))   # a cut-in 12 m closer
    assert f.resets == 1
    np.testing.assert_allclose(f.x_, [22.0 + 9.0 + L, 17.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P_, np.diag([0.01, 0.01]), rtol=0, atol=1e-15)
    assert f.track_age_s == 0.0


def test_radar_update_after_coasting_resumes_the_track():
    f = kf()
    f.step(0.0, 0.0, 20.0, RadarReturn(20.0, 0.0, 0.0))
    for k in range(1, 11):
        f.step(0.1 * k, 2.0 * k, 20.0, None)
    assert f.track_age_s == pytest.approx(1.0)
    f.step(1.1, 22.0, 20.0, RadarReturn(20.0, 0.0, 0.0))
    assert f.track_age_s == 0.0 and f.resets == 0
    assert f.P_[0, 0] < 0.01


def test_initial_covariance_from_the_config():
    f = kf(CFG.replace(init_sigma_s_m=0.5, init_sigma_v_mps=2.0))
    f.step(0.0, 0.0, 20.0, RadarReturn(20.0, 0.0, 0.0))
    np.testing.assert_allclose(f.P_, np.diag([0.25, 4.0]))


# ---------------------------------------------------------------------- V2V
def tracked():
    f = kf()
    for k in range(5):
        f.step(0.1 * k, 2.0 * k, 20.0, RadarReturn(20.0, 0.0, 0.0))
    return f


def test_v2v_correction_is_the_information_form_update_and_reduces_variance():
    f = tracked()
    x, P = f.x_, f.P_
    z, sz, sv = x + [0.05, -0.1], 0.15, 0.3
    assert f.correct_v2v(z[0], sz, z[1], sv)
    R = np.diag([sz**2, sv**2])
    P_ref = np.linalg.inv(np.linalg.inv(P) + np.linalg.inv(R))
    x_ref = P_ref @ (np.linalg.solve(P, x) + np.linalg.solve(R, z))
    np.testing.assert_allclose(f.P_, P_ref, rtol=1e-10)
    np.testing.assert_allclose(f.x_, x_ref, rtol=0, atol=1e-10)
    assert f.P_[0, 0] < P[0, 0] and f.P_[1, 1] < P[1, 1]
    assert f.v2v_accepted == 1 and f.v2v_rejected == 0


def test_v2v_position_only_correction():
    f = tracked()
    x, P = f.x_, f.P_
    assert f.correct_v2v(x[0] + 0.1, 0.2)
    H = np.array([[1.0, 0.0]])
    S = P[0, 0] + 0.04
    K = P @ H.T / S
    np.testing.assert_allclose(f.x_, x + K[:, 0] * 0.1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P_, P - K @ H @ P, rtol=1e-10)


def test_v2v_gate_rejects_inconsistent_messages():
    """NIS = νᵀ(P + R)⁻¹ν against χ²₂(0.99) = 9.21: just inside is applied, just outside
    is refused, counted, and leaves the estimate alone; a spoofed 10 m offset is refused."""
    f = tracked()
    x, P = f.x_, f.P_
    R = np.diag([0.2**2, 0.5**2])
    S = P + R
    d = np.array([1.0, 0.0])
    unit = d * math.sqrt(1.0 / (d @ np.linalg.solve(S, d)))   # NIS(unit) = 1
    gate = -2 * math.log(1 - 0.99)
    z = x + unit * math.sqrt(gate * 1.01)
    assert not f.correct_v2v(z[0], 0.2, z[1], 0.5)
    np.testing.assert_array_equal(f.x_, x)
    np.testing.assert_array_equal(f.P_, P)
    assert f.v2v_rejected == 1
    assert not f.correct_v2v(x[0] + 10.0, 0.1, x[1], 0.5)
    assert f.v2v_rejected == 2
    z = x + unit * math.sqrt(gate * 0.99)
    assert f.correct_v2v(z[0], 0.2, z[1], 0.5)
    assert f.v2v_accepted == 1


def test_v2v_sigma_floor():
    """A broadcast claiming σ = 0 is trusted with the configured floors only."""
    f, g = tracked(), tracked()
    x = f.x_
    f.correct_v2v(x[0] + 0.01, 0.0, x[1], 0.0)
    g.correct_v2v(x[0] + 0.01, CFG.v2v_min_sigma_s_m, x[1], CFG.v2v_min_sigma_v_mps)
    np.testing.assert_array_equal(f.P_, g.P_)
    assert f.P_[0, 0] > 0


def test_v2v_measurement_from_a_neighbour_prediction():
    from platoonmpc.comm import Regime
    from platoonmpc.platoon.neighbour import NeighbourPrediction

    s = 100.0 + 2.1 * np.arange(21)
    pred = NeighbourPrediction(1, 7, Regime.OPERATIONAL, 4.75, 1.8, 0.1, s,
                               np.full(21, 0.2), np.zeros(21))
    assert v2v_measurement(pred, 0.1, 0.4) == pytest.approx((100.0, 0.2, 21.0, 0.4))


# ---------------------------------------------------------------------- helpers, config
def test_path_speed_on_a_straight_and_on_an_arc():
    # straight: the velocity's component along the path
    st = (0.0, 0.0, 0.1, 20.0, 0.5, 0.0)
    assert path_speed(st, 0.0, 0.0, 0.0) == pytest.approx(
        20.0 * math.cos(0.1) - 0.5 * math.sin(0.1))
    # arc of radius 100 m (κ = 0.01), car 2 m inside it at 20 m/s, tangent: it sweeps
    # the angle at 20/98 rad/s, so the path point moves at 100·20/98 m/s
    assert path_speed((0, 0, 0.3, 20.0, 0.0, 0.0), 0.3, 0.01, 2.0) == \
        pytest.approx(100.0 * 20.0 / 98.0)


@pytest.mark.parametrize("field, value", [
    ("q_m2_s3", 0.0), ("reset_gate_m", -1.0), ("v2v_gate_prob", 1.0),
    ("init_sigma_s_m", 0.0), ("v2v_min_sigma_s_m", -0.1), ("assumed_length_m", 0.0),
])
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"PredecessorConfig\.{field}"):
        build(PredecessorConfig, {field: value})


def test_predecessor_length_enters_the_measurement():
    f = kf()
    f.set_predecessor_length(6.0)
    f.step(0.0, 10.0, 20.0, RadarReturn(20.0, 0.0, 0.0))
    assert f.x_[0] == pytest.approx(10.0 + 20.0 + (L + 6.0) / 2)
    with pytest.raises(ValueError, match="length_m"):
        f.set_predecessor_length(-1.0)


@pytest.mark.parametrize("accel, braking", [(-3.0, True), (0.0, False), (-0.1, False)])
def test_braking_flags_a_deceleration_beyond_the_dead_band(accel, braking):
    """An exact radar on a predecessor at a constant acceleration (ego at a constant
    20 m/s): after 1 s the low-pass estimate has settled on it (τ = 0.08 s), and
    ``braking`` says whether it lies beyond the 0.3 m/s² dead-band."""
    f = kf()
    assert not f.braking                                  # no track yet
    for k in range(11):
        t = 0.1 * k
        s_p, v_p = 30.0 + 20.0 * t + 0.5 * accel * t * t, 20.0 + accel * t
        rng = s_p - 20.0 * t - 0.5 * (f.ego_length_m + f.predecessor_length_m)
        f.step(t, 20.0 * t, 20.0, RadarReturn(rng, v_p - 20.0, 0.0))
    assert f.decel_ == pytest.approx(accel, abs=0.15)
    assert f.braking is braking
