"""``comet-tracker synth``: :func:`comet_tracker.data.synthetic.run_synth`."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="write procedural aerial small-object sequences in the folder format")
    p.add_argument("--output", required=True, type=Path)
    p.add_argument("--sequences", type=int, default=10)
    p.add_argument("--frames", type=int, default=None, help="frames per sequence")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", type=Path, default=None, help="TOML with SynthConfig fields")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..data.synthetic import run_synth

    run_synth(args.output, sequences=args.sequences, frames=args.frames, seed=args.seed, config=args.config,
              labels={"sequences": "--sequences", "frames": "--frames"})
    return 0
