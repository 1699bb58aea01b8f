"""Paired comparison of two evaluations: run-by-run AUC differences and their interval over the runs."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.eval.metrics import curves_from_errors, frame_errors, mean_curves
from comet_tracker.eval.paired import compare_paired, format_paired, run_aucs
from comet_tracker.eval.report import SequenceScore, TrackerScore

GT = np.array([[100.0, 100.0, 40.0, 40.0]] * 30)


def _score(name: str, shifts_by_sequence: dict[str, list[float]]) -> TrackerScore:
    """A tracker whose run r of sequence s is the ground truth shifted by shifts[s][r] px in x."""
    seqs = {}
    for s, shifts in shifts_by_sequence.items():
        errors = [frame_errors(GT + np.array([dx, 0.0, 0.0, 0.0]), GT, name=s) for dx in shifts]
        seqs[s] = SequenceScore(s, mean_curves([curves_from_errors(e) for e in errors]), errors, len(GT), None)
    return TrackerScore(name, "folder", seqs, mean_curves([q.curves for q in seqs.values()]), "exclude", True)


def test_identical_evaluations_differ_by_nothing():
    a = _score("a", {"s1": [4.0, 8.0, 12.0], "s2": [0.0, 2.0, 30.0]})
    c = compare_paired(a, a)
    assert c.difference == 0.0 and c.interval == (0.0, 0.0) and c.better == c.worse == 0 and c.pairs == 6


def test_a_tracker_better_on_every_run_has_an_interval_above_zero():
    a = _score("a", {"s1": [10.0, 14.0, 18.0], "s2": [8.0, 20.0, 12.0]})
    b = _score("b", {"s1": [4.0, 6.0, 9.0], "s2": [2.0, 10.0, 5.0]})  # smaller shifts: higher IoU on every run
    c = compare_paired(a, b)
    want = np.mean([np.mean(run_aucs(b.sequences[s]) - run_aucs(a.sequences[s])) for s in ("s1", "s2")])
    assert c.difference == pytest.approx(want) and c.difference > 0
    assert c.better == 6 and c.worse == 0 and 0 < c.interval[0] <= c.difference <= c.interval[1]
    # the overall difference is the OTB-style one: the AUC of B's overall curve minus A's
    assert c.difference == pytest.approx(b.overall.auc - a.overall.auc)
    assert "B higher in 6 and lower in 0 of 6" in format_paired(c, "A", "B")


def test_mixed_runs_give_an_interval_around_zero_and_unpaired_runs_are_refused():
    a = _score("a", {"s1": [4.0, 20.0, 4.0]})
    b = _score("b", {"s1": [20.0, 4.0, 4.0]})
    c = compare_paired(a, b)
    assert c.difference == pytest.approx(0.0, abs=1e-12) and c.interval[0] < 0 < c.interval[1]
    assert c.better == 1 and c.worse == 1
    with pytest.raises(ValueError, match="same runs"):
        compare_paired(a, _score("b", {"s1": [4.0, 4.0]}))
    with pytest.raises(ValueError, match="no sequence in common"):
        compare_paired(a, _score("b", {"s2": [4.0]}))
    assert "seeds differ" in format_paired(c, "A", "B", ([0, 1, 2], [3, 4, 5]))
