"""Scale-drift safeguards (``TrackerConfig.size_update_rate`` & co.): exact arithmetic, defaults = ATOM."""
from __future__ import annotations

import math

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.tracker import predicted_iou, safeguarded_size

OLD = np.array([20.0, 10.0])


def test_defaults_replace_the_size_as_atom_does():
    new = np.array([7.0, 31.0])
    assert np.array_equal(safeguarded_size(OLD, new, -0.9, TrackerConfig()), new)
    assert np.array_equal(safeguarded_size(OLD, new, float("nan"), TrackerConfig()), new)


def test_predicted_iou_maps_the_head_range():
    assert predicted_iou(1.0) == 1.0 and predicted_iou(-1.0) == 0.0 and predicted_iou(0.2) == pytest.approx(0.6)
    assert predicted_iou(3.0) == 1.0 and predicted_iou(float("nan")) == 0.0


def test_log_space_damping():
    cfg = TrackerConfig(size_update_rate=0.5)
    out = safeguarded_size(OLD, np.array([80.0, 2.5]), 0.0, cfg)
    assert np.allclose(out, [40.0, 5.0])  # geometric midpoint per axis


def test_damping_weighted_by_predicted_iou():
    cfg = TrackerConfig(size_update_rate=1.0, size_update_iou_weighting=True)
    out = safeguarded_size(OLD, np.array([80.0, 40.0]), 0.0, cfg)  # predicted IoU 0.5 -> a = 0.5
    assert np.allclose(out, [40.0, 20.0])
    assert np.allclose(safeguarded_size(OLD, np.array([80.0, 40.0]), -1.0, cfg), OLD)  # IoU 0: no update


def test_low_predicted_iou_keeps_the_previous_size():
    cfg = TrackerConfig(min_size_update_iou=0.6)
    assert np.array_equal(safeguarded_size(OLD, np.array([5.0, 5.0]), 0.1, cfg), OLD)  # IoU 0.55
    assert np.allclose(safeguarded_size(OLD, np.array([5.0, 5.0]), 0.3, cfg), [5.0, 5.0])  # IoU 0.65


def test_scale_and_aspect_bounds():
    cfg = TrackerConfig(max_scale_change=1.1)
    out = safeguarded_size(OLD, OLD * 4.0, 1.0, cfg)
    assert math.sqrt(out.prod()) == pytest.approx(1.1 * math.sqrt(OLD.prod()))
    assert out[0] / out[1] == pytest.approx(2.0)  # the aspect is untouched
    cfg = TrackerConfig(max_aspect_change=1.2)
    out = safeguarded_size(OLD, np.array([10.0, 20.0]), 1.0, cfg)  # same area, aspect 2 -> 0.5
    assert out[0] / out[1] == pytest.approx(2.0 / 1.2)
    assert out.prod() == pytest.approx(OLD.prod())
    small = safeguarded_size(OLD, np.array([20.5, 10.2]), 1.0, TrackerConfig(max_scale_change=1.1, max_aspect_change=1.2))
    assert np.allclose(small, [20.5, 10.2])  # changes inside the bounds pass unchanged


def test_size_bias_correction_scales_the_refined_size_before_the_bounds():
    cfg = TrackerConfig(size_bias_correction=0.05)
    new = np.array([18.0, 9.0])
    assert np.allclose(safeguarded_size(OLD, new, 0.0, cfg), new * math.exp(0.05))  # aspect kept
    # the offset is applied first, so the scale bound caps the corrected size, not the raw one
    bounded = safeguarded_size(OLD, OLD * 1.04, 0.0, TrackerConfig(size_bias_correction=0.05, max_scale_change=1.05))
    assert math.sqrt(bounded.prod()) == pytest.approx(1.05 * math.sqrt(OLD.prod()))
    # a perfectly steady head (refined == old) grows the box by exactly the offset per frame
    grown = safeguarded_size(OLD, OLD, 0.0, TrackerConfig(size_bias_correction=-0.02))
    assert np.allclose(grown, OLD * math.exp(-0.02))


@pytest.mark.parametrize(
    "field,value",
    [("size_update_rate", 0.0), ("size_update_rate", 1.5), ("min_size_update_iou", 1.0), ("max_scale_change", 0.5),
     ("max_aspect_change", float("inf")), ("min_size_update_iou", -0.1),
     ("size_bias_correction", 0.8), ("size_bias_correction", float("nan"))],
)
def test_bad_settings_are_errors_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        TrackerConfig(**{field: value})


def test_tracker_applies_the_bound_frame_by_frame(lite0):
    """A real tracker with a random head: with a 1.05 scale bound no frame changes the size by more."""
    pytest.importorskip("onnxruntime")
    from test_track_speedpaths import light_config, moving_target_frames, random_net

    from comet_tracker.track.tracker import Tracker

    frames, box = moving_target_frames(6, seed=2)

    def changes(**cfg):
        tr = Tracker(lite0, random_net("comet", seed=5), light_config(**cfg))
        tr.initialize(frames[0], box)
        prev, out = tr.target_sz.copy(), []
        for f in frames[1:]:
            tr.track(f)
            s = math.sqrt(tr.target_sz.prod() / prev.prod())
            a = (tr.target_sz[0] / tr.target_sz[1]) / (prev[0] / prev[1])
            out.append((abs(math.log(s)), abs(math.log(a))))
            prev = tr.target_sz.copy()
        tr.close()
        return np.array(out)

    free = changes()
    assert free[:, 0].max() > math.log(1.05) or free[:, 1].max() > math.log(1.1)  # the bound has work to do
    bounded = changes(max_scale_change=1.05, max_aspect_change=1.1)
    assert bounded[:, 0].max() <= math.log(1.05) + 1e-9 and bounded[:, 1].max() <= math.log(1.1) + 1e-9


def test_size_update_margin_keeps_the_size_unless_the_head_prefers_the_new_one(lite0):
    """``size_update_margin``: a margin no predicted-IoU gain can reach freezes the size (the position
    still moves); the decision compares the head's IoU of the refined box and of the old-size box."""
    pytest.importorskip("onnxruntime")
    from test_track_speedpaths import light_config, moving_target_frames, random_net

    from comet_tracker.track.tracker import Tracker

    frames, box = moving_target_frames(5, seed=2)
    tr = Tracker(lite0, random_net("comet", seed=5), light_config(size_update_margin=0.999))
    tr.initialize(frames[0], box)
    size0, pos0 = tr.target_sz.copy(), tr.pos.copy()
    for f in frames[1:]:
        tr.track(f)
        assert np.array_equal(tr.target_sz, size0)
    assert not np.array_equal(tr.pos, pos0)
    tr.close()
    with pytest.raises(ConfigError, match="size_update_margin"):
        TrackerConfig(size_update_margin=1.0)
