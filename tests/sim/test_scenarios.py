"""The bundled scenarios on the dual-track plant, and the ``run`` command's outputs."""

import json

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.errors import ConfigError
from platoonmpc.road.files import load_road
from platoonmpc.sim.metrics import compute_metrics, lane_violations
from platoonmpc.sim.runner import run_single
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.vehicle import PAPER_CAR


def test_lap_of_bundled_road_on_plant():
    run = load_run_config(scenario_file("single-lap"))
    log, counters = run_single(run, progress=False)
    ref = load_road(run.scenario.road).lane_reference(run.scenario.lane)
    m = compute_metrics(log, counters, ref, PAPER_CAR, run.controller.limits.mu, run.controller.Ts)
    assert m["distance_m"] > 0.95 * (ref.length - run.scenario.s_start - run.scenario.s_end_margin)
    assert m["lane_violations"] == 0 and m["qp_failures"] == 0
    assert m["contouring_max_m"] < 0.2
    assert m["speed_rms_error_mps"] < 0.5


def test_lane_violation_metric_sees_a_body_outside():
    ref = load_road("gra_a90").lane_reference(1)
    s = np.array([100.0, 200.0])
    fr = ref.frame(s)
    off = np.array([0.0, 1.0])  # 1.0 m left: body edge at 1.9 m > 1.8 m half-lane
    xy = fr.xy + off[:, None] * fr.normal
    log = {"X": xy[:, 0], "Y": xy[:, 1], "phi": fr.heading, "s": s}
    assert lane_violations(log, ref, PAPER_CAR) == 1


def test_run_command_writes_outputs_and_replays(tmp_path, capsys):
    scen = json.loads(scenario_file("single-speed-change").read_text())
    scen["scenario"]["duration_s"] = 3.0
    f = tmp_path / "short.json"
    f.write_text(json.dumps(scen))
    out1, out2 = tmp_path / "a", tmp_path / "b"
    assert main(["run", "--config", str(f), "--out", str(out1), "--json", "--quiet"]) == 0
    m1 = json.loads(capsys.readouterr().out)
    for name in ("config.json", "timeseries.csv", "metrics.json", "path.png", "qp_time.png"):
        assert (out1 / name).is_file()
    cfg = json.loads((out1 / "config.json").read_text())
    assert cfg["provenance"]["casadi"] and cfg["run"]["scenario"]["seed"] == 0
    assert main(["run", "--config", str(out1 / "config.json"), "--out", str(out2), "--json",
                 "--quiet", "--no-figures"]) == 0
    m2 = json.loads(capsys.readouterr().out)
    assert m1["steps"] == 30 and m1["contouring_rms_m"] == m2["contouring_rms_m"]


def test_bad_scenario_value_names_the_field(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"scenario": {"name": "x", "speed": {"v0": -3, "v1": 1}}}))
    with pytest.raises(ConfigError, match="v0"):
        load_run_config(f)


def test_with_noise_seeds_differ_a_seed_replays_and_the_lap_stays_in_lane():
    """The realism issue's check: on its own RTK sensing (the default) ``single-lap`` with
    seeds 1 and 2 differs, seed 1 again is the same bit for bit, and both keep the
    contouring RMS within 0.15 m with no lane violation."""
    run = load_run_config(scenario_file("single-lap"))
    assert run.scenario.sensing is not None
    ref = load_road(run.scenario.road).lane_reference(run.scenario.lane)
    logs, metrics = [], []
    for seed in (1, 2, 1):
        log, counters = run_single(run.replace(scenario={"seed": seed}), progress=False)
        logs.append(log)
        metrics.append(compute_metrics(log, counters, ref, PAPER_CAR, run.controller.limits.mu,
                                       run.controller.Ts))
    assert not np.array_equal(logs[0]["X"], logs[1]["X"])
    for key in ("X", "Y", "D", "delta", "est_err_pos_m"):
        np.testing.assert_array_equal(logs[0][key], logs[2][key], err_msg=key)
    for m in metrics[:2]:
        assert m["contouring_rms_m"] <= 0.15 and m["lane_violations"] == 0
        assert m["qp_failures"] == 0
