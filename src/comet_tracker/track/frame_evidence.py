"""One frame's evidence for the calibrated state model, and the state the model reads from it
(``state_model = "calibrated"``, beyond the paper; docs/design.md §2.3).

:func:`frame_evidence` gathers, for the box the tracker reports, what
:func:`~comet_tracker.track.state_model.state_features` turns into ``STATE_FEATURES``: the classifier's
scores and flag, the head's predicted IoU of the refined box, the loss count, how far the classifier's
peak jumped, where the camera's motion predicted the box, whether re-detection moved it, and how much
it still looks like the first frame's target. The tracker records it every frame
(``Tracker.state_features``), whichever state model reports the state; :func:`calibrated_state` is
what the calibrated one reports.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Optional

import numpy as np

from .box_update import predicted_iou
from .classifier import Localization
from .config import TrackerConfig
from .redetection import grey_patch
from .refine import RefineResult
from .state_model import held_state, patch_correlation, state_features, state_probability

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState

__all__ = ["frame_evidence", "calibrated_state"]


def frame_evidence(st: "SequenceState", img: np.ndarray, loc: Localization, flag: str, refined: Optional[RefineResult],
                   jump_px: float, predicted_box: np.ndarray, box: np.ndarray, redetected: bool,
                   lost_frames: int) -> np.ndarray:
    """This frame's :data:`~comet_tracker.track.state_model.STATE_FEATURES` for the reported ``box`` in
    frame ``img``, from the classifier's ``loc`` and ``flag`` and Algorithm 2's result ``refined``
    (None when it did not run)."""
    s = float(loc.score) if math.isfinite(loc.score) else 0.0
    iou = predicted_iou(refined.score) if refined is not None and refined.box is not None else None
    return state_features(
        st.state_evidence, score=s, second_score=float(loc.second_score), flag=flag, predicted_iou=iou,
        lost_frames=lost_frames, jump_px=jump_px, box=box, predicted_box=predicted_box,
        image_wh=st.image_wh, redetected=redetected,
        appearance=patch_correlation(grey_patch(img, box), st.state_evidence.first_patch),
    )


def calibrated_state(cfg: TrackerConfig, features: np.ndarray, was_lost: bool = False) -> tuple[float, str]:
    """The calibrated score (the model's probability that the box is on the target) and state
    (``lost`` / ``uncertain`` / ``tracked`` by ``state_lost_below`` and ``state_tracked_above``; after a
    ``lost`` frame (``was_lost``), ``lost`` until the score reaches ``state_regain_above``)."""
    score = state_probability(cfg.state_weights, features)
    return score, held_state(score, was_lost, cfg.state_lost_below, cfg.state_tracked_above, cfg.state_regain_above)
