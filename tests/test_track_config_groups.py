"""TrackerConfig's groups (algorithm / extensions / runtime) and the flat names kept as aliases of their paths."""
from __future__ import annotations

import dataclasses
import json
import warnings

import pytest

from comet_tracker.config import ConfigError, dump_toml, from_dict, parse_overrides, replace, to_dict
from comet_tracker.track.config import (
    DEPRECATED_ALIASES,
    TRACKER_CONFIG_ALIASES,
    AlgorithmConfig,
    ExtensionsConfig,
    RuntimeConfig,
    TrackerConfig,
    canonical_overrides,
    grouped_path,
    load_tracker_config,
    tracker_config_from_dict,
)
from comet_tracker.track.loading import check_overrides
from comet_tracker.track.state_model import STATE_FEATURES


def _old_flat_dict(cfg: TrackerConfig) -> dict:
    """``cfg`` as the flat ``tracker_config.json`` of earlier versions wrote it (``backbone_backend`` included)."""
    flat = {name: to_dict(getattr(cfg, name)) for name in TRACKER_CONFIG_ALIASES if name not in DEPRECATED_ALIASES}
    flat["backbone_backend"] = flat.pop("backbone_runtime")
    return flat


def test_groups_hold_every_field_once_and_serialise_grouped():
    groups = {"algorithm": AlgorithmConfig, "extensions": ExtensionsConfig, "runtime": RuntimeConfig}
    assert [f.name for f in dataclasses.fields(TrackerConfig)] == list(groups)
    names = [f.name for cls in groups.values() for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names))  # a flat name is never ambiguous
    assert {k: v for k, v in TRACKER_CONFIG_ALIASES.items() if k not in DEPRECATED_ALIASES} == {
        f.name: f"{g}.{f.name}" for g, cls in groups.items() for f in dataclasses.fields(cls)}
    d = to_dict(TrackerConfig())
    assert list(d) == list(groups)
    assert d["algorithm"]["box_refinement_iter"] == 5 and d["algorithm"]["augmentation"]["dropout_count"] == 7
    assert d["extensions"]["redetection"] is False and d["runtime"]["backbone_runtime"] == "auto"
    assert "backbone_backend" not in d["runtime"] and "box_refinement_iter" not in d


def test_flat_names_read_construct_and_override_the_grouped_fields():
    cfg = TrackerConfig()
    for name, path in TRACKER_CONFIG_ALIASES.items():
        group, leaf = path.split(".")
        assert getattr(cfg, name) == getattr(getattr(cfg, group), leaf), name
    flat = replace(cfg, box_refinement_iter=3, redetection=True, seed=4, **{"augmentation.rotate": [5.0]})
    grouped = replace(cfg, **{"algorithm.box_refinement_iter": 3, "extensions.redetection": True, "runtime.seed": 4,
                              "algorithm.augmentation.rotate": [5.0]})
    built = TrackerConfig(box_refinement_iter=3, redetection=True, seed=4,
                          augmentation=dataclasses.replace(cfg.augmentation, rotate=(5.0,)))
    assert flat == grouped == built
    assert flat.algorithm.box_refinement_iter == 3 and flat.box_refinement_iter == 3 and flat.augmentation.rotate == (5.0,)
    # a flat name sets its field on top of the group given with it
    mixed = TrackerConfig(runtime=RuntimeConfig(seed=7, overlap_stages=False), small_op_threads=2)
    assert (mixed.runtime.seed, mixed.runtime.overlap_stages, mixed.runtime.small_op_threads) == (7, False, 2)
    with pytest.raises(ConfigError, match="unknown config key 'box_refinment_iter'.*did you mean 'box_refinement_iter'"):
        TrackerConfig(box_refinment_iter=3)


def test_set_takes_flat_and_grouped_names():
    overrides = dict(parse_overrides(["algorithm.box_refinement_iter=3", "redetection=true",
                                      "runtime.overlap_stages=false", "augmentation.fliplr=false"]))
    check_overrides(overrides, "--set")
    cfg = tracker_config_from_dict(overrides)
    assert cfg.algorithm.box_refinement_iter == 3 and cfg.extensions.redetection is True
    assert cfg.runtime.overlap_stages is False and cfg.algorithm.augmentation.fliplr is False
    assert canonical_overrides(overrides) == {"algorithm.box_refinement_iter": 3, "extensions.redetection": True,
                                              "runtime.overlap_stages": False, "algorithm.augmentation.fliplr": False}
    assert grouped_path("algorithm.iounet_k") == "algorithm.iounet_k" and grouped_path("nonsense") == "nonsense"


@pytest.mark.parametrize("key, message", [
    ("box_refinment_iter", r"unknown config key 'box_refinment_iter' \(did you mean 'box_refinement_iter'"),
    ("algorithm.box_refinment_iter", r"unknown config key 'box_refinment_iter' in \[algorithm\] \(did you mean 'box_refinement_iter'"),
    ("algoritm.box_refinement_iter", r"unknown config section: unknown config key 'algoritm' \(did you mean 'algorithm'"),
    ("extensions.box_refinement_iter", r"unknown config key 'box_refinement_iter' in \[extensions\]"),
    ("dispalcement_scale", r"did you mean 'displacement_scale'"),
])
def test_unknown_names_are_refused_with_close_matches(key, message):
    with pytest.raises(ValueError, match=r"--set: overrides: .*" + message):
        check_overrides({key: 1}, "--set")


