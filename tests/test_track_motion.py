"""Occlusion handling: the search region follows the target's velocity while it is lost."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.config import ConfigError, replace
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.tracker import Tracker


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def occluded_pass(n: int = 34, hidden=range(10, 20), step: float = 6.0, seed: int = 3):
    """A textured 24x20 target crossing a 560x240 clip at ``step`` px/frame, invisible in ``hidden``
    frames (it keeps moving behind the "occluder"), and its ground-truth boxes."""
    rng = np.random.default_rng(seed)
    H, W = 240, 560
    noise = rng.random((H // 8, W // 8, 3)).astype(np.float32)
    bg = (cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC) * 80 + 70).clip(0, 255).astype(np.uint8)
    tex = (rng.random((20, 24, 3)) * 255).astype(np.uint8)
    frames, boxes = [], []
    for t in range(n):
        x, y = 60 + step * t, 110
        img = bg.copy()
        if t not in hidden:
            img[y : y + 20, int(x) : int(x) + 24] = tex
        frames.append(img)
        boxes.append((int(x), y, 24, 20))
    return frames, np.asarray(boxes, dtype=np.float64)


def run(lite0, model: str, frames, boxes):
    cfg = TrackerConfig(backbone_runtime="torch", use_iou_net=False, lost_motion_model=model, seed=0)
    cfg = replace(cfg, **{"augmentation.rotate": [10.0], "augmentation.blur": [[2.0, 2.0]], "augmentation.dropout_count": 2})
    tr = Tracker(lite0, None, cfg)
    tr.initialize(frames[0], boxes[0])
    outs = [tr.track(f) for f in frames[1:]]
    centres = np.array([o.box[:2] + o.box[2:] / 2 for o in outs])
    gt = boxes[1:, :2] + boxes[1:, 2:] / 2
    return outs, np.hypot(*(centres - gt).T)


def test_search_region_follows_the_velocity_through_an_occlusion(lite0):
    frames, boxes = occluded_pass()
    hidden = range(10, 20)
    for model in ("none", "constant_velocity"):
        outs, err = run(lite0, model, frames, boxes)
        states = [o.state for o in outs]
        # frames before the occlusion are tracked by both
        assert np.all(err[:8] < 12), (model, err[:8])
        lost = [i + 1 for i, s in enumerate(states) if s == "lost"]
        assert set(lost) & set(hidden), (model, states)
        # while lost, the reported box is the last one found (the contract), with either model
        for i in lost:  # frame i is outs[i - 1]
            if outs[i - 2].state == "lost":
                np.testing.assert_array_equal(outs[i - 1].box, outs[i - 2].box)
        if model == "none":
            # ATOM's behaviour: the region stays behind and the target, now 60+ px further on, is not found again
            assert np.all(err[-6:] > 40), err[-6:]
        else:
            # the region kept moving at ~6 px/frame, so the target is found again when it reappears
            assert np.all(err[-6:] < 12), err[-6:]
            assert states[-1] == "tracked"


def test_velocity_is_measured_on_tracked_frames_only(lite0):
    frames, boxes = occluded_pass(n=10, hidden=())
    cfg = TrackerConfig(backbone_runtime="torch", use_iou_net=False, lost_motion_model="constant_velocity",
                        velocity_momentum=0.5, seed=0)
    cfg = replace(cfg, **{"augmentation.rotate": [10.0], "augmentation.blur": [[2.0, 2.0]], "augmentation.dropout_count": 2})
    tr = Tracker(lite0, None, cfg)
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        tr.track(f)
    assert abs(tr.velocity[0] - 6.0) < 1.5 and abs(tr.velocity[1]) < 1.5, tr.velocity
    v = tr.velocity.copy()
    blank = np.full_like(frames[0], 128)
    pos = tr.pos.copy()
    out = tr.track(blank)
    assert out.state == "lost"
    np.testing.assert_allclose(tr.velocity, v)  # a lost frame does not change the velocity ...
    np.testing.assert_allclose(tr.pos, pos + v)  # ... and moves the search region by it
    tr.initialize(frames[0], boxes[0])
    np.testing.assert_array_equal(tr.velocity, 0.0)  # a new sequence starts at rest


def test_extrapolation_stops_after_max_frames(lite0):
    frames, boxes = occluded_pass(n=6, hidden=())
    cfg = TrackerConfig(backbone_runtime="torch", use_iou_net=False, lost_motion_model="constant_velocity",
                        max_extrapolation_frames=2, velocity_momentum=1.0, seed=0)
    cfg = replace(cfg, **{"augmentation.rotate": [10.0], "augmentation.blur": [[2.0, 2.0]], "augmentation.dropout_count": 2})
    tr = Tracker(lite0, None, cfg)
    tr.initialize(frames[0], boxes[0])
    for f in frames[1:]:
        tr.track(f)
    blank = np.full_like(frames[0], 128)
    positions = []
    for _ in range(5):
        assert tr.track(blank).state == "lost"
        positions.append(tr.pos.copy())
    moved = [not np.allclose(a, b) for a, b in zip(positions, positions[1:])]
    assert moved == [True, False, False, False]


def test_motion_config_is_checked():
    with pytest.raises(ConfigError, match="lost_motion_model"):
        TrackerConfig(lost_motion_model="kalman")
    with pytest.raises(ConfigError, match="velocity_momentum"):
        TrackerConfig(velocity_momentum=0.0)
    with pytest.raises(ConfigError, match="max_extrapolation_frames"):
        TrackerConfig(max_extrapolation_frames=-1)
    with pytest.raises(ConfigError, match="adaptive_miss_ratio"):
        TrackerConfig(adaptive_miss_ratio=0.0)
    with pytest.raises(ConfigError, match="adaptive_miss_ratio"):
        TrackerConfig(adaptive_miss_ratio=1.5)


def _lost_state(pos, velocity, virtual=None):
    from comet_tracker.track.sequence_state import SequenceState
    from comet_tracker.track.state_model import StateEvidence

    st = SequenceState(image_wh=(640, 360), gen=torch.Generator(), pos=np.asarray(pos, float),
                       target_sz=np.array([20.0, 10.0]), target_scale=1.0, base_target_sz=np.array([20.0, 10.0]),
                       crop_size=64, min_scale_factor=0.5, max_scale_factor=10.0,
                       state_evidence=StateEvidence(first_area=200.0))
    st.velocity = np.asarray(velocity, float)
    st.virtual_pos = None if virtual is None else np.asarray(virtual, float)
    return st


def test_out_of_view_model_moves_a_target_that_left_the_view_and_nothing_else():
    from comet_tracker.track.target_motion import motion_update

    cfg = TrackerConfig(lost_motion_model="out_of_view")
    # carried out of the frame's left edge (the veto set left_view and the unclamped position)
    st = _lost_state((-6.0, 100.0), (-20.0, 5.0), virtual=(-150.0, 100.0))
    st.left_view = st.vetoing = True
    motion_update(st, cfg, "not_found", st.pos.copy())
    np.testing.assert_allclose(st.virtual_pos, (-170.0, 105.0))  # beyond the edge, moved by the velocity
    np.testing.assert_allclose(st.pos, (-6.0, 105.0))  # the search centre is the clamped one
    # the view came back (veto over, position in view again): still lost, still moving
    st.vetoing, st.virtual_pos, st.pos = False, None, np.array([300.0, 100.0])
    motion_update(st, cfg, "not_found", st.pos.copy())
    np.testing.assert_allclose(st.pos, (280.0, 105.0))
    assert st.virtual_pos is None
    # found again: the next loss (an occlusion, no veto) leaves the search region where it was
    motion_update(st, cfg, "normal", st.pos.copy())
    assert not st.left_view
    motion_update(st, cfg, "not_found", st.pos.copy())
    np.testing.assert_allclose(st.pos, (280.0, 105.0))
    # constant_velocity moves an occluded target's region too
    occluded = _lost_state((300.0, 100.0), (-20.0, 5.0))
    motion_update(occluded, TrackerConfig(lost_motion_model="constant_velocity"), "not_found", occluded.pos.copy())
    np.testing.assert_allclose(occluded.pos, (280.0, 105.0))


class _Motion:
    """The camera-motion estimator's answers for :func:`expected_target`, one per frame (None: failed)."""

    def __init__(self, *shifts):
        from comet_tracker.track.camera_motion import MotionEstimate

        self._answers = [None if s is None else MotionEstimate(np.array([[1.0, 0.0, s[0]], [0.0, 1.0, s[1]]]), 20, 30)
                         for s in shifts]

    def estimate(self, image, box):
        return self._answers.pop(0)


