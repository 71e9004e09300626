"""``platoonmpc bench``: RTI step and QP timing per back-end against the IPOPT NMPC baseline,
and the closed-loop cost ratio RTI/NMPC, on single-lap and single-braking (README, Benchmarks)."""

from __future__ import annotations

import json


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time the controller per QP back-end and against the NMPC",
                              description=__doc__)
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quick", action="store_true", help="only the first 3 s of each scenario (smoke test)")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..sim.bench import format_table, run_bench

    res = run_bench(quick=args.quick)
    print(json.dumps(res, indent=2) if args.json else format_table(res))
    return 0
