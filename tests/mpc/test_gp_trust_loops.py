"""The GP trust test in closed loop, with ideal sensing and with the car's own RTK-class
sensors and EKF (each run sets ``scenario.sensing`` explicitly): quiet on the plant the
GP was trained on, firing on an outside car (tests/sim/outside_plant.py: brakes 20 %
weaker, tyres 30 % softer), safe."""

from pathlib import Path

import numpy as np
import pytest

from platoonmpc.estimation.sensors import SensorConfig
from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate

SIM_TESTS = Path(__file__).parent.parent / "sim"
SENSING = {"ideal": None, "rtk": SensorConfig().model_dump(mode="json")}


def _run(scenario, sensing, plant=None, seed=0, sim=None, **gp):
    sc = {"sensing": SENSING[sensing], "seed": seed}
    if plant is not None:
        sc["plant"] = plant
    run = load_run_config(scenario_file(scenario)).replace(
        scenario=sc, controller={"gp": dict({"enabled": True}, **gp)})
    res = simulate(run, progress=False) if sim is None else sim(run)
    return res, run_metrics(res, run)


def _assert_quiet_and_safe(res, m):
    for c in res.counters:                           # every car
        assert c["gp_distrust_steps"] == 0 and c["gp_distrust_episodes"] == 0
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0 and m["friction_violations"] == 0


@pytest.mark.parametrize("sensing", ["ideal", "rtk"])
@pytest.mark.parametrize("scenario", ["single-lap", "single-speed-change", "single-braking",
                                      "single-stop"])
def test_quiet_on_the_bundled_plant(scenario, sensing):
    """No false alarm: with RTK sensing the open-loop residual's largest statistic is 5.3–7.7
    against the bound 11.3 (single-braking's hard braking into the curve the highest)."""
    _assert_quiet_and_safe(*_run(scenario, sensing))


@pytest.mark.slow
@pytest.mark.parametrize("scenario, sensing, seed", [
    *[(s, "rtk", seed) for s in ("single-lap", "single-braking") for seed in (1, 2, 3)],
    *[(s, sensing, 0) for s in ("plf-speed-change", "plf-emergency-braking", "plf-stop-and-go")
      for sensing in ("ideal", "rtk")]])
def test_quiet_on_the_bundled_plant_other_sensor_seeds_and_platoons(scenario, sensing, seed,
                                                                    simulate_once):
    # the platoons' runs are tests/sim/test_plf_scenarios.py's GP-on runs (RTK: the
    # bundled sensing; ideal: the string-stability run knowing the states), made once
    _assert_quiet_and_safe(*_run(scenario, sensing, seed=seed, sim=simulate_once))


@pytest.mark.parametrize("sensing", ["ideal", "rtk"])
def test_a_quiet_test_changes_nothing(sensing):
    """While the GP is trusted the controller is the one without the test, bit for bit."""
    base = load_run_config(scenario_file("single-braking")).replace(
        scenario={"duration_s": 14.0, "sensing": SENSING[sensing]})
    logs = [run_single(base.replace(controller={"gp": {"enabled": True, "trust": {"enabled": on}}}),
                       progress=False)[0] for on in (True, False)]
    for key in ("D", "delta", "v_theta", "X", "Y"):
        np.testing.assert_array_equal(logs[0][key], logs[1][key])


@pytest.mark.parametrize("sensing", ["ideal", "rtk"])
@pytest.mark.parametrize("scenario", ["single-lap", "single-speed-change", "single-braking"])
def test_fires_on_an_outside_car_and_the_loop_stays_safe(scenario, sensing, monkeypatch):
    """With RTK sensing the per-step NIS is blind here (the estimate's 2 P_vv dominates S);
    the open-loop residual fires (measured: 686/1026, 235/600, 77/250 steps distrusted)."""
    monkeypatch.syspath_prepend(str(SIM_TESTS))
    res, m = _run(scenario, sensing, "outside_plant:SoftCar")
    c = res.counters[0]
    assert c["gp_distrust_episodes"] >= 1 and c["gp_distrust_steps"] >= 0.2 * m["steps"]
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0


def test_with_rtk_sensing_the_per_step_nis_alone_misses_the_outside_car(monkeypatch):
    """Why the second test: without it the outside car is never distrusted in
    single-braking with RTK sensing."""
    monkeypatch.syspath_prepend(str(SIM_TESTS))
    res, m = _run("single-braking", "rtk", "outside_plant:SoftCar", trust={"drift_test": False})
    assert res.counters[0]["gp_distrust_steps"] == 0
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0
