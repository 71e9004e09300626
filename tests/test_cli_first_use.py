"""What a new user hits first (issue 11): output folders, bad input before any work, file
names, help text, the first-run notice and progress lines — through the real command line.

Runs are kept short (``tests/data``-free scenario files of a few seconds, ``--no-figures``
where the figures are not the point).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from platoonmpc.sim.scenario import scenario_file

CLI = [sys.executable, "-m", "platoonmpc"]


def cli(*args, cwd=None, env=None, timeout=600):
    return subprocess.run([*CLI, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env=None if env is None else {**os.environ, **env}, timeout=timeout)


def one_error_line(proc, *needles):
    """Exit 2, exactly one line on stderr, naming every needle, no traceback."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def short_scenario(tmp_path: Path, name="single-braking", duration=1.0, **scenario) -> Path:
    data = json.loads(scenario_file(name).read_text())
    data["scenario"].update(duration_s=duration, **scenario)
    path = tmp_path / f"{name}-short.json"
    path.write_text(json.dumps(data))
    return path


# ------------------------------------------------------------------ item 1: unwritable --out
@pytest.mark.parametrize("where", ["proc", "below_file", "dev_null"])
def test_unwritable_run_out_is_one_line_exit_2_before_the_run(tmp_path, where):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = {"proc": "/proc/platoonmpc-run", "below_file": a_file / "run",
           "dev_null": "/dev/null"}[where]
    proc = cli("run", "single-braking", "--out", out, "--no-figures")
    one_error_line(proc, "--out", str(out))


def test_unwritable_road_show_out_is_one_line_exit_2(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out in ("/proc/road.png", a_file / "road.png"):
        one_error_line(cli("road", "show", "straight", "--out", out), "--out", str(out))


# ------------------------------------------------------------------ item 3: nothing on failure
def test_bad_config_values_leave_nothing_behind(tmp_path):
    bad_lane = short_scenario(tmp_path, lane=7)
    line = one_error_line(cli("run", "--config", bad_lane, "--out", tmp_path / "r1"),
                          "scenario.lane")
    assert "lane 7" in line
    data = json.loads(scenario_file("single-braking").read_text())
    data["controller"]["qp"] = {"backend": "nosuch"}
    bad_backend = tmp_path / "backend.json"
    bad_backend.write_text(json.dumps(data))
    one_error_line(cli("run", "--config", bad_backend, "--out", tmp_path / "r2"),
                   "controller.qp.backend", "nosuch")
    data = json.loads(scenario_file("plf-lane-change").read_text())
    data["scenario"]["lane_change"]["lane_to"] = 9  # only used 37 s into the run
    bad_target = tmp_path / "target.json"
    bad_target.write_text(json.dumps(data))
    one_error_line(cli("run", "--config", bad_target, "--out", tmp_path / "r3"),
                   "scenario.lane_change.lane_to")
    one_error_line(cli("run", "single-braking", "--cars", 0, "--out", tmp_path / "r4"),
                   "--cars")
    assert not any(tmp_path.glob("r*")), list(tmp_path.iterdir())


def test_a_non_empty_out_is_refused_and_force_replaces_a_run_folder(tmp_path):
    cfg = short_scenario(tmp_path)
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text("{}")            # a previous run's folder ...
    (out / "margins.png").write_bytes(b"stale")        # ... with a file this run will not write
    line = one_error_line(cli("run", "--config", cfg, "--out", out, "--no-figures"),
                          str(out), "not empty", "--force")
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "margins.png"]

    proc = cli("run", "--config", cfg, "--out", out, "--no-figures", "--force")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metrics.json",
                                                     "timeseries.csv"]
    assert json.loads((out / "metrics.json").read_text())["interrupted"] is False
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftovers

    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    one_error_line(cli("run", "--config", cfg, "--out", other, "--force"), "not a run folder")
    assert (other / "thesis.tex").read_text() == "precious"
    del line


# ------------------------------------------------------------------ item 5: --config vs name
def test_a_scenario_and_a_config_that_disagree_are_an_error(tmp_path):
    cfg = short_scenario(tmp_path, name="single-braking")
    one_error_line(cli("run", "single-cruise", "--config", cfg, "--out", tmp_path / "r"),
                   "single-braking", "single-cruise")
    assert not (tmp_path / "r").exists()


