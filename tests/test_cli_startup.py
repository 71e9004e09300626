"""The command line starts light: building the parser, ``--version`` and the ``--help`` of
every command import none of the numerical stack (it is imported by the command that
runs). Checked in a fresh interpreter, where nothing else has imported it yet."""

import json
import subprocess
import sys

# what building the parser imported before (each 0.1-0.6 s): the road's splines, the
# controller with scipy.stats and CasADi, the GP, NumPy; and what the commands run on
HEAVY = ("numpy", "scipy", "casadi", "pandas", "matplotlib", "dask", "distributed",
         "zenoh", "platoonmpc.road", "platoonmpc.mpc", "platoonmpc.vehicle",
         "platoonmpc.platoon", "platoonmpc.gp.sparse", "platoonmpc.gp.defaults",
         "platoonmpc.sim.scenario", "platoonmpc.campaign")

_PROBE = """
import argparse, contextlib, io, json, sys
from platoonmpc.cli import build_parser, main

def commands(parser, path=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield path + (name,)
                yield from commands(sub, path + (name,))

def heavy():
    return sorted(m for m in sys.modules if any(m == h or m.startswith(h + ".") for h in HEAVY))

HEAVY = tuple(json.loads(sys.argv[1]))
paths = list(commands(build_parser()))
seen = {"build_parser": heavy()}
for argv in [["--version"]] + [[*p, "--help"] for p in paths]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main(argv)
    seen[" ".join(argv)] = (heavy(), out.getvalue()[:40])
print(json.dumps(seen))
"""


def _probe() -> dict:
    proc = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(HEAVY)],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)


def test_parser_version_and_every_help_import_nothing_heavy():
    seen = _probe()
    assert seen.pop("build_parser") == []
    assert seen["--version"][1].startswith("platoonmpc ")
    helps = {argv: out for argv, (_, out) in seen.items() if argv != "--version"}
    # every command and sub-command was reached, and printed its usage
    assert {"run --help", "car --help", "gp train --help", "road show --help",
            "campaign --help"} <= set(helps)
    assert all(out.startswith("usage: platoonmpc") for out in helps.values()), helps
    loaded = {argv: mods for argv, (mods, _) in seen.items() if mods}
    assert loaded == {}

