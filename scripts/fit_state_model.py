"""Fit a zoo model's calibrated lost state (maintainers' tool, not part of the package).

    python scripts/fit_state_model.py --model comet-lite0 --root ../shared/data/train_crops \
        --sequences uavdt_S1001,uav123_car14,... --dataset-option canvas=true \
        --variant clean --variant occlusion=20 --variant out_of_view=20 ... \
        --out src/comet_tracker/weights/comet-lite0.state.json

Every ``--variant`` is one version of every sequence (``clean``, or ``+``-joined ``eval --perturb``
items such as ``occlusion=20+camera_shake=10``); each is tracked once per ``--seeds`` seed with
``state_model = "classifier"``, so the boxes are exactly the zoo model's. The logistic weights, the
``lost`` threshold and the hysteresis that holds ``lost`` (``state_regain_above``; ``--no-regain``: none)
(:func:`comet_tracker.eval.state_fit.fit_state_model`) are written with their provenance and fit-set
figures. ``--samples F.npz`` saves the collected frames; ``--add-samples F.npz`` (repeatable) fits
frames saved so (other videos, other seeds) together with this run's, or, without ``--root``, alone
(a refit without tracking again). Fit only on videos the model
was not trained on, and never on the sets you report (``../shared/data/real``, ``real_b``): check those with ``eval`` afterwards.
With ``--check FILE`` nothing is fitted: the model runs with FILE's settings and the reported state's
precision, recall and score calibration on these variants are printed.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from comet_tracker import load_tracker
from comet_tracker.config import parse_overrides
from comet_tracker.data import load_dataset
from comet_tracker.eval.perturb import parse_perturbations, perturb_sequence
from comet_tracker.eval.state_fit import StateSamples, add_fit_arguments, fit_record, fit_state_model, run_many, summarize_states, write_fitted
from comet_tracker.track.state_model import STATE_FEATURES, read_state_file


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_fit_arguments(ap, "clean, or eval --perturb items joined by +")
    ap.add_argument("--tracked-above", type=float, default=0.8)
    ap.add_argument("--no-regain", action="store_true",
                    help="fit no hysteresis on lost (state_regain_above = 0: every frame on its own)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="TrackerConfig overrides")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--check", type=Path, default=None, help="a .state.json to measure instead of fitting")
    ap.add_argument("--samples", type=Path, default=None, help="also save the collected frames (.npz)")
    ap.add_argument("--add-samples", type=Path, action="append", default=[], metavar="NPZ",
                    help="frames saved by an earlier --samples (other videos or seeds), fitted together with these; repeatable")
    return ap


def _collect(args: argparse.Namespace, options: dict, overrides: dict) -> tuple[StateSamples, list[str]]:
    """Track every (variant, sequence) of ``--root`` once per seed; the frames and the variants."""
    base = load_dataset(args.dataset, args.root, sequences=args.sequences, **options)
    variants = args.variant or ["clean"]
    jobs = []
    for v in variants:
        perts = [] if v == "clean" else parse_perturbations(v.split("+"))
        jobs += [(perturb_sequence(s, perts), v) for s in base]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]

    def make(seed: int):
        return load_tracker(args.model, head=args.head, seed=seed, **overrides)

    return run_many(make, jobs, seeds, progress=lambda line: print(line, file=sys.stderr, flush=True)), variants


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.root is None and (args.check is not None or not args.add_samples):
        ap.error("--root is needed, unless fitting --add-samples alone")
    options = dict(parse_overrides(args.dataset_option))
    overrides = dict(parse_overrides(args.set))
    if args.check is not None:
        overrides.update(read_state_file(args.check))
    else:
        overrides["state_model"] = "classifier"
    samples = StateSamples()
    if args.root is not None:
        samples, variants = _collect(args, options, overrides)
        if args.samples is not None:
            samples.save(args.samples)
        if args.check is not None:
            by_variant = {}
            for v in variants:
                idx = [i for i, src in enumerate(samples.sources) if src.split("|")[1] == v]
                by_variant[v] = summarize_states(samples.subset(idx))
            print(json.dumps({"overall": summarize_states(samples), "variants": by_variant}, indent=2))
            return 0
    files = []
    for extra in args.add_samples:  # after --samples: that file keeps this run's frames only
        more = StateSamples.load(extra)
        samples.extend(more)
        files.append({"file": extra.name, "frames": len(more)})
    fitted = fit_state_model(samples, l2=args.l2, tracked_above=args.tracked_above, regain=not args.no_regain)
    doc = {
        "features": list(STATE_FEATURES),
        "tracker": fitted["tracker"],
        "fit": {
            **fitted["fit"],
            **fit_record(args, options, samples.sources, files, overrides, "state_model"),
        },
    }
    write_fitted(doc, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
