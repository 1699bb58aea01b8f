"""A lost state that means something: the tracker's ``state`` and ``score`` from a calibrated model.

ATOM's state is its classifier's flag (``target_not_found_threshold`` on the peak score): it is right
when it says ``lost``, but it misses the frames where the box sits on something else (a look-alike
the classifier also likes, a patch over the target, the last edge of a target leaving the view), and
its score is a filter response, not a probability. With ``state_model = "calibrated"`` the tracker
reports instead

    score = P(the box is on the target | this frame's evidence)
          = sigmoid(w0 + sum_i w_i * feature_i),

a logistic model of the :data:`STATE_FEATURES` below (all computed from what the tracker already has
each frame; no extra network pass), fitted on held-out videos with absent frames made by occlusion
and out-of-view perturbations (``scripts/fit_state_model.py``; "on the target" = visible with IoU of
at least 0.1, the definition ``eval`` scores the ``lost`` state against). The state follows:
``"lost"`` below ``state_lost_below``, ``"tracked"`` at or above ``state_tracked_above``,
``"uncertain"`` between; with ``state_regain_above``, a ``lost`` state holds until the probability
reaches that value (hysteresis, :func:`held_state`). Only what is reported changes, so boxes are the
same with either model,
unless ``state_gates_learning`` (off in the zoo), ``redetect_on_state`` or ``redetect_lookalike_min_state``
(both used by ``comet-lite0``) let it steer the tracker.

The weights of a zoo model ship beside its head (``weights/<model>.state.json``); ``--set
state_model=classifier`` gives ATOM's flag-based state and score back.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence as Seq

import numpy as np

__all__ = [
    "STATE_FEATURES",
    "StateEvidence",
    "state_features",
    "state_probability",
    "state_of_probability",
    "held_state",
    "states_of_probabilities",
    "held_lost",
    "choose_regain_threshold",
    "fit_logistic",
    "choose_lost_threshold",
    "patch_correlation",
    "outside_share",
    "read_fitted_file",
    "read_state_file",
]

STATE_FEATURES: tuple[str, ...] = (
    "score",             # the classifier's peak response s1 (clipped to [-0.5, 1.5])
    "score_drop",        # the running mean of s1 over the previous frames minus s1 (clipped to [-1, 1.5])
    "distractor_ratio",  # second peak / first peak, s2 / s1 (clipped to [0, 2])
    "flag_not_found",    # 1 when the classifier says not_found (s1 < target_not_found_threshold)
    "flag_uncertain",    # 1 when it says uncertain (a distractor almost as strong, no clear winner)
    "predicted_iou",     # the head's predicted IoU of Algorithm 2's box, in [0, 1] (0 when not refined)
    "lost_frames",       # log(1 + consecutive frames the classifier has not found the target)
    "jump",              # the localisation step, in target sizes (|displacement| / sqrt(w h), clipped to 4)
    "outside",           # share of the box at the camera-motion-predicted position outside the frame
    "redetected",        # 1 on the frame a re-detection jumped to a candidate
    "appearance",        # normalised cross-correlation of the box's pixels with the first frame's target
    "size_change",       # |log(box area / first box area)| (clipped to 3)
    "recent_not_found",  # running mean of the not-found flag over recent frames, this one included
)

_SCORE_EMA = 0.3  # weight of the newest frame in score_drop's running mean
_NOT_FOUND_EMA = 0.2  # weight of the newest frame in recent_not_found's running mean


@dataclass
class StateEvidence:
    """Per-sequence running state for :func:`state_features` (reset at ``initialize``)."""

    score_mean: Optional[float] = None
    not_found_mean: float = 0.0
    first_area: float = 1.0
    first_patch: Optional[np.ndarray] = None  # grey, the first frame's target


def outside_share(box: np.ndarray, image_wh: tuple[int, int]) -> float:
    """The share of ``box`` (xywh, possibly beyond the frame) that lies outside a ``W x H`` frame."""
    W, H = image_wh
    x, y, w, h = (float(v) for v in box)
    w, h = max(w, 1e-6), max(h, 1e-6)
    inside = max(0.0, min(x + w, W) - max(x, 0.0)) * max(0.0, min(y + h, H) - max(y, 0.0))
    return min(1.0, max(0.0, 1.0 - inside / (w * h)))


def _clip(v: float, lo: float, hi: float) -> float:
    return float(min(hi, max(lo, v))) if math.isfinite(v) else lo


def state_features(
    evidence: StateEvidence,
    *,
    score: float,
    second_score: float,
    flag: str,
    predicted_iou: Optional[float],
    lost_frames: int,
    jump_px: float,
    box: np.ndarray,
    predicted_box: np.ndarray,
    image_wh: tuple[int, int],
    redetected: bool,
    appearance: Optional[float],
) -> np.ndarray:
    """The :data:`STATE_FEATURES` of one frame, in that order; updates ``evidence``'s running mean.

    ``box`` is the box reported this frame, ``predicted_box`` the previous box moved by the camera
    motion (unclamped: it may lie partly or wholly beyond the frame edge), ``jump_px`` the
    classifier's step in image pixels, ``appearance`` the correlation of the box's pixels with the
    first frame's target (None when the box has too few pixels: counted as 0).
    """
    s1 = _clip(score, -0.5, 1.5)
    mean = evidence.score_mean if evidence.score_mean is not None else s1
    drop = _clip(mean - s1, -1.0, 1.5)
    evidence.score_mean = (1.0 - _SCORE_EMA) * mean + _SCORE_EMA * s1
    not_found = 1.0 if flag == "not_found" else 0.0
    evidence.not_found_mean = (1.0 - _NOT_FOUND_EMA) * evidence.not_found_mean + _NOT_FOUND_EMA * not_found
    ratio = _clip(second_score / s1, 0.0, 2.0) if s1 > 1e-3 else 0.0
    w, h = max(float(box[2]), 1.0), max(float(box[3]), 1.0)
    outside = outside_share(predicted_box, image_wh)
    return np.array([
        s1,
        drop,
        ratio,
        1.0 if flag == "not_found" else 0.0,
        1.0 if flag == "uncertain" else 0.0,
        _clip(predicted_iou, 0.0, 1.0) if predicted_iou is not None else 0.0,
        math.log1p(max(0, int(lost_frames))),
        _clip(jump_px / math.sqrt(w * h), 0.0, 4.0),
        _clip(outside, 0.0, 1.0),
        1.0 if redetected else 0.0,
        _clip(appearance, -1.0, 1.0) if appearance is not None else 0.0,
        _clip(abs(math.log(w * h / max(evidence.first_area, 1e-6))), 0.0, 3.0),
        evidence.not_found_mean,
    ], dtype=np.float64)


def patch_correlation(patch: Optional[np.ndarray], template: Optional[np.ndarray]) -> Optional[float]:
    """Normalised cross-correlation of a grey ``patch`` resized to ``template``'s shape (None if either is missing)."""
    import cv2

    if patch is None or template is None:
        return None
    resized = cv2.resize(patch, (template.shape[1], template.shape[0]), interpolation=cv2.INTER_AREA)
    a = resized.astype(np.float32) - float(resized.mean())
    b = template.astype(np.float32) - float(template.mean())
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 1e-6 else 0.0


