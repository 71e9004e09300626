"""Runs of the ``reliability`` campaign that failed, kept as regression cases.

Each case is the campaign's spec with the axis values of the failed row (they are the
campaign's own parameters, so the run is the campaign's run exactly).
"""

import pytest

from platoonmpc.campaign.axes import apply_axes
from platoonmpc.campaign.spec import load_spec
from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.simulator import simulate

def _run(values):
    spec = load_spec("reliability")
    run = apply_axes(spec.scenario, spec.config, spec.changes or None, values)
    res = simulate(run, progress=False)
    return run_metrics(res, run)


def test_gp_on_follower_on_a_noisy_radar_does_not_weave_out_of_its_lane():
    """5 cars, 74 % loss in 1 s bursts, radar noise 3.5x: the last car, in ACC from the
    start, planned full throttle to close its gap and, with the GP's lateral derivatives
    in its friction rows, a weave that relieved the braking facet of the linearised rows:
    186 lane-violation steps and 31 QP failures, off the road at 15 s. The friction rows
    now take only the longitudinal derivatives of the GP's a_x (mpc/stage.py)."""
    m = _run({"cars": 5, "seed": 1967055032, "gp": True, "loss": 0.7411915005698926,
              "burst_s": 1.0, "latency_s": 0.020470869613153864, "outage_start_s": 12.0,
              "mass_spread": 0.2, "tyre_spread": 0.15, "radar_noise": 3.5057956034510407})
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["contouring_max_m"] < 0.5


# 5 cars, V2V lost from 6 s, 0.33 s latency, radar noise 4.6x, the leader braking
# 22 -> 10 m/s at 8 s: the followers in degraded, then ACC, on a noisy radar only
_ACC_CASE = {"cars": 5, "seed": 1511226871, "loss": 0.15247068799017882, "burst_s": 0.0,
             "latency_s": 0.32886033826446487, "outage_start_s": 6.0, "mass_spread": 0.2,
             "tyre_spread": 0.15, "radar_noise": 4.601394021060307}


def test_radar_only_followers_do_not_rush_to_close_a_gap_gp_off():
    """The campaign's collision: car 4, at full throttle to close a 2 m gap error on its
    noisy radar track (at 24 m/s, faster than every car ahead), met car 3 braking at
    8.8 m/s² and touched it at 2.5 m/s (min CoG gap 4.6 m). Without V2V a car behind its
    target now closes the gap at no more than 1 m/s relative to it
    (platoon/guidance.py ``shaped_reference``)."""
    m = _run({**_ACC_CASE, "gp": False})
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["min_gap_cog_m"] > 7.0


def test_radar_only_followers_do_not_rush_to_close_a_gap_gp_on():
    """The same run with the GP: 17 lane-violation steps and a min CoG gap of 7.3 m."""
    m = _run({**_ACC_CASE, "gp": True})
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["min_gap_cog_m"] > 7.0


# 5 cars, V2V lost from 6 s, the leader braking 22 -> 10 m/s at 8 s: the last car in ACC
# on the radar track behind a predecessor that brakes, speeds up and brakes again


_STOPPED_TAIL_DRAWS = {
    # Car 4's plan, braked to a stop by the end of its horizon at 10.2 s, kept that stop
    # for 1 s (last node at 0.12–0.16 m/s, D −0.62) while the car drove on at D up to
    # 0.71: the friction rows' braking facet at the last node, linearised at the foot of
    # the brake fade (18 m/s² per m/s), allowed it no more than 0.5 m/s, and the plan made
    # up for the stop it could not undo. When car 3 braked again the car was 5 m too close
    # and 5.2 m/s faster, its braking saturated, and the rear-end row, on the progress s,
    # let s stay at the bound with the car 2–3 m ahead of it as lag error, which the plan
    # bought back by steering (planned δ up to 0.5 rad): δ up to 0.22 rad, 0.76 m off
    # centre, 4 lane-violation steps, min CoG gap 7.9 m.
    "a": {"cars": 5, "seed": 152619948, "gp": False, "loss": 0.3406137979140069,
          "burst_s": 0.0, "latency_s": 0.19971074471625938, "outage_start_s": 6.0,
          "mass_spread": 0.2, "tyre_spread": 0.15, "radar_noise": 2.3692223272977446},
    # The same in another draw: the plan's last node held at 0.49–0.62 m/s with D = −1
    # for 1.3 s while the car went to full throttle (10.5 → 13.2 m/s) towards car 3
    # braking again; then the swerve: 0.87 m off centre, 6 lane-violation steps, min CoG
    # gap 7.6 m.
    "b": {"cars": 5, "seed": 1887113173, "gp": False, "loss": 0.27730925902428394,
          "burst_s": 0.0, "latency_s": 0.4251025010098169, "outage_start_s": 6.0,
          "mass_spread": 0.2, "tyre_spread": 0.15, "radar_noise": 2.4382535969289303},
}


@pytest.mark.parametrize("draw", sorted(_STOPPED_TAIL_DRAWS))
def test_a_plan_braked_to_a_stop_does_not_keep_the_stop_gp_off(draw):
    """Two GP-off draws (comments of ``_STOPPED_TAIL_DRAWS``). The friction rows now take
    eq. (1)'s traction law without the fade (mpc/stage.py ``friction_accel``); the
    rear-end row is on the car's own curvilinear position (``ego_progress``), raised to
    what the hardest braking reaches (mpc/controller.py, "Rear-end rows within reach")."""
    m = _run(_STOPPED_TAIL_DRAWS[draw])
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["contouring_max_m"] < 0.3
    assert m["min_gap_cog_m"] > 10.0
