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

    def offer(tracker, img, step=None, reach=None):
        own_scores.append(float(tracker.state.last_score))
        reaches.append((reach, float(tracker.state.crop_size * tracker.state.target_scale)))
        return FAR.copy(), candidate_score, np.array([24.0, 20.0])

    monkeypatch.setattr(tracker_module, "redetect", offer)
    tr.initialize(frames[0], boxes[0])
    outs = [tr.track(f) for f in frames[1:]]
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
