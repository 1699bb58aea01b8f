"""Fitting and checking the re-detection verifier (:mod:`comet_tracker.track.redetect_verifier`).

:func:`collect_candidates` runs a tracker over sequences (perturbed or not: ``occlusion`` and
``out_of_view`` make the losses) and keeps every re-detection candidate that cleared the fixed
floors, with its :data:`~comet_tracker.track.redetect_verifier.REDETECT_FEATURES` and its truth: the
candidate is *the target* when the target is visible in that frame and the candidate's box overlaps
it with IoU of at least :data:`REACQUIRED_IOU` (the re-acquisition criterion of
``benchmarks/reacquisition.py``). The candidates of one search share a ``call``: the tracker takes at
most one of them. :func:`fit_verifier` fits the logistic weights and :func:`decisions` counts, search
by search, what a rule would take (the target, a look-alike, or nothing when the target was there).
``scripts/fit_redetect_verifier.py`` is the command line around them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence as Seq

import numpy as np

from ..data.sequence import Sequence
from ..geometry import box_iou
from ..track.redetect_verifier import REDETECT_FEATURES, verifier_probability
from ..track.state_model import fit_logistic
from .state_fit import collect_seeded

__all__ = ["REACQUIRED_IOU", "CandidateSamples", "collect_candidates", "run_many", "fit_verifier", "probabilities",
           "decisions"]

REACQUIRED_IOU = 0.3  # a candidate box overlapping the visible target this much is the target


@dataclass
class CandidateSamples:
    """Re-detection candidates: features ``X (N, d)``, truth ``on_target (N,)``, the search each belongs
    to (``calls``, one id per search), the candidate's classifier score and where it came from."""

    X: np.ndarray = field(default_factory=lambda: np.zeros((0, len(REDETECT_FEATURES))))
    on_target: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    calls: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sources: list[str] = field(default_factory=list)  # "<sequence>|<run label>" per candidate

    def __len__(self) -> int:
        return int(self.on_target.shape[0])

    def extend(self, other: "CandidateSamples") -> None:
        offset = int(self.calls.max()) + 1 if len(self) else 0
        self.X = np.vstack([self.X, other.X])
        self.on_target = np.concatenate([self.on_target, other.on_target])
        self.calls = np.concatenate([self.calls, other.calls + offset])
        self.scores = np.concatenate([self.scores, other.scores])
        self.sources += other.sources

    def subset(self, mask: np.ndarray) -> "CandidateSamples":
        """The candidates where boolean ``mask`` holds."""
        m = np.asarray(mask, bool)
        return CandidateSamples(self.X[m], self.on_target[m], self.calls[m], self.scores[m],
                                [s for s, k in zip(self.sources, m) if k])

    def sequences(self) -> list[str]:
        """The sequence names the candidates came from, sorted."""
        return sorted({s.split("|", 1)[0] for s in self.sources})

    def of_sequence(self, name: str) -> np.ndarray:
        """A mask of the candidates from sequence ``name``."""
        return np.array([s.split("|", 1)[0] == name for s in self.sources], bool)

    def save(self, path: str | Path) -> None:
        """Write the candidates to ``path`` (``.npz``), for :meth:`load` (another fit without re-tracking)."""
        np.savez(path, X=self.X, on_target=self.on_target, calls=self.calls, scores=self.scores,
                 sources=np.array(self.sources), features=np.array(REDETECT_FEATURES))

    @classmethod
    def load(cls, path: str | Path) -> "CandidateSamples":
        """Candidates written by :meth:`save`; an error naming the file when they hold other features."""
        try:
            with np.load(path, allow_pickle=False) as d:
                names = [str(v) for v in d["features"]]
                out = cls(np.asarray(d["X"], np.float64), np.asarray(d["on_target"], bool), np.asarray(d["calls"], np.int64),
                          np.asarray(d["scores"], np.float64), [str(v) for v in d["sources"]])
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{path}: cannot read re-detection candidates ({e})") from e
        if names != list(REDETECT_FEATURES) or out.X.ndim != 2 or out.X.shape[1] != len(REDETECT_FEATURES):
            raise ValueError(f"{path}: candidates of other verifier features ({names}); this version has "
                             f"{', '.join(REDETECT_FEATURES)}: collect them again")
        if not (len(out.on_target) == len(out.calls) == len(out.scores) == len(out.sources) == out.X.shape[0]):
            raise ValueError(f"{path}: the arrays hold different numbers of candidates")
        return out


