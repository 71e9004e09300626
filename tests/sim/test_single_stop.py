"""single-stop: 22 m/s, stop at s = 400 m, hold 5 s, drive off to 15 m/s (realism issue)."""

import numpy as np
import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


@pytest.mark.parametrize("sensing", [None, {}], ids=["ideal", "rtk-ekf"])
@pytest.mark.parametrize("gp", [False, True], ids=["gp-off", "gp-on"])
def test_stops_at_the_point_holds_and_drives_off(gp, sensing):
    run = load_run_config(scenario_file("single-stop")).replace(
        scenario={"sensing": sensing}, controller={"gp": {"enabled": gp}})
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    lg = res.logs[0]
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0
    assert 0.0 <= m["tightening_lane_max_m"] <= 1.8 and np.isfinite(m["tightening_gap_max_m"])
    # at rest: below 0.1 m/s (the bundled plant's brakes fade as tanh(v_x / 0.5 m/s), as a
    # regularised Coulomb friction does, so a car held by a light brake creeps at a few cm/s)
    rest = lg["vx"] < 0.1
    first = int(np.argmax(rest))
    assert abs(lg["s"][first] - 400.0) < 0.5          # stops at the point (CoG)
    held = int(np.argmax(~rest[first:]))
    # the point rests 5 s; the car reaches rest along the point's last decimetres and,
    # previewing the drive-off, starts rolling a few tenths of a second before the point
    assert 4.0 <= held * 0.1 <= 6.5                    # holds ≈ 5 s at rest
    assert lg["s"][first + held] - lg["s"][first] < 0.3  # and creeps less than 0.3 m
    assert lg["vx"][-1] == pytest.approx(15.0, abs=0.3)  # and drives off to 15 m/s
