"""The stage map is built once per (car, configuration) and shared by the controllers."""

import numpy as np

from platoonmpc.mpc import stage as st
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import make_controller
from platoonmpc.vehicle.params import PAPER_CAR


def test_controllers_of_one_car_and_configuration_share_the_stage_map():
    cfg = load_run_config(scenario_file("single-braking")).controller
    a, b = make_controller(PAPER_CAR, cfg), make_controller(PAPER_CAR, cfg)
    assert a.problem.stage is b.problem.stage
    other = make_controller(PAPER_CAR, cfg.replace(weights={"q_c": 30.0}))
    assert other.problem.stage is not a.problem.stage
    heavier = make_controller(PAPER_CAR.replace(m=1500.0), cfg)
    assert heavier.problem.stage is not a.problem.stage


def test_a_shared_stage_map_steps_as_a_fresh_one():
    run = load_run_config(scenario_file("single-braking")).replace(scenario={"duration_s": 4.0})
    st._STAGE_CACHE.clear()
    fresh, _ = run_single(run, progress=False)
    assert len(st._STAGE_CACHE) == 1
    shared, _ = run_single(run, progress=False)  # its controller takes the cached map
    for key in ("D", "delta", "v_theta", "X", "Y", "vx"):
        np.testing.assert_array_equal(fresh[key], shared[key])