def collect_candidates(tracker: Any, seq: Sequence, label: str = "") -> CandidateSamples:
    """Run ``tracker`` (a COMET-family :class:`~comet_tracker.track.tracker.Tracker` with
    ``redetection``) over ``seq`` from its first box and keep every re-detection candidate that cleared
    the fixed floors, with its truth (module docstring). The tracker's boxes are its own: logging the
    candidates changes nothing it does.

    Raises ``ValueError`` when the first box is unusable or the tracker keeps no sequence state.
    """
    init = np.asarray(seq.boxes[0], np.float64)
    if not (np.isfinite(init).all() and init[2] > 0 and init[3] > 0):
        raise ValueError(f"sequence {seq.name!r}: the first frame has no valid ground-truth box")
    tracker.initialize(seq.frame(0), init)
    st = getattr(tracker, "state", None)
    if st is None or not hasattr(st, "candidate_log"):
        raise ValueError(f"{type(tracker).__name__} keeps no re-detection candidates: only COMET-family trackers can be fitted")
    st.candidate_log = []
    visible = np.ones(len(seq), bool) if seq.visible is None else np.asarray(seq.visible, bool)
    X: list[np.ndarray] = []
    truth: list[bool] = []
    calls: list[int] = []
    scores: list[float] = []
    call = 0
    for i in range(1, len(seq)):
        tracker.track(seq.frame(i))
        log = tracker.state.candidate_log
        if not log:
            continue
        gt = np.asarray(seq.boxes[i], np.float64)
        for c in log:
            box = np.concatenate([np.asarray(c.position, np.float64) - c.size / 2.0, c.size])
            seen = bool(visible[i]) and bool(np.isfinite(gt).all())
            X.append(np.asarray(c.features, np.float64))
            truth.append(seen and float(box_iou(box[None], gt[None])[0]) >= REACQUIRED_IOU)
            calls.append(call)
            scores.append(float(c.score))
        call += 1
        log.clear()
    if not X:
        return CandidateSamples()
    return CandidateSamples(np.stack(X), np.asarray(truth, bool), np.asarray(calls, np.int64), np.asarray(scores),
                            [f"{seq.name}|{label}"] * len(X))


def run_many(make_tracker: Callable[[int], Any], sequences: Iterable[tuple[Sequence, str]], seeds: Iterable[int],
             progress: Optional[Callable[[str], None]] = None) -> CandidateSamples:
    """:func:`collect_candidates` of every ``(sequence, label)`` with a tracker built per seed."""
    return collect_seeded(collect_candidates, CandidateSamples(), make_tracker, sequences, seeds, progress,
                          lambda part: f"{len(part)} candidates, {int(part.on_target.sum())} on the target")


def fit_verifier(samples: CandidateSamples, l2: float = 1e-2) -> np.ndarray:
    """The verifier's logistic weights (intercept first) fitted to ``samples``."""
    if len(samples) == 0 or samples.on_target.all() or not samples.on_target.any():
        raise ValueError("fit_verifier: needs candidates on the target and candidates off it")
    return fit_logistic(samples.X, samples.on_target, l2=l2)


def probabilities(weights: Seq[float], samples: CandidateSamples) -> np.ndarray:
    """The verifier's probability for every candidate of ``samples``."""
    return np.array([verifier_probability(weights, x) for x in samples.X], np.float64)


def decisions(samples: CandidateSamples, p: Optional[np.ndarray] = None, min_p: float = 0.5) -> dict[str, Any]:
    """What each search of ``samples`` takes: without ``p``, the best classifier score (no verifier);
    with ``p`` (per candidate), the most probable candidate with at least ``min_p``. Returns the counts
    of searches that took the target (``true``), took a look-alike (``false``) and that had the target
    among their candidates (``with_target``), and the shares ``true / with_target`` and ``false / searches``."""
    true = false = with_target = 0
    calls = np.unique(samples.calls)
    for c in calls:
        idx = np.flatnonzero(samples.calls == c)
        with_target += bool(samples.on_target[idx].any())
        if p is not None:
            idx = idx[p[idx] >= min_p]
        if idx.size == 0:
            continue
        key = p[idx] if p is not None else samples.scores[idx]
        k = idx[int(np.argmax(key))]
        if samples.on_target[k]:
            true += 1
        else:
            false += 1
    n = len(calls)
    return {"searches": n, "with_target": with_target, "true": true, "false": false,
            "true_share": true / with_target if with_target else float("nan"),
            "false_share": false / n if n else float("nan")}
