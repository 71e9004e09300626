"""The GP trust test in closed loop: quiet on the plant the GP was trained on, firing on an
outside car (tests/sim/outside_plant.py: brakes 20 % weaker, tyres 30 % softer), safe."""

from pathlib import Path

import numpy as np
import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate

SIM_TESTS = Path(__file__).parent.parent / "sim"


def _run(scenario, plant=None, **gp):
    sc = {} if plant is None else {"plant": plant}
    run = load_run_config(scenario_file(scenario)).replace(
        scenario=sc, controller={"gp": dict({"enabled": True}, **gp)})
    res = simulate(run, progress=False)
    return res, run_metrics(res, run)


@pytest.mark.parametrize("scenario", ["single-lap", "single-braking"])
def test_quiet_on_the_bundled_plant(scenario):
    res, m = _run(scenario)
    c = res.counters[0]
    assert c["gp_distrust_steps"] == 0 and c["gp_distrust_episodes"] == 0
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0 and m["friction_violations"] == 0


def test_a_quiet_test_changes_nothing():
    """While the GP is trusted the controller is the one without the test, bit for bit."""
    base = load_run_config(scenario_file("single-braking")).replace(scenario={"duration_s": 14.0})
    logs = [run_single(base.replace(controller={"gp": {"enabled": True, "trust": {"enabled": on}}}),
                       progress=False)[0] for on in (True, False)]
    for key in ("D", "delta", "v_theta", "X", "Y"):
        np.testing.assert_array_equal(logs[0][key], logs[1][key])


@pytest.mark.parametrize("scenario", ["single-lap", "single-speed-change", "single-braking"])
def test_fires_on_an_outside_car_and_the_loop_stays_safe(scenario, monkeypatch):
    monkeypatch.syspath_prepend(str(SIM_TESTS))
    res, m = _run(scenario, "outside_plant:SoftCar")
    c = res.counters[0]
    assert c["gp_distrust_episodes"] >= 1 and c["gp_distrust_steps"] >= 0.2 * m["steps"]
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0


@pytest.mark.parametrize("scenario, fires", [("single-lap", True), ("single-braking", False)])
def test_with_an_estimated_state_quiet_on_the_bundled_plant_firing_on_an_outside_car(
        scenario, fires, monkeypatch):
    """RTK-class sensors and the car's EKF: the test counts the estimate's covariance
    (Context.state_cov, gp_trust module notes). Without it the shipped GP was distrusted
    on nearly every step of an RTK-sensed run on the very plant it was trained on.

    With noise the test sees the GP's errors only as far as they stand out of the
    estimator's: on the outside car it fires in ``single-lap`` (the softer tyres in the
    curves); in ``single-braking`` it stays quiet and the outside car stays safe. (With
    that scenario's former steering-rate weight S_δ = 1000 it fired there, 61 steps, on
    a lateral loop that was marginal, ×1.03 per second with the GP on:
    tests/sim/test_lateral_loop.py. Ideal sensing: it fires, test above.)"""
    from platoonmpc.estimation.sensors import SensorConfig

    monkeypatch.syspath_prepend(str(SIM_TESTS))
    sensing = SensorConfig().model_dump(mode="json")
    for plant, quiet in ((None, True), ("outside_plant:SoftCar", not fires)):
        sc = {"sensing": sensing} if plant is None else {"sensing": sensing, "plant": plant}
        run = load_run_config(scenario_file(scenario)).replace(
            scenario=sc, controller={"gp": {"enabled": True}})
        res = simulate(run, progress=False)
        m, c = run_metrics(res, run), res.counters[0]
        if quiet:
            assert c["gp_distrust_steps"] == 0
        else:
            assert c["gp_distrust_episodes"] >= 1
        assert m["qp_failures"] == 0 and m["lane_violations"] == 0
        assert m["friction_violations"] == 0
