"""Re-detection started by the calibrated state (redetect_on_state) and its score margin
(redetect_on_state_margin): the tracker leaves its current place for a candidate only when the
candidate scores higher there, by the margin."""
from __future__ import annotations

import numpy as np
import pytest

import comet_tracker.track.tracker as tracker_module
from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.state_model import STATE_FEATURES
from comet_tracker.track.tracker import Tracker

from test_track_tracker import frames_with_target, quick

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FAR = np.array([40.0, 40.0])  # a place far from the toy target's path (it starts at x 120, y 100)


def _run(lite0, monkeypatch, candidate_score: float, margin: float, reach: float = 0.0):
    """The toy target tracked with state weights that disbelieve every frame, so redetect_on_state searches
    from the third frame on. The whole-frame search is replaced by one that always offers a candidate at
    FAR with ``candidate_score``: what is tested is the tracker's decision to jump, not the search.
    Like the real search, the stand-in refuses a candidate below the ``min_score`` it is given.
    Returns the outputs, the classifier scores the tracker held at its own place when it searched, and
    each search's ``(reach in px, search-region side in px)``."""
    frames, boxes = frames_with_target(7)
    w = np.zeros(len(STATE_FEATURES) + 1)
    w[0] = -10.0  # p ~ 5e-5: every frame is disbelieved
    tr = Tracker(lite0, None, quick(use_iou_net=False, overlap_stages=False, state_model="calibrated",
                                   state_weights=tuple(w), redetection=True, redetect_on_state=True,
                                   redetect_after=2, redetect_on_state_margin=margin, redetect_on_state_reach=reach))
    own_scores: list[float] = []
    reaches: list = []
    floors: list = []

    def offer(tracker, img, step=None, reach=None, min_score=None):
        own = float(tracker.state.last_score)
        own_scores.append(own)
        reaches.append((reach, float(tracker.state.crop_size * tracker.state.target_scale)))
        # the floor the state's search asks for: its own place's score plus the margin (a search after
        # a loss, which this stand-in also serves, asks for none)
        assert min_score is None or (margin >= 0 and min_score == pytest.approx(own + margin))
        floors.append(min_score)
        if min_score is not None and candidate_score < min_score:
            return None
        return FAR.copy(), candidate_score, np.array([24.0, 20.0])

    monkeypatch.setattr(tracker_module, "redetect", offer)
    tr.initialize(frames[0], boxes[0])
    outs = [tr.track(f) for f in frames[1:]]
    assert any(v is not None for v in floors) == (margin >= 0)
    return outs, own_scores, reaches


def _jumped(outs) -> bool:
    return any(np.hypot(*(o.box[:2] + o.box[2:] / 2 - FAR)) < 1.0 for o in outs)


def test_without_a_margin_the_state_s_search_jumps_to_any_confirmed_candidate(lite0, monkeypatch):
    outs, own, _ = _run(lite0, monkeypatch, candidate_score=0.01, margin=-1.0)
    assert own and min(own) > 0.01  # the tracker's own place scored higher than the candidate
    assert _jumped(outs)  # and it jumped all the same (the previous behaviour)


def test_with_a_margin_a_candidate_that_scores_lower_than_the_current_place_is_refused(lite0, monkeypatch):
    outs, own, _ = _run(lite0, monkeypatch, candidate_score=0.01, margin=0.0)
    assert own and min(own) > 0.01
    assert not _jumped(outs)  # it stays on the target


def test_with_a_margin_a_candidate_that_scores_higher_is_taken(lite0, monkeypatch):
    outs, own, _ = _run(lite0, monkeypatch, candidate_score=50.0, margin=0.1)
    assert own and max(own) + 0.1 < 50.0
    assert _jumped(outs)


def test_the_reach_is_in_search_region_sides(lite0, monkeypatch):
    _, _, reaches = _run(lite0, monkeypatch, candidate_score=0.01, margin=0.0, reach=1.5)
    assert reaches and all(r == pytest.approx(1.5 * side) for r, side in reaches)
    _, _, whole = _run(lite0, monkeypatch, candidate_score=0.01, margin=0.0)
    assert whole and all(r is None for r, _ in whole)  # 0: the whole frame, as after a loss


def test_the_margin_and_reach_settings_are_checked():
    assert TrackerConfig().redetect_on_state_margin < 0  # off: the previous behaviour
    assert TrackerConfig(redetect_on_state_margin=0.05).extensions.redetect_on_state_margin == 0.05
    for bad in (1.5, -2.0, float("nan")):
        with pytest.raises(ConfigError, match="redetect_on_state_margin"):
            TrackerConfig(redetect_on_state_margin=bad)
    assert TrackerConfig().redetect_on_state_reach == 0.0  # the whole frame
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="redetect_on_state_reach"):
            TrackerConfig(redetect_on_state_reach=bad)


def test_a_score_floor_refuses_candidates_before_the_head_refines_them(monkeypatch):
    """``redetect``'s ``min_score`` (what the margin asks of the state's search): the real search on the
    shipped model finds a target that is back far from where it was hidden; with a floor above the
    classifier score it found it with, it returns nothing and never runs the head's refinement."""
    from test_camera_motion import _hide_and_move_clip

    from comet_tracker import load_tracker
    from comet_tracker.track.redetection import redetect

    frames, where = _hide_and_move_clip()
    t = load_tracker("comet-lite0", redetection=True, seed=0)
    t.initialize(frames[0], [100, 100, 14, 14])
    for f in frames[1:30]:  # tracked, then hidden from frame 10 on: lost
        t.track(f)
    assert t.state.lost_frames > 0
    found = redetect(t, frames[30])  # the target is back, 380 px away
    assert found is not None and np.hypot(*(found[0] - (np.asarray(where[30]) + 7.0))) < 5.0
    refined: list = []
    original = Tracker._refine_from
    monkeypatch.setattr(Tracker, "_refine_from", lambda self, *a: refined.append(1) or original(self, *a))
    assert redetect(t, frames[30], min_score=found[1] + 1e-3) is None
    assert not refined  # every candidate was refused on its classifier score, before Algorithm 2
    again = redetect(t, frames[30], min_score=found[1] - 1e-3)
    assert again is not None and refined and again[1] == pytest.approx(found[1], abs=1e-3)