def test_values_are_checked_and_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"algorithm\.box_refinement_iter: expected an integer"):
        tracker_config_from_dict({"box_refinement_iter": "five"})
    with pytest.raises(ConfigError, match=r"iounet_k: expected an integer >= 1"):
        tracker_config_from_dict({"algorithm": {"iounet_k": 0}})
    with pytest.raises(ConfigError, match=r"redetect_min_iou: expected a value in \[0, 1\]"):
        replace(TrackerConfig(), redetect_min_iou=2.0)
    with pytest.raises(ConfigError, match=r"'box_refinement_iter' and 'algorithm.box_refinement_iter' both set"):
        replace(TrackerConfig(), box_refinement_iter=3, **{"algorithm.box_refinement_iter": 4})
    with pytest.raises(ConfigError, match="given twice"):
        from_dict(TrackerConfig, {"algorithm": {"iounet_k": 2}, "iounet_k": 2})


def test_backbone_backend_is_a_deprecated_alias_of_backbone_runtime():
    assert TRACKER_CONFIG_ALIASES["backbone_backend"] == "runtime.backbone_runtime"
    with pytest.warns(DeprecationWarning, match="'backbone_backend' is deprecated; use 'runtime.backbone_runtime'"):
        cfg = replace(TrackerConfig(), backbone_backend="torch")
    assert cfg.runtime.backbone_runtime == "torch" and cfg.backbone_backend == "torch" and cfg.backbone_runtime == "torch"
    with pytest.warns(DeprecationWarning):
        assert TrackerConfig(backbone_backend="onnx").runtime.backbone_runtime == "onnx"
    with pytest.warns(DeprecationWarning):
        assert tracker_config_from_dict({"backbone_backend": "torch"}) == cfg
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert replace(TrackerConfig(), backbone_runtime="torch") == cfg  # the new name does not warn
    with pytest.raises(ConfigError, match=r"runtime\.backbone_runtime: expected one of"):
        replace(TrackerConfig(), backbone_runtime="tensorrt")


def test_old_flat_files_read_back_equal(tmp_path):
    cfg = replace(TrackerConfig(), box_refinement_iter=3, redetection=True, camera_motion_compensation=True,
                  backbone_runtime="torch", state_model="calibrated", state_weights=[0.1] * (len(STATE_FEATURES) + 1),
                  **{"augmentation.rotate": [5.0]})
    old = _old_flat_dict(cfg)
    path = tmp_path / "tracker_config.json"
    path.write_text(json.dumps(old, indent=2) + "\n")
    with pytest.warns(DeprecationWarning):
        assert tracker_config_from_dict(json.loads(path.read_text())) == cfg
        assert from_dict(TrackerConfig, old) == cfg
    # partial flat tables over a base (zoo presets, model cards, state files), nested augmentation included
    base = tracker_config_from_dict({"redetection": True, "augmentation": {"fliplr": False}})
    layered = tracker_config_from_dict({"extensions": {"redetect_after": 9}, "iounet_k": 2}, base)
    assert layered.redetection is True and layered.redetect_after == 9 and layered.iounet_k == 2
    assert layered.augmentation.fliplr is False and layered.augmentation.rotate == TrackerConfig().augmentation.rotate


def test_grouped_round_trips(tmp_path):
    cfg = replace(TrackerConfig(), iounet_k=5, lost_motion_model="constant_velocity", seed=3,
                  **{"augmentation.blur": [[1.0, 2.0]]})
    assert tracker_config_from_dict(to_dict(cfg)) == cfg
    assert tracker_config_from_dict(json.loads(json.dumps(to_dict(cfg)))) == cfg
    assert from_dict(TrackerConfig, to_dict(cfg)) == cfg
    toml = tmp_path / "tracker.toml"
    toml.write_text(dump_toml(cfg))
    assert "[algorithm]" in toml.read_text() and "[algorithm.augmentation]" in toml.read_text()
    assert load_tracker_config(toml) == cfg


def test_eval_resume_compares_overrides_by_grouped_path():
    from comet_tracker.eval.runner import TrackerSpec, _comparable

    assert _comparable("overrides", {"box_refinement_iter": 3, "backbone_backend": "torch"}) == _comparable(
        "overrides", {"algorithm.box_refinement_iter": 3, "runtime.backbone_runtime": "torch"})
    assert _comparable("overrides", {"box_refinement_iter": 3}) != _comparable("overrides", {"box_refinement_iter": 4})
    spec = TrackerSpec("comet", "comet-lite0", overrides=(("runtime.seed", 9), ("redetection", True)))
    assert spec.for_run(2).overrides == (("redetection", True), ("seed", 2))
