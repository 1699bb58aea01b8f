"""Camera-motion compensation: the estimator's geometry, its refusals, and the tracker using it."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.track.camera_motion import CameraMotionEstimator, apply_motion

H, W = 360, 640


def _scene(seed: int = 0) -> np.ndarray:
    """A textured aerial-like scene (blurred noise at two scales), larger than the frames cut from it."""
    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((60, 100, 3)).astype(np.float32), (2 * W, 2 * H), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.random((2 * H, 2 * W, 3)).astype(np.float32), (0, 0), 1.5)
    return ((0.6 * coarse + 0.4 * fine) * 255).clip(0, 255).astype(np.uint8)


def _view(scene: np.ndarray, m: np.ndarray) -> np.ndarray:
    return cv2.warpAffine(scene, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _sim(tx: float, ty: float, deg: float = 0.0, zoom: float = 1.0) -> np.ndarray:
    a = np.radians(deg)
    c, s = zoom * np.cos(a), zoom * np.sin(a)
    return np.array([[c, -s, tx], [s, c, ty]])


def _then(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``b o a`` for 2x3 matrices."""
    return (np.vstack([b, [0, 0, 1]]) @ np.vstack([a, [0, 0, 1]]))[:2]


@pytest.mark.parametrize("motion", [(17.0, -9.0, 0.0, 1.0), (-24.0, 13.0, 0.8, 1.015), (3.0, 2.0, -0.5, 0.99)])
def test_estimates_a_known_similarity_to_a_fraction_of_a_pixel(motion):
    scene = _scene()
    a = _sim(-W / 2, -H / 2)
    prev = _view(scene, a)
    step = _sim(*motion)
    # the camera moves: the current view is the previous one moved by ``step`` about the frame centre
    centre = _then(_sim(W / 2, H / 2), _then(step, _sim(-W / 2, -H / 2)))
    cur = _view(scene, _then(centre, a))
    est = CameraMotionEstimator()
    est.reset(prev)
    m = est.estimate(cur, np.array([300.0, 170.0, 12.0, 10.0]))
    assert m is not None and m.inliers >= 12
    pts = np.array([[100.0, 80.0], [320.0, 180.0], [560.0, 300.0]])
    np.testing.assert_allclose(apply_motion(m.matrix, pts), apply_motion(centre, pts), atol=0.5)


def test_corners_are_carried_between_frames_and_stay_accurate(monkeypatch):
    """The last estimate's inliers are the next frame's corners (no new detection while enough of
    them remain), never inside the target's box, and the chained estimates stay exact."""
    scene = _scene(3)
    calls = []
    real_gftt = cv2.goodFeaturesToTrack
    monkeypatch.setattr(cv2, "goodFeaturesToTrack", lambda *a, **k: calls.append(1) or real_gftt(*a, **k))
    est = CameraMotionEstimator()
    pose = _sim(-W / 2, -H / 2)
    est.reset(_view(scene, pose))
    box = np.array([300.0, 170.0, 30.0, 24.0])
    for k in range(6):
        step = _sim(6.0 + k, -4.0)
        pose = _then(step, pose)
        m = est.estimate(_view(scene, pose), box)
        assert m is not None
        np.testing.assert_allclose(m.translation, step[:, 2], atol=0.3)
        pts = est._points / est._scale  # carried corners, full-resolution pixels
        cx, cy = box[:2] + box[2:] / 2
        half = box[2:] * est.target_margin / 2
        assert len(pts) >= est.max_corners // 2
        assert not np.any((np.abs(pts[:, 0] - cx) < half[0] - 6) & (np.abs(pts[:, 1] - cy) < half[1] - 6))
    assert len(calls) == 1  # detected once, on the first pair
    est.reset(_view(scene, pose))  # a new sequence starts from fresh corners
    est.estimate(_view(scene, _then(_sim(3.0, 3.0), pose)), box)
    assert len(calls) == 2


