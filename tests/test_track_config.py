"""TrackerConfig: every ATOM parameter (docs/design.md §5.8) with its default, COMET's fields, strict TOML loading."""
from __future__ import annotations

import dataclasses

import pytest

from comet_tracker.config import ConfigError, dump_toml, replace, to_dict
from comet_tracker.track.config import (
    ATOM_PARAMETER_NAMES,
    DEPRECATED_ALIASES,
    TRACKER_CONFIG_ALIASES,
    TrackerConfig,
    load_tracker_config,
    tracker_config_from_dict,
)

# ATOM parameter/atom/default.py values (docs/design.md §5.8)
SPEC_DEFAULTS = {
    "debug": 0,
    "visualization": False,
    "max_image_sample_size": (18 * 16) ** 2,
    "min_image_sample_size": (18 * 16) ** 2,
    "search_area_scale": 5,
    "feature_size_odd": False,
    "CG_iter": 5,
    "init_CG_iter": 60,
    "init_GN_iter": 6,
    "post_init_CG_iter": 0,
    "fletcher_reeves": False,
    "standard_alpha": True,
    "CG_forgetting_rate": None,
    "learning_rate": 0.01,
    "init_samples_minimum_weight": 0.25,
    "output_sigma_factor": 1 / 4,
    "sample_memory_size": 250,
    "train_skipping": 10,
    "kernel_size": (4, 4),
    "compressed_dim": 64,
    "filter_reg": 0.1,
    "projection_reg": 1e-4,
    "feature_window": False,
    "window_output": False,
    "scale_factors": (1.0,),
    "score_upsample_factor": 1,
    "augmentation_expansion_factor": 2,
    "random_shift_factor": 1 / 3,
    "use_augmentation": True,
    "update_projection_matrix": True,
    "proj_init_method": "randn",
    "filter_init_method": "randn",
    "projection_activation": "none",
    "response_activation": "mlu",
    "response_activation_alpha": 0.05,
    "advanced_localization": True,
    "target_not_found_threshold": 0.25,
    "distractor_threshold": 0.8,
    "hard_negative_threshold": 0.5,
    "target_neighborhood_scale": 2.2,
    "displacement_scale": 0.8,
    "hard_negative_learning_rate": 0.02,
    "hard_negative_CG_iter": 5,
    "update_scale_when_uncertain": True,
    "use_iou_net": True,
    "iounet_augmentation": False,
    "iounet_k": 3,
    "num_init_random_boxes": 9,
    "box_jitter_pos": 0.1,
    "box_jitter_sz": 0.5,
    "maximal_aspect_ratio": 6,
    "box_refinement_iter": 5,
    "box_refinement_step_length": 1,
    "box_refinement_step_decay": 1,
    # defaults the ATOM code reads
    "search_area_shape": "square",
    "use_classifier": True,
    "use_iounet_pos_for_learning": True,
    "use_projection_matrix": True,
    # docs/decisions.md D12 / COMET Algorithm 2 / D5, D9, D10
    "classifier_feature": "block4",
    "normalize_power": 2,
    "cle_step": 1.0,
    "cle_objective": "half_squared_norm",
    "topk_weighting": "mean",
    "rescore_after_last_step": False,
    "backbone_runtime": "auto",
}


def test_every_spec_default():
    cfg = TrackerConfig()
    for name, value in SPEC_DEFAULTS.items():
        assert getattr(cfg, name) == value, name
    assert cfg.num_refinement_boxes == 10  # Algorithm 2's N
    assert cfg.crop_size == 288
    assert TrackerConfig(feature_size_odd=True).crop_size == 304  # 19 x 19 cells at stride 16
    assert TrackerConfig(min_image_sample_size=100.0).crop_size is None
    assert cfg.direction_forget_factor == 0.0


