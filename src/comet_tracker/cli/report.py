"""``comet-tracker report``: :func:`comet_tracker.eval.report.run_report`."""
from __future__ import annotations

import argparse
from pathlib import Path

from ._common import csv_list, dataset_options

LABELS = {"results": "--results", "root": "--root", "output": "--output", "sequences": "--sequences",
          "dataset_options": "--dataset-option"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="metrics, tables and plots from existing result files")
    p.add_argument("--results", required=True, type=Path, help="folder holding <tracker>/<sequence>.txt")
    p.add_argument("--dataset", required=True)
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--trackers", type=csv_list, default=None, metavar="A,B", help="default: every sub-folder")
    p.add_argument("--output", type=Path, default=None, help="default: the results folder")
    p.add_argument("--sequences", type=csv_list, default=None, metavar="A,B", help="only these sequences")
    p.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE", dest="dataset_options",
                   help="a reader option (TOML value), as given to eval; repeatable")
    p.add_argument("--absent", choices=("exclude", "fail", "pytracking"), default="exclude",
                   help="how frames without a visible target are scored (default: exclude them)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Exit 1 when a sequence could not be read (the others are still scored)."""
    from ..eval.report import run_report

    rep = run_report(
        args.results, args.dataset, args.root, trackers=args.trackers, output=args.output, sequences=args.sequences,
        dataset_options=dataset_options(args.dataset_options), absent=args.absent or "exclude", labels=LABELS,
    )
    return 1 if rep["broken"] else 0
