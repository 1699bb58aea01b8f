"""OpenCV peer trackers behind the initialize/track protocol, on a synthetic moving square."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.eval.peers import PEER_TRACKERS, _init_rect, create_peer, is_peer
from comet_tracker.geometry import box_iou, center_error


def moving_square(n: int = 40, width: int = 160, height: int = 120, seed: int = 0):
    """A textured 16x16 square moving (2, 1) px per frame over a noisy background (RGB uint8)."""
    rng = np.random.default_rng(seed)
    background = rng.integers(60, 120, (height, width, 3)).astype(np.uint8)
    texture = rng.integers(0, 255, (16, 16, 3)).astype(np.uint8)
    texture[4:12, 4:12] = (230, 40, 40)
    frames, boxes = [], []
    for i in range(n):
        x, y = 20 + 2 * i, 30 + i
        f = background.copy()
        f[y:y + 16, x:x + 16] = texture
        frames.append(f)
        boxes.append([x, y, 16, 16])
    return frames, np.asarray(boxes, dtype=np.float64)


def run(tracker, frames, gt):
    tracker.initialize(frames[0], gt[0])
    outs = [tracker.track(f) for f in frames[1:]]
    boxes = np.concatenate([gt[:1], np.stack([o.box for o in outs])])
    return boxes, outs


@pytest.mark.parametrize("name", ["csrt", "kcf"])
def test_correlation_filters_follow_the_square(name):
    frames, gt = moving_square()
    tracker = create_peer(name)
    boxes, outs = run(tracker, frames, gt)
    assert all(o.state in ("tracked", "uncertain", "lost") for o in outs)
    assert all(isinstance(o.score, float) for o in outs)
    assert np.mean(center_error(boxes, gt)) < 4.0
    assert box_iou(boxes[-1], gt[-1]) > 0.5  # still on it after moving 78 px
    assert sum(o.state == "lost" for o in outs) == 0


def test_csrt_is_deterministic():
    frames, gt = moving_square(n=15)
    a, _ = run(create_peer("csrt"), frames, gt)
    b, _ = run(create_peer("csrt"), frames, gt)
    np.testing.assert_array_equal(a, b)


def test_failure_is_reported_lost_with_last_box():
    frames, gt = moving_square(n=10)
    tracker = create_peer("csrt")
    boxes, outs = run(tracker, frames, gt)
    out = tracker.track(np.zeros((8, 8, 3), np.uint8))  # a frame CSRT cannot search in
    assert out.state == "lost" and out.score == 0.0
    np.testing.assert_array_equal(out.box, boxes[-1])
    out = tracker.track(frames[-1])  # and it still runs afterwards
    assert out.box.shape == (4,)


def test_grayscale_frames_are_accepted():
    frames, gt = moving_square(n=6)
    gray = [f[:, :, 0] for f in frames]
    boxes, _ = run(create_peer("kcf"), gray, gt)
    assert np.all(np.isfinite(boxes))


def test_init_rect_rounds_corners_and_stays_inside():
    assert _init_rect(np.array([10.0, 20.0, 16.0, 8.0]), 100, 100) == (10, 20, 16, 8)
    assert _init_rect(np.array([10.4, 20.6, 15.2, 7.9]), 100, 100) == (10, 21, 16, 8)  # y2 = 28.5 -> 29
    assert _init_rect(np.array([-5.0, 95.0, 20.0, 20.0]), 100, 100) == (0, 95, 15, 5)
    assert _init_rect(np.array([10.0, 10.0, 0.2, 0.2]), 100, 100) == (10, 10, 1, 1)


def test_names_and_model_errors(tmp_path):
    assert set(PEER_TRACKERS) == {"csrt", "kcf", "nano", "vit"} and is_peer("CSRT") and not is_peer("atom")
    with pytest.raises(ValueError, match="unknown OpenCV peer"):
        create_peer("goturn")
    with pytest.raises(ValueError, match="needs peer_models, a folder holding"):
        create_peer("nano")
    with pytest.raises(FileNotFoundError, match="object_tracking_vittrack_2023sep.onnx"):
        create_peer("vit", tmp_path)
    with pytest.raises(RuntimeError, match="before initialize"):
        create_peer("kcf").track(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match="box"):
        create_peer("kcf").initialize(np.zeros((10, 10, 3), np.uint8), [1, 1, 0, 5])


@pytest.mark.parametrize("name", ["nano", "vit"])
def test_dnn_peers_follow_the_square(name, peer_models):
    frames, gt = moving_square()
    tracker = create_peer(name, peer_models)
    boxes, outs = run(tracker, frames, gt)
    assert np.mean(box_iou(boxes, gt)) > 0.5
    assert np.mean(center_error(boxes, gt)) < 5.0
    assert all(0.0 <= o.score <= 1.0 for o in outs)
    cfg = tracker.config
    assert cfg["tracker"] == name and all(len(m["sha256"]) == 64 for m in cfg["models"].values())
