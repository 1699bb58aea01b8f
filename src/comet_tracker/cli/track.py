"""``comet-tracker track SOURCE``: :func:`comet_tracker.track.app.run_track`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import HEAD_HELP, TRACKER_SET_HELP, set_overrides

LABELS = {"init": "--init", "head": "--head", "output": "--output", "max_frames": "--max-frames", "force": "--force",
          "overrides": "--set"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track one object in a video, image folder, sequence folder or webcam")
    p.add_argument("source", help="video file, image folder, sequence folder, or webcam:N")
    p.add_argument("--init", default=None, metavar="X,Y,W,H", help="first-frame box (top-left x, y, width, height)")
    p.add_argument("--model", default="comet-lite0", help="zoo name or checkpoint path (default: comet-lite0)")
    p.add_argument("--head", default=None, help=HEAD_HELP)
    p.add_argument("--output", type=Path, default=Path("track_out"), help="output folder for boxes.txt (and the video)")
    p.add_argument("--video", action="store_true", help="also write an annotated mp4")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace the results of an earlier run in --output")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=TRACKER_SET_HELP)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..track.app import run_track

    run_track(
        args.source, init=args.init, model=args.model, head=args.head, output=args.output, video=bool(args.video),
        device=args.device, max_frames=args.max_frames, progress=not args.no_progress, force=bool(args.force),
        overrides=set_overrides(args.set), command=["comet-tracker", *sys.argv[1:]], labels=LABELS,
    )
    return 0
