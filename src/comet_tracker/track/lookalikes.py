"""Look-alike rejection for re-detection (``redetect_lookalike_check``, beyond the paper;
docs/design.md §2.2 step 9).

Aerial video is full of objects that look like the target: the other white cars on a road, the other
riders in a skate park. When the target is hidden (under a bridge, behind a tree) re-detection searches
the frame, and the online classifier and the head often confirm one of those look-alikes with scores
as high as the target's own. What tells them apart is history: a look-alike was already there, as a
separate object, while the target was still being tracked; a target that re-appears was not.

So the tracker keeps the last frame in which it confidently tracked the target (:class:`LastSeen`: the
frame, the target's box then, and the camera's motion since, composed frame by frame from
``camera_motion_compensation``'s estimates; identity without it). Before re-detection jumps to a
candidate, :func:`was_there_before` maps the candidate's position back into that frame and scores a
search crop there with the classifier: if a target-like peak (at least ``redetect_lookalike_ratio``
of the candidate's own score, and at least ``redetect_min_score``) lies within
``redetect_lookalike_radius`` target sizes of that place, and outside the target's own box then
(doubled, so the target's peak is never taken for a look-alike), the candidate is an object that
existed beside the target: it is rejected. A refused look-alike is remembered (its place, moved with the
camera) until the target is confidently tracked again, so that the same object is refused on later
lost frames without a second look back, however far the camera has moved since the kept frame.

Cost: a copy of each confidently tracked frame (well under a millisecond at 1280x720) and one
backbone pass per candidate that is about to be accepted; nothing on frames where re-detection does
not find anything.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional

import numpy as np
import torch

from ..geometry import CropTransform, sample_crop
from .camera_motion import MotionEstimate, apply_motion
from .config import TrackerConfig

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState
    from .tracker import Tracker

__all__ = ["LastSeen", "compose_motion", "invert_motion", "first_sight", "follow_last_seen", "update_last_seen",
           "was_there_before"]

_IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def compose_motion(later: np.ndarray, earlier: np.ndarray) -> np.ndarray:
    """The 2x3 affine map ``x -> later(earlier(x))``."""
    return np.concatenate([later[:, :2] @ earlier[:, :2], apply_motion(later, earlier[:, 2])[:, None]], axis=1)


def invert_motion(matrix: np.ndarray) -> Optional[np.ndarray]:
    """The inverse of a 2x3 affine map, or None when it is singular or not finite."""
    if not np.all(np.isfinite(matrix)):
        return None
    A = matrix[:, :2]
    det = float(np.linalg.det(A))
    if abs(det) < 1e-9:
        return None
    Ai = np.linalg.inv(A)
    return np.concatenate([Ai, (-Ai @ matrix[:, 2])[:, None]], axis=1)


@dataclass(eq=False)
class LastSeen:
    """The last confidently tracked frame: its pixels, the target's centre, size and crop scale then,
    ``to_now``, the camera's motion from that frame to the current one (2x3 affine), and the places
    (current frame) of the look-alikes refused since."""

    image: Optional[np.ndarray] = None
    pos: np.ndarray = None  # type: ignore[assignment]
    target_sz: np.ndarray = None  # type: ignore[assignment]
    target_scale: float = 1.0
    to_now: np.ndarray = None  # type: ignore[assignment]
    refused: Optional[np.ndarray] = None  # (n, 2) image px, this frame

    def remember(self, img: np.ndarray, pos: np.ndarray, target_sz: np.ndarray, target_scale: float) -> None:
        """Keep ``img`` (copied into a buffer reused between frames: the caller may reuse its array) as
        the frame where the target was last seen, at ``pos`` with size ``target_sz``."""
        if self.image is None or self.image.shape != img.shape or self.image.dtype != img.dtype:
            self.image = np.empty_like(img)
        np.copyto(self.image, img)
        self.pos, self.target_sz = np.array(pos, dtype=np.float64), np.array(target_sz, dtype=np.float64)
        self.target_scale = float(target_scale)
        self.to_now = _IDENTITY.copy()
        self.refused = None

    def follow(self, motion: Optional[MotionEstimate]) -> None:
        """Compose this frame's camera motion (None: not measured or not trusted, taken as none)."""
        if self.image is not None and motion is not None:
            self.to_now = compose_motion(motion.matrix, self.to_now)
            if self.refused is not None:
                self.refused = apply_motion(motion.matrix, self.refused)

    def refuse(self, pos: np.ndarray, side: float) -> bool:
        """Whether ``pos`` is within ``side`` px of a look-alike refused before (its place then moves to
        ``pos``: the same object, moved)."""
        if self.refused is None:
            return False
        d = np.hypot(*(self.refused - pos).T)
        k = int(np.argmin(d))
        if d[k] > side:
            return False
        self.refused[k] = pos
        return True


