"""Each claim's criterion on synthetic logs: where the property holds it passes, where it
does not it fails (a growing oscillation does not 'decay', a late lane change does not
start 'at about 37 s', ...). Expected figures come from the signals' closed forms."""

import numpy as np
import pytest

from platoonmpc.report import claims as cl

DT = 0.1
D0 = 14.0
BODY = (4.75, 1.8)


def platoon(t, errors, v=20.0, v_ref=None, vx=None, vy=None, timing=None):
    """Logs of a platoon on a straight line along X: leader at v, follower i's gap
    s_{i-1} − s_i = d0 + e_i(t)."""
    n = len(errors) + 1
    s = [v * t]
    for e in errors:
        s.append(s[-1] - D0 - e)
    logs = []
    for i in range(n):
        g = {"t": t, "s": s[i], "X": s[i], "Y": np.zeros_like(t), "phi": np.zeros_like(t),
             "vx": np.full_like(t, v) if vx is None else vx[i],
             "vy": np.zeros_like(t) if vy is None else vy[i],
             "v_ref": np.full_like(t, v) if v_ref is None else v_ref}
        g.update(timing or {})
        logs.append(g)
    return logs


def speed_step(t, at=10.0, v0=22.0, v1=15.0):
    return np.where(t < at, v0, v1)


# ---------------------------------------------------------------------- Fig. 2
def oscillation(t, growth, amp=0.5, at=10.0):
    tau = np.clip(t - at, 0, None)
    return np.where(t >= at, amp * np.exp(growth * tau) * np.sin(1.5 * tau), 0.0)


def test_decaying_oscillation_passes_with_the_envelope_ratio():
    t = np.arange(0, 60, DT)
    lam = 0.15
    logs = platoon(t, [oscillation(t, -lam), 0.5 * oscillation(t, -lam)], v_ref=speed_step(t))
    c = cl.spacing_oscillation_decays(logs, D0)
    assert c.passed
    # envelope at the late window's start relative to the first peak (sin peak at 1.05 s)
    expected = np.exp(-lam * (40 - 10)) / np.exp(-lam * np.pi / 3)
    assert c.measured == pytest.approx(expected, rel=0.15)
    assert c.detail["t_change_s"] == pytest.approx(10.0)


def test_growing_oscillation_fails():
    t = np.arange(0, 60, DT)
    logs = platoon(t, [oscillation(t, +0.02)], v_ref=speed_step(t))
    c = cl.spacing_oscillation_decays(logs, D0)
    assert not c.passed and c.measured > 1


def test_sustained_oscillation_fails_the_stated_factor():
    t = np.arange(0, 60, DT)
    logs = platoon(t, [oscillation(t, 0.0)], v_ref=speed_step(t))
    c = cl.spacing_oscillation_decays(logs, D0)
    assert not c.passed and c.measured == pytest.approx(1.0, abs=0.01)


def test_a_noise_floor_is_taken_out_by_the_undisturbed_twin():
    """Sensor noise in every gap (the same realisation in the twin, as with the same
    seeds) would hide the decay; less the twin's errors the envelope ratio is the
    noise-free one, and the string's ratio the decaying oscillation's 0.5."""
    t = np.arange(0, 60, DT)
    lam = 0.15
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.05, (3, t.size))
    osc = [oscillation(t, -lam), 0.5 * oscillation(t, -lam), 0.25 * oscillation(t, -lam)]
    noisy = platoon(t, [o + n for o, n in zip(osc, noise)], v_ref=speed_step(t))
    twin = platoon(t, list(noise))
    assert not cl.spacing_oscillation_decays(noisy, D0).passed     # the floor stays
    c = cl.spacing_oscillation_decays(noisy, D0, twin)
    clean = cl.spacing_oscillation_decays(platoon(t, osc, v_ref=speed_step(t)), D0)
    assert c.passed and c.measured == pytest.approx(clean.measured, rel=1e-9)
    s = cl.string_stable(noisy, twin, D0)
    assert s.passed and s.measured == pytest.approx(0.5, rel=1e-9)
    growing = platoon(t, [o * g for o, g in zip(osc, (1.0, 4.0, 16.0))], v_ref=speed_step(t))
    bad = cl.string_stable(growing, platoon(t, [0 * t] * 3), D0)
    assert not bad.passed and bad.measured == pytest.approx(2.0, rel=1e-9)
    assert not cl.string_stable(noisy[:2], twin[:2], D0).passed    # one follower: nothing


def test_no_speed_change_or_no_oscillation_fails():
    t = np.arange(0, 60, DT)
    assert not cl.spacing_oscillation_decays(platoon(t, [oscillation(t, -0.1)]), D0).passed
    flat = cl.spacing_oscillation_decays(platoon(t, [0 * t], v_ref=speed_step(t)), D0)
    assert not flat.passed and "no oscillation" in flat.detail["why"]


# ---------------------------------------------------------------------- Fig. 3
def road_vy(t):
    """The curve's lateral velocity: ramps to −0.06 m/s between 25 and 32 s."""
    return -0.06 * np.clip((t - 25) / 7, 0, 1)


