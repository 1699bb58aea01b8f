"""Every tracker follows the one protocol (``comet_tracker.protocol``): COMET/ATOM and the OpenCV peers."""
from __future__ import annotations

import numpy as np

from comet_tracker.eval.peers import create_peer
from comet_tracker.eval.results import TrackOutput as ResultsTrackOutput
from comet_tracker.protocol import TRACK_STATES, SingleObjectTracker, TrackOutput
from comet_tracker.track.tracker import Tracker, TrackerConfig
from comet_tracker.track.tracker import TrackOutput as TrackerTrackOutput


def test_one_track_output_type_and_every_tracker_follows_the_protocol(lite0):
    assert ResultsTrackOutput is TrackOutput and TrackerTrackOutput is TrackOutput
    img = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    comet = Tracker(lite0, None, TrackerConfig(use_iou_net=False, backbone_runtime="torch"))
    for tracker in (comet, create_peer("csrt")):
        assert isinstance(tracker, SingleObjectTracker)
        tracker.initialize(img, (40, 30, 16, 12))
        out = tracker.track(img)
        assert isinstance(out, TrackOutput) and out.state in TRACK_STATES
        assert out.box.shape == (4,) and np.isfinite(out.box).all() and np.isfinite(out.score)
    assert not isinstance(object(), SingleObjectTracker)
