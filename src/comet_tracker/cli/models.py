"""``comet-tracker models``: :func:`comet_tracker.models.summary.print_summary`."""
from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="list network variants and backbones with parameter counts")
    p.add_argument("--no-weights", action="store_true", help="do not load pretrained backbone weights")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..models.summary import print_summary

    print_summary(load_weights=not args.no_weights)
    return 0
