"""The full-NMPC baseline against the RTI controller and its own constraint handling."""

import json

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.config import build
from platoonmpc.errors import ConfigError
from platoonmpc.mpc import Context, MpccConfig, MpccController, default_config
from platoonmpc.mpc.nmpc import NmpcController
from platoonmpc.qp import QpStatus
from platoonmpc.road.centerline import Centerline
from platoonmpc.road.files import load_road
from platoonmpc.sim.runner import make_controller
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import NominalPlant

CFG = default_config()
STRAIGHT = Centerline(np.c_[np.linspace(0, 3000, 60), np.zeros(60)], left_width=1.8, right_width=1.8)


def horizon_ref(s0, v, cfg=CFG):
    return s0 + v * cfg.Ts * np.arange(cfg.N + 1)


def closed_loop(ctrl, steps, v=25.0, y0=0.5):
    plant = NominalPlant(PAPER_CAR)
    plant.reset([0.0, y0, 0.0, v, 0.0, 0.0])
    for k in range(steps):
        res = ctrl.step(plant.state, k * CFG.Ts, Context(STRAIGHT, horizon_ref(k * v * CFG.Ts, v)))
        assert res.qp_status == QpStatus.SOLVED and res.fallback == ""
        plant.step(res.command, CFG.Ts)
    return res, plant.state


def test_straight_road_nmpc_and_rti_reach_the_same_steady_state():
    rn, xn = closed_loop(NmpcController(PAPER_CAR, CFG), 80)
    rr, xr = closed_loop(MpccController(PAPER_CAR, CFG), 80)
    assert abs(rn.e_c) < 1e-3 and abs(rr.e_c) < 1e-3  # both started 0.5 m off
    assert abs(xn[3] - 25.0) < 0.05
    np.testing.assert_allclose(rn.u, rr.u, atol=2e-4)  # same steady [D, δ, v_θ]
    assert rn.slack_max == 0.0


@pytest.mark.parametrize("road", ["straight", "circle"])
def test_converged_rti_is_the_nlp_solution(road):
    """An SQP fixed point of the RTI is a KKT point of the NLP: both first moves agree."""
    cfg = CFG.replace(sqp_passes=20, qp={"backend": "daqp", "tol": 1e-10},
                      nmpc={"options": {"tol": 1e-10, "print_level": 0, "sb": "yes"}})
    ref = STRAIGHT if road == "straight" else load_road("circle").lane_reference(0)
    fr = ref.frame(np.array([20.0]))
    xy = fr.xy[0] + 0.3 * fr.normal[0]
    state = np.array([xy[0], xy[1], fr.heading[0] + 0.02, 20.0, 0.1, 0.02])
    ctx = Context(ref, horizon_ref(20.0, 22.0, cfg))
    rti, nmpc = MpccController(PAPER_CAR, cfg), NmpcController(PAPER_CAR, cfg)
    for _ in range(2):  # the second step starts from each one's own converged plan
        a, b = rti.step(state, 0.0, ctx), nmpc.step(state, 0.0, ctx)
    assert a.qp_status == b.qp_status == QpStatus.SOLVED
    np.testing.assert_allclose(a.u, b.u, atol=1e-6)
    np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-6)
    np.testing.assert_allclose(a.x_pred, b.x_pred, atol=1e-6)


def test_start_outside_lane_is_absorbed_by_the_lane_slack():
    ctrl = NmpcController(PAPER_CAR, CFG)
    res = ctrl.step(np.array([0.0, 3.0, 0.0, 20.0, 0.0, 0.0]), 0.0,
                    Context(STRAIGHT, horizon_ref(0.0, 20.0)))
    assert res.qp_status == QpStatus.SOLVED and res.fallback == ""
    assert res.slack[0, 0] == pytest.approx(3.0 - 0.8, abs=1e-5)  # node 0: e_c − (1.8 − 1.0)
    assert res.slack_max > 0.5 and ctrl.counters["slack_events"] == 1
    assert res.command[1] < 0  # steering back to the right
    assert abs(res.command[1]) <= PAPER_CAR.delta_rate_max * CFG.Ts + 1e-6  # Δu box (IPOPT relaxes bounds by 1e-8)


