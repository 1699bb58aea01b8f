"""Reader options are declared with types and checked in one place (comet_tracker.data.options), so a
typo or a wrong type in a training config or a --dataset-option fails before any data is read."""
from __future__ import annotations

import typing

import pytest

from comet_tracker.config import ConfigError
from comet_tracker.data import DATASETS, check_dataset_options, dataset_options, load_dataset
from comet_tracker.train.config import DatasetConfig, TrainConfig


def _sample(tp):
    """A value of annotation ``tp`` that the reader accepts as far as its option checks go."""
    if typing.get_origin(tp) is typing.Union:
        return None  # every Optional option takes None
    return {bool: True, int: 30, float: 1.0, str: "x"}.get(tp, None)


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_every_declared_option_is_one_the_reader_takes(name, tmp_path):
    """No declared option is refused by the reader itself: with a missing root, each one gets as far as
    the root check (or the rootless generators' own refusal), never to an 'unknown option' error."""
    options = dataset_options(name)
    for key, tp in options.items():
        if key == "config":
            continue  # a Python-API object (SynthConfig / WarpPairConfig), not a TOML value
        with pytest.raises((FileNotFoundError, ValueError)) as info:
            load_dataset(name, tmp_path / "missing", **{key: _sample(tp)})
        assert "unknown option" not in str(info.value), (name, key, info.value)


def test_unknown_names_list_the_valid_ones_with_close_matches():
    with pytest.raises(ConfigError, match=r"synthetic: unknown option 'num_sequencs' \(did you mean 'num_sequences'\?\); "
                                          r"valid options: config, frames, num_sequences, seed"):
        check_dataset_options("synthetic", {"num_sequencs": 3})
    with pytest.raises(ConfigError, match=r"uav123: unknown option 'canvas'; valid options: none"):
        check_dataset_options("uav123", {"canvas": True})
    with pytest.raises(ValueError, match="unknown dataset 'nosuch'"):
        dataset_options("nosuch")


def test_values_are_checked_and_converted_by_type():
    assert check_dataset_options("folder", {"canvas": "true"}) == {"canvas": True}  # the command-line form
    assert check_dataset_options("folder", {"canvas": "no"}) == {"canvas": False}
    with pytest.raises(ConfigError, match="folder: option 'canvas' expects true or false, got 'sometimes'"):
        check_dataset_options("folder", {"canvas": "sometimes"})
    with pytest.raises(ConfigError, match="synthetic: option 'num_sequences': expected an integer, got 'abc'"):
        check_dataset_options("synthetic", {"num_sequences": "abc"})
    with pytest.raises(ConfigError, match="det: unknown option 'subset'; valid options: labels, max_size, min_size"):
        check_dataset_options("det", {"subset": "train2017"})  # COCO's, not the boxes.json format's
    assert check_dataset_options("det", {"subset": "train2017"}, split="coco") == {"subset": "train2017"}
    out = check_dataset_options("det", {"min_size": 2, "labels": ["car", "bus"], "max_size": None})
    assert out == {"min_size": 2.0, "labels": ["car", "bus"], "max_size": None} and isinstance(out["min_size"], float)
    with pytest.raises(ConfigError, match="det: option 'labels'"):
        check_dataset_options("det", {"labels": "car"})


def test_a_training_config_with_a_bad_option_is_refused_naming_it():
    with pytest.raises(ConfigError, match=r"data.datasets \(synthetic\).options: unknown option 'frame'"):
        DatasetConfig(name="synthetic", options={"frame": 30})
    with pytest.raises(ConfigError, match=r"data.datasets: unknown dataset 'nope'"):
        DatasetConfig(name="nope")
    cfg = TrainConfig.from_dict({"data": {"datasets": [{"name": "folder", "options": {"canvas": "true"}}]}}) \
        if hasattr(TrainConfig, "from_dict") else None
    if cfg is None:
        from comet_tracker.config import from_dict

        cfg = from_dict(TrainConfig, {"data": {"datasets": [{"name": "folder", "options": {"canvas": "true"}}]}})
    assert cfg.data.datasets[0].options == {"canvas": True}  # stored converted, as the reader gets it
