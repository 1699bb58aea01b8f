"""Where the target is expected from one frame to the next, beyond the classifier (docs/design.md §2.2 steps 2 and 8).

Two motions, both beyond the paper and both off in ``TrackerConfig``:

* the camera's (``camera_motion_compensation``): :func:`expected_target` moves the search centre, and a
  lost target's held box, with the frame-to-frame image motion that ``SequenceState.motion_estimator``
  measures, and tells whether that motion carried a tracked target wholly out of view
  (``out_of_view_veto``: the frame is then not_found, whatever the classifier says);
* the target's own (``lost_motion_model``; ``"adaptive"``: per loss, the ground's prediction or the
  image's, whichever missed less while tracked): :func:`motion_update` keeps a running velocity from
  tracked-to-tracked steps (relative to the background when the camera's motion is compensated:
  the step is measured from the compensated position) and, while the target is lost (or, with
  ``"out_of_view"``, only in a loss that began with the veto), moves the search region along it, beyond the frame
  edge too, while the reported box stays the last one found; ``out_of_view_keeps_velocity`` adds
  ``"out_of_view"``'s rule for vetoed losses to any model.

Both act on the tracker's :class:`~comet_tracker.track.sequence_state.SequenceState` and nothing else.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .boxes import clamp_position, clamp_to_image, output_box
from .camera_motion import CameraMotionEstimator, apply_motion
from .config import TrackerConfig
from .state_model import outside_share

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState

__all__ = ["camera_motion_estimator", "expected_target", "compensate_camera_motion", "extrapolates", "motion_update"]


def camera_motion_estimator(cfg: TrackerConfig, img: np.ndarray) -> "CameraMotionEstimator | None":
    """A sequence's camera-motion estimator, started on its first frame ``img`` (None without
    ``camera_motion_compensation``)."""
    if not cfg.camera_motion_compensation:
        return None
    estimator = CameraMotionEstimator(max_side=cfg.cmc_max_side, max_corners=cfg.cmc_max_corners,
                                      min_inliers=cfg.cmc_min_inliers)
    estimator.reset(img)
    return estimator


def _unclamped_centre(st: "SequenceState") -> np.ndarray:
    """Where the target is taken to be: a lost target's place beyond the frame edge (``virtual_pos``), else the search centre."""
    return st.virtual_pos if st.virtual_pos is not None else st.pos


def _move_search_centre(st: "SequenceState", centre: np.ndarray) -> None:
    """Put the search centre at ``centre``, clamped to the image's margins; a lost target whose
    ``centre`` lies beyond them keeps that unclamped place (``virtual_pos``), else it is cleared."""
    st.pos = clamp_position(st, centre)
    st.virtual_pos = centre if (st.lost_frames > 0 and not np.array_equal(centre, st.pos)) else None


