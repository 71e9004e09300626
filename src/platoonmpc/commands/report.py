"""``platoonmpc report``: the paper's scenarios run (or read) and its claims checked.

Writes --out (default runs/report) whole when done: index.html (one offline page: the
claims table, Figs. 2-5 reproduced, the QP time, the ablations GP on/off, RTI vs full
NMPC, PF/PLF/BD, ACC vs PLF, and with --campaign the plots of a campaign's results
against the V2V loss rate), claims.json (every claim: id, figure, claim, the paper's
words, measured, unit, threshold, passed; meta: versions, configuration hashes, the
quick flag), figures/ and runs/ (the run folders, made or copied). --from DIR reuses
the run folders in DIR whose whole configuration matches a run the report needs (a
previous report's runs/, or platoonmpc run outputs); the others are run. --quick: 3 cars and shorter runs,
marked as such on the page. Exit code 0 when every claim passes, 1 when one fails, 2 on
bad input, 130 on Ctrl-C (nothing written).
"""

from __future__ import annotations

import json
import sys

DEFAULT_OUT = "runs/report"


def register(subparsers) -> None:
    from ..cli import plain

    p = subparsers.add_parser("report", help="reproduce the paper's figures and check its "
                              "claims (HTML page + claims.json)", description=plain(__doc__))
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder, new or empty "
                   f"(default {DEFAULT_OUT})")
    p.add_argument("--from", dest="from_dir", metavar="DIR_OF_RUNS",
                   help="read matching run folders from this folder instead of running them")
    p.add_argument("--campaign", metavar="DIR", help="a campaign folder with a results/ "
                   "table: plot minimum gap and regime times against the loss rate")
    p.add_argument("--quick", action="store_true", help="3 cars, shorter runs (a check, "
                   "marked on the page as a quick report)")
    p.add_argument("--json", action="store_true", help="print claims.json to stdout")
    p.add_argument("--force", action="store_true", help="replace a previous report in --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=main)


def main(args) -> int:
    from ..report import write_report

    say = (lambda line: None) if args.quiet else \
        (lambda line: print(line, file=sys.stderr, flush=True))
    doc = write_report(args.out, quick=args.quick, from_dir=args.from_dir,
                       campaign_dir=args.campaign, force=args.force, say=say)
    if args.json:
        print(json.dumps(doc, indent=2))
    claims = doc["claims"]
    if not args.quiet:
        for c in claims:
            m = c["measured"]
            shown = (", ".join(f"{v:.4g}" for v in m) if isinstance(m, list)
                     else "–" if m is None else f"{m:.4g}")
            print(f"{'pass' if c['passed'] else 'FAIL'}  {c['id']}: {shown} "
                  f"{'' if c['unit'] == '-' else c['unit']} ({c['threshold']})",
                  file=sys.stderr)
    passed = sum(c["passed"] for c in claims)
    print(f"report: {passed} of {len(claims)} claims pass -> {args.out}/index.html",
          file=sys.stderr)
    return 0 if passed == len(claims) else 1