def test_the_veto_starts_from_a_target_lost_for_at_most_the_grace_frames():
    """The camera carries the box wholly out of the left edge; a target lost for one frame (a sliver
    was left in view) is vetoed with ``out_of_view_veto_grace = 1``, not with 0, and a longer loss
    never is."""
    from comet_tracker.track.target_motion import expected_target

    img = np.zeros((360, 640, 3), np.uint8)
    for lost, grace, vetoed in [(0, 0, True), (1, 0, False), (1, 1, True), (2, 1, False)]:
        st = _lost_state((15.0, 100.0), (0.0, 0.0))
        st.lost_frames = lost
        st.motion_estimator = _Motion((-60.0, 0.0))
        cfg = TrackerConfig(camera_motion_compensation=True, out_of_view_veto=True, out_of_view_veto_grace=grace)
        box, out = expected_target(st, cfg, img)
        np.testing.assert_allclose(box[:2], (15.0 - 60.0 - 10.0, 95.0))  # moved with the camera, beyond the edge
        assert out is vetoed and st.vetoing is vetoed, (lost, grace)


@pytest.mark.parametrize("needs_motion", [False, True])
def test_a_failed_motion_estimate_ends_the_veto_only_when_the_veto_needs_motion(needs_motion):
    from comet_tracker.track.target_motion import expected_target

    img = np.zeros((360, 640, 3), np.uint8)
    st = _lost_state((15.0, 100.0), (0.0, 0.0))
    st.motion_estimator = _Motion((-60.0, 0.0), None, None)
    cfg = TrackerConfig(camera_motion_compensation=True, out_of_view_veto=True,
                        out_of_view_veto_needs_motion=needs_motion)
    assert expected_target(st, cfg, img)[1]  # carried out by a measured motion: vetoed
    st.lost_frames = 1
    box, out = expected_target(st, cfg, img)  # the estimate fails: the prediction stays where it was
    np.testing.assert_allclose(box[:2], (-55.0, 95.0))
    assert out is (not needs_motion)
    st.lost_frames = 2
    assert expected_target(st, cfg, img)[1] is (not needs_motion)  # once ended, a lost target is not vetoed again
    # nor within a grace that would still cover its lost frames
    st = _lost_state((15.0, 100.0), (0.0, 0.0))
    st.motion_estimator = _Motion((-60.0, 0.0), None, None)
    cfg = replace(cfg, out_of_view_veto_grace=5)
    assert expected_target(st, cfg, img)[1]
    st.lost_frames = 1
    assert expected_target(st, cfg, img)[1] is (not needs_motion)
    st.lost_frames = 2
    assert expected_target(st, cfg, img)[1] is (not needs_motion)
    with pytest.raises(ConfigError, match="out_of_view_veto_grace"):
        TrackerConfig(out_of_view_veto_grace=-1)


