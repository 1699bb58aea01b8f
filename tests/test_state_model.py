"""The calibrated lost state: features, the logistic fit, thresholds, the state file and the tracker's use of them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.eval.state_fit import (
    StateSamples, calibration_error, collect_state_samples, fit_state_model, lost_precision_recall,
)
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.state_model import (
    STATE_FEATURES, StateEvidence, choose_lost_threshold, choose_regain_threshold, fit_logistic, held_lost, held_state,
    patch_correlation, read_state_file, state_features, state_of_probability, state_probability,
    states_of_probabilities,
)
from comet_tracker.track.tracker import STATE_OF_FLAG, Tracker

from test_track_tracker import frames_with_target, quick

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FEATURE = {name: i for i, name in enumerate(STATE_FEATURES)}


def _features(**kw):
    args = dict(score=0.8, second_score=0.2, flag="normal", predicted_iou=0.7, lost_frames=0, jump_px=0.0,
                box=np.array([100.0, 100.0, 20.0, 10.0]), predicted_box=np.array([100.0, 100.0, 20.0, 10.0]),
                image_wh=(640, 480), redetected=False, appearance=0.5)
    args.update(kw)
    ev = kw.pop("evidence", None) or StateEvidence(first_area=200.0)
    args.pop("evidence", None)
    return state_features(ev, **args)


def test_features_measure_what_they_name():
    f = _features()
    assert f.shape == (len(STATE_FEATURES),)
    assert f[FEATURE["score"]] == pytest.approx(0.8)
    assert f[FEATURE["distractor_ratio"]] == pytest.approx(0.25)
    assert f[FEATURE["predicted_iou"]] == pytest.approx(0.7)
    assert f[FEATURE["outside"]] == 0.0 and f[FEATURE["size_change"]] == pytest.approx(0.0)
    # a predicted box whose left 15 of 20 px lie beyond the frame edge: 75 % outside
    f = _features(predicted_box=np.array([-15.0, 100.0, 20.0, 10.0]))
    assert f[FEATURE["outside"]] == pytest.approx(0.75)
    # a step of 2 target sizes (sqrt(40*20) px each), 3 lost frames, a box of 4x the first area
    f = _features(jump_px=2 * math.sqrt(800.0), lost_frames=3, box=np.array([0.0, 0.0, 40.0, 20.0]), flag="not_found")
    assert f[FEATURE["jump"]] == pytest.approx(2.0)
    assert f[FEATURE["lost_frames"]] == pytest.approx(math.log(4.0))
    assert f[FEATURE["size_change"]] == pytest.approx(math.log(4.0))
    assert f[FEATURE["flag_not_found"]] == 1.0 and f[FEATURE["flag_uncertain"]] == 0.0
    # non-finite inputs never leak out
    f = _features(score=float("nan"), predicted_iou=None, appearance=None)
    assert np.isfinite(f).all()


def test_score_drop_is_against_the_running_mean_of_earlier_frames():
    ev = StateEvidence(first_area=200.0)
    assert _features(evidence=ev, score=0.9)[FEATURE["score_drop"]] == 0.0  # the first frame sets the mean
    assert _features(evidence=ev, score=0.3)[FEATURE["score_drop"]] == pytest.approx(0.6)
    # the mean moved 30 % towards 0.3: 0.72
    assert _features(evidence=ev, score=0.72)[FEATURE["score_drop"]] == pytest.approx(0.0, abs=1e-12)


def test_recent_not_found_remembers_losses_that_a_weak_find_does_not_reset():
    """lost_frames restarts at 0 on any found frame; recent_not_found keeps a running mean (newest weight
    0.2) of the not-found flag, so a weak find between lost frames still reads as a recent loss."""
    ev = StateEvidence(first_area=200.0)
    assert _features(evidence=ev)[FEATURE["recent_not_found"]] == 0.0
    for k in range(3):
        f = _features(evidence=ev, flag="not_found", lost_frames=k + 1)
    assert f[FEATURE["recent_not_found"]] == pytest.approx(1 - 0.8 ** 3)
    f = _features(evidence=ev, flag="normal", lost_frames=0)  # a find between losses
    assert f[FEATURE["lost_frames"]] == 0.0
    assert f[FEATURE["recent_not_found"]] == pytest.approx(0.8 * (1 - 0.8 ** 3))


def test_patch_correlation():
    rng = np.random.default_rng(0)
    t = (rng.random((12, 16)) * 255).astype(np.uint8)
    assert patch_correlation(t, t) == pytest.approx(1.0)
    assert patch_correlation(255 - t, t) == pytest.approx(-1.0, abs=1e-5)
    assert patch_correlation(None, t) is None
    assert patch_correlation(np.full((5, 5), 7, np.uint8), t) == 0.0  # flat: no evidence either way


def test_fit_logistic_recovers_the_weights_that_made_the_data():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(20000, 3))
    w = np.array([0.5, 2.0, -1.0, 0.0])
    p = 1.0 / (1.0 + np.exp(-(w[0] + X @ w[1:])))
    y = rng.random(len(p)) < p
    fitted = fit_logistic(X, y, l2=0.0)
    assert np.allclose(fitted, w, atol=0.1), fitted
    assert state_probability(fitted, X[0]) == pytest.approx(1.0 / (1.0 + np.exp(-(fitted[0] + X[0] @ fitted[1:]))))
    with pytest.raises(ValueError, match="one class"):
        fit_logistic(X, np.ones(len(X), bool))


def test_threshold_and_states():
    p = np.array([0.05, 0.1, 0.2, 0.7, 0.8, 0.95])
    on = np.array([False, False, False, True, True, True])
    t = choose_lost_threshold(p, on)
    assert 0.2 < t <= 0.7
    assert lost_precision_recall(p < t, on) == (1.0, 1.0)
    assert state_of_probability(0.1, 0.3, 0.8) == "lost"
    assert state_of_probability(0.5, 0.3, 0.8) == "uncertain"
    assert state_of_probability(0.8, 0.3, 0.8) == "tracked"


def test_lost_holds_until_the_score_regains_the_higher_threshold():
    # lost below 0.8; once lost, lost until 0.9
    assert held_state(0.85, False, 0.8, 0.8, 0.9) == "tracked"
    assert held_state(0.85, True, 0.8, 0.8, 0.9) == "lost"
    assert held_state(0.90, True, 0.8, 0.8, 0.9) == "tracked"
    assert held_state(0.85, True, 0.8, 0.8, 0.0) == "tracked"  # 0 (or <= lost_below): no hysteresis
    assert held_state(0.6, True, 0.5, 0.8, 0.7) == "lost" and held_state(0.75, True, 0.5, 0.8, 0.7) == "uncertain"
    p = [0.95, 0.5, 0.85, 0.88, 0.95, 0.85, 0.7, 0.85]
    assert states_of_probabilities(p, 0.8, 0.8, 0.9) == ["tracked", "lost", "lost", "lost", "tracked", "tracked", "lost", "lost"]
    assert states_of_probabilities(p, 0.8, 0.8, 0.0) == [state_of_probability(v, 0.8, 0.8) for v in p]


def _flicker_sequences():
    """Two sequences whose target hides for 6 frames: the probability falls to 0.3 on the first hidden
    frame, then an occluder scores 0.82-0.86 (above lost_below 0.8) for the rest; 0.95 while visible."""
    p, on, ids = [], [], []
    for k in range(2):
        seq = [0.95] * 10 + [0.3, 0.84, 0.82, 0.86, 0.83, 0.85] + [0.95] * 10
        p += seq
        on += [True] * 10 + [False] * 6 + [True] * 10
        ids += [f"s{k}"] * len(seq)
    return np.array(p), np.array(on), ids


def test_the_regain_threshold_is_chosen_on_sequences_in_order():
    p, on, ids = _flicker_sequences()
    # frame by frame at 0.8, 5 of 6 hidden frames look tracked; a hold above 0.86 catches them all
    assert lost_precision_recall(p < 0.8, on) == (1.0, pytest.approx(1 / 6))
    t = choose_regain_threshold(p, on, ids, 0.8, 0.8)
    assert 0.86 < t <= 0.95
    said = held_lost(p, ids, 0.8, 0.8, t)
    assert lost_precision_recall(said, on) == (1.0, 1.0)
    # where the frames alone are right, no hold is chosen (the tie keeps lost_below)
    clean = np.where(on, 0.95, 0.3)
    assert choose_regain_threshold(clean, on, ids, 0.8, 0.8) == 0.8
    # the hold must not run across sequences: a sequence that ends lost does not hold the next one's start
    ids2 = ["a"] * 16 + ["b"] * 10
    p2 = np.array([0.95] * 10 + [0.3] * 6 + [0.85] * 10)
    assert not held_lost(p2, ids2, 0.8, 0.8, 0.9)[16:].any()
    with pytest.raises(ValueError, match="sequence ids"):
        choose_regain_threshold(p, on, ids[:-1], 0.8, 0.8)
    with pytest.raises(ValueError, match="truths"):
        choose_regain_threshold(p, on[:-1], ids, 0.8, 0.8)


def test_samples_round_trip_and_refuse_other_features(tmp_path):
    rng = np.random.default_rng(0)
    n, d = 6, len(STATE_FEATURES)
    s = StateSamples(rng.random((n, d)), np.array([True, False] * 3), rng.random(n), ["tracked", "lost"] * 3,
                     ["a|clean|seed=0"] * 3 + ["b|occlusion=20|seed=0"] * 3)
    s.save(tmp_path / "s.npz")
    back = StateSamples.load(tmp_path / "s.npz")
    assert np.array_equal(back.X, s.X) and np.array_equal(back.on_target, s.on_target)
    assert back.states == s.states and back.sources == s.sources and np.array_equal(back.scores, s.scores)
    np.savez(tmp_path / "old.npz", X=s.X[:, :-1], on_target=s.on_target, scores=s.scores,
             states=np.array(s.states), sources=np.array(s.sources))  # no feature names, one feature short
    with pytest.raises(ValueError, match="old.npz.*other state features"):
        StateSamples.load(tmp_path / "old.npz")
    with pytest.raises(ValueError, match="cannot read"):
        StateSamples.load(tmp_path / "missing.npz")


def test_calibration_error():
    y = np.array([1, 0, 1, 0], float)
    assert calibration_error(np.full(4, 0.5), y)["ece"] == pytest.approx(0.0)
    assert calibration_error(np.full(4, 0.9), y)["ece"] == pytest.approx(0.4)
    assert calibration_error(y, y) == {"ece": 0.0, "brier": 0.0}


def test_config_checks_the_state_model():
    n = len(STATE_FEATURES) + 1
    TrackerConfig(state_model="calibrated", state_weights=tuple([0.0] * n))
    with pytest.raises(ConfigError, match="state_weights"):
        TrackerConfig(state_model="calibrated")
    with pytest.raises(ConfigError, match="state_weights"):
        TrackerConfig(state_model="calibrated", state_weights=tuple([float("nan")] * n))
    with pytest.raises(ConfigError, match="state_lost_below"):
        TrackerConfig(state_lost_below=0.9, state_tracked_above=0.5)
    with pytest.raises(ConfigError, match="state_model"):
        TrackerConfig(state_model="oracle")
    with pytest.raises(ConfigError, match="state_regain_above"):
        TrackerConfig(state_regain_above=1.5)
    with pytest.raises(ConfigError, match="state_learn_above"):
        TrackerConfig(state_learn_above=-0.1)


def test_state_file_must_match_this_version_features(tmp_path):
    good = {"features": list(STATE_FEATURES), "tracker": {"state_model": "calibrated"}}
    (tmp_path / "a.json").write_text(json.dumps(good))
    assert read_state_file(tmp_path / "a.json") == {"state_model": "calibrated"}
    (tmp_path / "b.json").write_text(json.dumps({**good, "features": list(STATE_FEATURES)[:-1]}))
    with pytest.raises(ValueError, match="refit"):
        read_state_file(tmp_path / "b.json")
    with pytest.raises(ValueError, match="cannot read"):
        read_state_file(tmp_path / "missing.json")


def test_the_calibrated_state_reports_the_model_and_leaves_the_boxes_alone(lite0):
    """Same boxes as ATOM's state; score = sigmoid of the weights on the frame's features; state from the thresholds."""
    frames, boxes = frames_with_target(7)
    n = len(STATE_FEATURES) + 1
    w = np.zeros(n)
    w[0], w[1 + FEATURE["score"]] = -2.0, 4.0  # p = sigmoid(4 s1 - 2)
    runs = {}
    for model in ("classifier", "calibrated"):
        tr = Tracker(lite0, None, quick(use_iou_net=False, state_model=model, state_weights=tuple(w) if model == "calibrated" else (),
                                       state_lost_below=0.3, state_tracked_above=0.7))
        tr.initialize(frames[0], boxes[0])
        outs, feats = [], []
        for f in frames[1:]:
            outs.append(tr.track(f))
            feats.append(tr.state_features.copy())
        runs[model] = (outs, feats)
    (a, fa), (b, fb) = runs["classifier"], runs["calibrated"]
    for oa, ob, f in zip(a, b, fb):
        assert np.array_equal(oa.box, ob.box)
        assert oa.state in STATE_OF_FLAG.values()
        s1 = f[FEATURE["score"]]
        assert oa.score == pytest.approx(s1, abs=1e-9) or s1 in (-0.5, 1.5)
        p = 1.0 / (1.0 + math.exp(-(4.0 * s1 - 2.0)))
        assert ob.score == pytest.approx(p)
        assert ob.state == ("lost" if p < 0.3 else "tracked" if p >= 0.7 else "uncertain")
    assert np.allclose(np.stack(fa), np.stack(fb))


def test_the_lost_hold_changes_the_reported_state_only(lite0):
    """With ``state_regain_above`` the tracker reports exactly :func:`states_of_probabilities` of its own
    scores; boxes and scores are those of the run without it."""
    frames, boxes = frames_with_target(8)
    n = len(STATE_FEATURES) + 1
    w = np.zeros(n)
    w[0], w[1 + FEATURE["score"]] = -2.0, 4.0

    def run(lost_below, regain):
        tr = Tracker(lite0, None, quick(use_iou_net=False, state_model="calibrated", state_weights=tuple(w),
                                       state_lost_below=lost_below, state_tracked_above=lost_below,
                                       state_regain_above=regain))
        tr.initialize(frames[0], boxes[0])
        return [tr.track(f) for f in frames[1:]]

    base = run(0.0, 0.0)
    scores = np.array([o.score for o in base])
    k = int(np.argmin(scores[:4]))
    lost_below = float(scores[k]) + 1e-9  # frame k is lost ...
    assert (scores[k + 1:] >= lost_below).any()  # ... and a later frame would be tracked on its own
    for regain in (0.0, float(np.median(scores)), 1.0):
        outs = run(lost_below, regain)
        assert [o.score for o in outs] == pytest.approx(list(scores), abs=0)
        assert all(np.array_equal(a.box, b.box) for a, b in zip(outs, base))
        assert [o.state for o in outs] == states_of_probabilities(scores, lost_below, lost_below, regain)
    held = [o.state for o in run(lost_below, 1.0)]
    first = held.index("lost")
    assert set(held[first:]) == {"lost"} and held != [state_of_probability(v, lost_below, lost_below) for v in scores]


def test_collected_samples_mark_hidden_frames_off_the_target(lite0):
    from comet_tracker.data.sequence import Sequence

    frames, boxes = frames_with_target(8)
    visible = np.ones(8, bool)
    visible[5:] = False
    seq = Sequence("toy", [], boxes, visible=visible, loader=lambda i: frames[i], num_frames=8)
    tr = Tracker(lite0, None, quick(use_iou_net=False))
    s = collect_state_samples(tr, seq, "clean")
    assert len(s) == 7 and s.X.shape == (7, len(STATE_FEATURES))
    assert not s.on_target[4:].any()  # frames 5-7 are hidden
    assert s.on_target[:4].all()  # the toy target is easy: tracked while visible
    fitted = fit_state_model(s, l2=1e-2)
    assert fitted["tracker"]["state_model"] == "calibrated" and len(fitted["tracker"]["state_weights"]) == len(STATE_FEATURES) + 1
    assert fitted["fit"]["frames"] == 7
    t = fitted["tracker"]
    assert t["state_regain_above"] == 0.0 or t["state_lost_below"] < t["state_regain_above"] < 1.0
    assert fit_state_model(s, l2=1e-2, regain=False)["tracker"]["state_regain_above"] == 0.0
    both = StateSamples()
    both.extend(s)
    both.extend(s)
    assert len(both) == 14 and both.sources[0] == "toy|clean"


def test_the_default_model_ships_its_fitted_state_and_atom_s_is_one_setting_away():
    from comet_tracker import load_tracker
    from comet_tracker.models.zoo import bundled_weight_path, get_entry

    entry = get_entry("comet-lite0")
    assert entry.state_file is not None
    settings = read_state_file(bundled_weight_path(entry.state_file))  # features match this version
    tr = load_tracker("comet-lite0")
    assert tr.config.state_model == "calibrated"
    assert list(tr.config.state_weights) == pytest.approx(settings["state_weights"])
    assert 0.0 < tr.config.state_lost_below <= tr.config.state_tracked_above < 1.0
    assert load_tracker("comet-lite0", state_model="classifier").config.state_model == "classifier"
    assert tr.config.out_of_view_veto and tr.config.camera_motion_compensation  # the veto needs the camera's motion


@pytest.mark.parametrize("gate", [False, True])
def test_a_frame_the_state_model_disbelieves_is_not_learnt_from(lite0, gate):
    """Weights that call every frame lost: with state_gates_learning the classifier stores no new
    sample (its memory holds the first frame's only); without it, ATOM's flag decides as before."""
    frames, boxes = frames_with_target(7)
    w = np.zeros(len(STATE_FEATURES) + 1)
    w[0] = -10.0  # p ~ 5e-5 on every frame
    tr = Tracker(lite0, None, quick(use_iou_net=False, overlap_stages=False, state_model="calibrated",
                                   state_weights=tuple(w), state_gates_learning=gate))
    tr.initialize(frames[0], boxes[0])
    first = tr.classifier.num_stored
    outs = [tr.track(f) for f in frames[1:]]
    assert all(o.state == "lost" for o in outs)
    if gate:
        assert tr.classifier.num_stored == first
    else:
        assert tr.classifier.num_stored == first + len(outs)  # the toy target is found on every frame


@pytest.mark.parametrize("learn_above", [0.0, 0.8])
def test_the_learning_gate_can_ask_for_more_than_not_lost(lite0, learn_above):
    """p = sigmoid(0.5) ~ 0.62 on every frame: above lost_below 0.5 (tracked), so the gate learns from
    every frame unless ``state_learn_above`` asks for more than that (0.8: none)."""
    frames, boxes = frames_with_target(6)
    w = np.zeros(len(STATE_FEATURES) + 1)
    w[0] = 0.5
    tr = Tracker(lite0, None, quick(use_iou_net=False, overlap_stages=False, state_model="calibrated",
                                   state_weights=tuple(w), state_lost_below=0.5, state_tracked_above=0.5,
                                   state_gates_learning=True, state_learn_above=learn_above))
    tr.initialize(frames[0], boxes[0])
    first = tr.classifier.num_stored
    outs = [tr.track(f) for f in frames[1:]]
    assert all(o.state == "tracked" for o in outs)
    assert tr.classifier.num_stored == (first if learn_above > 0.62 else first + len(outs))
