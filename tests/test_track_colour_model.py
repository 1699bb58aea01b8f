"""The target's colour model and re-detection's colour places (redetect_colour_tiles)."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.colour_model import BINS, UPDATE_RATE, ColourModel, downscale
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.redetection import colour_candidates, first_colour_model, refresh_looks
from comet_tracker.track.sequence_state import SequenceState

RED = (200, 30, 40)
BLUE = (30, 40, 200)


def _frame(seed: int = 0, wh: tuple[int, int] = (640, 360)) -> np.ndarray:
    """A textured grey-green background (no red or blue in it)."""
    rng = np.random.default_rng(seed)
    W, H = wh
    g = rng.integers(60, 140, size=(H, W), dtype=np.uint8)
    return np.stack([g // 2 + 20, g, g // 2 + 30], axis=-1).astype(np.uint8)


def _paint(img: np.ndarray, box: tuple[int, int, int, int], colour: tuple[int, int, int]) -> None:
    x, y, w, h = box
    img[y:y + h, x:x + w] = colour


def test_a_compact_blob_of_the_targets_colours_is_found_and_a_field_of_them_is_not():
    first = _frame(0)
    _paint(first, (100, 100, 12, 8), RED)
    model = ColourModel.from_box(first, np.array([100, 100, 12, 8], dtype=np.float64))
    later = _frame(1)
    _paint(later, (420, 250, 9, 12), RED)  # the target, moved, its shape changed
    _paint(later, (40, 220, 150, 120), RED)  # a large field of the same colour
    found = model.candidates(later, (12.0, 8.0), np.array([100.0, 100.0]), 3, exclude=0.0, min_apart=20.0)
    assert found, "no candidate at all"
    assert np.hypot(*(found[0] - (424.5, 256.0))) < 8.0  # the best place is the moved target
    # nothing inside the field beats it: every place the field offers scores below the blob
    S, sc = model.score_map(later, (12.0, 8.0))
    inside = S[int(260 * sc):int(320 * sc), int(70 * sc):int(160 * sc)]
    assert inside.max() < S[int(256 * sc), int(424 * sc)]


def test_candidates_keep_away_from_the_lost_position_and_within_reach():
    first = _frame(0)
    _paint(first, (100, 100, 12, 8), RED)
    model = ColourModel.from_box(first, np.array([100, 100, 12, 8], dtype=np.float64))
    later = _frame(2)
    _paint(later, (300, 200, 12, 8), RED)
    _paint(later, (560, 60, 12, 8), RED)
    lost_at = np.array([306.0, 204.0])  # the normal pass searches here: no candidate near it
    found = model.candidates(later, (12.0, 8.0), lost_at, 2, exclude=40.0, min_apart=20.0)
    assert all(np.hypot(*(c - lost_at)) >= 40.0 for c in found)
    assert any(np.hypot(*(c - (566.0, 64.0))) < 8.0 for c in found)
    # within a reach that does not get to the far blob, it is not proposed
    near = model.candidates(later, (12.0, 8.0), lost_at, 2, exclude=40.0, min_apart=20.0, reach=150.0)
    assert all(np.hypot(*(c - lost_at)) <= 150.0 + 4.0 for c in near)
    assert not any(np.hypot(*(c - (566.0, 64.0))) < 8.0 for c in near)


def test_no_candidates_when_no_place_has_the_targets_colours():
    first = _frame(0)
    _paint(first, (100, 100, 12, 8), RED)
    model = ColourModel.from_box(first, np.array([100, 100, 12, 8], dtype=np.float64))
    found = model.candidates(_frame(3), (12.0, 8.0), np.array([320.0, 180.0]), 3, exclude=0.0, min_apart=20.0)
    # the background's own colours are as frequent in the frame as anywhere: no blob stands out by much
    S, _ = model.score_map(_frame(3), (12.0, 8.0))
    assert S.max() < 0.2
    assert found == []  # no place scores above 0, so none is proposed


def test_update_blends_a_newer_look_into_the_histogram():
    img = np.zeros((40, 40, 3), np.uint8)
    _paint(img, (0, 0, 20, 40), RED)
    _paint(img, (20, 0, 20, 40), BLUE)
    model = ColourModel.from_box(img, np.array([0, 0, 20, 40], dtype=np.float64))
    assert model.target_hist.shape == (BINS ** 3,) and model.target_hist.max() == pytest.approx(1.0)
    model.update(img, np.array([20, 0, 20, 40], dtype=np.float64))
    assert sorted(model.target_hist[model.target_hist > 0]) == pytest.approx([UPDATE_RATE, 1.0 - UPDATE_RATE])
    # a box with too few pixels inside the frame neither builds nor changes a model
    assert ColourModel.from_box(img, np.array([39.5, 39.5, 5, 5])) is None
    before = model.target_hist.copy()
    model.update(img, np.array([-10, -10, 5, 5], dtype=np.float64))
    assert np.array_equal(model.target_hist, before)


def test_downscale_reaches_the_asked_size():
    img = _frame(0, (1280, 720))
    for scale in (1.0, 0.5, 0.3, 0.11):
        out = downscale(img, scale)
        assert out.shape[:2] == (round(720 * scale), round(1280 * scale)) and out.dtype == np.uint8


def _state(img: np.ndarray, model: ColourModel | None, pos=(106.0, 104.0), size=(12.0, 8.0)) -> SequenceState:
    st = SequenceState.__new__(SequenceState)
    st.image_wh = (img.shape[1], img.shape[0])
    st.pos, st.target_sz = np.asarray(pos), np.asarray(size)
    st.crop_size, st.target_scale = 64, 1.0
    st.colour_model, st.recent_template = model, None
    return st


def test_colour_candidates_skip_the_places_the_template_search_took():
    first = _frame(0)
    _paint(first, (100, 100, 12, 8), RED)
    cfg = TrackerConfig(redetection=True, redetect_colour_tiles=2)
    model = first_colour_model(cfg, first, np.array([100, 100, 12, 8], dtype=np.float64))
    assert model is not None
    later = _frame(4)
    _paint(later, (400, 200, 12, 8), RED)
    _paint(later, (200, 300, 12, 8), RED)
    st = _state(later, model)
    both = colour_candidates(later, st, 2, [])
    assert len(both) == 2
    taken = [both[0] + 3.0]  # the template search already proposed (about) the best place
    rest = colour_candidates(later, st, 2, taken)
    assert len(rest) >= 1 and all(np.hypot(*(c - taken[0])) > st.crop_size / 4.0 for c in rest)
    assert colour_candidates(later, _state(later, None), 2, []) == []  # no model: no places


def test_the_model_exists_only_when_re_detection_asks_for_colour_places():
    img = _frame(0)
    box = np.array([100, 100, 12, 8], dtype=np.float64)
    assert first_colour_model(TrackerConfig(redetection=True), img, box) is None  # 0 tiles: off
    assert first_colour_model(TrackerConfig(redetect_colour_tiles=2), img, box) is None  # no re-detection
    st = _state(img, first_colour_model(TrackerConfig(redetection=True, redetect_colour_tiles=1), img, box))
    before = st.colour_model.target_hist.copy()
    blue = img.copy()
    _paint(blue, (100, 100, 12, 8), BLUE)
    refresh_looks(st, blue, box)  # a confidently tracked look: the recent template and the colours
    assert st.recent_template is not None and st.recent_template.shape == (8, 12)
    assert not np.array_equal(st.colour_model.target_hist, before)


def test_config_checks_the_tile_count():
    assert TrackerConfig().redetect_colour_tiles == 0
    assert TrackerConfig(redetect_colour_tiles=2).extensions.redetect_colour_tiles == 2
    with pytest.raises(ConfigError, match="redetect_colour_tiles"):
        TrackerConfig(redetect_colour_tiles=-1)
    from comet_tracker.models.zoo import ZOO

    # both zoo presets search colour places (their cards have the measurements); the paper's trackers do not
    assert ZOO["comet-lite0"].tracker["redetect_colour_tiles"] == ZOO["comet-lite0-fast"].tracker["redetect_colour_tiles"] == 2
    assert "redetect_colour_tiles" not in ZOO["atom-lite0"].tracker


def test_the_tracker_asks_the_colour_model_on_lost_frames(monkeypatch):
    """The zoo model builds the colour model at initialize, and its re-detection asks it for two places
    on every searched lost frame (the real model and search; only a recorder wraps the call)."""
    from comet_tracker.track import redetection
    from comet_tracker.track.tracker import load_tracker

    calls: list[tuple[int, int]] = []
    real = redetection.colour_candidates

    def recorded(img, st, tiles, taken, reach=None):
        out = real(img, st, tiles, taken, reach)
        calls.append((tiles, len(out)))
        return out

    monkeypatch.setattr(redetection, "colour_candidates", recorded)
    tracker = load_tracker("comet-lite0", "cpu", seed=0)
    assert tracker.config.redetect_colour_tiles == 2
    first = _frame(0)
    _paint(first, (300, 170, 14, 10), RED)
    tracker.initialize(first, [300, 170, 14, 10])
    assert tracker.state.colour_model is not None
    for t in range(1, 4):  # tracked frames: the colour model is not asked
        img = _frame(t)
        _paint(img, (300 + 2 * t, 170, 14, 10), RED)
        tracker.track(img)
    assert calls == []
    for t in range(4, 16):  # the target is gone: lost, then searched for
        img = _frame(t)
        _paint(img, (560, 300, 10, 14), RED)  # elsewhere, turned: the colour model's place
        tracker.track(img)
    assert tracker.state.lost_frames > 0 or calls, "the tracker never lost the vanished target"
    assert calls and all(tiles == 2 for tiles, _ in calls)
    assert any(n > 0 for _, n in calls)  # the red blob far away is proposed
