"""Another head under a zoo model's preset (``load_tracker(name, head=...)``, ``eval --head``, ``track --head``).

A head trained with ``comet-tracker train`` carries no tracker settings of its own, so ``--model
PATH`` runs it with the paper's; ``head=`` runs it as the zoo name's tracker instead: the zoo entry's
settings and the bundled card's size bounds, not the lost-state fit of the bundled head.
"""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.cli import main
from comet_tracker.config import describe_differences
from comet_tracker.eval.runner import resolve_tracker
from comet_tracker.models.checkpoint import file_sha256, load_head, read_card, save_head
from comet_tracker.models.zoo import resolve
from comet_tracker.track.loading import load_model
from comet_tracker.track.tracker import load_tracker


def _own_head(folder, shift: float = 1e-3, card=None):
    """A run folder whose final head is the bundled one with its first weight shifted (a fine-tune)."""
    net, _ = load_head(resolve("comet-lite0").head_path)
    with torch.no_grad():
        next(net.parameters()).add_(shift)
    folder.mkdir(parents=True, exist_ok=True)
    save_head(net, folder / "head.safetensors", card)
    return folder, net


def _write_sequence(root, name: str, frames: int = 6) -> None:
    rng = np.random.default_rng(0)
    background = rng.integers(60, 120, (96, 128, 3)).astype(np.uint8)
    img = root / name / "img"
    img.mkdir(parents=True)
    rows = []
    for i in range(frames):
        x, y = 40 + 2 * i, 30 + i
        f = background.copy()
        f[y:y + 14, x:x + 14] = (230, 40, 40)
        cv2.imwrite(str(img / f"{i + 1:06d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        rows.append(f"{x},{y},14,14")
    (root / name / "groundtruth.txt").write_text("\n".join(rows) + "\n")


def test_a_head_under_the_preset_gets_its_settings_not_its_lost_state_fit(tmp_path):
    run, net = _own_head(tmp_path / "ft")
    assert read_card(run / "head.safetensors").get("tracker") is None  # a trained head has no tracker table
    bundled = load_model("comet-lite0")
    own = load_model("comet-lite0", head=run)
    assert own.name == "comet-lite0+ft"
    assert torch.equal(next(own.head.parameters()), next(net.parameters()))
    assert not torch.equal(next(own.head.parameters()), next(bundled.head.parameters()))
    changed = describe_differences(bundled.config, own.config)
    # the whole preset holds (crop, steps, drone-video settings, the bundled card's size bounds) ...
    assert own.config.max_scale_change == bundled.config.max_scale_change == 1.05
    assert own.config.search_area_scale == bundled.config.search_area_scale
    # ... except the lost state fitted on the bundled head's evidence
    assert changed and all(line.startswith("extensions.state_") for line in changed), changed
    assert own.config.state_model == "classifier"
    # the bare checkpoint is the paper's tracker: the preset is what head= adds
    bare = load_model(str(run))
    assert bare.config.max_scale_change != 1.05 and bare.config.search_area_scale != bundled.config.search_area_scale
    # the head's own card table and the caller's overrides come after the preset
    own_card, _ = _own_head(tmp_path / "carded", card={"tracker": {"max_scale_change": 1.2}})
    assert load_model("comet-lite0", head=own_card).config.max_scale_change == 1.2
    assert load_model("comet-lite0", head=own_card, overrides={"max_scale_change": 1.3}).config.max_scale_change == 1.3


def test_head_errors_are_clear(tmp_path):
    run, _ = _own_head(tmp_path / "ft")
    with pytest.raises(ValueError, match="checkpoint path, not a zoo name"):
        load_tracker(str(run), head=run)
    with pytest.raises(FileNotFoundError, match="^head: .*not found"):
        load_tracker("comet-lite0", head=tmp_path / "missing")
    with pytest.raises(ValueError, match="^--head applies to COMET-family"):
        resolve_tracker("csrt", head=run, labels={"head": "--head"})
    with pytest.raises(ValueError, match="not a zoo name"):
        resolve_tracker("runs/x.safetensors", head=run)
    name, spec = resolve_tracker("comet-lite0", head=run)
    assert name == "comet-lite0+ft" and spec.head == str(run / "head.safetensors")


def test_eval_with_a_head_records_it_and_resumes_only_with_the_same_weights(tmp_path, capsys):
    data = tmp_path / "data"
    _write_sequence(data, "a")
    run, _ = _own_head(tmp_path / "ft")
    out = tmp_path / "out"
    args = ["eval", "--dataset", "folder", "--root", str(data), "--tracker", "comet-lite0", "--head", str(run),
            "--output", str(out), "--threads", "1"]
    assert main(args) == 0
    d = out / "comet-lite0+ft"
    settings = json.loads((d / "settings.json").read_text())
    assert settings["head"] == {"path": str((run / "head.safetensors").resolve()),
                                "sha256": file_sha256(run / "head.safetensors")}
    resolved = json.loads((d / "tracker_config.json").read_text())
    assert resolved["extensions"]["state_model"] == "classifier" and resolved["extensions"]["max_scale_change"] == 1.05
    boxes = np.loadtxt(d / "a.txt", delimiter=",")
    assert boxes.shape == (6, 4) and np.all(np.isfinite(boxes))
    capsys.readouterr()
    assert main(args) == 0  # the same weights: finished, nothing re-run
    _own_head(tmp_path / "ft", shift=2e-3)  # other weights at the same path mix results: refused
    assert main(args) == 1
    assert "already holds results" in capsys.readouterr().err


def test_track_with_a_head_records_it_and_a_bare_checkpoint_says_what_it_ran(tmp_path, capsys):
    data = tmp_path / "data"
    _write_sequence(data, "a")
    run, _ = _own_head(tmp_path / "ft")
    out = tmp_path / "track"
    assert main(["track", str(data / "a"), "--head", str(run), "--output", str(out), "--no-progress"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["head"] == str(run) and info["tracker"] == "comet-lite0+ft" and info["status"] == "complete"
    assert info["tracker_config"]["extensions"]["max_scale_change"] == 1.05
    assert len((out / "boxes.txt").read_text().splitlines()) == 6
    assert "note:" not in capsys.readouterr().err
    assert main(["track", str(data / "a"), "--model", str(run), "--output", str(tmp_path / "bare"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "paper's" in err and f"--head {run}" in err


def test_the_calibration_benchmark_compares_heads_under_one_preset(tmp_path):
    from comet_tracker.eval.calibration import load_model as calibration_model

    run, net = _own_head(tmp_path / "ft")
    label, tracker = calibration_model(f"comet-lite0+{run}", backbone_runtime="torch", head_backend="torch")
    assert label == "comet-lite0+ft" and tracker.name == "comet-lite0+ft"
    assert torch.equal(next(tracker.head.parameters()), next(net.parameters()))
    assert tracker.config.max_scale_change == 1.05 and tracker.config.search_area_scale == load_model("comet-lite0").config.search_area_scale