def _panning_follow(st, cfg, img, camera=(-20.0, 0.0), target=(4.0, 0.0), frames=8):
    """Tracked frames of a camera that pans to follow the target: the ground moves ``camera`` px per
    frame in the image, the target only ``target``."""
    from comet_tracker.track.target_motion import expected_target, motion_update

    st.motion_estimator = _Motion(*([camera] * frames))
    for _ in range(frames):
        centre = st.pos.copy()
        expected_target(st, cfg, img)  # the search centre moved with the camera
        pos_before = st.pos.copy()
        st.pos = centre + np.asarray(target)  # where the classifier finds the target
        motion_update(st, cfg, "normal", pos_before)


@pytest.mark.parametrize("follows", [True, False])
def test_the_adaptive_model_keeps_a_target_the_camera_follows_in_the_image(follows):
    """``lost_motion_model = "adaptive"``: after a camera that followed its target, a loss keeps the
    search region out of the camera's motion and moves it at the target's image velocity; after a
    target that moved with the ground (a plain pan), the region moves with the camera, as with "none"."""
    from comet_tracker.track.target_motion import expected_target, motion_update

    img = np.zeros((360, 640, 3), np.uint8)
    cfg = TrackerConfig(camera_motion_compensation=True, lost_motion_model="adaptive", velocity_momentum=0.5)
    st = _lost_state((400.0, 180.0), (0.0, 0.0))
    target = (4.0, 0.0) if follows else (-20.0, 0.0)
    _panning_follow(st, cfg, img, target=target)
    assert (st.image_miss < st.ground_miss) is follows
    np.testing.assert_allclose(st.image_velocity, target, rtol=0.01)  # a running mean from 0
    start, v = st.pos.copy(), st.image_velocity.copy()
    st.motion_estimator = _Motion((-20.0, 0.0), (-20.0, 0.0))
    for k in (1, 2):  # two lost frames
        expected_target(st, cfg, img)
        held = motion_update(st, cfg, "not_found", st.pos.copy())
        expected = start + k * (v if follows else np.array([-20.0, 0.0]))
        np.testing.assert_allclose(st.pos, expected, atol=0.01)
        np.testing.assert_allclose(held[:2] + held[2:] / 2, start + (0.0 if follows else k * np.array([-20.0, 0.0])), atol=0.01)
    assert st.loss_in_image is follows
    motion_update(st, cfg, "normal", st.pos.copy())  # found again: the next loss chooses anew
    assert not st.loss_in_image


