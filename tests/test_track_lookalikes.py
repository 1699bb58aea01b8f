"""Re-detection's look-alike check (``redetect_lookalike_check``): the geometry of the kept frame's
camera mapping, and the shipped tracker refusing a look-alike that was in view beside the target
while still taking the target when it comes back."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.camera_motion import MotionEstimate, apply_motion
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.lookalikes import LastSeen, compose_motion, first_sight, invert_motion


def _affine(tx: float, ty: float, deg: float = 0.0, zoom: float = 1.0) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[zoom * np.cos(a), -zoom * np.sin(a), tx], [zoom * np.sin(a), zoom * np.cos(a), ty]])


def test_composed_and_inverted_motions_map_points_exactly():
    a, b = _affine(5.0, -3.0, 2.0, 1.02), _affine(-7.5, 11.0, -1.0, 0.97)
    pts = np.array([[0.0, 0.0], [640.0, 360.0], [123.4, 56.7]])
    np.testing.assert_allclose(apply_motion(compose_motion(b, a), pts), apply_motion(b, apply_motion(a, pts)), atol=1e-9)
    back = invert_motion(compose_motion(b, a))
    np.testing.assert_allclose(apply_motion(back, apply_motion(compose_motion(b, a), pts)), pts, atol=1e-9)
    assert invert_motion(np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0]])) is None  # singular
    assert invert_motion(np.full((2, 3), np.nan)) is None


def test_the_kept_frame_is_a_copy_and_follows_the_camera_until_the_next_confident_frame():
    img = np.zeros((40, 60, 3), np.uint8)
    seen = LastSeen()
    seen.remember(img, np.array([10.0, 20.0]), np.array([4.0, 6.0]), 0.5)
    img[:] = 255  # the caller reuses its buffer: the kept frame must not change
    assert seen.image.max() == 0
    steps = [_affine(3.0, 1.0), None, _affine(-1.0, 2.0, 1.0)]
    for m in steps:
        seen.follow(None if m is None else MotionEstimate(m, 20, 30))
    expected = compose_motion(steps[2], steps[0])  # an untrusted frame counts as no motion
    np.testing.assert_allclose(seen.to_now, expected)
    seen.remember(img, np.array([1.0, 2.0]), np.array([4.0, 6.0]), 0.5)
    np.testing.assert_array_equal(seen.to_now, np.eye(2, 3))
    assert seen.image.max() == 255 and seen.pos.tolist() == [1.0, 2.0]
    # kept only when re-detection and the check are both on
    assert first_sight(TrackerConfig(redetection=True), img, np.zeros(2), np.ones(2), 1.0) is None
    assert first_sight(TrackerConfig(redetection=True, redetect_lookalike_check=True), img, np.zeros(2), np.ones(2), 1.0)


@pytest.mark.parametrize("bad", [{"redetect_lookalike_ratio": 1.5}, {"redetect_lookalike_radius": 0.0},
                                 {"redetect_lookalike_radius": float("nan")}])
def test_lookalike_settings_are_checked(bad):
    with pytest.raises(ConfigError, match=next(iter(bad))):
        TrackerConfig(**bad)


def _clip(n: int = 45):
    """A framed, textured target tracked for 10 frames, hidden for 20, then back 380 px away; an identical
    copy of it stands still 200 px from where it was hidden, in view all the time."""
    rng = np.random.default_rng(0)
    base = (rng.random((360, 640, 3)) * 60 + 90).astype(np.uint8)
    tex = rng.integers(0, 255, (14, 14, 3), dtype=np.uint8)
    # a bright frame around a red core: the look must survive the coarse template search's
    # downscaling (a texture of pixel noise alone averages out there, and which noise peak wins
    # then depends on the CPU's SIMD rounding)
    tex[:3] = tex[-3:] = tex[:, :3] = tex[:, -3:] = 245
    tex[3:11, 3:11] = (250, 40, 40)
    frames, where = [], []
    for i in range(n):
        f = base.copy()
        f[200:214, 300:314] = tex  # the look-alike
        p = (100 + 2 * i, 100) if i < 10 else (None if i < 30 else (480 + (i - 30), 250))
        if p is not None:
            f[p[1]:p[1] + 14, p[0]:p[0] + 14] = tex
        frames.append(f)
        where.append(p)
    return frames, where


def test_a_lookalike_in_view_beside_the_target_is_refused_and_the_target_is_taken_back():
    from comet_tracker import load_tracker

    frames, where = _clip()
    boxes = {}
    for on in (False, True):
        t = load_tracker("comet-lite0", seed=0, redetect_lookalike_check=on)
        t.initialize(frames[0], [100, 100, 14, 14])
        boxes[on] = [np.asarray(t.track(f).box) for f in frames[1:]]

    def near(box, p):
        return np.hypot(*(box[:2] - np.asarray(p, float))) < 5

    # without the check, re-detection takes the copy while the target is hidden ...
    assert any(near(b, (300, 200)) for b in boxes[False][14:29])
    # ... with it, never: the copy was a separate object in the last frame the target was tracked in
    assert not any(near(b, (300, 200)) for b in boxes[True])
    # the target itself, which was nowhere near there, is taken back within two frames of its return
    back = [i + 1 for i in range(29, len(frames) - 1) if near(boxes[True][i], where[i + 1])]
    assert back and back[0] <= 32, back
    assert all(near(boxes[True][i], where[i + 1]) for i in range(back[0] - 1, len(frames) - 1))


def test_the_kept_frame_is_one_the_final_state_calls_tracked_not_only_the_classifier():
    """A tracker whose calibrated state says ``tracked`` keeps each frame it tracks confidently; with
    ``state_tracked_above`` out of reach the state is never ``tracked`` (the classifier's flag still is,
    as on a tracker drifted onto something else), so the first frame stays the kept one and only follows
    the camera."""
    from comet_tracker import load_tracker

    frames, where = _clip(8)
    kept = {}
    for above in (0.8, 0.9999):
        t = load_tracker("comet-lite0", seed=0, redetect_lookalike_check=True, state_tracked_above=above)
        assert t.config.state_model == "calibrated"
        t.initialize(frames[0], [100, 100, 14, 14])
        states = [t.track(f).state for f in frames[1:]]
        kept[above] = (states, t.state.last_seen.pos.copy())
    states, pos = kept[0.8]
    assert states[-1] == "tracked" and abs(pos[0] - (where[7][0] + 7)) < 3  # the last frame, at the target
    states, pos = kept[0.9999]
    assert "tracked" not in states and pos.tolist() == [107.0, 107.0]  # the first frame's centre


def test_a_kept_frame_needs_the_state_score_that_redetect_lookalike_min_state_asks_for():
    """``redetect_lookalike_min_state``: with the calibrated state, a tracked frame is kept only when its
    score (the probability that the box is on the target) reaches the value. Above every score, the
    first frame stays the kept one; the classifier's state has no such score, so the setting does
    not apply to it."""
    from comet_tracker import load_tracker

    frames, where = _clip(8)
    kept = {}
    for state_model, need in (("calibrated", 0.0), ("calibrated", 0.9999), ("classifier", 0.9999)):
        extra = {"state_model": "classifier"} if state_model == "classifier" else {}  # the zoo's is calibrated
        t = load_tracker("comet-lite0", seed=0, redetect_lookalike_check=True, redetect_lookalike_min_state=need, **extra)
        assert t.config.state_model == state_model
        t.initialize(frames[0], [100, 100, 14, 14])
        outs = [t.track(f) for f in frames[1:]]
        kept[state_model, need] = (outs, t.state.last_seen.pos.copy())
    outs, pos = kept["calibrated", 0.0]
    assert outs[-1].state == "tracked" and abs(pos[0] - (where[7][0] + 7)) < 3  # the last frame, at the target
    outs, pos = kept["calibrated", 0.9999]
    assert all(o.state != "tracked" or o.score < 0.9999 for o in outs)
    assert any(o.state == "tracked" for o in outs) and pos.tolist() == [107.0, 107.0]  # tracked, never sure enough
    outs, pos = kept["classifier", 0.9999]
    assert outs[-1].state == "tracked" and abs(pos[0] - (where[7][0] + 7)) < 3
    assert TrackerConfig().redetect_lookalike_min_state == 0.0
    with pytest.raises(ConfigError, match="redetect_lookalike_min_state"):
        TrackerConfig(redetect_lookalike_min_state=1.5)
