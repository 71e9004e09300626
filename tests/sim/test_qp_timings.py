"""The QP solver's own time in the log (qp_solver_ms): inside the back-end call's wall
time where the solver reports it, NaN (and None in the metrics) where it does not."""

import numpy as np
import pytest

from platoonmpc.sim.metrics import _solver_times
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file


@pytest.mark.parametrize("backend,reported", [("daqp", True), ("clarabel", False)])
def test_solver_time_is_logged_within_the_qp_wall_time(backend, reported):
    run = load_run_config(scenario_file("single-braking")).replace(
        scenario={"duration_s": 3.0}, controller={"qp": {"backend": backend}})
    log, _ = run_single(run, progress=False)
    solver, wall = log["qp_solver_ms"], log["qp_ms"]
    if reported:
        assert np.all(np.isfinite(solver)) and np.all(solver >= 0.0)
        assert np.all(solver <= wall + 1e-9)
        assert _solver_times(log)["qp_solver_ms_median"] <= float(np.median(wall))
    else:
        assert np.all(np.isnan(solver))
        assert _solver_times(log) == {"qp_solver_ms_median": None, "qp_solver_ms_p99": None}
