"""The ``comet-tracker`` command (also ``python -m comet_tracker``): one module per subcommand.

Each subcommand module has ``add_parser(sub)``, which declares its flags (the public contract in
docs/design.md §6.3), and ``run(args) -> int``, which turns the parsed flags into plain Python
arguments and calls the library function that does the work (``eval`` builds a
:class:`comet_tracker.eval.runner.Experiment`). Library modules are imported only inside ``run``, so
``--help`` is instant; no library module sees an ``argparse.Namespace``.
"""
from __future__ import annotations

import argparse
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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
