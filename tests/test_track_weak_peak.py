"""weak_peak_ratio: a classifier peak far below the target's typical one is not the target.

The clip: a textured target drifts over a smooth background; for 12 frames it is replaced by a faint
ghost of itself (15 % target, 85 % background), which ATOM's classifier still scores above its
absolute not-found threshold (0.25) and so tracks and learns as the target. Against the target's own
running peak, the ghost is weak."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.tracker import Tracker

from test_track_motion import occluded_pass
from test_track_tracker import quick

pytestmark = pytest.mark.usefixtures("one_torch_thread")

HIDDEN = range(10, 22)


def ghost_clip(alpha: float = 0.15, n: int = 30):
    frames, boxes = occluded_pass(n=n, hidden=(), step=2.0)
    background, _ = occluded_pass(n=n, hidden=range(n), step=2.0)
    out = [((alpha * f.astype(np.float32) + (1 - alpha) * b.astype(np.float32)).astype(np.uint8) if t in HIDDEN else f)
           for t, (f, b) in enumerate(zip(frames, background))]
    return out, boxes


def run(lite0, **overrides):
    cfg = quick(use_iou_net=False, seed=0, overlap_stages=False, **overrides)
    frames, boxes = ghost_clip()
    tr = Tracker(lite0, None, cfg)
    tr.initialize(frames[0], boxes[0])
    outs, stored, typical = [], [], []
    for f in frames[1:]:
        outs.append(tr.track(f))
        stored.append(tr.state.classifier.num_stored)
        typical.append(tr.state.typical_score)
    return outs, np.array(stored), typical


def test_a_ghost_above_atoms_threshold_is_learnt_by_atom_and_lost_with_the_weak_peak_check(lite0):
    hidden = [t - 1 for t in HIDDEN]  # outs index of frame t is t - 1
    shown = list(range(hidden[0]))
    atom, atom_stored, atom_typical = run(lite0)
    scores = np.array([atom[i].score for i in hidden])
    # the precondition: ATOM finds the ghost (above 0.25) and keeps learning it as the target...
    assert np.all(scores > 0.25) and all(atom[i].state == "tracked" for i in hidden), scores
    assert atom_stored[hidden[-1]] - atom_stored[hidden[0] - 1] == len(hidden)
    # ...though it starts under half the target's typical peak (the running mean over normal frames);
    # learnt, the ghost then scores higher and higher
    assert atom_typical[hidden[0] - 1] > 0.8 and np.all(scores[:6] < 0.5 * atom_typical[hidden[0] - 1]), scores
    assert scores[-1] > scores[0] + 0.1, scores

    for flag, state in (("not_found", "lost"), ("uncertain", "uncertain")):
        outs, stored, typical = run(lite0, weak_peak_ratio=0.5, weak_peak_flag=flag)
        # frames before are the same as ATOM's, the ghost frames are flagged and not learnt
        assert [outs[i].state for i in shown] == [atom[i].state for i in shown]
        assert all(outs[i].state == state for i in hidden), (flag, [outs[i].state for i in hidden])
        assert np.all(stored[hidden] == stored[hidden[0] - 1]), (flag, stored)
        assert typical[hidden[-1]] == typical[hidden[0] - 1]  # the typical peak is not pulled down by them
        # the target is found again when it comes back
        assert all(o.state == "tracked" for o in outs[hidden[-1] + 2:]), (flag, [o.state for o in outs])


def test_the_typical_peak_starts_after_the_warmup(lite0):
    """typical_score_warmup: the first normal frames (the classifier fitted on frame 1 alone scores the
    target high there) stay out of the typical peak, and no frame is weak before it starts."""
    outs, _, typical = run(lite0, weak_peak_ratio=0.5, typical_score_warmup=5)
    assert typical[:5] == [None] * 5 and typical[5] is not None
    hidden = [t - 1 for t in HIDDEN]
    assert all(outs[i].state == "lost" for i in hidden)  # the warm-up is over long before the ghost
    _, _, no_warmup = run(lite0, weak_peak_ratio=0.5)
    assert no_warmup[0] is not None and typical[hidden[0] - 1] < no_warmup[hidden[0] - 1]  # the early high peaks left out


def test_a_vetoed_frame_stays_out_of_the_typical_peak(lite0, monkeypatch):
    """While the out-of-view veto holds, whatever the classifier finds in view is not the target, so its
    peak must not move the typical peak (the veto is forced on three frames here, through the step that
    decides it, ``expected_target``)."""
    import comet_tracker.track.tracker as tracker_module

    real = tracker_module.expected_target
    calls = {"n": 0}
    vetoed = {4, 5, 6}  # the 4th to 6th track calls

    def forced(st, cfg, img):
        calls["n"] += 1
        box, out_of_view = real(st, cfg, img)
        return box, out_of_view or calls["n"] in vetoed

    monkeypatch.setattr(tracker_module, "expected_target", forced)
    outs, _, typical = run(lite0, weak_peak_ratio=0.5)
    assert all(outs[i - 1].state == "lost" for i in vetoed)
    assert typical[3] == typical[4] == typical[5] == typical[2] is not None  # calls 4-6: unchanged
    assert typical[6] != typical[5]  # the next found frame counts again


def test_weak_peak_settings_are_checked():
    for bad in ({"weak_peak_ratio": -0.1}, {"weak_peak_ratio": 1.5}, {"weak_peak_ratio": float("nan")},
                {"weak_peak_flag": "normal"}, {"typical_score_rate": 0.0}, {"typical_score_rate": 1.5},
                {"typical_score_warmup": -1}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            TrackerConfig(**bad)
    assert TrackerConfig().weak_peak_ratio == 0.0  # off: ATOM's absolute threshold alone
