"""``platoonmpc bench``: RTI step and QP timing per back-end against the IPOPT NMPC baseline,
and the closed-loop cost ratio RTI/NMPC, on single-lap (single-cruise) and single-braking
(README, Benchmarks); ``--platoon``: the whole platoon loop for 5 to 100 cars in one
process on one core. Ctrl-C stops it within one step with one line and exit code 130; a
benchmark is only meaningful whole, so nothing of a stopped one is printed."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    from ..cli import plain

    p = subparsers.add_parser("bench", help="time the controller per QP back-end and against the NMPC",
                              description=plain(__doc__))
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quick", action="store_true", help="only the first 3 s of each scenario (smoke test)")
    p.add_argument("--repeat", type=_repeat, default=1, metavar="N",
                   help="run each RTI closed loop N times (1-20) and pool the steps; with --platoon, "
                   "every row N times in interleaved rounds, each row the median run (default 1)")
    p.add_argument("--platoon", action="store_true",
                   help="time the platoon loop for 5, 10, 20, 50, 100 cars (one process pinned "
                   "to one core); JSON key 'platoon'")
    p.add_argument("--cars", type=int, nargs="+", metavar="N",
                   help="with --platoon: the platoon sizes (default 5 10 20 50 100)")
    p.add_argument("--gp", action="store_true", help="with --platoon: the GP on")
    p.add_argument("--sensing", action="store_true", help="with --platoon: every car on RTK-class sensors and its EKF (the step timed with the estimator)")
    p.set_defaults(func=main)


def _repeat(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 20:
        raise argparse.ArgumentTypeError(f"--repeat must be an integer in 1..20, got {text!r}")
    return n


def main(args) -> int:
    from ..interrupt import EXIT_CODE, Interrupted
    from ..mpc.settings import default_config
    from ..threads import blas_threads

    try:
        # the whole benchmark under the controllers' BLAS limit: it builds some of them
        # outside the simulator's loop, and a back-end picks its kernels when built
        with blas_threads(default_config().blas_threads):
            return _bench(args)
    except Interrupted:
        print("platoonmpc: bench interrupted; no results (a partial benchmark is not "
              "printed)", file=sys.stderr)
        return EXIT_CODE


def _bench(args) -> int:
    from ..sim.bench import format_table, run_bench

    if args.platoon:
        from ..errors import ConfigError
        from ..sim.bench_platoon import CARS, format_platoon, pin_to_one_core, run_bench_platoon

        cars = tuple(args.cars or CARS)
        if any(not 1 <= n <= 200 for n in cars):
            raise ConfigError(f"--cars must be in 1..200, got {list(cars)}")
        core = pin_to_one_core()
        res = run_bench_platoon(cars, quick=args.quick, gp=args.gp, sensing=args.sensing,
                                repeat=args.repeat)
        res["core"] = core
        print(json.dumps(res, indent=2) if args.json else format_platoon(res))
        return 0

    res = run_bench(quick=args.quick, repeat=args.repeat)
    print(json.dumps(res, indent=2) if args.json else format_table(res))
    return 0
