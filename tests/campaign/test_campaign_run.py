"""``platoonmpc campaign smoke`` end to end on a LocalCluster (127.0.0.1, 2 workers): the
table reads back with one row per run, a run's metrics are those of the same run made
in-process from a configuration built by hand, and a second invocation runs nothing."""

import json
import math
import subprocess
import sys

import pandas as pd
import pyarrow.parquet as pq
import pytest

import platoonmpc
from platoonmpc.campaign import load_spec, plan_runs
from platoonmpc.campaign.spec import config_hash

SAME = ("collisions", "lane_violations", "nan_commands", "qp_failures",
        "friction_violations", "min_gap_cog_m", "min_gap_bumper_m", "d_safe_m",
        "spacing_error_final_max_m", "string_stability_ratio", "messages_received",
        "messages_rejected", "steps")


def _campaign(*args):
    proc = subprocess.run([sys.executable, "-m", "platoonmpc", "campaign", *args],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), proc.stderr


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "smoke"
    summary, err = _campaign("smoke", "--out", str(out), "--json", "--workers", "2")
    return out, summary, err


def _by_hand(row):
    """The run a smoke row describes, configured from docs/campaign.md's axis table."""
    loss, burst = row.param_loss, row.param_burst_s
    chain = dict.fromkeys(("p", "p_good", "p_bad", "mean_good_s", "mean_bad_s"))
    if burst == 0:
        chain.update(model="bernoulli", p=loss)
    else:
        chain.update(model="gilbert_elliott", p_good=0.0, p_bad=1.0, mean_bad_s=burst,
                     mean_good_s=burst * (1 - loss) / loss)
    changes = {"scenario": {"duration_s": 5.0,
                            "v2v": {"loss": chain,
                                    "latency": {"mean_ms": 1000 * row.param_latency_s}},
                            "platoon": {"spread": {"mass": row.param_mass_spread,
                                                   "cornering": 0.0}}}}
    return platoonmpc.run("lossy-plf", seed=int(row.param_seed), gp=bool(row.param_gp),
                          cars=int(row.param_cars), changes=changes)


def test_smoke_campaign_writes_one_row_per_run(smoke):
    out, summary, err = smoke
    planned = plan_runs(load_spec("smoke"))
    assert summary["runs"] == summary["executed"] == len(planned) >= 8
    assert summary["skipped"] == 0 and summary["failed"] == 0
    assert summary["results"] == str(out / "results")
    assert json.loads((out / "summary.json").read_text()) == summary
    assert "smoke: 100 % (8/8 runs" in err                  # the progress lines (no TTY)
    table = pd.read_parquet(out / "results")
    assert sorted(table.run_id) == sorted(r.run_id for r in planned)
    assert pq.read_table(out / "results").num_rows == len(planned)
    assert (table.status == "ok").all() and (table.attempts == 1).all()
    assert (table.platoonmpc_version == platoonmpc.__version__).all()
    for key in ("collisions", "lane_violations", "nan_commands", "qp_failures"):
        assert summary[key] == table[key].sum()
    assert (table.steps == 50).all()
    regimes = table.regime_operational_s + table.regime_degraded_s + table.regime_acc_s
    assert regimes.tolist() == pytest.approx(5.0 * (table.param_cars - 1))  # followers
    spec = json.loads((out / "spec.json").read_text())
    assert spec["runs"] == len(planned) and spec["spec"]["name"] == "smoke"


def test_a_row_equals_the_same_run_made_in_process(smoke):
    out, _, _ = smoke
    table = pd.read_parquet(out / "results")
    row = table[(table.param_cars == 2) & ~table.param_gp].sort_values("run_id").iloc[0]
    run = _by_hand(row)
    assert config_hash(run.config) == row.config_hash
    m = run.metrics
    for key in SAME:
        want, got = m[key], row[key]
        assert (got == pytest.approx(want, rel=1e-12)) or (math.isnan(got) and want is None), key
    assert row.transitions == len(m["transitions"])
    assert row.regime_acc_s == pytest.approx(sum(t["acc"] for t in m["regime_time_s"][1:]))


def test_a_second_invocation_skips_every_finished_run(smoke):
    out, first, _ = smoke
    parts = {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()}
    again, _ = _campaign("smoke", "--out", str(out), "--json", "--quiet")
    assert again["skipped"] == again["runs"] == first["runs"]
    assert again["executed"] == 0 and again["failed"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()} == parts
