"""Re-detection's ring tiles (redetect_ring_tiles): search regions around the lost position, nearest
ring first, a few per lost frame, covering the frame and then starting again."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.redetection import loss_reach, ring_candidates, ring_offsets
from comet_tracker.track.sequence_state import SequenceState


def test_ring_offsets_are_rings_nearest_first():
    one = ring_offsets(1)
    assert sorted(one) == sorted((i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0))
    assert one[:4] == [(0, -1), (1, 0), (0, 1), (-1, 0)]  # the four edge neighbours before the corners
    two = ring_offsets(2)
    assert len(two) == 24 and two[:8] == one  # ring 2 after ring 1
    assert all(max(abs(i), abs(j)) == 2 for i, j in two[8:])


def _state(pos, lost, wh=(640, 480), crop=100, scale=1.0):
    st = SequenceState.__new__(SequenceState)
    st.image_wh, st.pos, st.lost_frames = wh, np.asarray(pos, dtype=np.float64), lost
    st.crop_size, st.target_scale = crop, scale
    return st


def test_ring_candidates_walk_the_rings_one_batch_per_lost_frame():
    st = _state((320, 240), lost=5)
    first = ring_candidates(st, 2, redetect_after=5)
    assert [tuple(c) for c in first] == [(320, 140), (420, 240)]  # one side (100 px) above, then right
    st.lost_frames = 6
    assert [tuple(c) for c in ring_candidates(st, 2, redetect_after=5)] == [(320, 340), (220, 240)]
    # over enough lost frames every tile of the frame is visited once, then the walk starts again
    seen = []
    for lost in range(5, 5 + 34):
        st.lost_frames = lost
        seen += [tuple(c) for c in ring_candidates(st, 2, redetect_after=5)]
    tiles = {(320 + 100 * i, 240 + 100 * j) for i, j in ring_offsets(7)
             if 0 <= 320 + 100 * i < 640 and 0 <= 240 + 100 * j < 480}
    assert set(seen) == tiles and len(tiles) == 34  # 7 x 5 tile centres in the frame, minus the centre
    assert seen[len(tiles):len(tiles) + 2] == seen[:2]
    assert ring_candidates(st, 0, redetect_after=5) == []


def test_ring_tiles_off_the_frame_are_skipped_and_scale_with_the_search_region():
    st = _state((10, 10), lost=5, crop=100, scale=2.0)  # a 200 px search region in a corner
    tiles = [tuple(c) for c in ring_candidates(st, 3, redetect_after=5)]
    assert tiles == [(210, 10), (10, 210), (210, 210)]


def test_ring_tiles_setting_is_checked():
    assert TrackerConfig().redetect_ring_tiles == 0  # off: the template search alone
    assert TrackerConfig(redetect_ring_tiles=2).extensions.redetect_ring_tiles == 2
    with pytest.raises(ConfigError, match="redetect_ring_tiles"):
        TrackerConfig(redetect_ring_tiles=-1)
    # a ring tile has no template evidence: its classifier bar is above the template candidates'
    assert TrackerConfig().redetect_ring_min_score > TrackerConfig().redetect_min_score
    with pytest.raises(ConfigError, match="redetect_ring_min_score"):
        TrackerConfig(redetect_ring_min_score=1.5)


def test_a_search_started_by_the_state_walks_the_ring_by_its_own_count():
    """With redetect_on_state the classifier still finds something, so its loss count stays 0; the
    search's own frame count must move the ring on, or every frame would look at the same tiles."""
    st = _state((320, 240), lost=0)
    assert [tuple(c) for c in ring_candidates(st, 2, redetect_after=5)] == [(320, 140), (420, 240)]
    assert [tuple(c) for c in ring_candidates(st, 2, redetect_after=5, step=0)] == [(320, 140), (420, 240)]
    assert [tuple(c) for c in ring_candidates(st, 2, redetect_after=5, step=1)] == [(320, 340), (220, 240)]
    # the same walk as the classifier's loss count gives
    for k in range(40):
        st.lost_frames = 5 + k
        by_loss = [tuple(c) for c in ring_candidates(st, 2, redetect_after=5)]
        st.lost_frames = 0
        assert [tuple(c) for c in ring_candidates(st, 2, redetect_after=5, step=k)] == by_loss