def test_impossible_braking_gives_rear_end_slack_and_brakes():
    ctrl = NmpcController(PAPER_CAR, CFG)
    state = np.array([0.0, 0.0, 0.0, 25.0, 0.0, 0.0])
    ctrl.step(state, 0.0, Context(STRAIGHT, horizon_ref(0.0, 25.0)))
    front = np.full(CFG.N + 1, 15.0)  # stopped car 15 m ahead
    res = ctrl.step(state, 0.1, Context(STRAIGHT, horizon_ref(0.0, 25.0), front_s=front))
    assert res.qp_status == QpStatus.SOLVED
    assert res.slack[:, -1].max() > 1.0
    assert res.command[0] < 0
    # the row bounds the car's own curvilinear position (eq. 13), on this road its X
    assert np.all(res.x_pred[1:, 0] <= front[1:] - CFG.limits.d_safe_m + res.slack[1:, -1] + 1e-6)


def test_controller_kind_selects_the_class():
    assert isinstance(make_controller(PAPER_CAR, CFG), MpccController)
    assert isinstance(make_controller(PAPER_CAR, CFG.replace(kind="nmpc")), NmpcController)
    with pytest.raises(ConfigError, match="kind"):
        build(MpccConfig, {**CFG.model_dump(), "kind": "ipopt"})


def test_run_command_with_nmpc(tmp_path, capsys):
    scen = tmp_path / "short.json"
    scen.write_text(json.dumps({"scenario": {"name": "short", "road": "straight", "lane": 1,
                                             "duration_s": 0.5, "s_start": 5.0,
                                             "speed": {"v0": 15.0, "v1": 15.0}}}))
    assert main(["run", "--config", str(scen), "--controller", "nmpc", "--out",
                 str(tmp_path / "out"), "--no-figures", "--quiet", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["steps"] == 5 and metrics["qp_failures"] == 0
    saved = json.loads((tmp_path / "out" / "config.json").read_text())
    assert saved["run"]["controller"]["kind"] == "nmpc"


def test_nmpc_with_gp_predicts_nominal_plus_lagged_gp_mean():
    """With the GP on, the converged NLP's plan obeys x⁺ = f_nom(x, u) + B_d μ(z) (eq. 5),
    z the model's regressor (the default "lagged" one takes the previous command), with
    μ from the NumPy posterior — independent of the CasADi expression inside the NLP."""
    from platoonmpc.gp.defaults import load_default
    from platoonmpc.mpc.model import B_D
    from platoonmpc.vehicle import NominalModel

    cfg = default_config(gp={"enabled": True})
    ctrl = NmpcController(PAPER_CAR, cfg)
    res = ctrl.step(np.array([0.0, 0.3, 0.0, 24.0, 0.0, 0.0]), 0.0,
                    Context(STRAIGHT, horizon_ref(0.0, 24.0, cfg)))
    assert res.qp_status == QpStatus.SOLVED
    gp, nom = load_default(), NominalModel(PAPER_CAR, cfg.Ts, cfg.n_sub)
    xb, ub = res.x_pred, res.u_pred
    prev = np.vstack([np.zeros(3), ub[:-1]])  # the controller starts from u_prev = 0
    z = np.column_stack([xb[:-1, 3:6], ub[:, :2], prev[:, :2]])
    assert gp.regressor == "lagged" and z.shape[1] == 7
    mu, _ = gp.predict(z)
    pred = np.array([nom.step(xb[t, :6], ub[t, :2]) + B_D[:6] @ mu[t] for t in range(cfg.N)])
    np.testing.assert_allclose(xb[1:, :6], pred, atol=1e-6)
    assert np.max(np.abs(mu)) > 1e-3  # the GP correction is not negligible here
