"""The bundled default model ``comet-lite0``: integrity, accuracy on a small synthetic target, and the demo."""
from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from comet_tracker import load_tracker
from comet_tracker.models import zoo
from comet_tracker.models.checkpoint import load_head

HEAD = zoo.bundled_weight_path("comet-lite0.safetensors")
pytestmark = pytest.mark.skipif(not HEAD.is_file(), reason="comet-lite0 head not installed")


def test_bundled_head_matches_its_recorded_sha256():
    digest = hashlib.sha256(HEAD.read_bytes()).hexdigest()
    assert zoo.recorded_sha256("comet-lite0.safetensors") == digest  # weights/SHA256SUMS
    resolved = zoo.resolve("comet-lite0")
    assert resolved.head_path == HEAD and resolved.head_sha256 == digest
    net, card = load_head(HEAD, expected_sha256=digest)
    assert card["variant"] == "comet" and card["backbone"] == "efficientnet_lite0"
    # the card states what the model card must: data, iterations, hardware
    for key in ("training", "data", "iterations", "hardware", "wall_time_s"):
        assert key in card, key
    assert not net.training  # load_head returns the network ready for tracking


def test_atom_baseline_is_bundled_and_verified():
    """``atom-lite0`` (alias ``atom``): the paper's baseline head, shipped beside comet-lite0."""
    path = zoo.bundled_weight_path("atom-lite0.safetensors")
    if not path.is_file():
        pytest.skip("atom-lite0 head not installed")
    entry = zoo.get_entry("atom")
    assert entry.name == "atom-lite0" and zoo.resolve("atom").head_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    tracker = load_tracker("atom")
    assert tracker.head.is_atom and not tracker.head.config.has_cle_head
    frames, box = _small_target_clip()
    tracker.initialize(frames[0], box)
    out = tracker.track(frames[1])
    assert np.all(np.isfinite(out.box)) and out.state in ("tracked", "uncertain", "lost")


def test_the_fast_preset_is_the_same_head_on_a_smaller_search_crop():
    """``comet-lite0-fast``: comet-lite0's verified head, a 128 px crop covering 128/288 of the paper's
    search area (the target keeps its trained pixel size), one Algorithm-2 step; overrides still win."""
    fast, base = zoo.get_entry("comet-lite0-fast"), zoo.get_entry("comet-lite0")
    assert fast.head_file == base.head_file and zoo.resolve("comet-lite0-fast").head_sha256 == zoo.resolve("comet-lite0").head_sha256
    tracker = load_tracker("comet-lite0-fast")
    cfg = tracker.config
    assert cfg.box_refinement_iter == 1 and cfg.camera_motion_compensation and cfg.redetection
    assert cfg.max_scale_change == 1.05  # the head's card settings apply under the preset's
    assert cfg.scale_filter == "dsst" and cfg.scale_filter_weight == 0.5
    assert cfg.scale_filter_aspect_weight == 0.0  # the aspect filter lost on the selection set for this preset
    assert not cfg.redetect_on_state  # so did the state-started re-detection
    frames, box = _small_target_clip(4)
    tracker.initialize(frames[0], box)
    assert tracker.crop_size == 128
    # the target covers the same crop pixels as in comet-lite0's 288 px crop
    ref = load_tracker("comet-lite0", min_image_sample_size=288.0**2, max_image_sample_size=288.0**2,
                       search_area_scale=5.0)  # the paper's crop
    ref.initialize(frames[0], box)
    in_crop = lambda t: float(np.sqrt(np.prod(t.target_sz))) / t.target_scale  # noqa: E731  (crop pixels)
    assert ref.crop_size == 288 and in_crop(tracker) == pytest.approx(in_crop(ref), rel=1e-3)
    for f in frames[1:4]:
        out = tracker.track(f)
        assert np.all(np.isfinite(out.box)) and out.state in ("tracked", "uncertain", "lost")
    assert load_tracker("comet-lite0-fast", box_refinement_iter=5).config.box_refinement_iter == 5
    card = zoo.bundled_weight_path("comet-lite0-fast.md").read_text()
    assert "NanoTrack" in card and "AUC" in card and "ms" in card  # accuracy stated next to speed


def test_load_tracker_refuses_a_tampered_bundled_head(monkeypatch):
    entry = zoo.get_entry("comet-lite0")
    fake = "0" * 64
    monkeypatch.setitem(zoo.ZOO, "comet-lite0", zoo.ZooEntry(**{**entry.__dict__, "head_sha256": fake}))
    with pytest.raises(ValueError, match="sha256"):
        load_tracker("comet-lite0")


