"""Closed-loop behaviour of the SQP-MPCC: convergence, soft constraints, fallbacks, config."""

import numpy as np
import pytest

from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.mpc import Context, MpccConfig, MpccController, default_config
from platoonmpc.qp import QpSolution, QpStatus
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import NominalPlant

CFG = default_config()
STRAIGHT = Centerline(np.c_[np.linspace(0, 3000, 60), np.zeros(60)], left_width=1.8, right_width=1.8)


def horizon_ref(s0, v):
    return s0 + v * CFG.Ts * np.arange(CFG.N + 1)


def assert_safe(res, p=PAPER_CAR):
    assert np.all(np.isfinite(res.command))
    assert p.D_min <= res.command[0] <= p.D_max
    assert abs(res.command[1]) <= p.delta_max


def test_straight_constant_speed_converges_to_centre():
    ctrl, plant, v = MpccController(PAPER_CAR, CFG), NominalPlant(PAPER_CAR), 25.0
    plant.reset([0.0, 0.5, 0.0, v, 0.0, 0.0])
    s_pt = 0.0
    for k in range(150):
        res = ctrl.step(plant.state, k * CFG.Ts, Context(STRAIGHT, horizon_ref(s_pt, v)))
        assert res.qp_status == QpStatus.SOLVED and res.fallback == ""
        plant.step(res.command, CFG.Ts)
        s_pt += v * CFG.Ts
    assert abs(res.e_c) < 1e-3  # started 0.5 m off
    assert abs(plant.state[3] - v) < 0.05
    assert res.slack_max == 0.0


def test_start_outside_lane_gives_slack_and_safe_command():
    ctrl, plant = MpccController(PAPER_CAR, CFG), NominalPlant(PAPER_CAR)
    plant.reset([0.0, 3.0, 0.0, 20.0, 0.0, 0.0])  # CoG 3 m left of a ±1.8 m lane
    res = ctrl.step(plant.state, 0.0, Context(STRAIGHT, horizon_ref(0.0, 20.0)))
    assert_safe(res)
    assert res.slack_max > 0.5  # the lane slab cannot hold at the first nodes
    assert ctrl.counters["slack_events"] == 1
    assert res.command[1] < 0  # steering back to the right


def test_impossible_braking_gives_rear_end_slack_and_brakes():
    ctrl, plant = MpccController(PAPER_CAR, CFG), NominalPlant(PAPER_CAR)
    plant.reset([0.0, 0.0, 0.0, 25.0, 0.0, 0.0])
    ctrl.step(plant.state, 0.0, Context(STRAIGHT, horizon_ref(0.0, 25.0)))
    front = np.full(CFG.N + 1, 15.0)  # stopped car 15 m ahead: cannot be avoided at 25 m/s
    res = ctrl.step(plant.state, 0.1, Context(STRAIGHT, horizon_ref(0.0, 25.0), front_s=front,
                                              front_sigma=np.full(CFG.N + 1, 0.5)))
    assert_safe(res)
    assert res.slack[:, -1].max() > 1.0  # rear-end row violated, reported
    assert res.command[0] < -0.2  # braking


def test_impossible_braking_is_not_bought_back_by_steering():
    """A stopped car 15 m ahead at 25 m/s, the car slightly yawed: the rear-end row cannot
    hold, and its exact penalty made the plan swerve to win centimetres along the path
    (planned δ up to 0.47 rad, 2.2 m off centre, the progress s held 6.7 m behind the car
    as lag). With the row on the car's own position and raised to the hardest braking's
    reach, the plan brakes as hard, stays in its lane and reports the violation."""
    ctrl = MpccController(PAPER_CAR, CFG)
    state = np.array([0.0, 0.05, 0.01, 25.0, 0.02, 0.02])
    ctrl.step(state, 0.0, Context(STRAIGHT, horizon_ref(0.0, 25.0)))
    front = np.full(CFG.N + 1, 15.0)
    for k in range(3):
        ctx = Context(STRAIGHT, horizon_ref(0.0, 25.0), front_s=front,
                      front_sigma=np.full(CFG.N + 1, 0.5))
        res = ctrl.step(state, 0.1 * (k + 1), ctx)
        assert_safe(res)
        assert np.abs(res.u_pred[:, 1]).max() < 0.05
        assert np.abs(res.x_pred[:, 1]).max() < 0.2
        assert np.abs(res.x_pred[:, 0] - res.x_pred[:, 6]).max() < 0.1  # no lag held as slack
        assert res.slack[:, -1].max() > 10.0  # the violation of the bound as given
    assert res.command[0] < -0.8
    assert ctrl.counters["rear_within_reach"] == 3


def test_failed_qp_falls_back_to_shifted_plan_then_brakes(monkeypatch):
    ctrl, plant = MpccController(PAPER_CAR, CFG), NominalPlant(PAPER_CAR)
    plant.reset([0.0, 0.0, 0.0, 20.0, 0.0, 0.0])
    ctx = Context(STRAIGHT, horizon_ref(0.0, 20.0))
    ok = ctrl.step(plant.state, 0.0, ctx)
    plan = ok.u_pred.copy()
    dims = ctrl.problem.dims

    def failing(qp):
        return QpSolution(np.full((dims.N + 1, dims.nx), np.nan), np.full((dims.N, dims.nu), np.nan),
                          np.zeros((dims.N + 1, dims.ng)), QpStatus.FAILED, -1, 0.0)

    monkeypatch.setattr(ctrl.solver, "solve", failing)
    monkeypatch.setattr(ctrl.solver, "solve_condensed", failing)  # condensed back-ends
    res = ctrl.step(plant.state, 0.1, ctx)
    assert res.fallback == "shifted" and res.qp_status == QpStatus.FAILED
    np.testing.assert_allclose(res.u, plan[1])
    kinds = [ctrl.step(plant.state, 0.1 * k, ctx).fallback for k in range(2, CFG.N + 3)]
    assert kinds[-1] == "brake" and "shifted" in kinds
    last = ctrl.step(plant.state, 3.0, ctx)
    assert_safe(last)
    assert last.command[0] <= 0.0
    assert ctrl.counters["qp_failures"] == CFG.N + 3


@pytest.mark.parametrize("path, value", [(("limits", "friction_facets"), 4), (("N",), 0),
                                         (("weights", "S"), [1.0, -1.0, 1.0])])
def test_bad_config_names_the_field(path, value):
    data = CFG.model_dump()
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError, match=path[-1]):
        build(MpccConfig, data)


def test_building_a_controller_leaves_the_process_blas_threads_alone():
    # issue 11, item 14: the limit is scoped to the simulator's loop (tests/test_threads.py)
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads():
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    before = threadpool_limits(limits=2, user_api="blas")  # as a multi-threaded start
    try:
        MpccController(PAPER_CAR, default_config())
        assert blas_threads() == {2}
    finally:
        before.restore_original_limits()