def first_sight(cfg: TrackerConfig, img: np.ndarray, pos: np.ndarray, target_sz: np.ndarray,
                target_scale: float) -> Optional[LastSeen]:
    """The first frame as the last one seen, when ``redetection`` and ``redetect_lookalike_check`` are
    on (else None: nothing is kept)."""
    if not (cfg.redetection and cfg.redetect_lookalike_check):
        return None
    seen = LastSeen()
    seen.remember(img, pos, target_sz, target_scale)
    return seen


def follow_last_seen(st: "SequenceState") -> None:
    """Carry the kept frame's mapping on by this frame's camera motion (before re-detection looks back)."""
    if st.last_seen is not None:
        st.last_seen.follow(st.camera_motion)


def update_last_seen(st: "SequenceState", img: np.ndarray, confident: bool) -> None:
    """At the end of a frame, after :func:`follow_last_seen`: keep ``img`` as the last frame where the
    target was seen if it was ``confident``-ly tracked in it. The tracker's confidence is its final
    state (the calibrated one, with ``state_model = "calibrated"``), not the classifier's flag alone: a
    tracker that has drifted onto something else often keeps a confident flag while the state says
    ``lost``, and keeping those frames would make the target itself, when re-detection finds it, look
    like an object that stood beside the kept place, so it would be refused. For the same reason the
    tracker also asks, with the calibrated state, for a score of at least
    ``redetect_lookalike_min_state``: a tracker sliding onto the background is only just ``tracked``."""
    if st.last_seen is not None and confident:
        st.last_seen.remember(img, st.pos, st.target_sz, st.target_scale)


def was_there_before(tracker: "Tracker", pos: np.ndarray, score: float) -> bool:
    """Whether the re-detection candidate at ``pos`` (image px, this frame) with classifier ``score``
    was a separate target-like object in the last confidently tracked frame (module docstring)."""
    st, cfg = tracker.state, tracker.config
    seen = st.last_seen
    if seen is None or seen.image is None:
        return False
    pos = np.asarray(pos, dtype=np.float64)
    side = math.sqrt(float(np.prod(seen.target_sz)))
    if seen.refuse(pos, side):
        return True
    back = invert_motion(seen.to_now)
    if back is None:
        return False
    then = apply_motion(back, pos)
    T = CropTransform((float(then[0]), float(then[1])), float(st.crop_size * seen.target_scale), int(st.crop_size))
    clf = st.classifier
    with torch.no_grad():
        feats = tracker.backbone.features(tracker._to_tensor(sample_crop(seen.image, T)[None]))
        up, px = clf.upsample(clf.scores(clf.project(clf.prepare(feats[cfg.classifier_feature])), st.score_filter),
                              st.crop_size)
    dy, dx = clf.cell_displacements(up.shape)
    ox, oy = dx * (px * seen.target_scale), dy * (px * seen.target_scale)  # each cell from ``then``, image px
    near_place = np.hypot(ox, oy) <= cfg.redetect_lookalike_radius * side
    off_target = ((np.abs(then[0] + ox - seen.pos[0]) > seen.target_sz[0])
                  | (np.abs(then[1] + oy - seen.pos[1]) > seen.target_sz[1]))
    zone = near_place & off_target
    if not zone.any():
        return False
    bar = max(float(cfg.redetect_min_score), float(cfg.redetect_lookalike_ratio) * float(score))
    if float(up.detach().cpu().numpy()[zone].max()) < bar:
        return False
    seen.refused = pos[None].copy() if seen.refused is None else np.vstack([seen.refused, pos])
    return True