def state_probability(weights: Seq[float], features: np.ndarray) -> float:
    """``sigmoid(w0 + w . features)``: the calibrated probability that the box is on the target."""
    w = np.asarray(weights, dtype=np.float64)
    z = float(w[0] + np.dot(w[1:], features))
    return 1.0 / (1.0 + math.exp(-z)) if z >= 0 else math.exp(z) / (1.0 + math.exp(z))


def state_of_probability(p: float, lost_below: float, tracked_above: float) -> str:
    """``"lost"`` below ``lost_below``, ``"tracked"`` from ``tracked_above``, ``"uncertain"`` between."""
    if p < lost_below:
        return "lost"
    return "tracked" if p >= tracked_above else "uncertain"


def held_state(p: float, was_lost: bool, lost_below: float, tracked_above: float, regain_above: float) -> str:
    """:func:`state_of_probability` with hysteresis: after a ``lost`` frame (``was_lost``), the state stays
    ``"lost"`` while ``p < regain_above``. ``regain_above <= lost_below`` is no hysteresis."""
    if was_lost and p < regain_above:
        return "lost"
    return state_of_probability(p, lost_below, tracked_above)


def states_of_probabilities(p: Seq[float], lost_below: float, tracked_above: float, regain_above: float) -> list[str]:
    """The states :func:`held_state` gives one sequence's probabilities ``p``, frame by frame from a
    tracked start (the tracker's rule, for fitting and checking ``regain_above`` offline)."""
    out: list[str] = []
    lost = False
    for v in p:
        s = held_state(float(v), lost, lost_below, tracked_above, regain_above)
        lost = s == "lost"
        out.append(s)
    return out


def held_lost(p: np.ndarray, sequence_ids: Seq[Any], lost_below: float, tracked_above: float,
              regain_above: float) -> np.ndarray:
    """Which frames :func:`states_of_probabilities` calls ``lost``, run over each sequence in order
    (``sequence_ids``: one id per frame, a sequence's frames contiguous and in time order)."""
    p = np.asarray(p, dtype=np.float64)
    ids = list(sequence_ids)
    if len(ids) != p.shape[0]:
        raise ValueError(f"held_lost: {p.shape[0]} probabilities but {len(ids)} sequence ids")
    said = np.zeros(p.shape[0], bool)
    start = 0
    for i in range(1, len(ids) + 1):
        if i == len(ids) or ids[i] != ids[start]:
            said[start:i] = [s == "lost" for s in states_of_probabilities(p[start:i], lost_below, tracked_above, regain_above)]
            start = i
    return said