def lane_change(t, onset, amp=0.02, decay=0.6, cars=3, lag=0.6):
    base = [{"t": t, "vy": road_vy(t)} for _ in range(cars)]
    runs = []
    for i in range(cars):
        tau = np.clip(t - onset - i * lag, 0, None)
        pulse = np.where(tau > 0, amp * np.exp(-decay * tau) * np.sin(1.2 * tau), 0.0)
        runs.append({"t": t, "vy": road_vy(t) + pulse})
    return runs, base


def test_lane_change_at_37_s_passes_onset_bound_and_decay():
    t = np.arange(0, 60, DT)
    logs, base = lane_change(t, onset=37.8)
    onset = cl.lane_change_onset(logs, base)
    assert onset.passed and 37.8 <= onset.measured <= 38.2
    bounded = cl.lateral_transient_bounded(logs, base)
    assert bounded.passed
    assert bounded.detail["road_geometry_peak_mps"] == pytest.approx(0.06)
    decays = cl.lateral_transient_decays(logs, base)
    assert decays.passed and decays.measured < 1e-3


def test_late_lane_change_fails_the_onset():
    t = np.arange(0, 70, DT)
    logs, base = lane_change(t, onset=45.0)
    c = cl.lane_change_onset(logs, base)
    assert not c.passed and c.measured == pytest.approx(45.1, abs=0.2)


def test_transient_larger_than_the_road_geometry_is_not_bounded():
    t = np.arange(0, 60, DT)
    logs, base = lane_change(t, onset=37.8, amp=0.3)
    c = cl.lateral_transient_bounded(logs, base)
    assert not c.passed and c.measured > 0.06


def test_undamped_transient_does_not_decay():
    t = np.arange(0, 60, DT)
    logs, base = lane_change(t, onset=37.8, decay=0.0)
    c = cl.lateral_transient_decays(logs, base)
    assert not c.passed and c.measured > 0.5


def test_no_lane_change_and_a_run_too_short_fail():
    t = np.arange(0, 60, DT)
    base = [{"t": t, "vy": road_vy(t)} for _ in range(3)]
    for fn in (cl.lane_change_onset, cl.lateral_transient_decays):
        assert not fn(base, base).passed
    short = np.arange(0, 42, DT)
    logs, base = lane_change(short, onset=37.8)
    c = cl.lateral_transient_decays(logs, base)
    assert not c.passed and "too soon" in c.detail["why"]


def test_baseline_of_another_platoon_is_refused():
    t = np.arange(0, 60, DT)
    logs, base = lane_change(t, onset=37.8)
    with pytest.raises(ValueError, match="baseline"):
        cl.lane_change_onset(logs, base[:2])


# ---------------------------------------------------------------------- Fig. 4
def braking(t, dip_to, v_end=6.0):
    v_ref = np.where(t < 5, 30.0, v_end)
    vx = np.where(t < 5, 30.0, np.maximum(v_end, 30.0 - 8.0 * (t - 5)))
    dip = (dip_to - D0) * np.exp(-((t - 8) / 1.5) ** 2)
    logs = platoon(t, [dip, 0.5 * dip], v_ref=v_ref, vx=[vx] * 3)
    return logs


def test_gaps_above_d_safe_through_the_braking_pass():
    t = np.arange(0, 30, DT)
    c = cl.gaps_above_safety_while_braking(braking(t, dip_to=10.0), d_safe=8.0,
                                           curvature=np.full(t.size, 1 / 350))
    assert c.passed and c.measured == pytest.approx(10.0, abs=0.01)
    assert c.detail["min_radius_m"] == pytest.approx(350)


def test_gap_below_d_safe_fails():
    t = np.arange(0, 30, DT)
    c = cl.gaps_above_safety_while_braking(braking(t, dip_to=7.0), d_safe=8.0)
    assert not c.passed and c.measured == pytest.approx(7.0, abs=0.01)


def test_a_leader_that_starts_braking_before_its_reference_still_counts():
    """A leader previewing its profile is already below 30 m/s when its reference point
    starts to brake: the run is still the 30 → 6 m/s braking."""
    t = np.arange(0, 30, DT)
    logs = braking(t, dip_to=10.0)
    early = np.where(t < 4, 30.0, np.maximum(6.0, 30.0 - 6.0 * (t - 4)))  # 1 s early
    for lg in logs:
        lg["vx"] = early.copy()
    c = cl.gaps_above_safety_while_braking(logs, d_safe=8.0)
    assert c.detail["leader_vx_at_onset_mps"] < 29.0 and c.passed


def test_a_leader_slower_than_30_before_the_onset_does_not_count():
    t = np.arange(0, 30, DT)
    logs = braking(t, dip_to=10.0)
    for lg in logs:
        lg["vx"] = np.where(t < 5, 25.0, np.maximum(6.0, 25.0 - 6.0 * (t - 5)))
    c = cl.gaps_above_safety_while_braking(logs, d_safe=8.0)
    assert not c.passed and "does not brake" in c.detail["why"]


