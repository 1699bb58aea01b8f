"""Is B better than A? A paired, run-by-run comparison of two ``eval`` folders on the same data.

    python benchmarks/paired_ab.py --a RESULTS_A/TRACKER --b RESULTS_B/TRACKER --dataset folder --root ROOT \
        [--dataset-option canvas=true] [--bootstrap 2000]

``--a`` and ``--b`` are tracker folders written by ``comet-tracker eval`` (``<output>/<tracker>``, a
perturbed one ``<tracker>@...`` too) with the same ``--runs`` and seeds. Prints each sequence's mean
AUC on both sides and the overall B - A with a 95 % interval over the runs
(:mod:`comet_tracker.eval.paired`).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--a", type=Path, required=True)
    ap.add_argument("--b", type=Path, required=True)
    ap.add_argument("--dataset", default="folder")
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--bootstrap", type=int, default=2000)
    args = ap.parse_args(argv)

    from comet_tracker.config import parse_overrides
    from comet_tracker.data import load_dataset
    from comet_tracker.eval.identity import read_settings
    from comet_tracker.eval.paired import compare_paired, format_paired
    from comet_tracker.eval.report import score_tracker, sequences_for_results

    clean = load_dataset(args.dataset, args.root, **dict(parse_overrides(args.dataset_option)))
    scores, seeds = [], []
    for folder in (args.a, args.b):
        settings = read_settings(folder) or {}
        seqs = sequences_for_results(folder, clean, settings)
        if settings.get("sequences"):  # the sequences that eval ran (--sequences)
            seqs = [s for s in seqs if s.name in set(settings["sequences"])]
        scores.append(score_tracker(folder, seqs, tracker=folder.name, dataset=args.dataset))
        seeds.append(settings.get("seeds"))
    c = compare_paired(scores[0], scores[1], bootstrap=args.bootstrap)
    print(format_paired(c, str(args.a), str(args.b), (seeds[0], seeds[1])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
