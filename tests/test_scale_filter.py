"""The online scale filter (``TrackerConfig.scale_filter``): it measures a zoom, blends as documented,
is validated, and reaches the tracker."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.scale_filter import BINS, CELL, ScaleFilter, SizeFilter, _features, _orientation_bins, fused_size

CENTRE = np.array([200.0, 200.0])


def _scene(zoom: float, w: float, h: float, seed: int = 0, stretch: float = 1.0) -> np.ndarray:
    """A textured ground with a two-coloured target at CENTRE, the whole view zoomed about it (and,
    with ``stretch``, its width times ``sqrt(stretch)`` and height divided by it: the ratio w/h
    times ``stretch`` at the same area)."""
    rng = np.random.default_rng(seed)
    bg = cv2.GaussianBlur((rng.random((400, 400, 3)) * 60 + 80).astype(np.uint8), (0, 0), 2)
    img = bg.copy()
    cx, cy = CENTRE
    cv2.rectangle(img, (int(cx - w / 2), int(cy - h / 2)), (int(cx + w / 2), int(cy + h / 2)), (230, 40, 40), -1)
    cv2.rectangle(img, (int(cx - w / 4), int(cy - h / 4)), (int(cx + w / 8), int(cy + h / 4)), (20, 20, 200), -1)
    m = cv2.getRotationMatrix2D((float(cx), float(cy)), 0.0, zoom)
    k = math.sqrt(stretch)
    m[0] *= k
    m[0, 2] += (1.0 - k) * cx
    m[1] /= k
    m[1, 2] += (1.0 - 1.0 / k) * cy
    return cv2.warpAffine(img, m, (400, 400), flags=cv2.INTER_LINEAR)


def _reference_features(patches: np.ndarray) -> np.ndarray:
    """The module docstring's features, one pixel at a time in float64 (what the vectorised code must equal)."""
    n, h, w = patches.shape
    rows = []
    for p in patches.astype(np.float64):
        hist = np.zeros((h // CELL, w // CELL, BINS))
        for y in range(h):
            for x in range(w):
                gx = p[y, x + 1] - p[y, x - 1] if 0 < x < w - 1 else 0.0
                gy = p[y + 1, x] - p[y - 1, x] if 0 < y < h - 1 else 0.0
                angle = math.atan2(gy, gx) % math.pi  # unsigned orientation
                hist[y // CELL, x // CELL, min(int(angle * BINS / math.pi), BINS - 1)] += math.hypot(gx, gy)
        hist = np.minimum(hist / (np.sqrt((hist ** 2).sum(axis=2, keepdims=True)) + 1e-3), 0.2)
        grey = p.reshape(h // CELL, CELL, w // CELL, CELL).mean(axis=(1, 3)) / 255.0 - 0.5
        rows.append(np.concatenate([hist.ravel(), grey.ravel()]))
    return np.array(rows)


def test_the_features_are_the_documented_cell_histograms_and_means():
    rng = np.random.default_rng(3)
    noise = rng.random((5, 12, 20)) * 255
    ramps = np.stack([np.add.outer(np.arange(12) * a, np.arange(20) * b) for a, b in
                      [(0, 7), (5, 0), (-3, 3), (4, -4), (0, -6)]])  # one orientation each, both signs
    for patches in (noise, np.round(noise), ramps + 100):
        got = _features(patches.astype(np.float32))
        assert got.shape == (5, (12 // CELL) * (20 // CELL) * (BINS + 1))
        np.testing.assert_allclose(got, _reference_features(patches.astype(np.float32)), atol=1e-5)


def test_orientation_bins_are_the_floor_modulo_bins_at_every_angle_and_at_the_ends():
    rng = np.random.default_rng(0)
    ends = np.float32([-math.pi, math.pi, 0.0, -0.0, np.nextafter(np.float32(-math.pi), np.float32(0))])
    steps = np.float32(np.arange(-BINS, BINS + 1) * math.pi / BINS)  # on every bin edge
    angle = np.concatenate([ends, steps, np.nextafter(steps, np.float32(9)), np.nextafter(steps, np.float32(-9)),
                            rng.uniform(-math.pi, math.pi, 10000).astype(np.float32)])
    angle = np.clip(angle, np.float32(-math.pi), np.float32(math.pi))
    expected = np.floor(angle * np.float32(BINS / math.pi)).astype(np.int64) % BINS
    np.testing.assert_array_equal(_orientation_bins(angle), expected)
    assert _orientation_bins(angle).min() >= 0 and _orientation_bins(angle).max() < BINS


def _at_offset(x: np.ndarray, offset: int) -> np.ndarray:
    """A copy of ``x`` starting ``offset`` bytes into a fresh buffer (another memory alignment)."""
    buf = np.empty(x.nbytes + 128, dtype=np.uint8)
    y = np.frombuffer(buf[offset:offset + x.nbytes].data, dtype=x.dtype).reshape(x.shape)
    y[...] = x
    return y


def test_the_features_have_the_same_bits_wherever_the_patches_lie_in_memory():
    """Bit-identical at every alignment (OpenCV's magnitude was not: its last bit followed the buffer's
    alignment, and through the filter the tracker's boxes differed between processes on the same input)."""
    rng = np.random.default_rng(5)
    patches = (rng.random((17, 16, 36)) * 255).astype(np.float32)
    want = _features(patches)
    for offset in (0, 4, 8, 12, 16, 20, 24, 28, 32, 36, 40, 44, 48, 52, 56, 60):
        keep = [np.empty(k) for k in range(1, 1 + offset // 4)]  # move the allocator's next blocks too
        np.testing.assert_array_equal(_features(_at_offset(patches, offset)), want, err_msg=f"offset {offset}")
        del keep


@pytest.mark.parametrize("w,h", [(20.0, 12.0), (60.0, 40.0)])
def test_the_filter_measures_a_zoom_of_the_view(w, h):
    size = np.array([w, h])
    sf = ScaleFilter()
    sf.initialize(_scene(1.0, w, h), CENTRE, size)
    assert sf.detect(_scene(1.0, w, h), CENTRE, size) == pytest.approx(1.0, abs=1e-6)
    for zoom in (0.9, 0.95, 1.05, 1.1):
        factor = sf.detect(_scene(zoom, w, h), CENTRE, size)
        ratio = math.log(factor) / math.log(zoom)  # 1: exact; one frame's reading falls a little short
        assert 0.4 < ratio < 1.3, (zoom, factor)
    # the estimate is relative to the size it is asked about: the same view at a size 5 % too small
    assert sf.detect(_scene(1.0, w, h), CENTRE, size / 1.05) == pytest.approx(1.05, abs=0.02)


@pytest.mark.parametrize("w,h", [(20.0, 12.0), (60.0, 40.0)])
def test_the_aspect_filter_measures_a_stretch_and_not_a_zoom(w, h):
    size = np.array([w, h])
    af = ScaleFilter(axis="aspect")
    af.initialize(_scene(1.0, w, h), CENTRE, size)
    assert af.detect(_scene(1.0, w, h), CENTRE, size) == pytest.approx(1.0, abs=1e-6)
    for stretch in (0.9, 1.1):
        factor = af.detect(_scene(1.0, w, h, stretch=stretch), CENTRE, size)
        ratio = math.log(factor) / math.log(stretch)
        assert 0.4 < ratio < 1.3, (stretch, factor)
    # a zoom changes the scale, not the ratio w/h: read at the scale filter's size, no aspect change
    both = SizeFilter(TrackerConfig(scale_filter="dsst", scale_filter_aspect_weight=0.5))
    both.initialize(_scene(1.0, w, h), CENTRE, size)
    scale, aspect = both.detect(_scene(1.08, w, h), CENTRE, size)
    assert 0.4 < math.log(scale) / math.log(1.08) < 1.3 and abs(math.log(aspect)) < 0.3 * math.log(1.08)
    # relative to the ratio asked about: the same view asked at a ratio 5 % too small
    asked = size * np.array([1.0 / math.sqrt(1.05), math.sqrt(1.05)])
    assert af.detect(_scene(1.0, w, h), CENTRE, asked) == pytest.approx(1.05, abs=0.02)


@pytest.mark.parametrize("axis", ["scale", "aspect"])
def test_the_filter_stays_finite_at_the_image_edge_and_for_tiny_boxes(axis):
    img = _scene(1.0, 20, 12)
    sf = ScaleFilter(axis=axis)
    sf.initialize(img, np.array([1.0, 1.0]), np.array([1.0, 1.0]))
    factor = sf.detect(img, np.array([-50.0, 399.0]), np.array([3.0, 2.0]))
    assert math.isfinite(factor) and 1 / 1.2 < factor < 1.2
    sf.update(img, np.array([398.0, 2.0]), np.array([2.0, 2.0]))
    assert np.array_equal(sf.size, [2.0, 2.0])


def test_fused_size_blends_log_scales_and_keeps_the_heads_aspect():
    previous, head = np.array([20.0, 10.0]), np.array([18.0, 12.0])
    assert np.allclose(fused_size(previous, head, 1.1, 0.0), head)
    full = fused_size(previous, head, 1.1, 1.0)
    assert math.sqrt(full.prod()) == pytest.approx(1.1 * math.sqrt(previous.prod()))
    assert full[0] / full[1] == pytest.approx(head[0] / head[1])
    half = fused_size(previous, head, 1.1, 0.5)
    expected = math.sqrt(math.sqrt(head.prod()) * 1.1 * math.sqrt(previous.prod()))
    assert math.sqrt(half.prod()) == pytest.approx(expected)
    bounded = fused_size(previous, head, 1.17, 1.0, max_scale_change=1.05)
    assert math.sqrt(bounded.prod()) == pytest.approx(1.05 * math.sqrt(previous.prod()))


def test_fused_size_blends_log_aspects_with_the_aspect_filter():
    previous, head = np.array([20.0, 10.0]), np.array([18.0, 12.0])
    assert np.allclose(fused_size(previous, head, 1.0, 0.0, aspect_factor=1.3, aspect_weight=0.0), head)
    full = fused_size(previous, head, 1.0, 0.0, aspect_factor=1.1, aspect_weight=1.0)
    assert full[0] / full[1] == pytest.approx(1.1 * previous[0] / previous[1])
    assert full.prod() == pytest.approx(head.prod())  # the scale stays the blended one (the head's here)
    half = fused_size(previous, head, 1.1, 0.5, aspect_factor=1.1, aspect_weight=0.5)
    assert half[0] / half[1] == pytest.approx(math.sqrt(1.1 * 2.0 * 1.5))
    assert math.sqrt(half.prod()) == pytest.approx(math.sqrt(math.sqrt(head.prod()) * 1.1 * math.sqrt(previous.prod())))
    bounded = fused_size(previous, head, 1.0, 0.0, aspect_factor=1.3, aspect_weight=1.0, max_aspect_change=1.05)
    assert bounded[0] / bounded[1] == pytest.approx(1.05 * 2.0)


@pytest.mark.parametrize(
    "field,value",
    [("scale_filter", "kcf"), ("scale_filter_weight", 1.5), ("scale_filter_scales", 16), ("scale_filter_scales", 1),
     ("scale_filter_step", 1.0), ("scale_filter_rate", 0.0), ("scale_filter_aspect_weight", -0.1),
     ("scale_filter_aspect_weight", 1.01), ("scale_filter_aspect_scales", 8), ("scale_filter_aspect_scales", 1)],
)
def test_bad_scale_filter_settings_are_errors_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        TrackerConfig(**{field: value})


def test_a_tracker_with_the_filter_follows_a_zoom_that_its_head_does_not_see(lite0):
    """With the head keeping the size it is given (no jittered boxes, no steps) the size only changes
    when the filter, alone deciding the scale (``scale_filter_weight = 1``), changes it: it follows a
    camera zooming in by 1 % a frame, over 15 frames."""
    pytest.importorskip("onnxruntime")
    from test_track_speedpaths import light_config, random_net

    from comet_tracker.track.tracker import Tracker

    frames = [_scene(1.01 ** t, 24.0, 16.0, seed=3) for t in range(16)]
    box = np.array([CENTRE[0] - 12.0, CENTRE[1] - 8.0, 24.0, 16.0])

    def final_scale(**cfg) -> float:
        tr = Tracker(lite0, random_net("comet", seed=5),
                     light_config(box_refinement_iter=0, num_init_random_boxes=0, **cfg))
        tr.initialize(frames[0], box)
        outs = [tr.track(f) for f in frames[1:]]
        tr.close()
        assert all(np.all(np.isfinite(o.box)) for o in outs)
        assert tr.state.scale_filter is None or tr.state.scale_filter.scale.size is not None
        return math.sqrt(float(np.prod(tr.state.target_sz)) / float(np.prod(box[2:])))

    filtered = final_scale(scale_filter="dsst", scale_filter_weight=1.0)
    assert abs(math.log(filtered) - 15 * math.log(1.01)) < 0.03, filtered
    assert final_scale() == pytest.approx(1.0, abs=1e-6)  # without it the size stays


def test_a_tracker_with_the_aspect_filter_follows_a_stretch_that_its_head_does_not_see(lite0):
    """As above, for the ratio w/h: the view stretches by 1.5 % a frame at constant area; with the
    aspect filter alone deciding the aspect the box follows it, without it the aspect stays."""
    pytest.importorskip("onnxruntime")
    from test_track_speedpaths import light_config, random_net

    from comet_tracker.track.tracker import Tracker

    frames = [_scene(1.0, 24.0, 16.0, seed=3, stretch=1.015 ** t) for t in range(16)]
    box = np.array([CENTRE[0] - 12.0, CENTRE[1] - 8.0, 24.0, 16.0])

    def final_aspect(**cfg) -> float:
        tr = Tracker(lite0, random_net("comet", seed=5),
                     light_config(box_refinement_iter=0, num_init_random_boxes=0, scale_filter="dsst",
                                  scale_filter_weight=0.0, **cfg))
        tr.initialize(frames[0], box)
        for f in frames[1:]:
            assert np.all(np.isfinite(tr.track(f).box))
        tr.close()
        return float(tr.state.target_sz[0] / tr.state.target_sz[1]) / 1.5

    assert abs(math.log(final_aspect(scale_filter_aspect_weight=1.0)) - 15 * math.log(1.015)) < 0.05
    assert final_aspect() == pytest.approx(1.0, abs=1e-6)