def test_a_run_that_does_not_brake_30_to_6_fails():
    t = np.arange(0, 30, DT)
    c = cl.gaps_above_safety_while_braking(braking(t, dip_to=10.0, v_end=15.0), d_safe=8.0)
    assert not c.passed and "does not brake" in c.detail["why"]


# ---------------------------------------------------------------------- Fig. 5
def overshoot_run(t, amps):
    """Followers' v_x = leader's + amp_i × a bump after the leader settles at 20 s."""
    v_ref = np.where(t < 10, 22.0, 15.0)
    lead = np.where(t < 10, 22.0, 15.0)
    bump = np.exp(-((t - 25) / 2) ** 2)
    vx = [lead] + [lead - a * bump for a in amps]
    return platoon(t, [0 * t] * len(amps), v_ref=v_ref, vx=vx)


def test_overshoot_growing_to_the_rear_passes_and_shrinking_fails():
    t = np.arange(0, 60, DT)
    c = cl.overshoot_grows_to_rear(overshoot_run(t, [1.0, 2.0, 2.0, 3.0]))
    assert c.passed and c.measured == pytest.approx([1.0, 2.0, 2.0, 3.0], abs=1e-3)
    assert not cl.overshoot_grows_to_rear(overshoot_run(t, [3.0, 2.0, 1.0])).passed
    assert not cl.overshoot_grows_to_rear(overshoot_run(t, [2.0, 2.0])).passed  # flat
    assert not cl.overshoot_grows_to_rear(overshoot_run(t, [2.0])).passed


def test_acc_more_conservative_than_plf():
    t = np.arange(0, 60, DT)
    acc, plf = overshoot_run(t, [2.0, 4.0]), overshoot_run(t, [0.5, 0.8])
    c = cl.acc_more_conservative(acc, plf)
    assert c.passed and c.measured == pytest.approx(1.5, abs=1e-3)
    assert not cl.acc_more_conservative(overshoot_run(t, [0.4, 4.0]), plf).passed


def test_collision_free_counts_overlapping_bodies():
    t = np.arange(0, 5, DT)
    apart = platoon(t, [0 * t, 0 * t])
    assert cl.collision_free(apart, [BODY] * 3).passed
    touching = platoon(t, [0 * t, np.where(t > 2, 3.0 - D0, 0.0)])  # 3 m CoG gap
    c = cl.collision_free(touching, [BODY] * 3)
    assert not c.passed and c.measured == 1


# ---------------------------------------------------------------------- timing
def timed(step, qp, n=200, solver=None):
    t = np.arange(0, n * DT, DT)
    qp = np.asarray(qp, float)
    return platoon(t, [0 * t], timing={"step_ms": np.full(t.size, step), "qp_ms": 2.0 * qp,
                                        "qp_solver_ms": qp if solver is None else solver})


def test_step_within_the_period():
    assert cl.step_within_period([timed(0.3, np.zeros(200))], 0.1).passed
    c = cl.step_within_period([timed(150.0, np.zeros(200))], 0.1)
    assert not c.passed and c.measured == pytest.approx(150.0)


def test_qp_time_against_the_papers_figures():
    fast = np.r_[np.full(195, 0.03), np.full(5, 0.06)]
    mean, crit = cl.qp_time_paper([timed(0.3, fast)])
    assert mean.passed and crit.passed
    assert mean.measured == pytest.approx(fast[cl.WARMUP_STEPS:].mean())
    slow = np.r_[np.full(190, 0.05), np.full(10, 0.2)]
    mean, crit = cl.qp_time_paper([timed(0.3, slow)])
    assert not mean.passed and not crit.passed
    assert crit.measured == pytest.approx(np.percentile(slow[cl.WARMUP_STEPS:], 99))
    # the solver's reported time is measured; the wall time is reported beside it
    assert mean.detail["wall_mean_ms"] == pytest.approx(2.0 * slow[cl.WARMUP_STEPS:].mean())
    # steps without a solver call (0) are left out of the solver's statistics
    with_idle = np.r_[np.zeros(100), np.full(100, 0.2)]
    mean, crit = cl.qp_time_paper([timed(0.3, with_idle)])
    assert mean.measured == pytest.approx(0.2) and not mean.passed
    assert mean.detail["no_solver_call_fraction"] == pytest.approx(
        np.mean(with_idle[cl.WARMUP_STEPS:] == 0.0))
    # a back-end that reports no solver time: nothing measured, the claim does not pass
    mean, crit = cl.qp_time_paper([timed(0.3, fast, solver=np.full(200, np.nan))])
    assert mean.measured is None and not mean.passed and not crit.passed


def test_claim_dict_has_the_schema_fields():
    c = cl.step_within_period([timed(0.3, np.zeros(200))], 0.1).on("run-x", ".v")
    d = c.as_dict()
    assert {"id", "figure", "claim", "paper", "measured", "unit", "threshold",
            "passed"} <= set(d)
    assert d["id"] == "realtime-step.v" and d["run"] == "run-x" and d["passed"] is True
