"""``comet-tracker bench``: :func:`comet_tracker.eval.speed.run_bench`, printed with ``format_report``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import TRACKER_SET_HELP, set_overrides


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="end-to-end and per-stage tracking speed")
    p.add_argument("--model", default="comet-lite0")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--real", type=Path, default=None, help="also time a folder dataset (e.g. ../shared/data/real)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=TRACKER_SET_HELP)
    p.set_defaults(func=run)


def _log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from ..eval.speed import format_report, run_bench

    report = run_bench(
        model=args.model, frames=int(args.frames), threads=args.threads, device=args.device, real=args.real,
        log=_log, tracker_overrides=set_overrides(args.set),
        labels={"frames": "--frames", "threads": "--threads", "real": "--real"},
    )
    print(format_report(report))
    return 0
