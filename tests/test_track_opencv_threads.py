"""OpenCV's thread count while the tracker works (``opencv_threads``): held for the call, restored after,
and without effect on the boxes."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

import comet_tracker.track.tracker as tracker_module
from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.scheduling import opencv_threads
from comet_tracker.track.tracker import Tracker

from test_track_tracker import frames_with_target, quick

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture
def two_opencv_threads():
    """OpenCV at 2 threads for the test, and the process's own setting back afterwards."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    yield
    cv2.setNumThreads(before)


def test_the_context_holds_the_count_and_restores_it(two_opencv_threads):
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == 2
    with opencv_threads(None):
        assert cv2.getNumThreads() == 2
    with pytest.raises(RuntimeError), opencv_threads(1):
        raise RuntimeError("an error inside the block")
    assert cv2.getNumThreads() == 2  # restored on the error path too


def _track(lite0, n_threads, monkeypatch=None, seen=None):
    """Six frames of a 640x480 clip with camera-motion compensation and the scale filter (the
    tracker's OpenCV work); returns the boxes. With ``seen``, records OpenCV's thread count at each
    search crop."""
    if seen is not None:
        crop = tracker_module.sample_crop

        def spy(img, T):
            seen.append(cv2.getNumThreads())
            return crop(img, T)

        monkeypatch.setattr(tracker_module, "sample_crop", spy)
    frames, boxes = frames_with_target(6, size=(480, 640), box=(300.0, 200.0, 24.0, 20.0))
    tr = Tracker(lite0, None, quick(use_iou_net=False, overlap_stages=False, camera_motion_compensation=True,
                                   scale_filter="dsst", opencv_threads=n_threads))
    tr.initialize(frames[0], boxes[0])
    return np.stack([tr.track(f).box for f in frames[1:]])


def test_a_frame_runs_with_the_setting_and_the_caller_s_comes_back(lite0, monkeypatch, two_opencv_threads):
    seen: list[int] = []
    _track(lite0, 1, monkeypatch, seen)
    assert seen and set(seen) == {1}  # every crop of initialize and track ran with one thread
    assert cv2.getNumThreads() == 2  # and the caller's setting is back between and after the calls
    seen.clear()
    _track(lite0, None, monkeypatch, seen)
    assert seen and set(seen) == {2}  # None leaves OpenCV's setting alone


def test_the_thread_count_does_not_change_the_boxes(lite0, two_opencv_threads):
    one, two = _track(lite0, 1), _track(lite0, 2)
    assert np.array_equal(one, two)


@pytest.mark.parametrize("bad", [0, -1])
def test_a_thread_count_below_one_is_refused(bad):
    with pytest.raises(ConfigError, match="opencv_threads"):
        TrackerConfig(opencv_threads=bad)
