"""The platoon in closed loop: order independence, settling at d0, bad bytes, the CLI."""

import json

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.comm.channel import IdealChannel
from platoonmpc.errors import ConfigError
from platoonmpc.sim.outcome import run_metrics
from platoonmpc.sim.scenario import load_run_config, scenario_file
from platoonmpc.sim.simulator import simulate

TIMING = ("step_ms", "qp_ms", "build_ms", "gp_ms", "est_ms")


def _short(name="plf-speed-change", **scenario):
    return load_run_config(scenario_file(name)).replace(scenario=scenario)


def _same(a, b):
    for la, lb in zip(a.logs, b.logs):
        for key in la:
            if key not in TIMING:
                np.testing.assert_array_equal(la[key], lb[key], err_msg=key)


def test_result_does_not_depend_on_the_order_cars_are_computed():
    run = _short(duration_s=3.0, platoon={"cars": 4})
    a = simulate(run, progress=False)
    b = simulate(run, progress=False, order=[3, 1, 0, 2])
    _same(a, b)
    assert a.logs[3]["heard"][0] == 2  # PLF: leader and predecessor heard from the start


@pytest.mark.parametrize("sensing", ["ideal", "rtk"])
def test_two_cars_follower_settles_at_d0(sensing):
    """The follower starts 6 m too far back on a straight road and closes to d0. Knowing
    their states the cars settle within 5 cm; on their own RTK sensing (≈ 2 cm of
    position error each, in both cars' progress) the last 5 s stay within 15 cm and
    their mean within 3 cm of d0: no offset, only the estimators' noise."""
    run = _short(road="straight", duration_s=30.0, speed={"v0": 20.0, "v1": 20.0, "steps": []},
                 platoon={"cars": 2, "start_gap_m": 20.0},
                 **({"sensing": None} if sensing == "ideal" else {}))
    assert (run.scenario.sensing is None) == (sensing == "ideal")
    res = simulate(run, progress=False)
    m = run_metrics(res, run)
    gap = res.logs[0]["s"] - res.logs[1]["s"]
    assert gap[0] == pytest.approx(20.0, abs=1e-6)
    last = gap[-50:] - 14.0  # the last 5 s
    if sensing == "ideal":
        assert abs(last).max() < 0.05
    else:
        assert abs(last).max() < 0.15 and abs(last.mean()) < 0.03
    assert m["collisions"] == 0 and m["min_gap_cog_m"] >= m["d_safe_m"]
    assert m["qp_failures"] == 0 and m["lane_violations"] == 0


class _NoisyChannel(IdealChannel):
    """Ideal delivery plus bytes that are no message (truncated, garbage) in every inbox."""

    def receive(self, t, receiver):
        good = super().receive(t, receiver)
        junk = [b"", b"PV2V", b"\x00" * 300] + [g[: len(g) // 2] for g in good]
        return junk + good


def test_malformed_bytes_are_dropped_and_change_nothing():
    run = _short(duration_s=2.0, platoon={"cars": 3})
    clean = simulate(run, progress=False)
    noisy = simulate(run, progress=False, channel=_NoisyChannel())
    _same(clean, noisy)
    assert noisy.counters[2]["messages_rejected"] > 3 * 20
    assert clean.counters[2]["messages_rejected"] == 0


def test_platoon_must_fit_on_the_road():
    run = _short(duration_s=1.0, platoon={"cars": 200})
    with pytest.raises(ConfigError, match="cars"):
        simulate(run, progress=False)


def test_run_command_platoon_outputs(tmp_path, capsys):
    out = tmp_path / "p"
    scen = json.loads(scenario_file("plf-lane-change").read_text())
    scen["scenario"].update(duration_s=3.0)
    scen["scenario"]["lane_change"]["t_s"] = 1.0
    f = tmp_path / "lc.json"
    f.write_text(json.dumps(scen))
    assert main(["run", "--config", str(f), "--cars", "3", "--topology", "bd", "--out",
                 str(out), "--json", "--quiet"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["cars"] == 3 and m["topology"] == "bd" and len(m["per_car"]) == 3
    assert m["collisions"] == 0 and m["cars_in_target_lane"] == 0  # too short to arrive
    for name in ("config.json", "timeseries.csv", "metrics.json", "gaps.png", "speed.png",
                 "lateral_velocity.png", "topview.png", "platoon.gif"):
        assert (out / name).is_file(), name
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "car"
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["run"]["scenario"]["platoon"]["graph"]["topology"] == "bd"
    out2 = tmp_path / "replay"
    assert main(["run", "--config", str(out / "config.json"), "--out", str(out2), "--json",
                 "--quiet", "--no-figures"]) == 0
    m2 = json.loads(capsys.readouterr().out)
    assert m2["min_gap_cog_m"] == m["min_gap_cog_m"]
    assert m2["spacing_error_rms_m"] == m["spacing_error_rms_m"]


def test_scenario_disturbances_and_parameter_spread_reach_the_plants():
    run = _short(duration_s=1.0, platoon={"cars": 3, "spread": {"mass": 0.2}},
                 disturbance={"wind": {"speed_mps": 8.0, "direction_deg": 90.0},
                              "road_patches": [{"s_from_m": 30.0, "s_to_m": 60.0,
                                                "lanes": [1], "mu": 0.4}]})
    from platoonmpc.sim.simulator import _setup
    _, _, _, _, plants = _setup(run, None, None)
    masses = [p.params.m for p in plants]
    assert len(set(masses)) == 3 and all(1040 <= m <= 1560 for m in masses)
    res = simulate(run, progress=False)
    assert res.logs[0]["t"].size == 10
    again = simulate(run, progress=False)  # seeded: the same cars, the same wind
    _same(res, again)
    calm = simulate(run.replace(scenario={"disturbance": None}), progress=False)
    assert not np.array_equal(calm.logs[2]["Y"], res.logs[2]["Y"])  # the crosswind acts


def test_noisy_sensing_is_seeded_and_the_metrics_use_the_true_state(tmp_path, capsys):
    run = _short(duration_s=3.0, platoon={"cars": 3}, sensing={})
    a = simulate(run, progress=False)
    b = simulate(run, progress=False)
    c = simulate(run.replace(scenario={"seed": 1}), progress=False)
    _same(a, b)  # the same seed reproduces exactly
    assert not np.array_equal(a.logs[1]["D"], c.logs[1]["D"])  # another seed differs
    m = run_metrics(a, run)
    err = m["estimation_error"]
    assert 0 < err["pos_m_rms"] < 0.1 and 0 < err["vx_mps_rms"] < 0.2
    assert m["collisions"] == 0 and m["qp_failures"] == 0
    # the logged progress is the true car's: its projection, not the estimate's
    ref = a.reference
    lg = a.logs[2]
    s_true = [ref.project_point(x, y, s)[0] for x, y, s in zip(lg["X"], lg["Y"], lg["s"])]
    np.testing.assert_allclose(lg["s"], s_true, atol=1e-6)
    out = tmp_path / "r"
    scen = json.loads(scenario_file("plf-speed-change").read_text())
    scen["scenario"]["duration_s"] = 1.0
    f = tmp_path / "s.json"
    f.write_text(json.dumps(scen))
    assert main(["run", "--config", str(f), "--sensing", "standard", "--cars", "2", "--out",
                 str(out), "--json", "--quiet", "--no-figures"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["estimation_error"]["pos_m_rms"] > 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["run"]["scenario"]["sensing"]["gnss_sigma_m"] > 0.1  # the standard receiver