def compensate_camera_motion(st: "SequenceState", img: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Move the search centre (and a lost target's held box) with the camera (config docstring).

    ``centre`` is where the target was (unclamped while it is lost); returns where the camera's
    motion carries it, unclamped (``centre`` itself when the motion is not trusted)."""
    prev_box = np.concatenate([st.pos - st.target_sz / 2.0, st.target_sz])
    est = st.motion_estimator.estimate(img, prev_box)
    st.camera_motion = est
    st.camera_shift = np.zeros(2)
    if est is None or st.loss_in_image:  # a loss the camera follows: the target stays in the image
        return centre
    # While the target is lost, its position may leave the frame (a pan): it is followed
    # unclamped, so that when the view comes back the search region comes back with it.
    moved = apply_motion(est.matrix, centre)
    st.camera_shift = moved - centre
    _move_search_centre(st, moved)
    if st.held_box is not None:
        c = apply_motion(est.matrix, st.held_box[:2] + st.held_box[2:] / 2.0)
        st.held_box = clamp_to_image(np.concatenate([c - st.held_box[2:] / 2.0, st.held_box[2:]]), *st.image_wh)
    return moved


def expected_target(st: "SequenceState", cfg: TrackerConfig, img: np.ndarray) -> tuple[np.ndarray, bool]:
    """Where the last box is expected in frame ``img``, moved with the camera (it may lie beyond the
    frame), and whether the out-of-view veto holds for this frame.

    The veto holds when the camera carried the last box wholly out of view: the target cannot be in
    this frame. Only from a tracked target, one lost for at most ``out_of_view_veto_grace`` frames
    or one already vetoed: a lost target's predicted position follows the background, which a camera
    that follows its target leaves behind. While it holds, the target's position is followed beyond
    the frame (``virtual_pos``); with ``out_of_view_veto_needs_motion`` a frame without a motion
    estimate ends it for the rest of the loss.
    """
    predicted_centre = _unclamped_centre(st).copy()
    if st.motion_estimator is not None:
        predicted_centre = compensate_camera_motion(st, img, predicted_centre)
    predicted_box = np.concatenate([predicted_centre - st.target_sz / 2.0, st.target_sz])
    # a vetoed target can no longer be followed once the camera's motion is unknown: the view may have
    # come back unseen, so the frame is an ordinary lost one again (out_of_view_veto_needs_motion)
    lapsed = cfg.out_of_view_veto_needs_motion and st.vetoing and st.camera_motion is None
    out_of_view = (cfg.out_of_view_veto and st.motion_estimator is not None
                   and outside_share(predicted_box, st.image_wh) >= 1.0
                   and not lapsed
                   # a loss the veto already had (and gave up) is not vetoed again
                   and (st.vetoing or (st.lost_frames <= cfg.out_of_view_veto_grace and not st.left_view)))
    st.vetoing = out_of_view
    if out_of_view:
        st.virtual_pos = predicted_centre.copy()
        st.left_view = True
    return predicted_box, out_of_view


def extrapolates(st: "SequenceState", cfg: TrackerConfig) -> bool:
    """Whether this lost frame moves the search region along the target's velocity (``lost_motion_model``):
    ``"constant_velocity"`` on any of the first ``max_extrapolation_frames`` lost frames (``"adaptive"``
    the same in a loss that keeps the target in the image: its image velocity),
    ``"out_of_view"`` (or any model with ``out_of_view_keeps_velocity``) on every lost frame of a loss
    that began with the out-of-view veto (the camera carried the tracked target out of the frame),
    until the target is found again."""
    if cfg.lost_motion_model == "constant_velocity" or (cfg.lost_motion_model == "adaptive" and st.loss_in_image):
        return st.lost_frames <= cfg.max_extrapolation_frames
    return _follows_ground_velocity(st, cfg)


def _follows_ground_velocity(st: "SequenceState", cfg: TrackerConfig) -> bool:
    """Whether this loss moves at the target's velocity over the ground on every lost frame: one that
    began with the out-of-view veto, under ``"out_of_view"`` or ``out_of_view_keeps_velocity``."""
    return st.left_view and (cfg.lost_motion_model == "out_of_view" or cfg.out_of_view_keeps_velocity)


def _start_loss_in_image(st: "SequenceState", cfg: TrackerConfig) -> None:
    """``lost_motion_model = "adaptive"``, the first lost frame: when the image's prediction (the target's
    own image velocity) missed the found target less than the ground's (the camera's motion alone),
    this loss keeps the search region (and so the held box) out of the camera's motion, starting with
    this frame's shift. The image's must miss less than ``adaptive_miss_ratio`` of the ground's miss."""
    if cfg.lost_motion_model != "adaptive" or st.vetoing or not st.image_miss < cfg.adaptive_miss_ratio * st.ground_miss:
        return
    st.loss_in_image = True
    _move_search_centre(st, _unclamped_centre(st) - st.camera_shift)


def _note_motion(st: "SequenceState", m: float, step: np.ndarray) -> None:
    """A tracked-to-tracked ``step`` (relative to the camera-moved position): the velocity over the
    ground, the image velocity, and how far each prediction missed (running means, weight ``m``): the
    ground's (the camera's motion alone) by the step, the image's by the step in the image less its velocity."""
    image_step = step + st.camera_shift
    st.ground_miss = (1.0 - m) * st.ground_miss + m * float(np.hypot(*step))
    st.image_miss = (1.0 - m) * st.image_miss + m * float(np.hypot(*(image_step - st.image_velocity)))
    st.velocity = (1.0 - m) * st.velocity + m * step
    st.image_velocity = (1.0 - m) * st.image_velocity + m * image_step


def motion_update(st: "SequenceState", cfg: TrackerConfig, flag: str, pos_before: np.ndarray) -> np.ndarray:
    """The box to report for this frame, given the classifier's ``flag`` and where the target was
    before this frame's move (``pos_before``); keeps the velocity and, while the target is lost, moves
    the search region along it (``lost_motion_model``) while the reported box stays the last one found."""
    if flag == "not_found":
        if st.held_box is None:
            _start_loss_in_image(st, cfg)
            st.held_box = output_box(st)
        st.lost_frames += 1
        if extrapolates(st, cfg):
            if st.loss_in_image or _follows_ground_velocity(st, cfg):
                # the target may be beyond the frame edge: its unclamped position is the one that moves
                _move_search_centre(st, _unclamped_centre(st) + (st.image_velocity if st.loss_in_image else st.velocity))
            else:
                st.pos = clamp_position(st, st.pos + st.velocity)
        return st.held_box.copy()
    if flag in ("normal", "hard_negative") and st.lost_frames == 0:
        # a re-detection jump after a loss is not motion, so only tracked-to-tracked steps count
        _note_motion(st, cfg.velocity_momentum, st.pos - pos_before)
    st.lost_frames = 0
    st.held_box = None
    st.left_view = False
    st.loss_in_image = False
    return output_box(st)