@pytest.mark.parametrize("ratio", [1.0, 0.5])
def test_the_adaptive_model_takes_the_image_only_when_it_missed_far_less(ratio):
    """``adaptive_miss_ratio``: a target that the camera half follows, and that moves unevenly, leaves
    the two predictions missing by comparable amounts (image 4 px, ground 7 px a frame here).
    Whichever missed less (ratio 1) takes the image's; a ratio of 0.5 asks for more than that, so the
    loss keeps the ground's (the camera's motion, as ``"none"``)."""
    from comet_tracker.track.target_motion import expected_target, motion_update

    img = np.zeros((360, 640, 3), np.uint8)
    cfg = TrackerConfig(camera_motion_compensation=True, lost_motion_model="adaptive", velocity_momentum=0.5,
                        adaptive_miss_ratio=ratio)
    st = _lost_state((400.0, 180.0), (0.0, 0.0))
    # the ground moves -20 px a frame in the image, the target -17 or -11 px in turn: its steps over
    # the ground are 3 and 9 px (the ground's misses), and they differ from its image velocity by 4
    for k in range(12):
        st.motion_estimator = _Motion((-20.0, 0.0))
        centre = st.pos.copy()
        expected_target(st, cfg, img)
        pos_before = st.pos.copy()
        st.pos = centre + np.array([-14.0 + (3.0 if k % 2 else -3.0), 0.0])
        motion_update(st, cfg, "normal", pos_before)
    np.testing.assert_allclose((st.image_miss, st.ground_miss), (4.0, 7.0), atol=0.01)
    st.motion_estimator = _Motion((-20.0, 0.0))
    start = st.pos.copy()
    expected_target(st, cfg, img)
    motion_update(st, cfg, "not_found", st.pos.copy())
    assert st.loss_in_image is (ratio == 1.0)
    if ratio == 0.5:  # the ground's prediction: the region moved with the camera
        np.testing.assert_allclose(st.pos, start + np.array([-20.0, 0.0]), atol=0.01)
