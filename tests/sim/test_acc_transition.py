"""The fall-back to ACC in closed loop: every V2V link lost at the onset of an emergency
brake in a curve (``outage-braking``), the followers on radar and their predecessor
filters alone.

Seed 5 GP off is the draw on which the old reference law amplified the braking down the
string: a follower too close took the full position error (braked harder than its
predecessor), one behind closed at the predecessor's speed + 1 m/s into a predecessor
still braking; car 3 dipped to 1.8 m/s, car 4 stopped at its brakes' limit 0.6 m off its
lane centre (13 lane-violation steps) with a 5.85 m CoG gap at 16.4 s, below d_safe.
The reference now removes the gap error at a bounded speed on both sides and does not
close on a braking predecessor (:func:`platoonmpc.platoon.guidance.shaped_reference`).
The run is cut at 18 s: the failure is over by 16.5 s.
"""

import numpy as np

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


def test_radar_only_followers_brake_without_amplifying_it_down_the_string():
    run = load_run_config(scenario_file("outage-braking")).replace(
        scenario={"seed": 5, "duration_s": 18.0}, controller={"gp": {"enabled": False}})
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    assert m["final_regime"] == ["operational"] + ["acc"] * 4  # radar-only followers
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["min_gap_cog_m"] >= m["d_safe_m"]
    # the leader brakes to 6 m/s and rolls on: no follower comes near a stop (was 0 m/s)
    assert min(float(np.min(lg["vx"])) for lg in res.logs[1:]) > 1.0
