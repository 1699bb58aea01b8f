"""``comet-tracker train``: the training loop of :mod:`comet_tracker.train.trainer` (single process or torchrun)."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the COMET head (single process or under torchrun)")
    p.add_argument("--config", required=True, type=Path, help="TOML training config (see configs/)")
    p.add_argument("--data", action="append", default=[], metavar="NAME=DIR", help="dataset root, repeatable")
    p.add_argument("--output", required=True, type=Path, help="run folder (checkpoints, logs, resolved config)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --output")
    p.add_argument("--device", default=None, help="default: cuda when available, else cpu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key (TOML value syntax)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..train import trainer

    return trainer.run_training(args.config, args.output, data=args.data or [], overrides=args.set or [],
                                resume=bool(args.resume), device=args.device)
