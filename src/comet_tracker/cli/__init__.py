"""The ``comet-tracker`` command (also ``python -m comet_tracker``): one module per subcommand.

Each subcommand module has ``add_parser(sub)``, which declares its flags (the public contract in
docs/design.md §6.3), and ``run(args) -> int``, which turns the parsed flags into plain Python
arguments and calls the library function that does the work (``eval`` builds a
:class:`comet_tracker.eval.runner.Experiment`). Library modules are imported only inside ``run``, so
``--help`` is instant; no library module sees an ``argparse.Namespace``.
"""
from __future__ import annotations

import argparse
import re
import sys
from typing import Sequence

from .._version import __version__
from . import bench, demo, eval as eval_, models, report, synth, track, train

SUBCOMMANDS = (demo, track, eval_, report, train, bench, models, synth)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="comet-tracker",
        description="COMET small-object tracker for aerial and drone video.",
    )
    parser.add_argument("--version", action="version", version=f"comet-tracker {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in SUBCOMMANDS:
        command.add_parser(sub)
    return parser


# Flags whose value may start with a minus sign: a box whose corner is left of or above the frame
# (``--init -5,-3,20,20``), which argparse would otherwise take for an unknown flag.
SIGNED_VALUE_FLAGS = ("--init",)
_SIGNED_VALUE = re.compile(r"^-[0-9.]")


def join_signed_values(argv: Sequence[str]) -> list[str]:
    """``argv`` with ``FLAG -VALUE`` written as ``FLAG=-VALUE`` for :data:`SIGNED_VALUE_FLAGS`."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        if args[i] in SIGNED_VALUE_FLAGS and i + 1 < len(args) and _SIGNED_VALUE.match(args[i + 1]):
            out.append(f"{args[i]}={args[i + 1]}")
            i += 2
            continue
        out.append(args[i])
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_signed_values(sys.argv[1:] if argv is None else argv))
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError, RuntimeError) as exc:
        # Expected user errors (bad flags, data, paths, permissions): one clear line, no traceback.
        # Set COMET_DEBUG=1 to see it.
        import os

        if os.environ.get("COMET_DEBUG"):
            raise
        print(f"comet-tracker {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
