"""The paper's PLF scenarios (Section IV-A) on the dual-track plant, GP off and on.

What the platoon issue asks of every ``plf-*`` scenario: no collision, no lane
violation, no QP failure, the smallest CoG gap above d_safe, the spacing error of every
follower below 0.5 m over the last 10 s; string stability in ``plf-speed-change``; every
car in the target lane after ``plf-lane-change``. The scenarios run as bundled: every car
on its own RTK-class sensors and EKF. There the string stability of the leader's
manoeuvre is measured against the run's undisturbed twin (same seeds, no manoeuvre:
:mod:`platoonmpc.sim.string_stability`), since each car's estimation noise is a floor in
every gap that the plain ratio would also count; with ideal sensing (the paper's
controllers, which know their states) the plain ratio itself.
"""

import pytest

from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate
from platoonmpc.sim.string_stability import manoeuvre_response, undisturbed

SCENARIOS = ("plf-speed-change", "plf-lane-change", "plf-emergency-braking", "plf-stop-and-go")


@pytest.mark.parametrize("gp", [False, True], ids=["gp-off", "gp-on"])
@pytest.mark.parametrize("name", SCENARIOS)
def test_plf_scenario_is_safe_and_settles(name, gp, simulate_once):
    run = load_run_config(scenario_file(name)).replace(controller={"gp": {"enabled": gp}})
    assert run.scenario.sensing is not None  # the bundled default: RTK sensing
    res = simulate_once(run)  # GP on: also tests/mpc/test_gp_trust_loops.py's run
    m = run_metrics(res, run)
    assert m["cars"] == 5
    assert m["collisions"] == 0
    assert m["lane_violations"] == 0
    assert m["qp_failures"] == 0
    assert m["min_gap_cog_m"] >= m["d_safe_m"]
    assert m["spacing_error_final_max_m"] <= 0.5
    if name == "plf-speed-change":
        twin = simulate(undisturbed(run), progress=False)
        ss = manoeuvre_response(res.logs, twin.logs, run.scenario.platoon.d0_m)
        assert ss["string_stability_ratio_manoeuvre"] <= 1.0
    if name == "plf-lane-change":
        assert m["cars_in_target_lane"] == 5
    if name == "plf-stop-and-go":  # every car really stopped and drove off again
        for log in res.logs:
            assert log["vx"].min() < 0.1 and log["vx"][-1] > 20.0


@pytest.mark.parametrize("gp", [False, True], ids=["gp-off", "gp-on"])
def test_plf_speed_change_is_string_stable_knowing_the_states(gp, simulate_once):
    """With ideal sensing the plain ratio ‖e_i‖/‖e_{i−1}‖ measures the manoeuvre alone."""
    run = load_run_config(scenario_file("plf-speed-change")).replace(
        scenario={"sensing": None}, controller={"gp": {"enabled": gp}})
    res = simulate_once(run)
    m = run_metrics(res, run)
    assert m["collisions"] == 0 and m["qp_failures"] == 0 and m["lane_violations"] == 0
    assert m["string_stability_ratio"] <= 1.0
    assert m["spacing_error_final_max_m"] <= 0.5
