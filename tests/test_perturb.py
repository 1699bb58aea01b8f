"""``eval --perturb``: each perturbation's geometry, exactly, on sequences whose content is known."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.data.sequence import Sequence
from comet_tracker.eval import perturb as pt
from comet_tracker.eval.perturb import Perturbation, parse_perturbations, perturb_sequence, perturbation_label

H, W = 120, 160


def _frames(n: int, boxes: np.ndarray) -> Sequence:
    """Noise background with a white square at each box (generated in memory)."""
    bg = np.random.default_rng(5).integers(0, 90, (H, W, 3), dtype=np.uint8)

    def load(i: int) -> np.ndarray:
        img = bg.copy()
        x, y, w, h = (int(v) for v in boxes[i])
        img[y:y + h, x:x + w] = 255
        return img

    return Sequence(name="sq", frames=[], boxes=boxes, loader=load, num_frames=n)


def _square_seq(n: int = 40) -> Sequence:
    boxes = np.array([[60 + (i % 5), 50, 10, 10] for i in range(n)], dtype=np.float64)
    return _frames(n, boxes)


def _white_centroid(img: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero((img > 250).all(axis=2))
    return np.array([xs.mean() + 0.5, ys.mean() + 0.5])


def test_parse_orders_validates_and_labels():
    ps = parse_perturbations(["occlusion=20", "camera_shake=30"])
    assert [p.kind for p in ps] == ["camera_shake", "occlusion"]
    assert perturbation_label(ps) == "camera_shake=30+occlusion=20"
    for bad, msg in (("shake=3", "unknown kind"), ("occlusion", "KIND=VALUE"), ("occlusion=2.5", "whole number"),
                     ("camera_shake=-1", ">= 0"), ("frame_drop=x", "a number")):
        with pytest.raises(ValueError, match=msg):
            parse_perturbations([bad])
    with pytest.raises(ValueError, match="twice"):
        parse_perturbations(["occlusion=2", "occlusion=3"])
    # the library's messages name no command-line flag; a caller may pass how it names the argument
    with pytest.raises(ValueError, match=r"^perturbation: unknown kind 'shake'"):
        parse_perturbations(["shake=3"])
    with pytest.raises(ValueError, match=r"^--perturb occlusion: expected a whole number"):
        parse_perturbations(["occlusion=2.5"], label="--perturb")
    assert perturb_sequence(_square_seq(), []) is not None


def test_a_known_shift_moves_the_ground_truth_by_that_shift(monkeypatch):
    seq = _square_seq(12)
    shifts = np.array([[3.0 * i - 10, 7.0 - 2 * i] for i in range(12)])
    shifts[0] = 0.0

    def pure_translation(p, s, size):
        return np.stack([np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]]) for dx, dy in shifts])

    monkeypatch.setattr(pt, "_shake_matrices", pure_translation)
    out = perturb_sequence(seq, [Perturbation("camera_shake", 30)])
    np.testing.assert_allclose(out.boxes[:, :2], seq.boxes[:, :2] + shifts, atol=1e-12)
    np.testing.assert_allclose(out.boxes[:, 2:], seq.boxes[:, 2:], atol=1e-12)
    for i in (1, 5, 11):  # the pixels moved with the box: the white square is where the new box says
        c = _white_centroid(out.frame(i))
        np.testing.assert_allclose(c, out.boxes[i, :2] + out.boxes[i, 2:] / 2, atol=0.6)


def test_camera_shake_is_seeded_bounded_and_moves_pixels_with_the_box():
    seq = _square_seq(30)
    a = perturb_sequence(seq, [Perturbation("camera_shake", 30)])
    b = perturb_sequence(seq, [Perturbation("camera_shake", 30)])
    np.testing.assert_array_equal(a.boxes, b.boxes)  # deterministic
    centre = lambda bx: bx[:, :2] + bx[:, 2:] / 2  # noqa: E731
    move = np.abs(centre(a.boxes) - centre(seq.boxes))
    # translation <= 30 px, plus what the 1 degree / 2 % about the frame centre adds at this distance
    r = np.hypot(*(centre(seq.boxes) - [W / 2, H / 2]).T).max()
    assert move.max() <= 30 + r * (np.radians(1.0) + 0.02) + 1e-9 and move.max() > 5
    zoom = a.boxes[:, 2] / seq.boxes[:, 2]
    assert np.all(np.abs(zoom - 1) <= 0.02 + 1e-12) and np.allclose(a.boxes[:, 3] / seq.boxes[:, 3], zoom)
    for i in (3, 17, 29):
        np.testing.assert_allclose(_white_centroid(a.frame(i)), centre(a.boxes)[i], atol=0.8)
    assert a.visible.all() and a.digest() != seq.digest()


def test_occlusion_covers_the_target_with_same_frame_texture_and_marks_absent():
    seq = _square_seq(40)
    out = perturb_sequence(seq, [Perturbation("occlusion", 20)])
    start, stop = out.extra["perturbed_frames"]["occlusion"]
    assert stop - start == 20 and start >= 1
    assert not out.visible[start:stop].any() and out.visible[:start].all() and out.visible[stop:].all()
    np.testing.assert_array_equal(out.boxes, seq.boxes)  # the truth is kept
    for i in range(len(seq)):
        img, orig = out.frame(i), seq.frame(i)
        x, y, w, h = (int(v) for v in seq.boxes[i])
        target = img[y:y + h, x:x + w]
        if start <= i < stop:
            assert not (target > 250).all(axis=2).any()  # no target pixel left
            assert target.std() > 5  # texture of the same frame, not a flat fill
        else:
            np.testing.assert_array_equal(img, orig)


def test_out_of_view_pans_the_target_out_for_exactly_n_frames():
    seq = _square_seq(60)
    out = perturb_sequence(seq, [Perturbation("out_of_view", 15)])
    start, stop = out.extra["perturbed_frames"]["out_of_view"]
    assert stop - start == 15
    b = out.boxes
    outside = (b[:, 0] >= W) | (b[:, 1] >= H) | (b[:, 0] + b[:, 2] <= 0) | (b[:, 1] + b[:, 3] <= 0)
    np.testing.assert_array_equal(np.flatnonzero(outside), np.arange(start, stop))
    np.testing.assert_array_equal(out.visible, ~outside)
    for i in range(start, stop):
        assert not (out.frame(i) > 250).all(axis=2).any()  # the target is not in the picture
    ramp = start - pt.PAN_RAMP  # the pan slides: frames before the ramp are untouched
    np.testing.assert_array_equal(out.boxes[:ramp], seq.boxes[:ramp])
    np.testing.assert_array_equal(out.frame(0), seq.frame(0))
    for i in (start - 2, stop + 1):  # on the ramps the target is visible where its box says
        np.testing.assert_allclose(_white_centroid(out.frame(i)), b[i, :2] + b[i, 2:] / 2, atol=0.6)
    with pytest.raises(ValueError, match="too few"):
        perturb_sequence(_square_seq(20), [Perturbation("out_of_view", 15)])


def test_frame_drop_keeps_every_kth_frame():
    seq = _square_seq(23)
    out = perturb_sequence(seq, [Perturbation("frame_drop", 4)])
    assert len(out) == 6
    np.testing.assert_array_equal(out.boxes, seq.boxes[::4])
    for j in range(6):
        np.testing.assert_array_equal(out.frame(j), seq.frame(4 * j))
