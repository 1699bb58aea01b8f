"""``comet-tracker demo``: :func:`comet_tracker.demo.run_demo`."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="track a generated small-object aerial clip with comet-lite0 and CSRT")
    p.add_argument("--output", type=Path, default=Path("demo"), help="output folder (default: demo)")
    p.add_argument("--frames", type=int, default=None, help="clip length in frames (default: the demo's own)")
    p.add_argument("--seed", type=int, default=None, help="seed of the generated clip (default: the demo's own)")
    p.add_argument("--model", default="comet-lite0", help="zoo name or head checkpoint (default: comet-lite0)")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import run_demo
    from ..files import check_output_dir

    check_output_dir(args.output, "--output")
    run_demo(args.output, frames=args.frames, seed=args.seed, device=args.device, model=args.model,
             labels={"frames": "--frames"})
    return 0
