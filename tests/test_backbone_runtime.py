"""BackboneRunner: ONNX Runtime reproduces the torch backbone; auto fallback; in-memory export and cache."""
from __future__ import annotations

import logging
from pathlib import Path

import pytest
import numpy as np
import torch

import comet_tracker
from comet_tracker.models import BackboneRunner, build_backbone
from comet_tracker.models import backbone_runtime as rt

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def lite0():
    return build_backbone("efficientnet_lite0")


def _package_files() -> set[Path]:
    root = Path(comet_tracker.__file__).parent
    return {p for p in root.rglob("*") if "__pycache__" not in p.parts}


def test_onnx_matches_torch_for_lite0_with_dynamic_batch(lite0):
    before = _package_files()
    runner = BackboneRunner(lite0, backend="onnx", threads=1, input_size=288, cache_dir=None)
    assert runner.backend == "onnx"
    assert _package_files() == before  # exported in memory, nothing written into the package
    gen = torch.Generator().manual_seed(1)
    for batch in (1, 3):
        x = torch.rand(batch, 3, 288, 288, generator=gen)
        with torch.inference_mode():
            want = lite0(x)
        got = runner(x)
        assert set(got) == {"block3", "block4"}
        for k in want:
            assert got[k].dtype == torch.float32 and got[k].shape == want[k].shape
            torch.testing.assert_close(got[k], want[k], atol=1e-4, rtol=1e-4)
    assert runner.channels == lite0.channels and runner.strides == lite0.strides


def test_other_input_sizes_are_exported_on_first_use(lite0):
    runner = BackboneRunner(lite0, backend="onnx", threads=1, input_size=None, cache_dir=None, verify=False)
    x = torch.rand(2, 3, 97, 130)  # odd/asymmetric: TF "same" padding differs per size
    with torch.inference_mode():
        want = lite0(x)
    got = runner(x)
    for k in want:
        torch.testing.assert_close(got[k], want[k], atol=1e-4, rtol=1e-4)


def test_runner_validates_input_like_the_backbone(lite0):
    runner = BackboneRunner(lite0, backend="onnx", threads=1, input_size=None, cache_dir=None)
    with pytest.raises(ValueError, match="images"):
        runner(torch.rand(1, 3, 64, 64) * 255)
    with pytest.raises(ValueError, match="images"):
        runner(torch.rand(3, 64, 64))
    with pytest.raises(ValueError, match="backend"):
        BackboneRunner(lite0, backend="tensorrt")
    with pytest.raises(ValueError, match="threads"):
        BackboneRunner(lite0, threads=0)
    with pytest.raises(ValueError, match="input_size"):
        BackboneRunner(lite0, input_size=(288,))
    with pytest.raises(ValueError, match="input_size"):
        BackboneRunner(lite0, input_size=8)
    with pytest.raises(ValueError, match="backbone"):
        BackboneRunner(torch.nn.Conv2d(3, 3, 1))


def test_disk_cache_is_keyed_by_weights(lite0, tmp_path):
    a = BackboneRunner(lite0, backend="onnx", threads=1, input_size=64, cache_dir=tmp_path)
    files = sorted(tmp_path.glob("*.onnx"))
    assert len(files) == 1 and files[0].name.startswith("efficientnet_lite0-64x64-")
    stamp = files[0].stat().st_mtime_ns
    b = BackboneRunner(lite0, backend="onnx", threads=1, input_size=64, cache_dir=tmp_path)  # reads the cache
    assert sorted(tmp_path.glob("*.onnx")) == files and files[0].stat().st_mtime_ns == stamp
    x = torch.rand(1, 3, 64, 64)
    torch.testing.assert_close(a(x)["block4"], b(x)["block4"])
    # Different weights -> a different file, never a stale graph.
    other = build_backbone("efficientnet_lite0", weights=None)
    c = BackboneRunner(other, backend="onnx", threads=1, input_size=64, cache_dir=tmp_path)
    assert len(list(tmp_path.glob("*.onnx"))) == 2
    with torch.inference_mode():
        torch.testing.assert_close(c(x)["block4"], other(x)["block4"], atol=1e-4, rtol=1e-4)


