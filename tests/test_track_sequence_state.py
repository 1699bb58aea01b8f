"""The tracker's per-sequence state lives in one dataclass (``Tracker.state``, set by ``initialize``):
tracking changes that state and nothing else of the tracker, and the frame check has no side effect."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from comet_tracker.track.sequence_state import SequenceState
from comet_tracker.track.tracker import Tracker

from test_track_tracker import frames_with_target, quick

pytestmark = pytest.mark.usefixtures("one_torch_thread")

#: Everything a Tracker holds; all set in ``__init__`` (``state`` is None until ``initialize``).
TRACKER_ATTRIBUTES = {
    "config", "device", "name", "card", "feature_stride", "max_stride", "backbone", "head",
    "_test_stream", "timings", "_scheduler", "debug_info", "state",
}


@pytest.fixture(scope="module")
def random_head():
    from comet_tracker.models.comet_net import build_network

    torch.manual_seed(0)
    return build_network("comet", "efficientnet_lite0")


def _identities(obj) -> dict[str, int]:
    return {k: id(v) for k, v in vars(obj).items()}


@pytest.mark.parametrize("overlap", [False, True])
def test_tracking_sets_no_attribute_but_through_the_sequence_state(lite0, random_head, overlap):
    # camera motion, re-detection and the calibrated state exercise every per-sequence field
    cfg = quick(overlap_stages=overlap, camera_motion_compensation=True, redetection=True, redetect_after=1,
                out_of_view_veto=True, lost_motion_model="constant_velocity", head_backend="torch")
    tr = Tracker(lite0, random_head, cfg)
    assert set(vars(tr)) == TRACKER_ATTRIBUTES and tr.state is None
    with pytest.raises(AttributeError, match="initialize"):
        tr.pos  # noqa: B018  (the per-sequence values exist once a sequence does)
    frames, boxes = frames_with_target(8)
    frames[4] = frames[4][:, ::-1].copy()  # a frame where the target is elsewhere
    tr.initialize(frames[0], boxes[0])
    assert set(vars(tr)) == TRACKER_ATTRIBUTES and isinstance(tr.state, SequenceState)
    fields = {f.name for f in dataclasses.fields(SequenceState)}
    assert set(vars(tr.state)) == fields
    before, state = _identities(tr), tr.state
    for f in frames[1:]:
        tr.track(f)
    tr.flush()
    assert set(vars(tr)) == TRACKER_ATTRIBUTES
    assert _identities(tr) == before and tr.state is state  # only the state's contents changed
    assert set(vars(tr.state)) == fields  # and it gained no loose attribute either
    assert tr.state.frame_num == len(frames) and tr.frame_num == tr.state.frame_num
    assert np.array_equal(tr.pos, tr.state.pos) and tr.classifier is tr.state.classifier
    # a new sequence replaces the state as a whole
    tr.initialize(frames[2], boxes[2])
    assert tr.state is not state and tr.state.frame_num == 1 and tr.state.lost_frames == 0
    assert set(vars(tr)) == TRACKER_ATTRIBUTES
    tr.close()


def test_a_failed_initialisation_leaves_no_sequence(lite0):
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    frames, boxes = frames_with_target(3)
    tr.initialize(frames[0], boxes[0])
    with pytest.raises(ValueError, match="outside"):
        tr.initialize(frames[0], [1000.0, 1000.0, 10.0, 10.0])
    assert tr.state is None
    with pytest.raises(RuntimeError, match="initialize"):
        tr.track(frames[1])


def test_the_frame_check_does_not_change_the_tracker(lite0):
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    frames, boxes = frames_with_target(3)
    tr.initialize(frames[0], boxes[0])
    tr.track(frames[1])
    before, state_before = _identities(tr), _identities(tr.state)
    size = tr.state.image_wh
    grey = frames[1][..., 0].copy()
    img = Tracker._check_image(grey, size)  # a static check: usable without a tracker
    assert img.shape == frames[1].shape and img.dtype == np.uint8
    assert np.array_equal(tr._check_image(frames[1], size), frames[1])
    with pytest.raises(ValueError, match="differs from the first frame"):
        tr._check_image(frames[1][:100], size)
    with pytest.raises(ValueError, match="image"):
        tr._check_image("not an image", size)
    assert _identities(tr) == before and _identities(tr.state) == state_before
    assert tr.state.image_wh == size == (320, 240)
    with pytest.raises(ValueError, match="differs from the first frame"):
        tr.track(frames[2][:100])  # the frame size is the first frame's, set by initialize
