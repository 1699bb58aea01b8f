"""The re-detection verifier (``redetect_verifier_weights``, beyond the paper; docs/design.md §2.2 step 9).

Re-detection (:mod:`.redetection`) confirms a candidate with fixed floors on the classifier score
and the head's predicted IoU, then jumps to the best-scoring one. In aerial video a look-alike (a
car of the same colour, the ground beside an occluder) clears both floors about as often as the
target does, because the classifier and the head see a target of a few pixels through stride-16
features. The verifier is a logistic model over evidence the tracker already has for each
candidate that passed the floors (:data:`REDETECT_FEATURES`), above all pixel-level agreement with
the target's templates at a shift tolerance of a quarter box, which the stride-16 features cannot
give. A candidate is taken only when the model's probability that it is the target reaches
``redetect_verifier_min``; among those the most probable is taken. The weights are fitted on
re-detection candidates of tracking runs with the truth known (:mod:`comet_tracker.eval.redetect_fit`,
``scripts/fit_redetect_verifier.py``); without weights the floors alone decide, as before.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Sequence as Seq

import cv2
import numpy as np

from .colour_model import box_pixels
from .state_model import read_fitted_file, state_probability

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState

__all__ = ["REDETECT_FEATURES", "SHIFT_MARGIN", "Candidate", "grey_patch", "shifted_agreement", "candidate_features",
           "verifier_probability", "read_verifier_file"]

#: The verifier's evidence for one candidate, in this order (each clipped to a fixed range).
REDETECT_FEATURES = (
    "score",             # the candidate's classifier peak
    "score_ratio",       # that peak over the target's typical peak on normal frames (clipped to 3)
    "distractor_ratio",  # the candidate crop's second peak over its first (clipped to 2)
    "predicted_iou",     # the head's predicted IoU for the candidate's fitted box (0 without a head)
    "first_agreement",   # grey NCC of the box with the first frame's target, best within SHIFT_MARGIN
    "recent_agreement",  # the same with the latest confidently tracked look (first_agreement if none)
    "size_change",       # |log(candidate area / the lost box's area)| (clipped to 3)
    "ring",              # 1 for a ring tile around the lost position, 0 for a template peak
)
# Left out on purpose: how long the target has been lost and how far the candidate is from where it
# was lost. On perturbed benchmarks both say when and where the hidden target comes back (after the
# occlusion's N frames, wherever it walked meanwhile), so a model fitted there would learn the
# benchmark's timing instead of the target's look.

SHIFT_MARGIN = 0.25  # the agreement's shift tolerance, as a share of the box on each side


@dataclass
class Candidate:
    """One re-detection candidate: its fitted box (centre ``position`` and ``size``, image px), its
    classifier ``score``, its :data:`REDETECT_FEATURES` and whether it cleared the fixed floors."""

    position: np.ndarray
    size: np.ndarray
    score: float
    features: np.ndarray
    passed: bool
    probability: Optional[float] = None  # the verifier's, when it has weights


def grey_patch(img: np.ndarray, box: np.ndarray) -> Optional[np.ndarray]:
    """The grey pixels of ``box`` (xywh) inside ``img``, or None when fewer than 3 x 3 remain."""
    pixels = box_pixels(img, box, min_side=3)
    return None if pixels is None else cv2.cvtColor(np.ascontiguousarray(pixels), cv2.COLOR_RGB2GRAY)


def shifted_agreement(img: np.ndarray, centre: np.ndarray, size: np.ndarray, template: Optional[np.ndarray]) -> Optional[float]:
    """The best normalised cross-correlation of a grey ``template`` with the box (``centre``, ``size``,
    image px) of ``img`` shifted by up to :data:`SHIFT_MARGIN` of its size: the region around the box
    is scaled so the box has the template's shape, and the template slides over it. A box fitted to a
    few-pixel target is often a pixel or two off, which a fixed-place correlation punishes. None when
    either is missing or the region is too small."""
    if template is None:
        return None
    size = np.maximum(np.asarray(size, dtype=np.float64), 1.0)
    grown = size * (1.0 + 2.0 * SHIFT_MARGIN)
    region = grey_patch(img, np.concatenate([np.asarray(centre, dtype=np.float64) - grown / 2.0, grown]))
    if region is None:
        return None
    th, tw = template.shape[:2]
    rw = max(tw + 1, int(round(region.shape[1] * tw / size[0])))
    rh = max(th + 1, int(round(region.shape[0] * th / size[1])))
    region = cv2.resize(region, (rw, rh), interpolation=cv2.INTER_AREA)
    response = np.nan_to_num(cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED), nan=-1.0)
    return float(response.max())


def _clip(v: Optional[float], lo: float, hi: float, missing: float) -> float:
    if v is None or not math.isfinite(v):
        return missing
    return float(min(hi, max(lo, v)))


def candidate_features(st: "SequenceState", img: np.ndarray, position: np.ndarray, size: np.ndarray, score: float,
                       second_score: float, predicted_iou: Optional[float], ring: bool) -> np.ndarray:
    """The :data:`REDETECT_FEATURES` of a candidate box (centre ``position``, ``size``, image px) in
    ``img``, against the tracker's state ``st`` at the loss (its size, templates and typical
    classifier peak)."""
    typical = st.typical_score if st.typical_score is not None and st.typical_score > 1e-3 else None
    s = _clip(score, -0.5, 1.5, 0.0)
    first = shifted_agreement(img, position, size, st.redetect_template)
    recent = shifted_agreement(img, position, size, st.recent_template)
    lost_area = max(float(np.prod(st.target_sz)), 1e-6)
    area = max(float(np.prod(np.maximum(size, 1.0))), 1e-6)
    return np.array([
        s,
        _clip(s / typical, 0.0, 3.0, 1.0) if typical is not None else 1.0,
        _clip(second_score / s, 0.0, 2.0, 0.0) if s > 1e-3 else 0.0,
        _clip(predicted_iou, 0.0, 1.0, 0.0),
        _clip(first, -1.0, 1.0, 0.0),
        _clip(recent if recent is not None else first, -1.0, 1.0, 0.0),
        _clip(abs(math.log(area / lost_area)), 0.0, 3.0, 3.0),
        1.0 if ring else 0.0,
    ], dtype=np.float64)


def verifier_probability(weights: Seq[float], features: np.ndarray) -> float:
    """``sigmoid(w0 + w . features)``: the verifier's probability that a candidate is the target."""
    return state_probability(weights, features)


def read_verifier_file(path: str | Path) -> dict[str, Any]:
    """The ``tracker`` settings (``redetect_verifier_weights``, ``redetect_verifier_min``) of a
    ``<model>.verifier.json`` file, checked against :data:`REDETECT_FEATURES`."""
    return read_fitted_file(path, REDETECT_FEATURES, "re-detection verifier", "scripts/fit_redetect_verifier.py")
