"""The re-detection verifier (``redetect_verifier_weights``): its evidence, its settings, the candidate
collection it is fitted on, and the shipped tracker refusing a look-alike the fixed floors take."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from comet_tracker.config import ConfigError
from comet_tracker.data.sequence import Sequence
from comet_tracker.eval.redetect_fit import CandidateSamples, collect_candidates, decisions, fit_verifier, probabilities
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.redetect_verifier import (REDETECT_FEATURES, candidate_features, read_verifier_file,
                                                   shifted_agreement)
from comet_tracker.track.redetection import grey_patch, template_agreement
from comet_tracker.track.sequence_state import SequenceState


def _texture(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (14, 14, 3), dtype=np.uint8)


def _frame(pastes: list[tuple[np.ndarray, tuple[int, int]]]) -> np.ndarray:
    img = (np.random.default_rng(0).random((120, 160, 3)) * 40 + 100).astype(np.uint8)
    for tex, (x, y) in pastes:
        img[y:y + tex.shape[0], x:x + tex.shape[1]] = tex
    return img


def _state(template: np.ndarray, **fields) -> SequenceState:
    st = SequenceState.__new__(SequenceState)
    st.redetect_template, st.recent_template = template, None
    st.typical_score = None
    for k, v in fields.items():
        setattr(st, k, v)
    return st


def test_shifted_agreement_forgives_a_box_a_few_pixels_off_but_not_another_texture():
    target = _texture(1)
    img = _frame([(target, (40, 50)), (_texture(2), (110, 60))])
    template = grey_patch(img, np.array([40.0, 50.0, 14.0, 14.0]))
    size = np.array([14.0, 14.0])
    assert shifted_agreement(img, np.array([47.0, 57.0]), size, template) == pytest.approx(1.0, abs=1e-5)
    off = np.array([49.0, 55.0])  # 2 px right and up: a fixed-place correlation loses most of it
    fixed = template_agreement(img, _state(template), off, size)
    assert fixed < 0.6
    assert shifted_agreement(img, off, size, template) == pytest.approx(1.0, abs=1e-5)
    assert shifted_agreement(img, np.array([117.0, 67.0]), size, template) < 0.5  # another texture
    assert shifted_agreement(img, np.array([-50.0, -50.0]), size, template) is None  # no pixels
    assert shifted_agreement(img, np.array([47.0, 57.0]), size, None) is None


def test_candidate_features_are_what_their_names_say():
    img = _frame([(_texture(1), (40, 50))])
    template = grey_patch(img, np.array([40.0, 50.0, 14.0, 14.0]))
    st = _state(template, typical_score=0.5, target_sz=np.array([10.0, 10.0]), pos=np.array([20.0, 20.0]))
    f = candidate_features(st, img, np.array([47.0, 57.0]), np.array([14.0, 14.0]), 0.6, 0.15, 0.7, True)
    v = dict(zip(REDETECT_FEATURES, f))
    assert len(f) == len(REDETECT_FEATURES) and np.isfinite(f).all()
    assert v["score"] == pytest.approx(0.6) and v["score_ratio"] == pytest.approx(1.2)
    assert v["distractor_ratio"] == pytest.approx(0.25) and v["predicted_iou"] == pytest.approx(0.7)
    assert v["first_agreement"] == pytest.approx(1.0, abs=1e-5)
    assert v["recent_agreement"] == v["first_agreement"]  # no recent look yet: the first one stands in
    assert v["size_change"] == pytest.approx(abs(math.log(196 / 100)))
    assert v["ring"] == 1.0
    # no head and no typical peak yet: neutral values, never NaN
    st.typical_score = None
    g = dict(zip(REDETECT_FEATURES, candidate_features(st, img, np.array([-90.0, -90.0]), np.array([5.0, 5.0]),
                                                        0.6, 0.0, None, False)))
    assert g["score_ratio"] == 1.0 and g["predicted_iou"] == 0.0 and g["first_agreement"] == 0.0 and g["ring"] == 0.0


def test_verifier_settings_are_checked():
    assert TrackerConfig().redetect_verifier_weights == ()  # off: the floors decide, as before
    n = len(REDETECT_FEATURES) + 1
    TrackerConfig(redetect_verifier_weights=tuple([0.0] * n))
    for bad in ([0.0] * (n - 1), [float("nan")] * n):
        with pytest.raises(ConfigError, match="redetect_verifier_weights"):
            TrackerConfig(redetect_verifier_weights=tuple(bad))
    with pytest.raises(ConfigError, match="redetect_verifier_min"):
        TrackerConfig(redetect_verifier_min=1.5)


def test_verifier_file_must_match_this_version_features(tmp_path):
    good = {"features": list(REDETECT_FEATURES), "tracker": {"redetect_verifier_min": 0.5}}
    (tmp_path / "a.json").write_text(json.dumps(good))
    assert read_verifier_file(tmp_path / "a.json") == {"redetect_verifier_min": 0.5}
    (tmp_path / "b.json").write_text(json.dumps({**good, "features": list(REDETECT_FEATURES)[:-1]}))
    with pytest.raises(ValueError, match="fit_redetect_verifier"):
        read_verifier_file(tmp_path / "b.json")


def _samples() -> CandidateSamples:
    """Three searches: the first offers a look-alike (best score) and the target, the second only a
    look-alike, the third only the target."""
    X = np.zeros((4, len(REDETECT_FEATURES)))
    X[:, 4] = [0.1, 0.9, 0.2, 0.8]  # first_agreement
    return CandidateSamples(X, np.array([False, True, False, True]), np.array([0, 0, 1, 2]),
                            np.array([0.9, 0.6, 0.7, 0.5]), ["a|v|seed=0"] * 2 + ["b|v|seed=0"] * 2)


def test_decisions_count_what_each_search_takes():
    s = _samples()
    assert decisions(s) == {"searches": 3, "with_target": 2, "true": 1, "false": 2, "true_share": 0.5,
                            "false_share": pytest.approx(2 / 3)}
    p = np.array([0.2, 0.9, 0.3, 0.8])  # a verifier that prefers agreement
    d = decisions(s, p, 0.5)
    assert (d["true"], d["false"]) == (2, 0)
    d = decisions(s, p, 0.85)  # too strict: the third search's target is refused
    assert (d["true"], d["false"]) == (1, 0)


def test_a_fitted_verifier_ranks_by_the_evidence_and_samples_round_trip(tmp_path):
    s = _samples()
    w = fit_verifier(s, l2=1e-3)
    p = probabilities(w, s)
    assert p[1] > p[0] and p[3] > p[2] and w[1 + REDETECT_FEATURES.index("first_agreement")] > 0
    s.save(tmp_path / "c.npz")
    back = CandidateSamples.load(tmp_path / "c.npz")
    np.testing.assert_array_equal(back.X, s.X)
    assert back.sources == s.sources and back.calls.tolist() == [0, 0, 1, 2]
    merged = CandidateSamples()
    merged.extend(s)
    merged.extend(back)
    assert merged.calls.tolist() == [0, 0, 1, 2, 3, 3, 4, 5] and merged.sequences() == ["a", "b"]
    with pytest.raises(ValueError, match="on the target and candidates off"):
        fit_verifier(s.subset(s.on_target))


def _clip(n: int = 45):
    """A framed, red-cored target tracked for 10 frames, hidden for 20, then back 380 px away; a framed
    look-alike with another core stands still in view all the time (the fixed floors accept it)."""
    rng = np.random.default_rng(0)
    base = (rng.random((360, 640, 3)) * 60 + 90).astype(np.uint8)

    def framed(seed: int) -> np.ndarray:
        t = _texture(seed)
        t[:3] = t[-3:] = t[:, :3] = t[:, -3:] = 245  # a look that survives the coarse search's downscaling
        t[3:11, 3:11] = (250, 40, 40)
        return t

    target, other = framed(1), framed(2)
    other[3:11, 3:11] = np.random.default_rng(5).integers(0, 255, (8, 8, 3))
    frames, boxes, visible = [], [], []
    for i in range(n):
        f = base.copy()
        f[200:214, 300:314] = other
        p = (100 + 2 * i, 100) if i < 10 else (None if i < 30 else (480 + (i - 30), 250))
        if p is not None:
            f[p[1]:p[1] + 14, p[0]:p[0] + 14] = target
        frames.append(f)
        boxes.append([p[0], p[1], 14, 14] if p else [118, 100, 14, 14])
        visible.append(p is not None)
    return Sequence("clip", [], np.array(boxes, float), visible=np.array(visible), loader=lambda i: frames[i],
                    num_frames=n)


def test_the_verifier_refuses_a_lookalike_the_floors_take_and_the_target_is_taken_back():
    from comet_tracker import load_tracker

    seq = _clip()
    n = len(REDETECT_FEATURES) + 1
    strict = [0.0] * n
    strict[0], strict[1 + REDETECT_FEATURES.index("score")] = -34.0, 40.0  # p >= 0.5 from a classifier peak of 0.85
    boxes = {}
    # the shipped look-alike check also refuses this look-alike (it stood beside the target while tracked):
    # off here, so that the floors and the verifier are compared alone
    for name, w in (("floors", []), ("verifier", strict)):
        t = load_tracker("comet-lite0", seed=0, redetect_verifier_weights=w, redetect_lookalike_check=False)
        t.initialize(seq.frame(0), seq.boxes[0])
        boxes[name] = np.array([t.track(seq.frame(i)).box for i in range(1, len(seq))])

    def near(b, xy):
        return np.hypot(*(b[:2] - np.asarray(xy, float))) < 5

    # the floors alone take the look-alike while the target is hidden, and stay on it
    assert any(near(b, (300, 200)) for b in boxes["floors"][14:29])
    # the verifier never does; the target is taken back within two frames of its return and kept
    assert not any(near(b, (300, 200)) for b in boxes["verifier"])
    back = [i + 1 for i in range(29, len(seq) - 1) if near(boxes["verifier"][i], seq.boxes[i + 1][:2])]
    assert back and back[0] <= 32, back
    # the candidates it judged, with their truth: the hidden frames' look-alike, then the target
    s = collect_candidates(load_tracker("comet-lite0", seed=0, redetect_verifier_weights=strict,
                                        redetect_lookalike_check=False), seq, "clip")
    assert len(s) >= 3 and s.on_target.any() and not s.on_target.all()
    assert s.on_target[-2:].any() and not s.on_target[:-2].any()
    assert np.all(s.scores[~s.on_target] < s.scores[s.on_target].min())
