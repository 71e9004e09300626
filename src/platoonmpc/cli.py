"""Command-line entry point: ``platoonmpc <command> ...``.

Each command lives in :mod:`platoonmpc.commands` as a module exposing
``register(subparsers)``; it sets ``func`` on its parser, which receives the parsed
arguments and returns the exit code. Any :class:`~platoonmpc.errors.PlatoonMPCError`
(bad input) and any argument error ends the program with one line on stderr and exit
code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .errors import PlatoonMPCError

COMMAND_MODULES = ("road", "run", "gp", "bench")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="platoonmpc",
        description="Distributed real-time GP-augmented SQP-MPCC for vehicle platooning.",
    )
    parser.add_argument("--version", action="version", version=f"platoonmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"platoonmpc.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PlatoonMPCError as err:
        print(f"platoonmpc: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
