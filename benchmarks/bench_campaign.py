"""Campaign throughput: the same runs on an embedded Dask LocalCluster of 1 and of 2 workers.

Run ``python benchmarks/bench_campaign.py [--spec reliability] [--runs 40] [--repeat 2]``
from the repository root. The first ``--runs`` runs of the spec's plan (a spec with a
sample gets ``sample.n`` cut so that grid × sample gives that many) go to a fresh
campaign folder for each worker count, in turn (1, 2, 1, 2, … so that a drifting machine
load hits both alike). Prints, per worker count, the wall time of each repeat, runs per
minute, the median and p99 of one run's wall time on its worker, and the speed-up of
2 workers over 1 (median over repeats). The campaign's own summary (collisions, lane
violations, QP failures) is printed too: a benchmark that broke the runs would show it.
The machine's load average at start and end says how quiet it was.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from platoonmpc.campaign.engine import run_campaign
from platoonmpc.campaign.spec import load_spec
from platoonmpc.campaign.table import read_table


def subset(spec, runs: int):
    """``spec`` with its sample cut so that it plans ``runs`` runs (at least one sample)."""
    grid = math.prod(len(v) for v in spec.grid.values()) if spec.grid else 1
    if spec.sample is None:
        return spec
    n = max(1, runs // grid)
    return spec.model_copy(update={"sample": spec.sample.model_copy(update={"n": n})})


def one(spec, workers: int) -> dict:
    """Run ``spec`` on ``workers`` local workers in a fresh folder; timings and summary."""
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        out = Path(tmp) / "c"
        summary = run_campaign(spec, out, workers=workers)
        table = read_table(out / "results")
    per_run = table["wall_s"].to_numpy(float)
    return {"workers": workers, "wall_s": summary["wall_s"], "runs": summary["runs"],
            "runs_per_min": 60.0 * summary["runs"] / summary["wall_s"],
            "run_wall_s_median": float(np.median(per_run)),
            "run_wall_s_p99": float(np.percentile(per_run, 99)),
            "collisions": summary["collisions"], "lane_violations": summary["lane_violations"],
            "qp_failures": summary["qp_failures"], "failed": summary["failed"]}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="reliability", help="bundled spec name or file")
    ap.add_argument("--runs", type=int, default=40, help="runs per campaign (default 40)")
    ap.add_argument("--repeat", type=int, default=2, help="repeats per worker count")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.repeat < 1:
        ap.error("--runs and --repeat must be ≥ 1")
    spec = subset(load_spec(args.spec), args.runs)
    load0 = os.getloadavg()[0]
    rows = [one(spec, w) for _ in range(args.repeat) for w in (1, 2)]
    load1 = os.getloadavg()[0]
    walls = {w: [r["wall_s"] for r in rows if r["workers"] == w] for w in (1, 2)}
    result = {"spec": spec.name, "runs": rows[0]["runs"], "rows": rows,
              "speedup_2_over_1": float(np.median(walls[1]) / np.median(walls[2])),
              "load_average_1min": {"start": load0, "end": load1, "cpus": os.cpu_count()}}
    if args.json:
        print(json.dumps(result, indent=2))
        return result
    print(f"{spec.name}: {result['runs']} runs per campaign, load {load0:.2f} → {load1:.2f} "
          f"on {os.cpu_count()} cores")
    for r in rows:
        print(f"  {r['workers']} worker(s): wall {r['wall_s']:6.1f} s, "
              f"{r['runs_per_min']:5.1f} runs/min, one run median {r['run_wall_s_median']:.2f} s "
              f"p99 {r['run_wall_s_p99']:.2f} s; collisions {r['collisions']}, lane "
              f"{r['lane_violations']}, QP failures {r['qp_failures']}, failed {r['failed']}")
    print(f"  speed-up 2 over 1 worker (median wall): {result['speedup_2_over_1']:.2f}×")
    return result


if __name__ == "__main__":
    main()
