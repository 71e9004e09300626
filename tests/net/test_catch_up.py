"""A car process's estimator when its readings come late (a real-time world's missed
ticks, a rejoin): :func:`platoonmpc.net.car_process.catch_up`."""

import numpy as np
import pytest

from platoonmpc.estimation.sensors import Sensors
from platoonmpc.net.car_process import catch_up
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import _setup


def _car():
    run = load_run_config(scenario_file("single-cruise")).replace(
        scenario={"road": "straight", "speed": {"v0": 20.0, "v1": 20.0}})
    assert run.scenario.sensing is not None
    _, ref, _, cars, _ = _setup(run, None, None)
    fr = ref.frame(np.array([50.0]))
    x0 = np.array([fr.xy[0, 0], fr.xy[0, 1], fr.heading[0], 20.0, 0.0, 0.0])
    return cars[0], x0, Sensors(run.scenario.sensing, seed=0), run.controller.Ts


@pytest.mark.parametrize("late_steps", [1, 3])
@pytest.mark.parametrize("started", [False, True], ids=["first-reading", "running"])
def test_a_late_reading_is_reached_by_predicting_through_the_missed_steps(late_steps, started):
    """A car at 20 m/s on a straight road whose reading comes ``late_steps`` T_s after
    the one its estimator expects: the estimate lands on the car's true position (6 m
    travelled in 0.3 s), not where it was."""
    car, x0, sensors, Ts = _car()
    car.start(0.0, x0)
    steps = 0
    if started:   # one regular step first: the car has applied a command (here: coasting)
        car.estimate(sensors.measure(0.0, x0))
        car._u_applied = np.zeros(2)
        steps = 1
    t_read = (steps + late_steps) * Ts    # the estimator expects steps * Ts
    x_true = x0.copy()
    x_true[:2] += 20.0 * t_read * np.array([np.cos(x0[2]), np.sin(x0[2])])
    reading = sensors.measure(t_read, x_true)
    assert catch_up(car.estimator, car._u_applied, t_read) == late_steps
    car.estimate(reading)
    assert car.estimator.t_ == pytest.approx(t_read)
    x_hat = car._estimated[0]
    assert np.hypot(*(x_hat[:2] - x_true[:2])) < 0.3
    assert x_hat[3] == pytest.approx(20.0, abs=0.3)


def test_on_time_nothing_is_predicted_and_late_without_it_is_refused():
    car, x0, sensors, Ts = _car()
    car.start(0.0, x0)
    assert catch_up(car.estimator, None, 0.0) == 0
    car.estimate(sensors.measure(0.0, x0))
    car._u_applied = np.zeros(2)
    assert catch_up(car.estimator, car._u_applied, Ts) == 0
    with pytest.raises(ValueError, match="expected"):
        car.estimate(sensors.measure(3 * Ts, x0))