# ------------------------------------------------------------------ items 4, 7: gp files, help
def test_gp_out_is_written_exactly_as_given(tmp_path):
    proc = cli("gp", "collect", "--duration", 20, "--seed", 3, "--out", "train.data",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "train.data").is_file()
    assert not (tmp_path / "train.data.npz").exists()
    proc = cli("gp", "train", "train.data", "--out", "model.gp", "--inducing", 8,
               "--n-hyper", 50, "--n-iter", 3, "--inducing-iter", 0, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "model.gp").is_file() and not (tmp_path / "model.gp.npz").exists()
    proc = cli("gp", "eval", "model.gp", "train.data", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.gp", "train.data"]


def test_gp_collect_duration_zero_means_run_data_only(tmp_path):
    line = one_error_line(cli("gp", "collect", "--duration", 0, "--out", tmp_path / "d.npz"),
                          "--duration 0", "--from-run")
    del line
    run = tmp_path / "run"
    proc = cli("run", "--config", short_scenario(tmp_path), "--out", run, "--no-figures")
    assert proc.returncode == 0, proc.stderr
    proc = cli("gp", "collect", "--duration", 0, "--from-run", run, "--out", tmp_path / "d")
    assert proc.returncode == 0, proc.stderr
    assert "wrote 9 transitions" in proc.stdout  # 10 steps of the run, no excitation
    assert (tmp_path / "d").is_file()


def _help(capsys, *cmd) -> str:
    """``platoonmpc CMD --help`` through the CLI's entry point in this process (argparse's
    text and exit 0; nothing in it depends on the process boundary), at the width a
    subprocess with a pipe for stdout gets: $COLUMNS, else 80."""
    from platoonmpc.cli import main

    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_help_has_no_rst_markup_and_every_gp_train_option_is_explained(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", os.environ.get("COLUMNS", "80"))
    for cmd in (["run"], ["bench"], ["gp"], ["gp", "train"], ["gp", "collect"]):
        out = _help(capsys, *cmd)
        assert "``" not in out and ":func:" not in out, cmd
    text = " ".join(_help(capsys, "gp", "train").split())
    assert "--method {fitc,dtc} sparse approximation" in text
    assert "--seed SEED seed of the hyper-parameter subset" in text
    assert "0 for none" in " ".join(_help(capsys, "gp", "collect").split())


# ------------------------------------------------------------------ item 8: first run, progress
def test_first_run_says_it_compiles_and_a_pipe_gets_progress_lines(tmp_path):
    cache = {"PLATOONMPC_CACHE": str(tmp_path / "cache")}
    first = cli("gp", "collect", "--duration", 1, "--out", tmp_path / "a.npz", env=cache)
    assert first.returncode == 0, first.stderr
    notices = [ln for ln in first.stderr.splitlines() if "first run only" in ln]
    assert len(notices) == 1 and notices[0].startswith("platoonmpc: compiling")
    again = cli("gp", "collect", "--duration", 1, "--out", tmp_path / "b.npz", env=cache)
    assert again.returncode == 0 and "first run only" not in again.stderr

    proc = cli("run", "--config", short_scenario(tmp_path, duration=2.0), "--out",
               tmp_path / "run", "--no-figures")                  # stderr is a pipe here
    assert proc.returncode == 0, proc.stderr
    pct = [ln for ln in proc.stderr.splitlines() if " % (" in ln]
    assert [ln.split(":")[1].split("%")[0].strip() for ln in pct] == \
        [str(p) for p in range(10, 101, 10)]
    quiet = cli("run", "--config", short_scenario(tmp_path, duration=2.0), "--out",
                tmp_path / "run2", "--no-figures", "--quiet")
    assert " % (" not in quiet.stderr


# ------------------------------------------------------------------ item 11: the scenario name
def test_single_lap_is_an_alias_of_single_cruise(tmp_path):
    from platoonmpc.sim.scenario import SCENARIOS, load_run_config

    assert "single-cruise" in SCENARIOS and "single-lap" not in SCENARIOS
    assert scenario_file("single-lap") == scenario_file("single-cruise")
    run = load_run_config(scenario_file("single-lap"))
    assert run.scenario.name == "single-cruise" and run.scenario.road == "gra_a90"
    proc = cli("run", "single-lap", "--config", scenario_file("single-cruise"), "--out",
               "/dev/null")  # the names agree; fails only on the output folder
    one_error_line(proc, "--out /dev/null")
