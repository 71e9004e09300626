"""``platoonmpc campaign SPEC --out DIR``: many runs on Dask, one table of their metrics.

SPEC is a bundled spec (smoke, reliability) or a YAML/JSON file naming a scenario and
the axes to sweep (grid) or sample (docs/campaign.md). The runs go to an embedded Dask
LocalCluster (one worker process per core, or --workers N, on 127.0.0.1) or, with
--scheduler tcp://HOST:PORT, to an existing cluster (its workers must see DIR). Each
finished run is one row of the Parquet table DIR/results/ (one part file per run,
written by the worker when the run ends); pandas.read_parquet(DIR/results) reads it.
Running again skips the runs already in the table (--retry-failed reruns the failed
ones); a run whose worker dies is run again. The summary (runs, skipped, failed,
collisions, lane_violations, nan_commands, qp_failures, wall_s, runs_per_min, results)
is printed as one line, with --json as JSON, and written to DIR/summary.json.
"""

from __future__ import annotations

import json
import sys

from ..interrupt import EXIT_CODE


def register(subparsers) -> None:
    from ..cli import plain
    from ..names import bundled_specs

    p = subparsers.add_parser("campaign", help="run a batch of scenarios on Dask into a "
                              "Parquet table", description=plain(__doc__))
    p.add_argument("spec", metavar="SPEC", help="bundled spec (" + ", ".join(bundled_specs())
                   + ") or a YAML/JSON spec file")
    p.add_argument("--out", required=True, help="campaign folder (created; an existing "
                   "one of the same campaign is resumed)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler "
                   "(tcp://HOST:PORT); default: an embedded LocalCluster")
    p.add_argument("--workers", type=int, help="LocalCluster worker processes (default: "
                   "one per core)")
    p.add_argument("--run-folders", action="store_true", help="also write each run's "
                   "folder DIR/runs/<run_id>/ (config.json, timeseries.csv, metrics.json)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the runs whose row says failed")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..campaign.engine import line_progress, run_campaign
    from ..campaign.spec import load_spec
    from ..errors import ConfigError

    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise ConfigError(f"--workers must be in 1..1024, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers sizes the embedded cluster; with --scheduler the "
                          "cluster has its own workers: give one of them")
    spec = load_spec(args.spec)
    bar = None
    if args.quiet:
        progress = None
    elif sys.stderr.isatty():
        from tqdm import tqdm

        def progress(done: int, total: int) -> None:
            nonlocal bar
            if bar is None:
                bar = tqdm(total=total, desc=spec.name, unit="run")
            bar.update(done - bar.n)
    else:
        progress = line_progress(spec.name)
    try:
        summary = run_campaign(spec, args.out, scheduler=args.scheduler,
                               workers=args.workers, run_folders=args.run_folders,
                               retry_failed=args.retry_failed, progress=progress)
    except KeyboardInterrupt:
        print(f"platoonmpc: interrupted; the runs finished are in {args.out}/results "
              "(run again to resume)", file=sys.stderr)
        return EXIT_CODE
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        s = summary
        print(f"{spec.name}: {s['runs']} runs ({s['skipped']} skipped, {s['failed']} "
              f"failed), collisions {s['collisions']}, lane violations "
              f"{s['lane_violations']}, NaN commands {s['nan_commands']}, QP failures "
              f"{s['qp_failures']}, {s['wall_s']:.0f} s ({s['runs_per_min']} runs/min) "
              f"-> {s['results']}", file=sys.stderr)
    return 0 if summary["failed"] == 0 else 1
