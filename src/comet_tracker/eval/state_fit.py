"""Fitting and checking the calibrated lost state (:mod:`comet_tracker.track.state_model`).

:func:`collect_state_samples` runs a tracker over sequences (perturbed or not) and keeps, for every
frame after the first, the tracker's :attr:`~comet_tracker.track.tracker.Tracker.state_features`
and the truth the ``lost`` state is scored against in ``eval`` (:func:`~.metrics.lost_state_counts`):
the box is *on the target* when the target is visible and the box overlaps it with IoU of at least
:data:`~.metrics.LOST_IOU`. :func:`fit_state_model` fits the logistic model and the ``lost``
threshold to those samples; :func:`calibration_error` measures how well a score predicts the truth.
``scripts/fit_state_model.py`` is the command line around them.
"""
from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

import numpy as np

from ..data.sequence import Sequence
from ..track.state_model import STATE_FEATURES, choose_lost_threshold, choose_regain_threshold, fit_logistic, held_lost
from .metrics import lost_counts, on_target_frames

__all__ = ["StateSamples", "collect_state_samples", "fit_state_model", "calibration_error", "lost_precision_recall",
           "summarize_states", "run_many", "collect_seeded", "add_fit_arguments", "fit_record", "write_fitted",
           "sample_provenance"]


@dataclass
class StateSamples:
    """Frames of tracking runs: features ``X (N, d)``, truth ``on_target (N,)``, and where each came from."""

    X: np.ndarray = field(default_factory=lambda: np.zeros((0, len(STATE_FEATURES))))
    on_target: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the tracker's reported score
    states: list[str] = field(default_factory=list)  # the tracker's reported state
    sources: list[str] = field(default_factory=list)  # "<sequence>|<run label>" per frame

    def extend(self, other: "StateSamples") -> None:
        self.X = np.vstack([self.X, other.X])
        self.on_target = np.concatenate([self.on_target, other.on_target])
        self.scores = np.concatenate([self.scores, other.scores])
        self.states += other.states
        self.sources += other.sources

    def __len__(self) -> int:
        return int(self.on_target.shape[0])

    def save(self, path: str | Path) -> None:
        """Write the frames to ``path`` (``.npz``), for :meth:`load` (another fit without re-tracking)."""
        np.savez(path, X=self.X, on_target=self.on_target, scores=self.scores, states=np.array(self.states),
                 sources=np.array(self.sources), features=np.array(STATE_FEATURES))

    @classmethod
    def load(cls, path: str | Path) -> "StateSamples":
        """Frames written by :meth:`save`; an error naming the file when they hold other features."""
        try:
            with np.load(path, allow_pickle=False) as d:
                names = [str(v) for v in d["features"]] if "features" in d.files else None
                X, y = np.asarray(d["X"], np.float64), np.asarray(d["on_target"], bool)
                scores, states, sources = np.asarray(d["scores"], np.float64), [str(v) for v in d["states"]], [str(v) for v in d["sources"]]
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"{path}: cannot read state samples ({e})") from e
        if names != list(STATE_FEATURES) or X.ndim != 2 or X.shape[1] != len(STATE_FEATURES):
            raise ValueError(f"{path}: samples of other state features ({names or X.shape}); this version has "
                             f"{', '.join(STATE_FEATURES)}: collect them again")
        if not (len(y) == len(scores) == len(states) == len(sources) == X.shape[0]):
            raise ValueError(f"{path}: the arrays hold different numbers of frames")
        return cls(X, y, scores, states, sources)

    def subset(self, idx: Iterable[int]) -> "StateSamples":
        """The frames at positions ``idx``."""
        i = list(idx)
        return StateSamples(self.X[i], self.on_target[i], self.scores[i], [self.states[k] for k in i],
                            [self.sources[k] for k in i])


