"""Training config: paper defaults, strict TOML loading, overrides, dataset roots."""
from __future__ import annotations

from pathlib import Path

import pytest

from comet_tracker.config import ConfigError
from comet_tracker.train.config import (
    DatasetConfig,
    TrainConfig,
    dump_train_toml,
    load_train_config,
    parse_data_roots,
    parse_overrides,
    resolve_root,
)

REPO = Path(__file__).resolve().parents[1]


def test_defaults_are_the_papers_recipe():
    c = TrainConfig()
    p = c.processing
    assert (p.num_test_proposals, p.T1, p.test_max_iter) == (16, 0.1, 20)
    assert (p.num_reference_proposals, p.T2, p.reference_max_iter) == (7, 0.8, 200)
    assert (p.search_area_factor, p.output_size) == (5.0, 288)
    assert (p.center_jitter_factor, p.scale_jitter_factor) == (4.5, 0.5)
    assert (p.grayscale_probability, p.brightness_jitter, p.reference_flip_probability) == (0.05, 0.2, 0.5)
    assert p.sigma_factors == (0.01, 0.05, 0.1, 0.2, 0.3) and p.on_exhaust == "best"
    assert c.data.max_gap == 50 and c.loss.lambda_cle == 4.0
    o = c.optimizer
    assert (o.lr, o.weight_decay, o.lr_decay, o.lr_decay_epochs) == (1e-4, 1e-5, 0.2, 15)
    s = c.schedule
    assert (s.epochs, s.batch_size, s.samples_per_epoch, s.iterations_per_epoch) == (60, 64, 64000, 1000)


def test_paper_config_file_loads_with_its_datasets():
    c = load_train_config(REPO / "configs" / "comet-r50.toml")
    assert c.model.backbone == "resnet50" and c.model.variant == "comet"
    names = [(d.name, d.split) for d in c.data.datasets]
    assert names == [("lasot", "train"), ("got10k", "train"), ("got10k", "val"), ("nfs", None),
                     ("visdrone", "train"), ("visdrone", "val")]
    assert c.processing == TrainConfig().processing and c.optimizer == TrainConfig().optimizer


def test_smoke_config_loads():
    c = load_train_config(REPO / "configs" / "smoke.toml")
    assert c.data.datasets and c.schedule.epochs >= 1


def test_unknown_key_is_named(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[processing]\nT3 = 0.5\n[[data.datasets]]\nname = "synthetic"\n')
    with pytest.raises(ConfigError, match=r"'T3'.*processing"):
        load_train_config(f)
    f.write_text('[[data.datasets]]\nname = "synthetic"\nwieght = 2.0\n')
    with pytest.raises(ConfigError, match="wieght"):
        load_train_config(f)


def test_wrong_type_is_named(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[optimizer]\nlr = "fast"\n')
    with pytest.raises(ConfigError, match=r"optimizer\.lr"):
        load_train_config(f)
    f.write_text('[processing]\non_exhaust = "first"\n')
    with pytest.raises(ConfigError, match=r"processing\.on_exhaust"):
        load_train_config(f)
    f.write_text("[schedule]\nbatch_size = 6.5\n")
    with pytest.raises(ConfigError, match=r"schedule\.batch_size"):
        load_train_config(f)


def test_bad_values_are_named():
    with pytest.raises(ConfigError, match="T2"):
        load_train_config(data={"processing": {"T2": 1.5}})
    with pytest.raises(ConfigError, match="weight"):
        load_train_config(data={"data": {"datasets": [{"name": "x", "weight": 0.0}]}})


def test_overrides_use_toml_values_and_reach_into_lists():
    sets = parse_overrides(["optimizer.lr=1e-3", "model.backbone=efficientnet_lite0",
                            "data.datasets.0.weight=2", "processing.sigma_factors=[0.1, 0.2]"])
    c = load_train_config(data={"data": {"datasets": [{"name": "synthetic"}]}}, overrides=sets)
    assert c.optimizer.lr == 1e-3 and c.model.backbone == "efficientnet_lite0"
    assert c.data.datasets[0].weight == 2.0 and c.processing.sigma_factors == (0.1, 0.2)
    with pytest.raises(ConfigError, match="lrr"):
        load_train_config(data={}, overrides=parse_overrides(["optimizer.lrr=1"]))
    with pytest.raises(ConfigError, match="index"):
        load_train_config(data={"data": {"datasets": []}}, overrides=parse_overrides(["data.datasets.3.weight=1"]))
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["optimizer.lr"])


def test_toml_dump_round_trips():
    c = load_train_config(REPO / "configs" / "comet-r50.toml", overrides=[("data.datasets.0.options", {"split_file": "ids.txt"})])
    again = load_train_config(data=__import__("tomllib").loads(dump_train_toml(c)))
    assert again == c


def test_dataset_roots(tmp_path, monkeypatch):
    ds = DatasetConfig(name="lasot")
    with pytest.raises(ValueError, match=r"--data lasot=DIR.*COMET_DATA_LASOT"):
        resolve_root(ds, {})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resolve_root(ds, {"lasot": tmp_path / "missing"})
    monkeypatch.setenv("COMET_DATA_LASOT", str(tmp_path))
    assert resolve_root(ds, {}) == tmp_path
    other = tmp_path / "cli"
    other.mkdir()
    assert resolve_root(ds, parse_data_roots([f"lasot={other}"])) == other  # the flag wins
    assert resolve_root(DatasetConfig(name="synthetic"), {}) is None
    with pytest.raises(ValueError, match="NAME=DIR"):
        parse_data_roots(["lasot"])
