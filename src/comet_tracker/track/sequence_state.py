"""Everything the tracker knows about the sequence it is tracking (``Tracker.state``).

:meth:`Tracker.initialize <comet_tracker.track.tracker.Tracker.initialize>` builds a new
:class:`SequenceState` from the first frame and box, and :meth:`~comet_tracker.track.tracker.Tracker.track`
updates it frame by frame; nothing else of a tracker changes while it tracks (its model, settings,
worker threads and timers are set when it is built). A second ``initialize`` replaces the state
as a whole, so no value of one sequence can leak into the next.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import torch
from torch import Tensor

from ..data.sequence import to_rgb
from ..geometry import CropTransform
from .camera_motion import CameraMotionEstimator, MotionEstimate
from .classifier import OnlineClassifier
from .colour_model import ColourModel
from .lookalikes import LastSeen
from .scale_filter import SizeFilter
from .state_model import StateEvidence

__all__ = ["SequenceState", "rgb_frame", "checked_frame"]


def rgb_frame(image: Any) -> np.ndarray:
    """``image`` as RGB uint8, or a ``ValueError`` saying what it is instead."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image: expected an RGB or grayscale uint8 numpy array, got {type(image).__name__}")
    return to_rgb(image, "image")


def checked_frame(image: Any, image_wh: tuple[int, int]) -> np.ndarray:
    """``image`` as RGB uint8 if it is ``image_wh`` (width, height) in size, else a ``ValueError``.
    A pure check: the sequence's frame size is set by ``initialize`` (``SequenceState.image_wh``)."""
    img = rgb_frame(image)
    size = (img.shape[1], img.shape[0])
    if size != tuple(image_wh):
        raise ValueError(
            f"image: frame size {size[0]}x{size[1]} differs from the first frame's "
            f"{image_wh[0]}x{image_wh[1]}; call initialize() again for a new sequence"
        )
    return img


@dataclass(eq=False)
class SequenceState:
    """One sequence's tracking state (docs/design.md §2). Image-pixel quantities are float64 arrays.

    Set at the first frame: the frame size, the random generator (seeded from ``TrackerConfig.seed``),
    the crop geometry (``crop_size``, ``base_target_sz`` and the scale bounds) and the first frame's
    look of the target; the classifier, its scoring filter and the head's modulation are added by
    the later stages of ``initialize``. Updated by every ``track`` call: the frame count, position,
    size and scale, the lost-target bookkeeping, the camera-motion estimate and the state evidence.
    """

    image_wh: tuple[int, int]  # the sequence's frame size (width, height)
    gen: torch.Generator  # every random draw of the sequence (augmentation, classifier, box jitter)
    pos: np.ndarray  # the target centre (x, y), image px
    target_sz: np.ndarray  # the target size (w, h), image px
    target_scale: float  # image px per crop px
    base_target_sz: np.ndarray  # the first frame's target size in crop px (target_sz / target_scale)
    crop_size: int  # the search crop's side, px
    min_scale_factor: float  # bounds of target_scale (Tracker._set_scale)
    max_scale_factor: float
    state_evidence: StateEvidence  # running statistics of the calibrated state model
    redetect_template: Optional[np.ndarray] = None  # the first frame's target, grey (redetection)
    motion_estimator: Optional[CameraMotionEstimator] = None  # camera_motion_compensation
    frame_num: int = 1  # frames seen, the first one included
    classifier: Optional[OnlineClassifier] = None  # ATOM's online classifier and its sample memory
    score_filter: Optional[Tensor] = None  # the filter this frame is scored with (filter_update_delay)
    modulation: Any = None  # the head's reference modulation (R = 1, the first frame)
    box_head: Any = None  # the closed-form refinement predictor for this modulation, or None (autograd)
    recent_template: Optional[np.ndarray] = None  # the latest confidently tracked look of the target
    colour_model: Optional[ColourModel] = None  # the target's colours (redetect_colour_tiles)
    camera_motion: Optional[MotionEstimate] = None  # the last frame's accepted camera-motion estimate
    virtual_pos: Optional[np.ndarray] = None  # a lost target's position beyond the frame edge
    state_features: Optional[np.ndarray] = None  # the last frame's STATE_FEATURES (None before frame 2)
    disbelieved: int = 0  # consecutive frames found by the classifier but called lost by the state model
    state_lost: bool = False  # the calibrated state reported lost on the last frame (state_regain_above)
    vetoing: bool = False  # the out-of-view veto holds (the target was carried out of view while tracked)
    left_view: bool = False  # this loss began with the veto (lost_motion_model 'out_of_view'); reset when found
    last_score: float = 1.0  # the last frame's classifier score
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # image px / frame (lost_motion_model)
    # lost_motion_model 'adaptive': the target's image velocity (camera included), how far each of the two
    # motion predictors missed the found target recently, this frame's camera shift of the search centre,
    # and whether the current loss keeps the target in the image (the camera follows it)
    image_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    ground_miss: float = 0.0
    image_miss: float = 0.0
    camera_shift: np.ndarray = field(default_factory=lambda: np.zeros(2))
    loss_in_image: bool = False
    lost_frames: int = 0  # consecutive frames the target has not been found
    held_box: Optional[np.ndarray] = None  # the box reported while the target is lost
    last_seen: Optional[LastSeen] = None  # the last confidently tracked frame (redetect_lookalike_check)
    scale_filter: Optional[SizeFilter] = None  # the online size estimate (scale_filter)
    typical_score: Optional[float] = None  # running mean of the peak score on normal frames (weak_peak_ratio)
    normal_frames: int = 0  # frames flagged normal so far (typical_score_warmup)
    candidate_log: Optional[list] = None  # re-detection appends each candidate clearing its floors (verifier fitting)

    def weak_below(self, ratio: float) -> Optional[float]:
        """``ratio`` times :attr:`typical_score`, the peak below which a frame is weak (None: ``ratio`` 0
        or no normal frame yet), for :meth:`OnlineClassifier.localize`'s ``weak_below``."""
        if ratio <= 0.0 or self.typical_score is None:
            return None
        return ratio * self.typical_score

    def note_score(self, flag: str, score: float, rate: float, warmup: int = 0) -> None:
        """Fold a frame's peak ``score`` into :attr:`typical_score` when the classifier found the target
        unambiguously (flag ``normal``), with weight ``rate``; the first such frame after ``warmup``
        normal ones starts it (just after the first frame the classifier, fitted on that frame alone,
        scores the target higher than it will later)."""
        if flag != "normal" or not np.isfinite(score):
            return
        self.normal_frames += 1
        if self.normal_frames <= warmup:
            return
        ts = self.typical_score
        self.typical_score = float(score) if ts is None else (1.0 - rate) * ts + rate * float(score)

    @property
    def search_side(self) -> float:
        """The search region's side in image px (``crop_size x target_scale``): the unit of every
        re-detection reach and ring."""
        return float(self.crop_size * self.target_scale)

    def search_transform(self) -> CropTransform:
        """This frame's search crop: centred on ``pos``, :attr:`search_side` image px, resized to ``crop_size``."""
        return CropTransform((float(self.pos[0]), float(self.pos[1])), self.search_side, int(self.crop_size))
