"""The int8 backbone: bundled ranges match the shipped backbone, quantised features stay close to
float, every way it cannot be built falls back to float32 with a warning, and a tracker runs on it."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime.quantization")

from comet_tracker import load_tracker  # noqa: E402
from comet_tracker.config import ConfigError  # noqa: E402
from comet_tracker.models import BackboneRunner, build_backbone  # noqa: E402
from comet_tracker.models import backbone_int8 as q8  # noqa: E402
from comet_tracker.models.backbone_runtime import export_backbone_onnx, weights_digest  # noqa: E402
from comet_tracker.models.zoo import bundled_weight_path, recorded_sha256  # noqa: E402


@pytest.fixture(scope="module")
def lite0():
    return build_backbone("efficientnet_lite0")


def _aerial_crops(size: int, n: int = 3) -> torch.Tensor:
    """Crops of generated aerial frames (natural-looking statistics, unlike uniform noise)."""
    from comet_tracker.data.synthetic import SynthConfig, make_sequence

    seq = make_sequence(SynthConfig.clean(width=2 * size, height=2 * size), seed=5, frames=n)
    crops = [seq.frame(i)[:size, :size] for i in range(n)]
    return torch.from_numpy(np.stack(crops).astype(np.float32) / 255.0).permute(0, 3, 1, 2).contiguous()


def test_bundled_ranges_are_recorded_and_match_the_shipped_backbone_and_graph(lite0):
    name = q8.ranges_file_name("efficientnet_lite0")
    data = bundled_weight_path(name).read_bytes()
    assert hashlib.sha256(data).hexdigest() == recorded_sha256(name)
    ranges = q8.load_int8_ranges("efficientnet_lite0")
    assert ranges.weights_digest == weights_digest(lite0)
    # the graph (names and ops) is the same at every crop size, so one set of ranges serves them all
    for size in (128, 160):
        pre = q8.preprocess_onnx(export_backbone_onnx(lite0, size, size))
        assert q8.graph_signature(pre) == ranges.signature
    assert all(lo <= hi for lo, hi in ranges.ranges.values()) and len(ranges.ranges) > 30
    assert set(ranges.calibration["sizes"]) >= {128, 192}


@pytest.mark.parametrize("size", [128, 192])
def test_int8_features_are_close_to_float_but_not_equal(lite0, size):
    images = _aerial_crops(size)
    f32 = BackboneRunner(lite0, backend="onnx", threads=1, input_size=size, cache_dir=None)
    i8 = BackboneRunner(lite0, backend="onnx", threads=1, input_size=size, cache_dir=None, precision="int8")
    assert f32.precision == "float32" and i8.precision == "int8" and "int8" in repr(i8)
    a, b = f32(images), i8(images)
    for key in ("block3", "block4"):
        assert a[key].shape == b[key].shape and torch.isfinite(b[key]).all()
        for x, y in zip(a[key], b[key]):
            cos = q8.feature_cosine([x.numpy()], [y.numpy()])[0]
            assert cos > 0.93, f"{key}: cosine {cos:.3f}"
        assert not torch.allclose(a[key], b[key], atol=1e-4)  # really the quantised graph


def test_int8_export_is_cached_on_disk_beside_the_float_one(lite0, tmp_path):
    BackboneRunner(lite0, backend="onnx", threads=1, input_size=128, cache_dir=tmp_path, precision="int8")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert len(names) == 2 and sum("-int8-" in n for n in names) == 1
    again = BackboneRunner(lite0, backend="onnx", threads=1, input_size=128, cache_dir=tmp_path, precision="int8")
    assert again.precision == "int8" and len(list(tmp_path.iterdir())) == 2


def test_ranges_of_another_graph_fall_back_to_float_with_a_warning(lite0, monkeypatch, caplog):
    real = q8.load_int8_ranges("efficientnet_lite0")
    monkeypatch.setattr(q8, "load_int8_ranges", lambda name: dataclasses.replace(real, signature="0" * 32))
    images = _aerial_crops(128, 1)
    with caplog.at_level(logging.WARNING):
        r = BackboneRunner(lite0, backend="onnx", threads=1, input_size=128, cache_dir=None, precision="int8")
    assert r.precision == "float32" and "not the one the int8 ranges were measured on" in caplog.text
    f32 = BackboneRunner(lite0, backend="onnx", threads=1, input_size=128, cache_dir=None)
    assert torch.equal(r(images)["block4"], f32(images)["block4"])


def test_other_backbone_weights_or_the_torch_backend_run_float_with_a_warning(caplog):
    other = build_backbone("efficientnet_lite0")
    with torch.no_grad():
        next(other.parameters()).add_(0.01)
    with caplog.at_level(logging.WARNING):
        r = BackboneRunner(other, backend="onnx", threads=1, input_size=128, cache_dir=None, precision="int8")
        t = BackboneRunner(other, backend="torch", precision="int8")
    assert r.precision == "float32" and t.precision == "float32"
    assert "other backbone weights" in caplog.text and "runs in ONNX Runtime" in caplog.text


def test_a_damaged_ranges_file_is_refused_clearly(tmp_path):
    bad = tmp_path / "r.json"
    bad.write_text("{not json")
    with pytest.raises(q8.Int8Unavailable, match="not an int8 ranges file"):
        q8.load_int8_ranges("efficientnet_lite0", bad)
    doc = json.loads(bundled_weight_path(q8.ranges_file_name("efficientnet_lite0")).read_text())
    key = next(iter(doc["ranges"]))
    doc["ranges"][key] = [1.0, float("nan")]
    bad.write_text(json.dumps(doc))
    with pytest.raises(q8.Int8Unavailable, match="not finite"):
        q8.load_int8_ranges("efficientnet_lite0", bad)
    with pytest.raises(q8.Int8Unavailable, match="no int8 ranges"):
        q8.load_int8_ranges("resnet50")


def test_backbone_precision_is_validated_and_reaches_the_tracker():
    with pytest.raises(ConfigError, match="backbone_precision"):
        load_tracker("comet-lite0", backbone_precision="fp16")
    tracker = load_tracker("comet-lite0", backbone_precision="int8")
    assert tracker.config.backbone_precision == "int8" and tracker.backbone.precision == "int8"
    assert load_tracker("comet-lite0").backbone.precision == "float32"


def test_a_tracker_on_the_int8_backbone_follows_a_small_target():
    """Centre error below the target size on most frames of a generated clip, as with float."""
    from comet_tracker.data.synthetic import SynthConfig, make_sequence

    seq = make_sequence(SynthConfig.clean(width=480, height=320, min_target_size=14.0, max_target_area=0.003),
                        seed=3, frames=30)
    tracker = load_tracker("comet-lite0", backbone_precision="int8")
    tracker.initialize(seq.frame(0), seq.boxes[0])
    hits = []
    for i in range(1, len(seq)):
        out = tracker.track(seq.frame(i))
        assert np.all(np.isfinite(out.box))
        gt = seq.boxes[i]
        err = np.hypot(*((out.box[:2] + out.box[2:] / 2) - (gt[:2] + gt[2:] / 2)))
        hits.append(err < np.sqrt(gt[2] * gt[3]))
    assert np.mean(hits) >= 0.8, f"centre error below target size on only {np.mean(hits):.0%} of frames"
