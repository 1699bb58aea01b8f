"""Thin argparse front-end of the ``comet-tracker`` command.

Each subcommand has one ``add_*`` function that declares its flags (the public contract in
docs/design.md §6.3) and dispatches to a ``cli_main(args)`` function in the module that implements it.
Implementation modules are imported only when their subcommand runs, so ``--help`` is instant.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Callable, Sequence

from ._version import __version__

Handler = Callable[[argparse.Namespace], int]


def _dispatch(module: str) -> Handler:
    def run(args: argparse.Namespace) -> int:
        mod = importlib.import_module(module)
        return int(mod.cli_main(args) or 0)

    return run


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


_TRACKER_SET_HELP = "override a TrackerConfig field for this run, repeatable (TOML value syntax, e.g. lost_motion_model=none)"


def add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="track a generated small-object aerial clip with comet-lite0 and CSRT")
    p.add_argument("--output", type=Path, default=Path("demo"), help="output folder (default: demo)")
    p.add_argument("--frames", type=int, default=None, help="clip length in frames (default: the demo's own)")
    p.add_argument("--seed", type=int, default=None, help="seed of the generated clip (default: the demo's own)")
    p.add_argument("--model", default="comet-lite0", help="zoo name or head checkpoint (default: comet-lite0)")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_dispatch("comet_tracker.demo"))


def add_track(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("track", help="track one object in a video, image folder, sequence folder or webcam")
    p.add_argument("source", help="video file, image folder, sequence folder, or webcam:N")
    p.add_argument("--init", default=None, metavar="X,Y,W,H", help="first-frame box (top-left x, y, width, height)")
    p.add_argument("--model", default="comet-lite0", help="zoo name or checkpoint path (default: comet-lite0)")
    p.add_argument("--output", type=Path, default=Path("track_out"), help="output folder for boxes.txt (and the video)")
    p.add_argument("--video", action="store_true", help="also write an annotated mp4")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace the results of an earlier run in --output")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_TRACKER_SET_HELP)
    p.set_defaults(func=_dispatch("comet_tracker.track.app"))


def add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="run a tracker on a benchmark and score it")
    p.add_argument("--dataset", required=True, help="uavdt, visdrone, small90, uav123, uav20l, uav123_10fps, dtb70, otb, lasot, got10k, folder")
    p.add_argument("--root", required=True, type=Path, help="dataset root folder")
    p.add_argument("--tracker", required=True, help="comet-lite0, comet-r50, a variant, a checkpoint path, atom, csrt, kcf, nano, vit")
    p.add_argument("--model", default=None, help="zoo name or checkpoint for COMET-family trackers")
    p.add_argument("--output", required=True, type=Path, help="results folder")
    p.add_argument("--sequences", type=_csv_list, default=None, metavar="A,B", help="only these sequences")
    p.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE", dest="dataset_options",
                   help="a reader option (TOML value), e.g. canvas=true for crop sequences as frame canvases; repeatable")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    p.add_argument("--runs", type=int, default=1, help="repeat stochastic trackers K times and report the mean")
    p.add_argument("--peer-models", type=Path, default=None, help="folder with NanoTrack / VitTrack ONNX files")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch threads per worker")
    p.add_argument("--absent", choices=("exclude", "fail", "pytracking"), default="exclude",
                   help="how frames without a visible target are scored (default: exclude them)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help=_TRACKER_SET_HELP + "; COMET-family trackers only")
    p.add_argument("--perturb", action="append", default=[], metavar="KIND=VALUE",
                   help="seeded robustness perturbation, repeatable: camera_shake=PX, occlusion=N, out_of_view=N, "
                        "frame_drop=K (results go to <tracker>@<perturbations>/)")
    p.set_defaults(func=_dispatch("comet_tracker.eval.runner"))


def add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="metrics, tables and plots from existing result files")
    p.add_argument("--results", required=True, type=Path, help="folder holding <tracker>/<sequence>.txt")
    p.add_argument("--dataset", required=True)
    p.add_argument("--root", required=True, type=Path)
    p.add_argument("--trackers", type=_csv_list, default=None, metavar="A,B", help="default: every sub-folder")
    p.add_argument("--output", type=Path, default=None, help="default: the results folder")
    p.add_argument("--sequences", type=_csv_list, default=None, metavar="A,B", help="only these sequences")
    p.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE", dest="dataset_options",
                   help="a reader option (TOML value), as given to eval; repeatable")
    p.add_argument("--absent", choices=("exclude", "fail", "pytracking"), default="exclude",
                   help="how frames without a visible target are scored (default: exclude them)")
    p.set_defaults(func=_dispatch("comet_tracker.eval.report"))


def add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the COMET head (single process or under torchrun)")
    p.add_argument("--config", required=True, type=Path, help="TOML training config (see configs/)")
    p.add_argument("--data", action="append", default=[], metavar="NAME=DIR", help="dataset root, repeatable")
    p.add_argument("--output", required=True, type=Path, help="run folder (checkpoints, logs, resolved config)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --output")
    p.add_argument("--device", default=None, help="default: cuda when available, else cpu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key (TOML value syntax)")
    p.set_defaults(func=_dispatch("comet_tracker.train.trainer"))


def add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="end-to-end and per-stage tracking speed")
    p.add_argument("--model", default="comet-lite0")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--real", type=Path, default=None, help="also time a folder dataset (e.g. ../shared/data/real)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=_TRACKER_SET_HELP)
    p.set_defaults(func=_dispatch("comet_tracker.eval.speed"))


def add_models(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("models", help="list network variants and backbones with parameter counts")
    p.add_argument("--no-weights", action="store_true", help="do not load pretrained backbone weights")
    p.set_defaults(func=_dispatch("comet_tracker.models.summary"))


def add_synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth", help="write procedural aerial small-object sequences in the folder format")
    p.add_argument("--output", required=True, type=Path)
    p.add_argument("--sequences", type=int, default=10)
    p.add_argument("--frames", type=int, default=None, help="frames per sequence")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", type=Path, default=None, help="TOML with SynthConfig fields")
    p.set_defaults(func=_dispatch("comet_tracker.data.synthetic"))


SUBCOMMANDS = [add_demo, add_track, add_eval, add_report, add_train, add_bench, add_models, add_synth]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="comet-tracker",
        description="COMET small-object tracker for aerial and drone video.",
    )
    parser.add_argument("--version", action="version", version=f"comet-tracker {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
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
