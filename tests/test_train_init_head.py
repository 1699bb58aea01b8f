"""model.init_head: fine-tuning starts from the given head's weights, and only from a matching network."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from comet_tracker.models.checkpoint import load_head, save_head
from comet_tracker.models.zoo import resolve
from comet_tracker.train.config import load_train_config
from comet_tracker.train.trainer import _build_network, _effective_reference_proposals, _load_initial_head

REPO = Path(__file__).resolve().parents[1]


def _net(config: str):
    cfg = load_train_config(REPO / "configs" / config)
    return _build_network(cfg, _effective_reference_proposals(cfg))


def test_the_bundled_head_by_zoo_name_and_a_checkpoint_folder(tmp_path):
    shipped, _ = load_head(resolve("comet-lite0").head_path)
    net = _net("comet-lite0.toml")
    assert not all(torch.equal(a, b) for a, b in zip(net.state_dict().values(), shipped.state_dict().values()))
    _load_initial_head(net, "comet-lite0")
    for (k, a), b in zip(net.state_dict().items(), shipped.state_dict().values()):
        assert torch.equal(a, b), k
    # a checkpoint folder holding head.safetensors (what the trainer writes)
    (tmp_path / "step_00000010").mkdir()
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
    save_head(net, tmp_path / "step_00000010" / "head.safetensors")
    other = _net("comet-lite0.toml")
    _load_initial_head(other, str(tmp_path / "step_00000010"))
    for (k, a), b in zip(other.state_dict().items(), net.state_dict().values()):
        assert torch.equal(a, b), k


def test_a_head_of_another_network_is_refused():
    with pytest.raises(ValueError, match=r"model.init_head atom-lite0: its network differs .*variant"):
        _load_initial_head(_net("comet-lite0.toml"), "atom-lite0")