def test_augmentation_defaults_are_atoms():
    aug = TrackerConfig().augmentation
    assert aug.relative_shift == ((0.6, 0.6), (-0.6, 0.6), (0.6, -0.6), (-0.6, -0.6))
    assert aug.fliplr is True
    assert sorted(aug.blur) == sorted(((2, 0.2), (0.2, 2), (3, 1), (1, 3), (2, 2)))
    assert sorted(aug.rotate) == sorted((5, -5, 10, -10, 20, -20, 30, -30, 45, -45, -60, 60))
    assert (aug.dropout_count, aug.dropout_prob) == (7, 0.2)
    assert aug.num_image_samples == 23 and aug.num_samples == 30


def test_atom_parameter_map_is_complete_and_points_at_fields():
    fields = set(TRACKER_CONFIG_ALIASES) - set(DEPRECATED_ALIASES)  # the flat names
    spec_names = set(SPEC_DEFAULTS) - {"classifier_feature", "normalize_power", "cle_step", "cle_objective",
                                       "topk_weighting", "rescore_after_last_step", "backbone_runtime",
                                       "displacement_scale", "response_activation_alpha"}
    spec_names |= {"use_gpu", "augmentation", "dispalcement_scale", "features"}
    assert spec_names <= set(ATOM_PARAMETER_NAMES)
    for atom_name, here in ATOM_PARAMETER_NAMES.items():
        if here.startswith("(") or here.startswith("load_tracker"):
            continue
        for part in here.split("(")[0].split(","):
            assert part.strip() in fields, (atom_name, here)
    assert "dispalcement_scale" not in fields and ATOM_PARAMETER_NAMES["dispalcement_scale"] == "displacement_scale"


def test_toml_roundtrip_partial_tables_and_strict_keys(tmp_path):
    cfg = replace(TrackerConfig(), iounet_k=5, cle_step=2.0, **{"augmentation.rotate": [5.0]})
    text = dump_toml(cfg)
    full = tmp_path / "full.toml"
    full.write_text(text)
    assert load_tracker_config(full) == cfg
    part = tmp_path / "part.toml"
    part.write_text("[tracker]\ncle_objective = \"l1\"\n[tracker.augmentation]\nfliplr = false\n")
    p = load_tracker_config(part)
    assert p.cle_objective == "l1" and p.augmentation.fliplr is False and p.augmentation.rotate == TrackerConfig().augmentation.rotate
    bad = tmp_path / "bad.toml"
    bad.write_text("dispalcement_scale = 0.8\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*unknown config key 'dispalcement_scale'"):
        load_tracker_config(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("iounet_k = \"three\"\n")
    with pytest.raises(ConfigError, match="iounet_k"):
        load_tracker_config(wrong)
    with pytest.raises(ConfigError, match="cle_objective"):
        tracker_config_from_dict({"cle_objective": "squared"})
    assert to_dict(tracker_config_from_dict({})) == to_dict(TrackerConfig())


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"init_CG_iter": 61}, "init_CG_iter"),
        ({"learning_rate": 0.0}, "learning_rate"),
        ({"sample_memory_size": 30}, "sample_memory_size"),
        ({"min_image_sample_size": 1e6}, "min_image_sample_size"),
        ({"maximal_aspect_ratio": 0.5}, "maximal_aspect_ratio"),
        ({"iounet_k": 0}, "iounet_k"),
        ({"cle_step": -1.0}, "cle_step"),
        ({"kernel_size": (4, 0)}, "kernel_size"),
        ({"scale_factors": (1.0, 1.02)}, "scale_factors"),
        ({"CG_forgetting_rate": 2.0}, "CG_forgetting_rate"),
        ({"seed": -1}, "seed"),
        ({"search_area_scale": float("nan")}, "search_area_scale"),
        ({"augmentation.dropout_prob": 1.0}, "dropout_prob"),
        ({"augmentation.blur": [[0.0, 1.0]]}, "blur"),
    ],
)
def test_invalid_values_name_the_field(overrides, key):
    with pytest.raises(ConfigError, match=key):
        replace(TrackerConfig(), **overrides)


def test_forgetting_factor():
    assert TrackerConfig(CG_forgetting_rate=0.1).direction_forget_factor == pytest.approx(0.9**10)
