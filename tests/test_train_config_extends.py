"""``extends = "..."`` in training configs: tables merge, lists replace, paths are relative, cycles fail."""
from __future__ import annotations

from pathlib import Path

import pytest

from comet_tracker.config import ConfigError, to_dict
from comet_tracker.train.config import load_train_config

REPO = Path(__file__).resolve().parents[1]


def test_tables_merge_and_lists_replace(tmp_path):
    (tmp_path / "base.toml").write_text(
        'seed = 3\n[schedule]\nepochs = 7\nbatch_size = 8\nsamples_per_epoch = 64\n'
        '[[data.datasets]]\nname = "synthetic"\nsplit = "train"\n[[data.datasets]]\nname = "warp"\nsplit = "train"\n'
    )
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "child.toml").write_text(
        'extends = "../base.toml"\n[schedule]\nepochs = 2\n[[data.datasets]]\nname = "warp"\nsplit = "val"\n'
    )
    cfg = load_train_config(tmp_path / "sub" / "child.toml", [("schedule.batch_size", 4)])
    assert cfg.seed == 3 and cfg.schedule.epochs == 2 and cfg.schedule.samples_per_epoch == 64
    assert cfg.schedule.batch_size == 4  # --set still applies last
    assert [(d.name, d.split) for d in cfg.data.datasets] == [("warp", "val")]  # the list is replaced whole


def test_a_chain_of_extends_and_its_errors(tmp_path):
    (tmp_path / "a.toml").write_text('seed = 1\n[schedule]\nepochs = 5\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n[schedule]\nbatch_size = 16\n')
    (tmp_path / "c.toml").write_text('extends = "b.toml"\nseed = 2\n')
    cfg = load_train_config(tmp_path / "c.toml")
    assert (cfg.seed, cfg.schedule.epochs, cfg.schedule.batch_size) == (2, 5, 16)
    (tmp_path / "a.toml").write_text('extends = "c.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_train_config(tmp_path / "c.toml")
    (tmp_path / "d.toml").write_text('extends = "nowhere.toml"\n')
    with pytest.raises(ConfigError, match="no such file"):
        load_train_config(tmp_path / "d.toml")
    (tmp_path / "e.toml").write_text("extends = 3\n")
    with pytest.raises(ConfigError, match="extends"):
        load_train_config(tmp_path / "e.toml")


def test_the_shipped_variants_differ_from_the_recipe_only_where_they_say():
    recipe = to_dict(load_train_config(REPO / "configs" / "comet-lite0.toml"))
    atom = to_dict(load_train_config(REPO / "configs" / "atom-lite0.toml"))
    assert {k: v for k, v in atom.items() if k != "model"} == {k: v for k, v in recipe.items() if k != "model"}
    assert atom["model"] == {**recipe["model"], "variant": "atom"}
    for path in sorted((REPO / "configs" / "ablations").glob("*.toml")):
        cfg = to_dict(load_train_config(path))
        assert cfg["model"] == recipe["model"] and cfg["optimizer"] == recipe["optimizer"], path.name