def test_the_target_does_not_pull_the_estimate_and_flat_frames_are_refused():
    scene = _scene(1)
    prev = _view(scene, _sim(-100, -50))
    cur = prev.copy()
    # only the target moves (a textured 40x40 patch jumps 15 px): the camera did not
    patch = _scene(2)[:40, :40]
    prev[150:190, 300:340] = patch
    cur[150:190, 315:355] = patch
    est = CameraMotionEstimator()
    est.reset(prev)
    m = est.estimate(cur, np.array([300.0, 150.0, 40.0, 40.0]))
    assert m is not None
    np.testing.assert_allclose(m.translation, [0.0, 0.0], atol=0.3)
    flat = np.full((H, W, 3), 128, np.uint8)
    est.reset(flat)
    assert est.estimate(flat.copy()) is None  # no corners: no compensation, never a guess
    est.reset(prev)
    assert est.estimate(np.zeros((H // 2, W // 2, 3), np.uint8)) is None  # another frame size


def test_the_tracker_follows_a_still_target_through_large_camera_jumps():
    """A target still in the scene; the camera jumps up to 90 px between frames. Compensated, the tracker
    stays on it; the paper's tracker (no compensation) is measured beside it on the same frames."""
    from comet_tracker.models.backbones import build_backbone
    from comet_tracker.track.tracker import Tracker, TrackerConfig

    torch.manual_seed(0)
    scene = _scene(3)
    target = np.zeros((14, 14, 3), np.uint8)
    target[2:12, 2:12] = (250, 40, 40)
    scene[H - 7:H + 7, W - 7:W + 7] = target  # at the scene's centre
    rng = np.random.default_rng(4)
    offsets = rng.uniform(-45, 45, size=(25, 2))  # a shake: jumps of up to 90 px between frames
    offsets[0] = 0.0
    frames = [_view(scene, _sim(-W / 2 + dx, -H / 2 + dy)) for dx, dy in offsets]
    truth = np.array([[W / 2 - 7 + dx, H / 2 - 7 + dy] for dx, dy in offsets]) + 7.0  # centres
    backbone = build_backbone("efficientnet_lite0")
    errors = {}
    for on in (True, False):
        cfg = TrackerConfig(use_iou_net=False, camera_motion_compensation=on, seed=0)
        t = Tracker(backbone, None, cfg)
        t.initialize(frames[0], [truth[0, 0] - 7, truth[0, 1] - 7, 14, 14])
        err = []
        for i in range(1, len(frames)):
            b = t.track(frames[i]).box
            err.append(np.hypot(*(b[:2] + b[2:] / 2 - truth[i])))
            if on:
                assert t.camera_motion is not None  # every frame of this textured scene is estimated
        errors[on] = np.asarray(err)
    assert np.median(errors[True]) < 3.0 and np.mean(errors[True] < 10) >= 0.95, errors[True]
    print({k: np.round(v, 1).tolist() for k, v in errors.items()})
    assert np.mean(errors[True]) < np.mean(errors[False])


def _hide_and_move_clip(n: int = 45, lookalike: bool = False):
    """A textured target tracked for 10 frames, hidden for 20, then back 380 px away (beyond any
    local search). With ``lookalike`` it never comes back; a same-coloured patch with another
    texture appears there instead."""
    scene = _scene(3)
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 255, (14, 14, 3), dtype=np.uint8)
    tex[3:11, 3:11] = (250, 40, 40)
    other = rng.integers(0, 255, (14, 14, 3), dtype=np.uint8)
    other[3:11, 3:11] = (250, 40, 40)
    base = _view(scene, _sim(-W / 2, -H / 2))
    frames, where = [], []
    for i in range(n):
        f = base.copy()
        p = (100 + 2 * i, 100) if i < 10 else (None if i < 30 else (480 + (i - 30), 250))
        if p is not None:
            f[p[1]:p[1] + 14, p[0]:p[0] + 14] = other if (lookalike and i >= 30) else tex
        frames.append(f)
        where.append(None if (p is None or (lookalike and i >= 30)) else p)
    return frames, where


def _run(frames, seed=0, **cfg):
    """The shipped model: its IoU head confirms re-detections (the classifier alone cannot tell a
    look-alike from the target as well)."""
    from comet_tracker import load_tracker

    t = load_tracker("comet-lite0", seed=seed, **cfg)
    t.initialize(frames[0], [100, 100, 14, 14])
    return [t.track(f) for f in frames[1:]]


def test_redetection_reacquires_a_target_that_reappears_far_away():
    frames, where = _hide_and_move_clip()
    outs = {on: _run(frames, redetection=on) for on in (False, True)}
    for on, out in outs.items():
        assert all(o.state == "lost" for o in out[14:28]), [o.state for o in out]  # hidden: lost either way
    found = [i + 1 for i, o in enumerate(outs[True]) if where[i + 1] is not None and i + 1 >= 30
             and np.hypot(*(o.box[:2] - where[i + 1])) < 5]
    assert found and found[0] <= 32  # re-acquired within two frames of its return
    # the shipped calibrated state: unsure on the jump itself, sure again once the target is followed
    jump = outs[True][found[0] - 1]
    assert jump.state != "tracked" and jump.score > max(o.score for o in outs[True][14:28])
    assert all(o.state == "tracked" for o in outs[True][found[0]:])
    assert all(np.hypot(*(o.box[:2] - where[i + 31])) < 5 for i, o in enumerate(outs[True][30:]))
    # the paper's local search never finds it again
    assert all(np.hypot(*(o.box[:2] - where[i + 31])) > 100 for i, o in enumerate(outs[False][30:]))
    # the appearance check lets the target itself through: it is its own template
    checked = _run(frames, redetection=True, redetect_min_agreement=0.25)
    assert any(np.hypot(*(o.box[:2] - where[i + 31])) < 5 for i, o in enumerate(checked[30:32]))


def test_a_growing_reach_takes_a_far_return_only_once_the_search_has_grown_to_it():
    """redetect_reach_growth: the same return 380 px away (27 target sizes; the search region is about
    47 px). Growing by half a search region per lost frame, the search covers it when the target comes
    back after 20 lost frames and finds it as fast as a whole-frame search; growing by a twentieth, it
    covers at most 2.75 regions (130 px) by the clip's end, so the tracker never jumps there."""
    frames, where = _hide_and_move_clip()

    def found(out):
        return [i + 1 for i, o in enumerate(out) if where[i + 1] is not None and i + 1 >= 30
                and np.hypot(*(o.box[:2] - where[i + 1])) < 5]

    fast = found(_run(frames, redetection=True, redetect_reach_growth=0.5))
    assert fast and fast[0] <= 32
    slow = _run(frames, redetection=True, redetect_reach_growth=0.05)
    assert not found(slow)
    assert all(np.hypot(*(o.box[:2] - [100 + 2 * 9, 100])) < 140 for o in slow[9:])  # it stays near where it was lost


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_the_appearance_check_keeps_redetection_off_a_same_coloured_lookalike(seed):
    """The look-alike has the target's red centre and another texture: the classifier scores it like
    the target (0.86) and the head predicts a good box on it, so without ``redetect_min_agreement``
    whether re-detection takes it depends on the coarse template search proposing it (it does in 4
    of 6 seeds, with this release's default and the previous one alike). With the check it never does."""
    frames, _ = _hide_and_move_clip(lookalike=True)
    out = _run(frames, seed=seed, redetection=True, redetect_min_agreement=0.25)
    assert all(o.state == "lost" for o in out[29:]), [(o.state, o.score) for o in out[29:]]
    assert all(np.hypot(*(o.box[:2] - [480, 250])) > 100 for o in out[29:])


def _pan_clip(lookalike: bool):
    """A still target in a textured scene; the view pans it out of the left edge (20 px/frame), holds,
    and pans back. With ``lookalike`` a copy of the target sits in the scene where the view's left
    edge is while the target is out of view."""
    scene = _scene(5)
    target = np.zeros((14, 14, 3), np.uint8)
    target[2:12, 2:12] = (250, 40, 40)
    scene[H - 7:H + 7, W - 7:W + 7] = target  # at the scene's centre
    if lookalike:
        scene[H - 7:H + 7, W + 360 - 7:W + 360 + 7] = target
    pan = [0.0] + [-20.0 * k for k in range(1, 20)] + [-380.0] * 8 + [-380.0 + 20.0 * k for k in range(1, 20)]
    frames = [_view(scene, _sim(-W / 2 + dx, -H / 2)) for dx in pan]
    centres = np.array([[W / 2 + dx, H / 2] for dx in pan])
    return frames, centres


@pytest.mark.parametrize("lookalike", [False, True])
def test_a_target_panned_out_of_view_is_lost_until_the_view_returns(lookalike):
    from comet_tracker.models.backbones import build_backbone
    from comet_tracker.track.tracker import Tracker, TrackerConfig

    torch.manual_seed(0)
    frames, centres = _pan_clip(lookalike)
    backbone = build_backbone("efficientnet_lite0")
    t = Tracker(backbone, None, TrackerConfig(use_iou_net=False, camera_motion_compensation=True,
                                              out_of_view_veto=True, redetection=True, seed=0))
    t.initialize(frames[0], [centres[0, 0] - 7, centres[0, 1] - 7, 14, 14])
    wholly_out = (centres[:, 0] + 7 < 0)
    for i in range(1, len(frames)):
        out = t.track(frames[i])
        c = out.box[:2] + out.box[2:] / 2
        if wholly_out[i]:
            assert out.state == "lost", (i, out)
            if lookalike:  # never on the copy that stays in view
                assert np.hypot(*(c - (centres[i] + [360, 0]))) > 20, (i, c)
        elif i >= 2 and not wholly_out[i - 2] and not wholly_out[i - 1]:
            assert np.hypot(*(c - centres[i])) < 5 or centres[i, 0] < 7, (i, c, centres[i])
    # back in view at the end of the pan: found again where it is
    assert np.hypot(*(c - centres[-1])) < 5 and out.state != "lost"


def test_a_pan_that_leaves_few_corners_in_view_is_still_measured(shared_data):
    """``out_of_view`` on a real drone video: in one frame the view slides 217 px, so most of the last
    frame's corners leave the new view (and a black border fills it), too few for the flow to confirm
    a motion; the sharp phase-correlation peak still gives the translation, within a few pixels."""
    from comet_tracker.data import load_dataset
    from comet_tracker.eval.perturb import parse_perturbations, perturb_sequence

    seq = load_dataset("folder", shared_data / "real", sequences="uav123_truck2")[0]
    ps = perturb_sequence(seq, parse_perturbations(["out_of_view=20"]))
    est = CameraMotionEstimator()
    est.reset(ps.frame(17))
    shifts = []
    for i in range(18, 25):
        m = est.estimate(ps.frame(i), ps.boxes[i - 1])
        assert m is not None, i
        shifts.append(m.translation)
    # the perturbation's own pan (vertical) plus the drone's drift of about -8 px/frame in x
    jump = shifts[23 - 18]
    assert abs(jump[1] - 217.0) < 4.0 and abs(jump[0] + 8.0) < 4.0, shifts


def _followed_target_clip():
    """A camera that follows a target moving 8 px/frame through the scene (it stays at x = 200 in
    the view while the ground flows by); from frame 12 the view also slides down 25 px/frame, so the
    target leaves through the bottom edge (wholly out in frames 19-27), holds, and slides back by
    frame 36. Returns the frames and the target's view centres."""
    scene = _scene(7)
    target = np.zeros((14, 14, 3), np.uint8)
    target[2:12, 2:12] = (250, 40, 40)
    frames, centres = [], []
    for t in range(44):
        sx = 380 + 8 * t  # the target's centre in the scene (y = H)
        s = scene.copy()
        s[H - 7:H + 7, sx - 7:sx + 7] = target
        off = 0 if t < 12 else 25 * (t - 11) if t < 20 else 200 if t < 28 else max(0, 200 - 25 * (t - 27))
        frames.append(_view(s, _sim(200 - sx, -H / 2 + off)))
        centres.append((200.0, H / 2 + off))
    return frames, np.array(centres)


def test_out_of_view_motion_model_brings_back_a_target_the_camera_follows():
    """The out-of-view veto alone follows the ground, which a camera that follows its target leaves
    behind (8 px per lost frame here); ``lost_motion_model = "out_of_view"`` adds the target's velocity
    relative to the ground, measured while it was tracked, and finds it where it comes back. So does
    ``out_of_view_keeps_velocity`` under another model (``"adaptive"``, the presets')."""
    from comet_tracker.models.backbones import build_backbone
    from comet_tracker.track.tracker import Tracker, TrackerConfig

    frames, centres = _followed_target_clip()
    wholly_out = centres[:, 1] - 7 >= H
    backbone = build_backbone("efficientnet_lite0")
    errors = {}
    variants = {"none": {"lost_motion_model": "none"}, "out_of_view": {"lost_motion_model": "out_of_view"},
                "adaptive": {"lost_motion_model": "adaptive"},
                "keeps": {"lost_motion_model": "adaptive", "out_of_view_keeps_velocity": True}}
    for model, settings in variants.items():
        torch.manual_seed(0)
        t = Tracker(backbone, None, TrackerConfig(use_iou_net=False, camera_motion_compensation=True,
                                                  out_of_view_veto=True, seed=0, **settings))
        t.initialize(frames[0], [centres[0, 0] - 7, centres[0, 1] - 7, 14, 14])
        outs = [t.track(f) for f in frames[1:]]
        assert all(o.state == "lost" for o, out in zip(outs, wholly_out[1:]) if out), (model, [o.state for o in outs])
        errors[model] = [float(np.hypot(*(o.box[:2] + o.box[2:] / 2 - c))) for o, c in zip(outs, centres[1:])]
        assert max(errors[model][:10]) < 5, (model, errors[model][:10])  # followed before it leaves
    for model in ("out_of_view", "keeps"):
        assert max(errors[model][37:]) < 5, (model, errors[model])  # found where it comes back
    for model in ("none", "adaptive"):  # a vetoed loss follows the ground under both
        assert min(errors[model][37:]) > 50, (model, errors[model])  # left behind with the ground


def _flat_field_clip():
    """A target in a small textured patch on a flat field (water, sky, a canvas's plain surround): the
    view pans it out of the left edge at 20 px/frame, so the camera's motion carries it out of view
    while the patch still shows, then holds where only the flat field is in view (no corners: every
    motion estimate fails), and jumps back in one frame. Returns the frames and the target's view centres."""
    scene = np.full((2 * H, 2 * W, 3), 110, np.uint8)
    patch = _scene(11)[:200, :200]
    scene[H - 100:H + 100, W - 100:W + 100] = patch
    target = np.zeros((14, 14, 3), np.uint8)
    target[2:12, 2:12] = (250, 40, 40)
    scene[H - 7:H + 7, W - 7:W + 7] = target
    pan = [0.0] + [-20.0 * k for k in range(1, 23)] + [-440.0] * 10 + [0.0] * 15
    frames = [_view(scene, _sim(-W / 2 + dx, -H / 2)) for dx in pan]
    return frames, np.array([[W / 2 + dx, H / 2] for dx in pan])


@pytest.mark.parametrize("needs_motion", [False, True])
def test_the_out_of_view_veto_ends_when_the_camera_motion_cannot_be_measured(needs_motion):
    """Over the flat field the motion estimate fails, so the veto's prediction cannot follow the view's
    jump back. Held through the failed estimates (``out_of_view_veto_needs_motion = False``), the veto
    keeps the tracker blind for ``out_of_view_patience`` frames although the target is back in view;
    ending it there makes the loss an ordinary one, and re-detection finds the target on its return."""
    from comet_tracker.models.backbones import build_backbone
    from comet_tracker.track.tracker import Tracker, TrackerConfig

    torch.manual_seed(0)
    frames, centres = _flat_field_clip()
    est = CameraMotionEstimator()
    est.reset(frames[24])
    assert est.estimate(frames[25]) is None  # nothing in view to measure a motion on
    t = Tracker(build_backbone("efficientnet_lite0"), None, TrackerConfig(
        use_iou_net=False, camera_motion_compensation=True, out_of_view_veto=True, redetection=True, seed=0,
        out_of_view_veto_needs_motion=needs_motion))
    t.initialize(frames[0], [centres[0, 0] - 7, centres[0, 1] - 7, 14, 14])
    wholly_out = centres[:, 0] + 7 < 0
    outs = [t.track(f) for f in frames[1:]]
    for i, out in enumerate(outs, start=1):
        if wholly_out[i]:
            assert out.state == "lost", (i, out)  # never anything on the flat field
    errors = [float(np.hypot(*(o.box[:2] + o.box[2:] / 2 - c))) for o, c in zip(outs, centres[1:])]
    assert max(errors[:15]) < 5, errors[:15]  # followed before it leaves
    back = len(frames) - 15 - 1  # index in outs of the first frame back in view
    if needs_motion:
        assert min(errors[back:back + 3]) < 5, errors[back:]  # found again on its return
        assert errors[-1] < 5 and outs[-1].state != "lost"
    else:
        assert min(errors[back:]) > 100 and all(o.state == "lost" for o in outs[back:]), errors[back:]
