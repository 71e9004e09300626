"""Platoon loop timing for 5 to 100 cars in one process on one core (issue: the platoon).

Run ``python benchmarks/bench_platoon.py [--cars 5 10 20 50 100] [--quick] [--repeat R] [--json]`` from
the repository root; the same code as ``platoonmpc bench --platoon``. Prints, per N: the
real-time factor of the whole loop (plants, V2V bytes, reconstruction, eq. (2), logging),
the controller step median / p99 pooled over the cars, the followers' step while the
rear-end rows are active, and the wall cost per car and step relative to the first N.
"""

from __future__ import annotations

import argparse
import json

from platoonmpc.sim.bench_platoon import CARS, format_platoon, pin_to_one_core, run_bench_platoon


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=list(CARS))
    ap.add_argument("--quick", action="store_true", help="3 s of simulated time per row")
    ap.add_argument("--gp", action="store_true", help="the GP on")
    ap.add_argument("--sensing", action="store_true", help="RTK sensors and EKF per car")
    ap.add_argument("--repeat", type=int, default=1,
                    help="interleaved rounds (1-20); each row the median run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    core = pin_to_one_core()
    res = run_bench_platoon(tuple(args.cars), quick=args.quick, gp=args.gp,
                            sensing=args.sensing, repeat=args.repeat)
    res["core"] = core
    print(json.dumps(res, indent=2) if args.json else format_platoon(res))


if __name__ == "__main__":
    main()