def choose_regain_threshold(p: np.ndarray, on_target: np.ndarray, sequence_ids: Seq[Any], lost_below: float,
                            tracked_above: float) -> float:
    """The ``regain_above`` that maximises min(precision, recall) of ``lost`` on these frames, with the
    hysteresis run over each sequence in order (:func:`held_lost`). Candidates: ``lost_below`` (no
    hysteresis), then every 0.01 up to 0.99; a tie keeps the lower value (less hysteresis).
    """
    p = np.asarray(p, dtype=np.float64)
    lost_truth = ~np.asarray(on_target, dtype=bool)
    if lost_truth.shape[0] != p.shape[0]:
        raise ValueError(f"choose_regain_threshold: {p.shape[0]} probabilities but {lost_truth.shape[0]} truths")
    if not lost_truth.any():
        return float(lost_below)
    candidates = [float(lost_below)] + [round(v, 2) for v in np.arange(0.01, 1.0, 0.01) if v > lost_below + 1e-9]
    best, best_t = -1.0, float(lost_below)
    for t in candidates:
        said = held_lost(p, sequence_ids, lost_below, tracked_above, t)
        if not said.any():
            continue
        tp = float((said & lost_truth).sum())
        worst = min(tp / said.sum(), tp / lost_truth.sum())
        if worst > best + 1e-12:
            best, best_t = worst, t
    return best_t


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 50) -> np.ndarray:
    """L2-regularised logistic regression by Newton's method: ``[w0, w_1..w_d]`` for ``P(y=1 | x)``.

    ``l2`` penalises the feature weights (not the intercept) per sample, so its strength does not
    depend on how many frames were collected. Raises ``ValueError`` when ``y`` holds one class only.
    """
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if X.ndim != 2 or X.shape[0] != y.shape[0] or X.shape[0] == 0:
        raise ValueError(f"fit_logistic: expected X (N, d) and y (N,), got {X.shape} and {y.shape}")
    if y.min() == y.max():
        raise ValueError("fit_logistic: the samples hold one class only; add frames where the target is lost")
    n, d = X.shape
    A = np.hstack([np.ones((n, 1)), X])
    w = np.zeros(d + 1)
    reg = np.full(d + 1, l2 * n)
    reg[0] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(A @ w, -30, 30)))
        grad = A.T @ (p - y) + reg * w
        hess = (A * (p * (1 - p))[:, None]).T @ A + np.diag(reg) + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(hess, grad)
        w -= step
        if float(np.abs(step).max()) < 1e-8:
            break
    return w


def choose_lost_threshold(p: np.ndarray, on_target: np.ndarray) -> float:
    """The ``lost_below`` threshold that maximises min(precision, recall) of ``lost`` on these frames.

    ``p``: calibrated probabilities; ``on_target``: the truth (True = the box is on the target).
    """
    p = np.asarray(p, dtype=np.float64)
    lost = ~np.asarray(on_target, dtype=bool)
    if not lost.any():
        return 0.5
    best, best_t = -1.0, 0.5
    for t in np.linspace(0.05, 0.95, 91):
        said = p < t
        if not said.any():
            continue
        tp = float((said & lost).sum())
        worst = min(tp / said.sum(), tp / lost.sum())
        if worst > best + 1e-12:
            best, best_t = worst, float(t)
    return best_t


def read_fitted_file(path: str | Path, features: Seq[str], what: str, refit_with: str) -> dict[str, Any]:
    """The ``tracker`` settings of a fitted-model file (``<model>.state.json``, ``<model>.verifier.json``), checked.

    The file records the feature names it was fitted with; a file whose names differ from
    ``features`` (fitted by another version) is an error naming ``what`` and the script ``refit_with``,
    rather than a silently wrong model.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the {what}: {exc}") from None
    if not isinstance(doc, Mapping) or list(doc.get("features", [])) != list(features):
        raise ValueError(f"{path}: the {what}'s features {doc.get('features') if isinstance(doc, Mapping) else None} "
                         f"are not this version's {list(features)}; refit it with {refit_with}")
    tracker = doc.get("tracker")
    if not isinstance(tracker, Mapping):
        raise ValueError(f"{path}: expected a 'tracker' table of the {what}'s settings")
    return dict(tracker)


def read_state_file(path: str | Path) -> dict[str, Any]:
    """The ``tracker`` settings of a ``<model>.state.json`` file (weights and thresholds), checked
    against :data:`STATE_FEATURES` (:func:`read_fitted_file`)."""
    return read_fitted_file(path, STATE_FEATURES, "state model", "scripts/fit_state_model.py")
