"""GP on/off in the closed loop: GP off is the previous controller; GP on is eq. (5)."""

import json
from pathlib import Path

import numpy as np

from platoonmpc.cli import main
from platoonmpc.gp.defaults import load_default
from platoonmpc.mpc.stage import P_GP
from platoonmpc.mpc.controller import Context, MpccController
from platoonmpc.mpc.model import B_D
from platoonmpc.mpc.settings import default_config
from platoonmpc.road.files import load_road
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.vehicle import PAPER_CAR, NominalModel

DATA = Path(__file__).parent.parent / "data"


def test_gp_off_gives_the_previous_controllers_commands():
    """Reference: the controller before the GP layer (commit 63f6fc6), same run."""
    ref = np.load(DATA / "gp_off_commands.npz")
    run = load_run_config(scenario_file("single-lap")).replace(
        scenario={"s_start": 700.0, "duration_s": 5.0, "sensing": None},  # as recorded
        controller={"gp": {"enabled": False, "beta_lane": 9.0, "model": "nowhere.npz"}})
    log, _ = run_single(run, progress=False)
    for key in ("D", "delta", "v_theta"):
        np.testing.assert_allclose(log[key], ref[key], rtol=0, atol=1e-7)
    assert np.all(log["tight_lane_max_m"] == 0) and np.all(log["gp_ms"] == 0)


def test_gp_on_prediction_is_nominal_plus_gp_mean_at_the_linearisation_point():
    cfg = default_config(gp={"enabled": True})
    ctrl = MpccController(PAPER_CAR, cfg)
    road = load_road("gra_a90").lane_reference(1)
    fr = road.frame(np.array([800.0]))
    x = np.array([fr.xy[0, 0], fr.xy[0, 1], fr.heading[0], 24.0, 0.1, 0.05])
    res = ctrl.step(x, 0.0, Context(reference=road, s_ref=800 + 2.4 * np.arange(cfg.N + 1)))
    nom, gp = NominalModel(PAPER_CAR, cfg.Ts, cfg.n_sub), load_default()
    xb, ub = res.x_pred, res.u_pred
    prev = np.vstack([ctrl.u_prev, ub[:-1]])          # u_prev,t of the QP built below
    z = np.column_stack([xb[:-1, 3:6], ub[:, :2], prev[:, :2]])   # the "lagged" regressor
    mu, _ = gp.predict(z)
    g = np.array([np.r_[np.asarray(nom.f_disc(xb[t, :6], ub[t, :2])).ravel(),
                        xb[t, 6] + cfg.Ts * ub[t, 2]] + B_D @ mu[t] for t in range(cfg.N)])
    # the QP's model: step-form defect b_t = (g(x̄_t, ū_t) − x̄_{t+1}) / T_x at that point,
    # with the GP mean linearised there by the layer (stage rows P_GP)
    tight = ctrl.gp_layer(xb, ub, road.frame(xb[:, 6]), ctrl.u_prev)
    ctrl.problem.P_rows[:cfg.N, P_GP] = tight.gp_rows
    qp = ctrl.problem.build(xb, ub, ctrl.u_prev, road.frame(xb[:, 6]),
                            800 + 2.4 * np.arange(cfg.N + 1), np.zeros(cfg.N + 1),
                            np.full(cfg.N + 1, np.inf))
    np.testing.assert_allclose(qp.b[:, :7] * ctrl.problem.T_xi[:7], g - xb[1:], atol=1e-9)
    assert res.cov_pred.shape == (cfg.N + 1, 7, 7)
    np.testing.assert_allclose(res.cov_pred[:, 6, 6], (res.gap_margin / cfg.limits.beta) ** 2)


def test_run_command_gp_flag_records_model_and_metrics(tmp_path, capsys):
    scen = json.loads(scenario_file("single-braking").read_text())
    scen["scenario"]["duration_s"] = 2.0
    f = tmp_path / "short.json"
    f.write_text(json.dumps(scen))
    out = tmp_path / "on"
    assert main(["run", "--config", str(f), "--gp", "on", "--out", str(out), "--json",
                 "--quiet"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["gp_enabled"] and m["tightening_lane_max_m"] > 0 and m["tightening_gap_max_m"] > 0
    cfg = json.loads((out / "config.json").read_text())
    assert len(cfg["gp_model"]["sha256"]) == 64 and cfg["run"]["controller"]["gp"]["enabled"]
    assert (out / "margins.png").is_file()
    assert main(["run", "--config", str(f), "--gp", "off", "--out", str(tmp_path / "off"),
                 "--json", "--quiet", "--no-figures"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert not m["gp_enabled"] and m["tightening_lane_max_m"] == 0
