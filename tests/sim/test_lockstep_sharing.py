"""The QP arrays shared between lockstep slots (:func:`share_lockstep_buffers`): only
between the controllers the simulator builds itself, and bit for bit without effect."""

from __future__ import annotations

import numpy as np

from platoonmpc.mpc.horizon import LOCKSTEP_GROUP
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import make_controller, simulate, vehicle_of

N_CARS = LOCKSTEP_GROUP + 2  # two slots with a second car in them


def _run():
    return load_run_config(scenario_file("plf-speed-change")).replace(
        scenario={"duration_s": 1.5, "platoon": {"cars": N_CARS}})


def test_own_controllers_share_and_a_callers_do_not_with_the_same_trajectories():
    run = _run()
    own = simulate(run, progress=False)
    qps = [c.controller.condenser.qp for c in own.cars]
    assert qps[0] is qps[LOCKSTEP_GROUP] and qps[1] is qps[LOCKSTEP_GROUP + 1]
    assert len({id(q) for q in qps}) == LOCKSTEP_GROUP
    mine = [make_controller(vehicle_of(run, i), run.controller) for i in range(N_CARS)]
    theirs = simulate(run, progress=False, controllers=mine)
    assert len({id(c.condenser.qp) for c in mine}) == N_CARS  # each keeps its own arrays
    for a, b in zip(own.logs, theirs.logs):
        for key in ("X", "Y", "vx", "s", "e_c", "D", "delta", "gap_ref"):
            np.testing.assert_array_equal(a[key], b[key])