def test_cache_dir_env_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("COMET_TRACKER_CACHE", str(tmp_path / "c"))
    assert rt.default_cache_dir() == tmp_path / "c" / "onnx"


def test_auto_falls_back_to_torch_with_a_warning(lite0, monkeypatch, caplog):
    monkeypatch.setattr(rt, "onnxruntime_available", lambda: False)
    with caplog.at_level(logging.WARNING, logger=rt.__name__):
        runner = BackboneRunner(lite0, backend="auto", cache_dir=None)
    assert runner.backend == "torch"
    assert "onnxruntime is not installed" in caplog.text
    x = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        want = lite0(x)
    assert torch.equal(runner(x)["block3"], want["block3"])
    with pytest.raises(RuntimeError, match="onnxruntime"):
        BackboneRunner(lite0, backend="onnx", cache_dir=None)


def test_auto_falls_back_when_export_fails(lite0, monkeypatch, caplog):
    def broken_export(*args, **kwargs):
        raise RuntimeError("exporter unavailable")

    monkeypatch.setattr(rt, "export_backbone_onnx", broken_export)
    with caplog.at_level(logging.WARNING, logger=rt.__name__):
        runner = BackboneRunner(lite0, backend="auto", input_size=64, cache_dir=None)
    assert runner.backend == "torch" and "exporter unavailable" in caplog.text
    with pytest.raises(RuntimeError, match="exporter unavailable"):
        BackboneRunner(lite0, backend="onnx", input_size=64, cache_dir=None)


def test_torch_backend_never_exports(lite0, monkeypatch):
    monkeypatch.setattr(rt, "export_backbone_onnx", lambda *a, **k: pytest.fail("exported"))
    runner = BackboneRunner(lite0, backend="torch")
    assert runner.backend == "torch"
    assert runner(torch.rand(1, 3, 32, 32))["block4"].shape == (1, 112, 2, 2)


def test_chunked_batches_give_the_same_features_and_bound_the_arena(lite0):
    """``max_batch`` splits a batch into independent calls: outputs equal one big call's."""
    x = torch.rand(5, 3, 64, 64, generator=torch.Generator().manual_seed(3))
    whole = BackboneRunner(lite0, backend="onnx", threads=1, input_size=64, cache_dir=None, max_batch=None)(x)
    chunked = BackboneRunner(lite0, backend="onnx", threads=1, input_size=64, cache_dir=None, max_batch=2)(x)
    for k in whole:
        assert chunked[k].shape == whole[k].shape
        torch.testing.assert_close(chunked[k], whole[k], rtol=1e-5, atol=1e-5)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="max_batch"):
            BackboneRunner(lite0, backend="torch", max_batch=bad)


def test_trackers_of_one_process_share_one_backbone_runner(tmp_path):
    """Two trackers of the same model share the runner; it goes with the last of them."""
    import gc

    from comet_tracker import load_tracker
    from comet_tracker.track import loading

    a = load_tracker("comet-lite0", use_iou_net=False, backbone_runtime="torch")
    b = load_tracker("comet-lite0", use_iou_net=False, backbone_runtime="torch")
    c = load_tracker("comet-lite0", use_iou_net=False, backbone_runtime="torch", backbone_max_batch=4)
    assert a.backbone is b.backbone and c.backbone is not a.backbone and c.backbone.max_batch == 4
    # both track independently from the shared runner
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    a.initialize(img, [40, 40, 20, 20])
    b.initialize(img, [90, 60, 16, 16])
    assert not np.allclose(a.track(img).box, b.track(img).box)
    import weakref

    shared = weakref.ref(a.backbone)
    assert shared() in loading._SHARED_RUNNERS.values()
    del a, b
    gc.collect()
    assert shared() is None  # freed with its last tracker (c's runner is the most recent one)
    # the most recent one outlives its tracker, for the next one (eval: one tracker per sequence)
    kept = c.backbone
    del c
    gc.collect()
    d = load_tracker("comet-lite0", use_iou_net=False, backbone_runtime="torch", backbone_max_batch=4)
    assert d.backbone is kept
