"""Paired comparison of two evaluations of the same sequences with the same seeds.

A run repeats exactly from process to process, so run ``k`` of two ``eval`` folders made with the
same seeds (``settings.json``'s ``seeds``) differs only by what the two trackers do differently.
The comparison is then paired: per sequence and run, the AUC of B minus that of A. The overall
difference is the OTB-style one (the mean over sequences of each sequence's mean over runs), and its
interval comes from resampling every sequence's runs with replacement, i.e. the noise of the seeds on
these sequences (not the sampling of the sequences themselves, which a handful of videos cannot
give). On few sequences and a chaotic tracker a single run that loses its target moves a 3-run mean
by several hundredths; an interval that contains 0 says the sets cannot tell the two apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .metrics import curves_from_errors
from .report import SequenceScore, TrackerScore

__all__ = ["PairedComparison", "run_aucs", "compare_paired", "format_paired"]


@dataclass(frozen=True)
class PairedComparison:
    """B against A: ``per_sequence`` maps a sequence to (mean AUC of A, mean AUC of B) over its runs;
    ``difference`` is the overall B - A, ``interval`` its 2.5 and 97.5 percentiles over the run
    resamples; ``better`` / ``worse`` count the (sequence, run) pairs where B's AUC is higher / lower."""

    per_sequence: dict[str, tuple[float, float]]
    difference: float
    interval: tuple[float, float]
    better: int
    worse: int
    pairs: int


def run_aucs(score: SequenceScore) -> np.ndarray:
    """The AUC of each run of one sequence, in run order."""
    return np.array([curves_from_errors(e, name=score.name).auc for e in score.errors], dtype=np.float64)


def compare_paired(a: TrackerScore, b: TrackerScore, bootstrap: int = 2000, seed: int = 0) -> PairedComparison:
    """Compare ``b`` with ``a`` run by run on their common sequences (see the module docstring).

    Both must hold the same number of runs of every common sequence; ``bootstrap`` resamples (0: no
    interval, it is then the point difference twice) drawn with a generator seeded by ``seed``.
    """
    names = [n for n in a.sequences if n in b.sequences]
    if not names:
        raise ValueError(f"{a.tracker} and {b.tracker} have no sequence in common")
    if bootstrap < 0:
        raise ValueError(f"bootstrap: expected a count >= 0, got {bootstrap}")
    diffs, per_sequence = [], {}
    for n in names:
        ra, rb = run_aucs(a.sequences[n]), run_aucs(b.sequences[n])
        if ra.size != rb.size:
            raise ValueError(f"{n}: {ra.size} run(s) of {a.tracker} against {rb.size} of {b.tracker}; "
                             "a paired comparison needs the same runs (the same seeds) on both sides")
        diffs.append(rb - ra)
        per_sequence[n] = (float(ra.mean()), float(rb.mean()))
    point = float(np.mean([d.mean() for d in diffs]))
    interval: tuple[float, float] = (point, point)
    if bootstrap > 0:
        rng = np.random.default_rng(seed)
        draws = np.zeros(bootstrap)
        for d in diffs:
            draws += d[rng.integers(0, d.size, size=(bootstrap, d.size))].mean(axis=1)
        draws /= len(diffs)
        interval = (float(np.percentile(draws, 2.5)), float(np.percentile(draws, 97.5)))
    flat = np.concatenate(diffs)
    return PairedComparison(per_sequence, point, interval, int((flat > 0).sum()), int((flat < 0).sum()), int(flat.size))


def format_paired(c: PairedComparison, name_a: str, name_b: str, seeds: Optional[tuple[list, list]] = None) -> str:
    """The comparison as a text table: per sequence, then overall with its interval."""
    lines = [f"A = {name_a}", f"B = {name_b}"]
    if seeds is not None and seeds[0] != seeds[1]:
        lines.append(f"WARNING: the seeds differ (A {seeds[0]}, B {seeds[1]}): runs are not paired by seed")
    lines.append("sequence | AUC A | AUC B | B - A")
    for n, (ma, mb) in c.per_sequence.items():
        lines.append(f"{n} | {ma:.3f} | {mb:.3f} | {mb - ma:+.3f}")
    lo, hi = c.interval
    lines.append(f"overall B - A: {c.difference:+.3f}, 95 % interval over the runs [{lo:+.3f}, {hi:+.3f}]; "
                 f"B higher in {c.better} and lower in {c.worse} of {c.pairs} (sequence, run) pairs")
    return "\n".join(lines)