def collect_state_samples(tracker: Any, seq: Sequence, label: str = "") -> StateSamples:
    """Run ``tracker`` (a COMET-family :class:`~comet_tracker.track.tracker.Tracker`) over ``seq`` from
    its first box and keep every later frame's evidence, reported score and state, and truth.

    Raises ``ValueError`` when the tracker exposes no ``state_features`` or the first box is unusable.
    """
    init = np.asarray(seq.boxes[0], np.float64)
    if not (np.isfinite(init).all() and init[2] > 0 and init[3] > 0):
        raise ValueError(f"sequence {seq.name!r}: the first frame has no valid ground-truth box")
    tracker.initialize(seq.frame(0), init)
    n = len(seq)
    boxes = np.full((n, 4), np.nan)
    boxes[0] = init
    feats, scores, states = [], [], []
    for i in range(1, n):
        out = tracker.track(seq.frame(i))
        f = getattr(tracker, "state_features", None)
        if f is None:
            raise ValueError(f"{type(tracker).__name__} exposes no state_features: only COMET-family trackers can be fitted")
        boxes[i] = np.asarray(out.box, np.float64)
        feats.append(np.asarray(f, np.float64))
        scores.append(float(out.score))
        states.append(str(out.state))
    if not feats:
        return StateSamples()
    visible = np.ones(n, bool) if seq.visible is None else seq.visible
    return StateSamples(np.stack(feats), on_target_frames(boxes, seq.boxes, visible)[1:], np.asarray(scores), states,
                        [f"{seq.name}|{label}"] * len(feats))


def calibration_error(p: np.ndarray, y: np.ndarray, bins: int = 10) -> dict[str, float]:
    """Expected calibration error (``ece``: mean |accuracy - confidence| over equal-width bins of
    ``p``, weighted by their frames) and Brier score of probabilities ``p`` for outcomes ``y``."""
    p = np.clip(np.asarray(p, np.float64), 0.0, 1.0)
    y = np.asarray(y, np.float64)
    if p.size == 0:
        return {"ece": float("nan"), "brier": float("nan")}
    idx = np.minimum((p * bins).astype(int), bins - 1)
    ece = 0.0
    for b in range(bins):
        m = idx == b
        if m.any():
            ece += m.mean() * abs(float(y[m].mean()) - float(p[m].mean()))
    return {"ece": float(ece), "brier": float(np.mean((p - y) ** 2))}


def lost_precision_recall(said_lost: np.ndarray, on_target_frames: np.ndarray) -> tuple[float, float]:
    """Precision and recall of ``lost`` against "not on the target" (NaN where undefined)."""
    c = lost_counts(said_lost, on_target_frames)
    return c.precision, c.recall


def fit_state_model(samples: StateSamples, l2: float = 1e-2, tracked_above: float = 0.8,
                    regain: bool = True) -> dict[str, Any]:
    """Weights and thresholds for ``state_model = "calibrated"`` from ``samples``, with their fit-set figures.

    The weights and ``state_lost_below`` are fitted frame by frame; then, with ``regain``,
    ``state_regain_above`` (the hysteresis that holds ``lost``) on the same frames run in order per
    source (:func:`~comet_tracker.track.state_model.choose_regain_threshold`; a value at
    ``state_lost_below`` means none helps, written as 0: off). The fit-set figures are of the state with both.
    Returns ``{"tracker": {state_* settings}, "fit": {frames, lost share, precision, recall, ece, brier}}``.
    """
    if len(samples) == 0:
        raise ValueError("fit_state_model: no samples")
    w = fit_logistic(samples.X, samples.on_target, l2=l2)
    z = w[0] + samples.X @ w[1:]
    p = 1.0 / (1.0 + np.exp(-np.clip(z, -30, 30)))
    lost_below = min(choose_lost_threshold(p, samples.on_target), tracked_above)
    frame_precision, frame_recall = lost_precision_recall(p < lost_below, samples.on_target)
    regain_above = (choose_regain_threshold(p, samples.on_target, samples.sources, lost_below, tracked_above)
                    if regain else 0.0)
    if regain_above <= lost_below:
        regain_above = 0.0  # no hold helps: written as off
    said = held_lost(p, samples.sources, lost_below, tracked_above, regain_above)
    precision, recall = lost_precision_recall(said, samples.on_target)
    return {
        "tracker": {"state_model": "calibrated", "state_weights": [float(v) for v in w],
                    "state_lost_below": float(lost_below), "state_tracked_above": float(tracked_above),
                    "state_regain_above": float(regain_above)},
        "fit": {"frames": len(samples), "lost_share": float(1.0 - samples.on_target.mean()),
                "lost_precision": precision, "lost_recall": recall,
                "frame_lost_precision": frame_precision, "frame_lost_recall": frame_recall,
                **calibration_error(p, samples.on_target)},
    }