def test_a_reach_keeps_the_ring_walk_near_the_lost_position():
    """redetect_on_state_reach: the state's search walks only the tiles within the reach."""
    st = _state((320, 240), lost=5)
    near = [tuple(c) for k in range(8) for c in ring_candidates(st, 2, redetect_after=5, step=k, reach=150.0)]
    ring1 = {(320 + 100 * i, 240 + 100 * j) for i, j in ring_offsets(1)}
    assert set(near) == ring1  # the eight neighbours (the corners are 141 px away), then again
    assert near[:8] == near[8:]
    edge = {tuple(c) for k in range(4) for c in ring_candidates(st, 2, redetect_after=5, step=k, reach=100.0)}
    assert edge == {(320, 140), (420, 240), (320, 340), (220, 240)}  # 100 px: the edge neighbours only
    assert ring_candidates(st, 2, redetect_after=5, reach=50.0) == []  # no tile that near


def test_the_search_thins_out_after_the_backoff_and_counts_its_own_frames():
    from comet_tracker.track.redetection import search_step

    assert search_step(-1, 0, 8) is None  # before redetect_after: no search
    assert [search_step(k, 0, 8) for k in range(50)] == list(range(50))  # off: every lost frame, as before
    steps = [search_step(k, 4, 8) for k in range(40)]
    due = [k for k, s in enumerate(steps) if s is not None]
    # every frame for 4, every 2nd for 4, every 4th for 4, then every 8th for good
    assert due == [0, 1, 2, 3, 4, 6, 8, 12, 20, 28, 36]
    assert [steps[k] for k in due] == list(range(len(due)))  # the ring walk moves one batch per search
    assert all(search_step(k, 5, 1) == k for k in range(30))  # an interval of 1 never thins out
    # after a long loss the share of searching frames approaches 1 / max_interval
    frames = 10_000
    searched = sum(search_step(k, 30, 8) is not None for k in range(frames))
    assert frames / 8 <= searched <= frames / 8 + 30 * (1 + 1 / 2 + 1 / 4)


def test_backoff_settings_are_checked():
    assert TrackerConfig().redetect_backoff_after == 0  # off: every lost frame searches
    with pytest.raises(ConfigError, match="redetect_backoff_after"):
        TrackerConfig(redetect_backoff_after=-1)
    with pytest.raises(ConfigError, match="redetect_max_interval"):
        TrackerConfig(redetect_max_interval=0)


def test_the_reach_after_a_loss_grows_with_the_lost_frames_to_the_whole_frame():
    """redetect_reach_growth: 1 + growth * lost_frames search-region sides, None (the whole frame) when
    off or once that covers the frame's diagonal (800 px for 640 x 480)."""
    st = _state((320, 240), lost=4, crop=100, scale=1.0)
    assert loss_reach(st, TrackerConfig()) is None  # off: the whole frame from the first search
    cfg = TrackerConfig(redetect_reach_growth=0.5)
    assert loss_reach(st, cfg) == pytest.approx(300.0)  # (1 + 0.5 * 4) * 100 px
    st.target_scale = 2.0  # a search region twice as large: twice the reach
    assert loss_reach(st, cfg) == pytest.approx(600.0)
    st.lost_frames = 7  # (1 + 3.5) * 200 = 900 px > 800: the whole frame
    assert loss_reach(st, cfg) is None
    with pytest.raises(ConfigError, match="redetect_reach_growth"):
        TrackerConfig(redetect_reach_growth=-0.1)
    with pytest.raises(ConfigError, match="redetect_reach_growth"):
        TrackerConfig(redetect_reach_growth=float("nan"))