def test_shipped_model_carries_its_tracker_settings_and_overrides_win():
    """The card's ``tracker`` table (the scale-drift bounds) applies by zoo name and by file path alike,
    and ``load_tracker`` keyword overrides (e.g. the paper's behaviour) take precedence."""
    _, card = load_head(HEAD)
    settings = card.get("tracker") or {}
    assert settings.get("max_scale_change") == 1.05 and settings.get("max_aspect_change") == 1.1
    by_name, by_path = load_tracker("comet-lite0"), load_tracker(str(HEAD))
    for t in (by_name, by_path):
        assert (t.config.max_scale_change, t.config.max_aspect_change) == (1.05, 1.1)
    # the zoo entry's drone-video settings come with the name; the head file alone keeps the paper's
    assert by_name.config.out_of_view_veto and not by_path.config.out_of_view_veto
    # a loss after a camera that followed its target stays in the image (zoo); the file alone keeps
    # the paper's occlusion behaviour
    assert (by_name.config.lost_motion_model, by_name.config.adaptive_miss_ratio) == ("adaptive", 0.5)
    assert by_name.config.out_of_view_keeps_velocity and not by_path.config.out_of_view_keeps_velocity
    assert by_path.config.lost_motion_model == "none"
    assert (by_name.config.scale_filter, by_name.config.scale_filter_weight) == ("dsst", 0.5)
    assert by_name.config.scale_filter_aspect_weight == 0.25  # the aspect filter too (last section of the card)
    # the state-started re-detection, near the current place and only for a higher-scoring candidate
    assert by_name.config.redetect_on_state and not by_path.config.redetect_on_state
    assert (by_name.config.redetect_on_state_margin, by_name.config.redetect_on_state_reach) == (0.0, 1.5)
    assert by_name.config.redetect_backoff_after == 30 and by_path.config.redetect_backoff_after == 0
    # the search after a loss grows from the lost position (zoo); the file alone searches the whole frame
    assert by_name.config.redetect_reach_growth == 0.5 and by_path.config.redetect_reach_growth == 0.0
    assert load_tracker("comet-lite0-fast").config.redetect_reach_growth == 0.0
    # the look-alike check, against the last frame the state was sure of (zoo); off for the file alone
    assert by_name.config.redetect_lookalike_check and not by_path.config.redetect_lookalike_check
    assert by_name.config.redetect_lookalike_min_state == 0.9
    assert by_path.config.scale_filter == "none"  # the head alone sizes the box, as in the paper
    paper = load_tracker("comet-lite0", max_scale_change=0.0, max_aspect_change=0.0)
    assert (paper.config.max_scale_change, paper.config.max_aspect_change) == (0.0, 0.0)


@pytest.mark.parametrize("damage", ["truncate", "flip_weight_byte", "garbage"])
def test_corrupted_or_truncated_weights_give_a_clear_error(tmp_path, damage):
    bad = tmp_path / "head.safetensors"
    shutil.copyfile(HEAD, bad)
    data = bytearray(bad.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip_weight_byte":
        data[-1000] ^= 0xFF  # inside the tensor payload: only the card's weight digest can notice
    else:
        data = bytearray(b"not a safetensors file at all" * 10)
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=str(bad.name)):
        load_tracker(str(bad))


def _small_target_clip(frames: int = 2):
    from comet_tracker.data.synthetic import SynthConfig, make_sequence

    seq = make_sequence(SynthConfig.clean(width=320, height=240, min_target_size=14.0), seed=1, frames=frames)
    return [seq.frame(i) for i in range(frames)], seq.boxes[0]


def test_shipped_model_tracks_a_small_synthetic_target():
    """Centre error below the target size (sqrt(w*h)) on most frames of a generated aerial clip."""
    from comet_tracker.data.synthetic import SynthConfig, make_sequence

    cfg = SynthConfig.clean(width=640, height=360, min_target_size=14.0, max_target_area=0.0025,
                            camera_motion_probability=1.0, scene_weights={"photo": 0.0, "rural": 1.0, "urban": 0.0,
                                                                          "park": 0.0, "water": 0.0, "flat": 0.0})
    seq = make_sequence(cfg, seed=3, frames=40)
    tracker = load_tracker("comet-lite0")
    tracker.initialize(seq.frame(0), seq.boxes[0])
    hits = []
    for i in range(1, len(seq)):
        out = tracker.track(seq.frame(i))
        assert np.all(np.isfinite(out.box)) and out.box[2] >= 1 and out.box[3] >= 1
        gt = seq.boxes[i]
        err = np.hypot(*((out.box[:2] + out.box[2:] / 2) - (gt[:2] + gt[2:] / 2)))
        hits.append(err < np.sqrt(gt[2] * gt[3]))
    assert np.mean(hits) >= 0.8, f"centre error below target size on only {np.mean(hits):.0%} of frames"


@pytest.mark.slow
def test_demo_writes_its_files(tmp_path):
    from comet_tracker.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--output", str(out), "--frames", "12"]) == 0
    for name in ("comet.mp4", "boxes.txt", "metrics.json", "success.png", "precision.png", "preview.jpg"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    rows = (out / "boxes.txt").read_text().strip().splitlines()
    assert len(rows) == 12 and rows[0].endswith(",init")
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["trackers"]) == {"comet-lite0", "csrt"}
    for block in metrics["trackers"].values():
        o = block["overall"]
        assert 0.0 <= o["auc"] <= 1.0 and 0.0 <= o["precision"] <= 1.0 and o["fps"] > 0