def summarize_states(samples: StateSamples) -> dict[str, Any]:
    """Precision/recall of the reported ``lost`` state and calibration of the reported score."""
    precision, recall = lost_precision_recall(np.array([s == "lost" for s in samples.states], bool), samples.on_target)
    return {"frames": len(samples), "lost_precision": precision, "lost_recall": recall,
            **calibration_error(samples.scores, samples.on_target)}


def collect_seeded(collect: Callable[[Any, Sequence, str], Any], out: Any, make_tracker: Callable[[int], Any],
                   sequences: Iterable[tuple[Sequence, str]], seeds: Iterable[int],
                   progress: Optional[Callable[[str], None]], describe: Callable[[Any], str]) -> Any:
    """``collect(tracker, sequence, source)`` of every ``(sequence, label)`` and seed, each with a tracker
    built by ``make_tracker(seed)``, appended to ``out`` (source ``"label|seed=k"``); ``progress`` gets a
    line per part that ``describe`` fills in. The loop the state and verifier fits share."""
    seeds = list(seeds)
    for seq, label in sequences:
        for seed in seeds:
            part = collect(make_tracker(seed), seq, f"{label}|seed={seed}")
            out.extend(part)
            if progress is not None:
                progress(f"{seq.name} {label} seed {seed}: {describe(part)}")
    return out


def run_many(make_tracker: Callable[[int], Any], sequences: Iterable[tuple[Sequence, str]], seeds: Iterable[int],
             progress: Optional[Callable[[str], None]] = None) -> StateSamples:
    """:func:`collect_state_samples` of every ``(sequence, label)`` with a tracker built per seed."""
    return collect_seeded(collect_state_samples, StateSamples(), make_tracker, sequences, seeds, progress,
                          lambda part: f"{len(part)} frames, {int((~part.on_target).sum())} off the target")


def add_fit_arguments(ap: Any, variant_help: str) -> None:
    """The command-line options the fitting scripts share (``scripts/fit_state_model.py``,
    ``scripts/fit_redetect_verifier.py``): the model (and a head under its preset), the videos and their
    variants, the seeds and L2."""
    ap.add_argument("--model", default="comet-lite0")
    ap.add_argument("--head", default=None, help="a trained head to fit for, run under --model's zoo preset")
    ap.add_argument("--dataset", default="folder")
    ap.add_argument("--root", type=Path, default=None, help="the videos to track (omit to fit --add-samples alone)")
    ap.add_argument("--sequences", default=None)
    ap.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--variant", action="append", default=[], help=variant_help)
    ap.add_argument("--seeds", default="0", help="comma-separated tracker seeds")
    ap.add_argument("--l2", type=float, default=1e-2)


def fit_record(args: Any, options: Mapping[str, Any], sources: Iterable[str], sample_files: list,
               overrides: Mapping[str, Any], fitted_setting: str) -> dict[str, Any]:
    """What a fitted file records of how it was made, beside its fit figures: the model, the data and
    its options, the samples' sequences, variants and seeds, the extra sample files, the L2 weight,
    the tracker overrides (less ``fitted_setting``, which the file itself sets) and the time."""
    return {
        "model": args.model, "head": None if getattr(args, "head", None) is None else str(args.head),
        "dataset": args.dataset, "root": args.root.name if args.root else None,
        "dataset_options": dict(options), **sample_provenance(sources),
        "sample_files": sample_files, "l2": args.l2,
        "overrides": {k: v for k, v in overrides.items() if k != fitted_setting},
        "created_utc": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }


def write_fitted(doc: Mapping[str, Any], out: Optional[Path]) -> None:
    """``doc`` as indented JSON to ``out`` (when given) and to stdout."""
    text = json.dumps(doc, indent=2) + "\n"
    if out is not None:
        out.write_text(text, encoding="utf-8")
    print(text)


def sample_provenance(sources: Iterable[str]) -> dict[str, list]:
    """Sequences, variants and seeds of fitted samples, read from their sources ("seq|variant|seed=k"),
    for the provenance a fitted file records."""
    parts = [src.split("|") for src in sources]
    return {"sequences": sorted({p[0] for p in parts}),
            "variants": sorted({p[1] for p in parts if len(p) > 1}),
            "seeds": sorted({int(p[2].split("=", 1)[1]) for p in parts if len(p) > 2 and p[2].startswith("seed=")})}
