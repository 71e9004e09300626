"""The lateral loop of the braking scenarios' tuning on the bundled plant's steering lag.

``single-braking``, ``plf-emergency-braking`` and ``outage-braking`` weight contouring
4× the default (q_c = 80, the paper's "higher contouring weight" for Fig. 4). The
controller's model (eq. 1) steers without lag; the plant's steering follows its command
with 0.1 s lag. At 30 m/s that loop, GP off, grew a 5 mrad heading error ×1.5 per second
with the default steering-rate weight S_δ = 1000: the sensor noise of RTK-class sensing
was enough to start it (sensor seed 1: a collision and 671 lane-violation steps in
``plf-emergency-braking``, 131 in ``single-braking``). The scenarios now weight the
steering rate 16× (S_δ = 16000), which damps it (×0.69 per second). The GP on was
stable either way: its lagged regressor has learnt the lag.
"""

import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate


@pytest.mark.parametrize("scenario", ["single-braking", "plf-emergency-braking"])
def test_gp_off_stays_in_lane_on_noisy_sensing(scenario):
    run = load_run_config(scenario_file(scenario)).replace(
        scenario={"seed": 1, "sensing": {}}, controller={"gp": {"enabled": False}})
    assert run.controller.weights.q_c == 80.0      # the scenario's high contouring weight
    m = run_metrics(simulate(run, progress=False), run)
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m.get("collisions", 0) == 0
    assert m["contouring_max_m"] < 0.3
