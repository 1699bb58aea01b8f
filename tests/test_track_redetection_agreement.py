"""Re-detection's appearance check (redetect_min_agreement): a candidate must look like the target's
templates pixel for pixel, which a same-coloured object of another texture does not."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.redetection import grey_patch, template_agreement
from comet_tracker.track.sequence_state import SequenceState


def _frame_with(textures, places, seed=0):
    """A grey-ish textured frame with 14 x 14 targets of ``textures`` pasted at ``places`` (top-left)."""
    rng = np.random.default_rng(seed)
    img = (rng.random((240, 320, 3)) * 40 + 100).astype(np.uint8)
    for tex, (x, y) in zip(textures, places):
        img[y:y + 14, x:x + 14] = tex
    return img


def _texture(seed):
    rng = np.random.default_rng(seed)
    tex = rng.integers(0, 255, (14, 14, 3), dtype=np.uint8)
    tex[3:11, 3:11] = (250, 40, 40)  # the same red centre on every texture
    return tex


def _state(first, recent=None):
    st = SequenceState.__new__(SequenceState)
    st.redetect_template, st.recent_template = first, recent
    return st


def test_the_target_agrees_with_its_template_and_a_same_coloured_lookalike_does_not():
    target, other = _texture(1), _texture(2)
    img = _frame_with([target, other], [(40, 50), (200, 120)])
    st = _state(grey_patch(img, np.array([40.0, 50.0, 14.0, 14.0])))
    size = np.array([14.0, 14.0])
    assert template_agreement(img, st, np.array([47.0, 57.0]), size) == pytest.approx(1.0, abs=1e-5)
    lookalike = template_agreement(img, st, np.array([207.0, 127.0]), size)
    assert lookalike < 0.4
    # the latest template counts too: once the look-alike's pixels are the recent look, it agrees
    st.recent_template = grey_patch(img, np.array([200.0, 120.0, 14.0, 14.0]))
    assert template_agreement(img, st, np.array([207.0, 127.0]), size) == pytest.approx(1.0, abs=1e-5)
    # a box off the frame has no pixels: no agreement
    assert template_agreement(img, st, np.array([-50.0, -50.0]), size) == -1.0


def test_agreement_setting_is_checked():
    assert TrackerConfig().redetect_min_agreement == 0.0  # off: the classifier and the head decide, as before
    for bad in (1.5, -2.0, float("nan")):
        with pytest.raises(ConfigError, match="redetect_min_agreement"):
            TrackerConfig(redetect_min_agreement=bad)


def test_a_reach_limits_the_template_search_to_places_near_the_lost_position():
    """Two copies of the target, one near the lost position and one far: the whole-frame search
    offers the far one too; with a reach, only the near one is offered."""
    from comet_tracker.track.redetection import template_candidates

    target = _texture(1)
    img = _frame_with([target, target], [(120, 100), (280, 200)])
    st = _state(grey_patch(img, np.array([120.0, 100.0, 14.0, 14.0])))
    st.image_wh, st.crop_size, st.target_scale = (320, 240), 40, 1.0
    st.target_sz = np.array([14.0, 14.0])
    st.pos = np.array([100.0, 80.0])  # lost 28 px up and left of the near copy's centre (127, 107)
    everywhere = template_candidates(img, st, 2)
    assert any(np.hypot(*(c - (127, 107))) < 3 for c in everywhere)
    assert any(np.hypot(*(c - (287, 207))) < 3 for c in everywhere)
    near = template_candidates(img, st, 2, reach=60.0)
    assert near and all(np.hypot(*(c - st.pos)) <= 60.0 + 1.0 for c in near)
    assert any(np.hypot(*(c - (127, 107))) < 3 for c in near)
