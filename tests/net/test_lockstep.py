"""Lockstep over Zenoh on 127.0.0.1 gives the in-process run, and ``run --net`` its folder."""

import json

import numpy as np
import pytest

from platoonmpc.api import execute, resolve_run
from platoonmpc.cli import main
from platoonmpc.net.launch import execute_networked

TIMING = ("step_ms", "qp_ms", "build_ms", "gp_ms", "est_ms")
SAFETY = ("collisions", "min_gap_cog_m", "min_gap_bumper_m", "spacing_error_rms_m",
          "spacing_error_max_m", "spacing_error_final_max_m", "messages_received",
          "messages_rejected", "transitions", "regime_time_s", "lane_violations")


def test_lockstep_equals_the_in_process_run_on_a_lossy_channel():
    """Three car processes, each with the channel model of its incoming links (bursty
    loss, latency, duplicates, an outage, distance-dependent delivery from the positions
    the world sends): the fates, the logs and the metrics are the in-process run's."""
    v2v = {"duplicate_p": 0.2, "distance": {"d_half_m": 32.0},
           "outages": [{"t_start_s": 1.0, "t_end_s": 1.6, "link": [0, 2]}]}
    run = resolve_run("lossy-plf", cars=3, duration_s=3.0, changes={"scenario": {"v2v": v2v}})
    ref = execute(run)
    net = execute_networked(run, mode="lockstep", join_s=120.0)
    for i, (a, b) in enumerate(zip(ref.result.logs, net.result.logs)):
        assert a.keys() == b.keys()
        for key in a:
            if key not in TIMING:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"car {i} {key}")
    for key in SAFETY:
        if key in ref.metrics:
            assert net.metrics[key] == ref.metrics[key], key
    va, vb = ref.metrics["v2v"], net.metrics["v2v"]
    for key in va:  # per-receiver statistics pooled: equal up to rounding
        assert vb[key] == pytest.approx(va[key], rel=1e-12), key
    for cause in ("lost_random", "lost_outage", "lost_distance", "duplicates"):
        assert va[cause] > 0, cause  # every part of the channel model did act
    assert net.metrics["deadline_misses"] == 0
    assert net.metrics["v2v_latency_ms_median"] > 0
    assert net.metrics["net"]["car_exit_codes"] == [0, 0, 0]


def test_run_net_writes_the_run_folder_of_an_in_process_run(tmp_path, capsys):
    scenario = tmp_path / "short.json"
    spec = json.loads((__import__("platoonmpc.sim.scenario", fromlist=["x"])
                       .scenario_file("plf-speed-change")).read_text())
    spec["scenario"].update(duration_s=2.0, platoon=dict(spec["scenario"]["platoon"], cars=2))
    scenario.write_text(json.dumps(spec))
    assert main(["run", "--config", str(scenario), "--out", str(tmp_path / "a"), "--quiet"]) == 0
    assert main(["run", "--config", str(scenario), "--out", str(tmp_path / "b"), "--quiet",
                 "--net", "lockstep", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    a, b = tmp_path / "a", tmp_path / "b"
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())
    ma = json.loads((a / "metrics.json").read_text())
    mb = json.loads((b / "metrics.json").read_text())
    assert mb == metrics and mb["collisions"] == ma["collisions"] == 0
    assert mb["spacing_error_rms_m"] == ma["spacing_error_rms_m"]
    assert {"deadline_misses", "v2v_latency_ms_median", "v2v_latency_ms_p99"} <= set(mb)
    ta, tb = (np.genfromtxt(d / "timeseries.csv", delimiter=",", names=True) for d in (a, b))
    for key in ta.dtype.names:
        if key not in TIMING:
            np.testing.assert_array_equal(ta[key], tb[key], err_msg=key)
    cfg = json.loads((b / "config.json").read_text())
    assert cfg["net"]["mode"] == "lockstep" and cfg["run"] == json.loads(
        (a / "config.json").read_text())["run"]
