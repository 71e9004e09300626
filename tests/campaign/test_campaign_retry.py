"""A worker that dies mid-run loses nothing already written, and its run is run again."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

HERE = Path(__file__).parent


def test_a_run_whose_worker_dies_is_run_again(tmp_path):
    spec = {"name": "dying", "scenario": "lossy-plf",
            "changes": {"scenario": {"duration_s": 1.0, "plant": "dying_plant:DyingPlant"}},
            "grid": {"cars": [2], "seed": [1, 2, 3]}}
    (tmp_path / "dying.json").write_text(json.dumps(spec))
    marker = tmp_path / "died"
    # two plants per run, one worker: the second run's first plant kills the worker
    env = dict(os.environ, DYING_PLANT_MARKER=str(marker), DYING_PLANT_AT="3",
               PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "platoonmpc", "campaign",
                           str(tmp_path / "dying.json"), "--out", str(tmp_path / "out"),
                           "--json", "--workers", "1"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert marker.is_file()                                  # a worker did die
    assert summary["runs"] == 3 and summary["failed"] == 0
    results = tmp_path / "out" / "results"
    table = pd.read_parquet(results).set_index("run_id")
    assert len(table) == 3 and (table.status == "ok").all()
    assert sorted(table.attempts) == [1, 1, 2]               # the killed run, started twice
    died_at = marker.stat().st_mtime_ns
    before = [r for r in table.index
              if (results / f"part-{r}.parquet").stat().st_mtime_ns < died_at]
    assert len(before) == 1 and table.attempts[before[0]] == 1  # written before, kept
