"""The leader's exogenous speed profile and its preview over the horizon.

The preview (``SpeedProfile.preview``) is the progress reference of the leader: it is
checked against kinematics (distance of a constant-rate ramp, rate bounds, a stop that
never passes its point), and in closed loop the leader must follow the profile's rates
instead of braking at the car's limit to catch up with a reference that did not preview
the change.
"""

import numpy as np
import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import SpeedProfile, StopAt, load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate

DT = 0.1


def test_preview_of_a_ramp_obeys_its_rate_and_covers_the_ramp_distance():
    prof = SpeedProfile(v0=30.0, v1=6.0, s_change=800.0, accel=6.0)
    s, v = prof.preview(790.0, 30.0, DT, 80)
    assert s.shape == v.shape == (81,)
    assert (s[0], v[0]) == (790.0, 30.0)
    np.testing.assert_allclose(np.diff(s), v[1:] * DT)          # s_{k+1} = s_k + v_{k+1} dt
    assert np.all(np.abs(np.diff(v)) <= 6.0 * DT + 1e-12)      # the ramp's rate, never more
    assert v[-1] == pytest.approx(6.0) and v.min() == pytest.approx(6.0)
    # the ramp from 30 to 6 m/s at 6 m/s² covers (30² − 6²) / (2·6) = 72 m, to a step's travel
    begin = int(np.argmax(v < 30.0)) - 1
    end = int(np.argmax(v <= 6.0 + 1e-12))
    assert s[end] - s[begin] == pytest.approx(72.0, abs=30.0 * DT)
    assert s[begin] < 800.0 + 30.0 * DT and s[begin] >= 800.0 - 1e-9


def test_preview_of_a_stop_rests_at_the_point_holds_and_drives_off():
    prof = SpeedProfile(v0=15.0, v1=15.0, stop=StopAt(s_m=100.0, decel=3.0, hold_s=2.0,
                                                       v_after=10.0, accel_after=2.0))
    s, v = prof.preview(20.0, 15.0, DT, 200)
    rest = np.flatnonzero(v <= 1e-9)
    assert rest.size and np.all(s[:rest[-1] + 1] <= 100.0 + 1e-9)  # never passes the stop
    assert s[rest[0]] == pytest.approx(100.0, abs=0.01)
    assert rest.size * DT == pytest.approx(2.0, abs=DT + 1e-9)  # held for hold_s
    assert np.all(np.diff(v[rest[-1]:]) <= 2.0 * DT + 1e-12)   # then drives off at accel_after
    assert v[-1] == pytest.approx(10.0)


def test_preview_continues_the_point_it_is_started_from():
    """Previewing n steps, then one more from node 1, is the same path shifted by one."""
    prof = SpeedProfile(v0=22.0, v1=15.0, s_change=50.0, accel=2.0)
    s, v = prof.preview(40.0, 22.0, DT, 30)
    s1, v1 = prof.preview(s[1], v[1], DT, 29, t=DT)
    np.testing.assert_array_equal(s1, s[1:])
    np.testing.assert_array_equal(v1, v[1:])


@pytest.mark.parametrize("sensing", ["ideal", "rtk"])
@pytest.mark.parametrize("gp", [False, True], ids=["gp-off", "gp-on"])
def test_leader_follows_the_profile_rate_without_overshoot(gp, sensing):
    """single-braking: 30 → 6 m/s at 6 m/s². Without a preview the leader lagged its
    virtual point, braked at the tyres' limit (≈ 9 m/s²) to catch up and undershot 6 m/s
    by more than 2 m/s; with it the car follows the profile's rate: within 10 % of it
    knowing its state, within 15 % on its own RTK sensing (the controller acts on an
    estimated v_x with ≈ 0.02 m/s of noise, so the true deceleration step to step jitters:
    6.6 m/s² peak, seed 0)."""
    run = load_run_config(scenario_file("single-braking")).replace(
        scenario={"sensing": None} if sensing == "ideal" else {},
        controller={"gp": {"enabled": gp}})
    assert (run.scenario.sensing is None) == (sensing == "ideal")
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    v = res.logs[0]["vx"]
    a = np.diff(v) / run.controller.Ts
    assert -a.min() <= 6.0 * (1.1 if sensing == "ideal" else 1.15)  # the profile's 6 m/s²
    assert v[np.argmin(v):].min() >= 6.0 - 0.3     # no undershoot below v1
    assert abs(v[-1] - 6.0) < 0.1
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0
    assert m["friction_violations"] == 0
