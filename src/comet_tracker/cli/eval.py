"""``comet-tracker eval``: builds a :class:`comet_tracker.eval.runner.Experiment` from the flags and runs it."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import HEAD_HELP, TRACKER_SET_HELP, csv_list, dataset_options, set_overrides

# how the Experiment's messages name its arguments: by these flags
LABELS = {
    "dataset": "--dataset", "root": "--root", "tracker": "--tracker", "model": "--model", "head": "--head", "output": "--output",
    "sequences": "--sequences", "dataset_options": "--dataset-option", "workers": "--workers", "runs": "--runs",
    "peer_models": "--peer-models", "device": "--device", "threads": "--threads", "absent": "--absent",
    "overrides": "--set", "perturbations": "--perturb",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="run a tracker on a benchmark and score it")
    p.add_argument("--dataset", required=True, help="uavdt, visdrone, small90, uav123, uav20l, uav123_10fps, dtb70, otb, lasot, got10k, folder")
    p.add_argument("--root", required=True, type=Path, help="dataset root folder")
    p.add_argument("--tracker", required=True, help="comet-lite0, comet-r50, a variant, a checkpoint path, atom, csrt, kcf, nano, vit")
    p.add_argument("--model", default=None, help="zoo name or checkpoint for COMET-family trackers")
    p.add_argument("--head", default=None, help=HEAD_HELP + " (results go to <tracker>+<head name>/)")
    p.add_argument("--output", required=True, type=Path, help="results folder")
    p.add_argument("--sequences", type=csv_list, default=None, metavar="A,B", help="only these sequences")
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
                   help=TRACKER_SET_HELP + "; COMET-family trackers only")
    p.add_argument("--perturb", action="append", default=[], metavar="KIND=VALUE",
                   help="seeded robustness perturbation, repeatable: camera_shake=PX, occlusion=N, out_of_view=N, "
                        "frame_drop=K (results go to <tracker>@<perturbations>/)")
    p.set_defaults(func=run)


def experiment(args: argparse.Namespace):
    """The :class:`~comet_tracker.eval.runner.Experiment` the flags describe."""
    from ..eval.runner import Experiment

    return Experiment(
        dataset=args.dataset, root=args.root, tracker=args.tracker, output=args.output, model=args.model,
        head=args.head, sequences=args.sequences, dataset_options=dataset_options(args.dataset_options), workers=args.workers,
        runs=args.runs, peer_models=args.peer_models, device=args.device, threads=args.threads,
        absent=args.absent or "exclude", overrides=set_overrides(args.set), perturbations=list(args.perturb or []),
        command=["comet-tracker", *sys.argv[1:]], labels=LABELS,
    )


def run(args: argparse.Namespace) -> int:
    """Exit 1 when any sequence failed or could not be read (the others are still scored)."""
    return 0 if experiment(args).run().ok else 1
