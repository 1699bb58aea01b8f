"""Fit a zoo model's re-detection verifier (maintainers' tool, not part of the package).

    python scripts/fit_redetect_verifier.py --model comet-lite0 --root ../shared/data/train_crops \\
        --sequences dtb70_Animal3,uav123_bike1,... --dataset-option canvas=true \\
        --variant occlusion=20 --variant out_of_view=20 ... --seeds 0,1 \\
        --out src/comet_tracker/weights/comet-lite0.verifier.json

Every ``--variant`` is one version of every sequence (``eval --perturb`` items joined by ``+``; the
losses that make re-detection run come from ``occlusion`` and ``out_of_view``); each is tracked once
per ``--seeds`` seed with the verifier off (``redetect_verifier_weights = []``: the floors alone
decide, so the candidates are the ones the floors pass). The candidates that cleared the floors are
kept with their truth (:func:`comet_tracker.eval.redetect_fit.collect_candidates`), the logistic
weights are fitted, and the weights with ``--min-p`` are written with their provenance. Printed
besides: what each search takes without and with the verifier, on the fitted candidates and with
each video's candidates scored by weights fitted on the other videos (leave one video out: the
honest figure, and the one to choose ``--min-p`` on). ``--samples F.npz`` saves the candidates;
``--add-samples F.npz`` (repeatable) fits them together with this run's, or, without ``--root``,
alone. Fit on videos the reported sets do not contain (never ``../shared/data/real`` or ``real_b``).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from comet_tracker import load_tracker
from comet_tracker.config import parse_overrides
from comet_tracker.data import load_dataset
from comet_tracker.eval.perturb import parse_perturbations, perturb_sequence
from comet_tracker.eval.redetect_fit import CandidateSamples, decisions, fit_verifier, probabilities, run_many
from comet_tracker.eval.state_fit import add_fit_arguments, fit_record, write_fitted
from comet_tracker.track.redetect_verifier import REDETECT_FEATURES

THRESHOLDS = (0.3, 0.4, 0.5, 0.6, 0.7)  # the --min-p values the leave-one-video-out table lists


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_fit_arguments(ap, "eval --perturb items joined by +")
    ap.add_argument("--min-p", type=float, default=0.5, help="the probability a candidate needs (redetect_verifier_min)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="TrackerConfig overrides")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--samples", type=Path, default=None, help="also save the collected candidates (.npz)")
    ap.add_argument("--add-samples", type=Path, action="append", default=[], metavar="NPZ",
                    help="candidates saved by an earlier --samples, fitted together with these; repeatable")
    return ap


def _collect(args: argparse.Namespace, options: dict, overrides: dict) -> CandidateSamples:
    """Track every (variant, sequence) of ``--root`` once per seed; the candidates. A sequence too short
    for a variant is left out of that variant with a line on stderr."""
    base = load_dataset(args.dataset, args.root, sequences=args.sequences, **options)
    jobs = []
    for v in args.variant or ["occlusion=20"]:
        perts = parse_perturbations(v.split("+"))
        for s in base:
            try:
                jobs.append((perturb_sequence(s, perts), v))
            except ValueError as exc:
                print(f"left out: {exc}", file=sys.stderr)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]

    def make(seed: int):
        return load_tracker(args.model, head=args.head, seed=seed, **overrides)

    return run_many(make, jobs, seeds, progress=lambda line: print(line, file=sys.stderr, flush=True))


def leave_one_video_out(samples: CandidateSamples, l2: float) -> np.ndarray:
    """Each candidate's probability under weights fitted on the other videos' candidates (NaN where
    the other videos cannot be fitted)."""
    p = np.full(len(samples), np.nan)
    for name in samples.sequences():
        held = samples.of_sequence(name)
        rest = samples.subset(~held)
        try:
            w = fit_verifier(rest, l2=l2)
        except ValueError:
            continue
        p[held] = probabilities(w, samples.subset(held))
    return p


def _line(label: str, d: dict) -> str:
    return (f"{label:28s} took the target in {d['true']:4d} of {d['with_target']:4d} searches that had it "
            f"({100 * d['true_share']:.0f} %), a look-alike in {d['false']:4d} of {d['searches']:4d} ({100 * d['false_share']:.0f} %)")


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.root is None and not args.add_samples:
        ap.error("--root is needed, unless fitting --add-samples alone")
    if not 0.0 <= args.min_p <= 1.0:
        ap.error("--min-p: expected a probability in [0, 1]")
    options = dict(parse_overrides(args.dataset_option))
    overrides = dict(parse_overrides(args.set))
    overrides["redetect_verifier_weights"] = []  # the floors alone: the candidates the verifier will judge
    samples = CandidateSamples()
    if args.root is not None:
        samples = _collect(args, options, overrides)
        if args.samples is not None:
            samples.save(args.samples)
    files = []
    for extra in args.add_samples:  # after --samples: that file keeps this run's candidates only
        more = CandidateSamples.load(extra)
        samples.extend(more)
        files.append({"file": extra.name, "candidates": len(more)})
    w = fit_verifier(samples, l2=args.l2)
    fitted, lovo = probabilities(w, samples), leave_one_video_out(samples, args.l2)
    known = np.isfinite(lovo)
    print(f"{len(samples)} candidates ({int(samples.on_target.sum())} on the target) from {len(samples.sequences())} videos",
          file=sys.stderr)
    print(_line("floors alone", decisions(samples)), file=sys.stderr)
    print(_line(f"fitted, min-p {args.min_p:g}", decisions(samples, fitted, args.min_p)), file=sys.stderr)
    lovo_table = {}
    for t in THRESHOLDS:
        d = decisions(samples.subset(known), lovo[known], t)
        lovo_table[f"{t:g}"] = d
        print(_line(f"leave one video out, {t:g}", d), file=sys.stderr)
    doc = {
        "features": list(REDETECT_FEATURES),
        "tracker": {"redetect_verifier_weights": [float(v) for v in w], "redetect_verifier_min": float(args.min_p)},
        "fit": {
            "candidates": len(samples), "on_target": int(samples.on_target.sum()),
            "floors_alone": decisions(samples), "fitted": decisions(samples, fitted, args.min_p),
            "leave_one_video_out": lovo_table,
            **fit_record(args, options, samples.sources, files, overrides, "redetect_verifier_weights"),
        },
    }
    write_fitted(doc, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
