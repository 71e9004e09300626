"""Command-line entry point: ``platoonmpc <command> ...``.

Each command lives in :mod:`platoonmpc.commands` as a module exposing
``register(subparsers)``; it sets ``func`` on its parser, which receives the parsed
arguments and returns the exit code. Any :class:`~platoonmpc.errors.PlatoonMPCError`
(bad input) and any argument error ends the program with one line on stderr and exit
code 2. Ctrl-C ends it with one line and exit code 130; a closed loop then stops at the
next step and keeps what it did (:mod:`platoonmpc.interrupt`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import re
import sys

from . import __version__
from .errors import PlatoonMPCError

_FIRST = ("road", "run", "gp", "bench")  # the order of the help text; the rest follow by name


def command_modules() -> tuple[str, ...]:
    """Every module of :mod:`platoonmpc.commands` (one per command)."""
    from . import commands

    found = sorted(m.name for m in pkgutil.iter_modules(commands.__path__)
                   if not m.name.startswith("_"))
    return tuple(n for n in _FIRST if n in found) + tuple(n for n in found if n not in _FIRST)

_ROLE = re.compile(r":(?:[a-z]+:)?[a-z]+:`~?(?:[^`<]*<)?([^`>]+)>?`")


def plain(doc: str | None) -> str:
    """A docstring as plain help text: RST roles and ``literal`` markup removed."""
    if not doc:
        return ""
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], doc)
    return text.replace("``", "")


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Notice(logging.Handler):
    """The build notices of :mod:`platoonmpc.codegen` as ``platoonmpc: ...`` lines."""

    def emit(self, record: logging.LogRecord) -> None:
        print(f"platoonmpc: {record.getMessage()}", file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="platoonmpc",
        description="Distributed real-time GP-augmented SQP-MPCC for vehicle platooning.",
    )
    parser.add_argument("--version", action="version", version=f"platoonmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in command_modules():
        importlib.import_module(f"platoonmpc.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .interrupt import EXIT_CODE, graceful_sigint

    parser = build_parser()
    args = parser.parse_args(argv)
    notices = logging.getLogger("platoonmpc.codegen")
    handler = _Notice(logging.INFO)
    notices.addHandler(handler)
    level, notices.level = notices.level, logging.INFO
    try:
        with graceful_sigint():
            return int(args.func(args) or 0)
    except PlatoonMPCError as err:
        print(f"platoonmpc: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("platoonmpc: interrupted; nothing written", file=sys.stderr)
        return EXIT_CODE
    finally:
        notices.removeHandler(handler)
        notices.setLevel(level)


if __name__ == "__main__":
    sys.exit(main())
