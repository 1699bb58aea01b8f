"""load_tracker on training outputs: a checkpoint folder or a run folder gives its head; zoo names still win."""
from __future__ import annotations

import pytest
import torch

from comet_tracker.models.checkpoint import head_file, load_head, save_head
from comet_tracker.models.zoo import resolve
from comet_tracker.track.tracker import load_tracker


def _run_folder(tmp_path, steps=(10, 20)):
    net, _ = load_head(resolve("comet-lite0").head_path)
    run = tmp_path / "run"
    for step in steps:
        ck = run / "checkpoints" / f"step_{step:08d}"
        ck.mkdir(parents=True)
        with torch.no_grad():
            next(net.parameters()).add_(1.0)  # each checkpoint's weights differ
        save_head(net, ck / "head.safetensors")
        torch.save({"step": step}, ck / "state.pt")
    (run / "checkpoints" / "latest").write_text(f"step_{steps[-1]:08d}\n")
    return run, net


def _first_weight(tracker) -> torch.Tensor:
    return next(tracker.head.parameters()).detach()


def test_run_and_checkpoint_folders_load_their_heads(tmp_path):
    run, newest = _run_folder(tmp_path)
    assert head_file(run) == run / "checkpoints" / "step_00000020" / "head.safetensors"
    t = load_tracker(str(run))
    assert torch.equal(_first_weight(t), next(newest.parameters()))
    older = load_tracker(str(run / "checkpoints" / "step_00000010"))
    assert not torch.equal(_first_weight(older), _first_weight(t))
    # the final head of a finished run wins over its checkpoints
    save_head(load_head(resolve("comet-lite0").head_path)[0], run / "head.safetensors")
    shipped, _ = load_head(resolve("comet-lite0").head_path)
    assert torch.equal(_first_weight(load_tracker(str(run))), next(shipped.parameters()))


def test_an_empty_folder_is_a_clear_error_and_zoo_names_win_over_folders(tmp_path, monkeypatch):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no head.safetensors and no complete checkpoint"):
        load_tracker(str(tmp_path / "empty"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "comet-lite0").mkdir()  # e.g. an eval results subfolder
    t = load_tracker("comet-lite0")
    shipped, _ = load_head(resolve("comet-lite0").head_path)
    assert torch.equal(_first_weight(t), next(shipped.parameters()))
