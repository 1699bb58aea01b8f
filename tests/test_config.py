"""Strict TOML -> frozen dataclass loading."""
from dataclasses import dataclass, field

import pytest

from comet_tracker.config import ConfigError, dump_toml, from_dict, load_config, replace, to_dict


@dataclass(frozen=True)
class Inner:
    lr: float = 1e-4
    steps: tuple[int, ...] = (15, 30)


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    flag: bool = False


def test_roundtrip_and_types(tmp_path):
    cfg = from_dict(Outer, {"name": "a", "inner": {"lr": 1, "steps": [1, 2]}, "flag": True})
    assert cfg.inner.lr == 1.0 and isinstance(cfg.inner.lr, float)
    assert cfg.inner.steps == (1, 2)
    path = tmp_path / "c.toml"
    path.write_text(dump_toml(cfg))
    assert load_config(Outer, path) == cfg
    assert to_dict(cfg)["inner"]["steps"] == [1, 2]


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match="'lrr'.*inner"):
        from_dict(Outer, {"inner": {"lrr": 0.1}})


def test_wrong_type_is_named():
    with pytest.raises(ConfigError, match="inner.lr"):
        from_dict(Outer, {"inner": {"lr": "fast"}})
    with pytest.raises(ConfigError, match="flag"):
        from_dict(Outer, {"flag": 1})


def test_replace_dotted():
    cfg = replace(Outer(), **{"inner.lr": 0.5, "name": "b"})
    assert cfg.inner.lr == 0.5 and cfg.name == "b"
    with pytest.raises(ConfigError):
        replace(Outer(), **{"inner.nope": 1})


def test_missing_file_names_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        load_config(Outer, tmp_path / "nope.toml")


def test_describe_differences_names_each_changed_setting_with_both_values():
    from comet_tracker.config import describe_differences
    from comet_tracker.track.config import TrackerConfig

    a = TrackerConfig()
    b = TrackerConfig(box_refinement_iter=2, backbone_precision="int8")
    assert describe_differences(a, a) == []
    lines = describe_differences(a, b)
    assert "algorithm.box_refinement_iter: 5 -> 2" in lines and "runtime.backbone_precision: 'float32' -> 'int8'" in lines
    assert describe_differences(a, b, skip=lambda p: p.startswith("runtime")) == ["algorithm.box_refinement_iter: 5 -> 2"]
    # list items are named by index, with both values
    c, d = TrackerConfig(state_weights=(1.0, 2.0)), TrackerConfig(state_weights=(1.0, 3.0))
    assert describe_differences(c, d) == ["extensions.state_weights[1]: 2.0 -> 3.0"]
    assert describe_differences({"x": [[1, 2]]}, {"x": [[1, 5]]}) == ["x[0][1]: 2 -> 5"]
