"""The model zoo: named entries as data, file resolution, sha256 verification, clear messages."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch

from comet_tracker.models import zoo


def test_entries_and_aliases():
    assert {"comet-lite0", "comet-r50", "atom-lite0", "atom-r50"} <= set(zoo.list_models())
    assert zoo.get_entry("atom").name == "atom-lite0"
    e = zoo.get_entry("comet-lite0")
    assert e.variant == "comet" and e.backbone == "efficientnet_lite0" and e.bundled
    assert e.head_file == "comet-lite0.safetensors"
    r50 = zoo.get_entry("comet-r50")
    assert r50.backbone == "resnet50" and not r50.bundled
    assert (r50.head_env, r50.backbone_env) == ("COMET_R50_HEAD", "COMET_R50_BACKBONE")
    with pytest.raises(ValueError, match="known zoo models"):
        zoo.get_entry("resnet-9000")


def test_bundled_files_live_in_the_package():
    p = zoo.bundled_weight_path("comet-lite0.safetensors")
    import comet_tracker

    assert p.parent == Path(comet_tracker.__file__).parent / "weights"


def test_missing_bundled_head_says_so():
    if zoo.bundled_weight_path("comet-lite0.safetensors").is_file():
        pytest.skip("the trained head is installed")
    with pytest.raises(FileNotFoundError, match="not installed"):
        zoo.resolve("comet-lite0")


def test_user_supplied_entries_name_every_missing_file(monkeypatch, tmp_path):
    monkeypatch.delenv("COMET_R50_HEAD", raising=False)
    monkeypatch.delenv("COMET_R50_BACKBONE", raising=False)
    with pytest.raises(FileNotFoundError) as info:
        zoo.resolve("comet-r50")
    msg = str(info.value)
    assert "COMET_R50_HEAD" in msg and "COMET_R50_BACKBONE" in msg and "torchvision" in msg
    head, bb = tmp_path / "h.safetensors", tmp_path / "r50.pth"
    head.write_bytes(b"x")
    bb.write_bytes(b"y")
    monkeypatch.setenv("COMET_R50_HEAD", str(head))
    monkeypatch.setenv("COMET_R50_BACKBONE", str(bb))
    r = zoo.resolve("comet-r50")
    assert r.head_path == head and r.backbone_weights == bb and r.head_sha256 is None
    monkeypatch.setenv("COMET_R50_BACKBONE", str(tmp_path / "gone.pth"))
    with pytest.raises(FileNotFoundError, match="gone.pth"):
        zoo.resolve("comet-r50")
    r = zoo.resolve("comet-r50", head=head, backbone_weights=bb)  # explicit arguments win
    assert r.backbone_weights == bb


def test_bundled_head_sha256_is_verified(monkeypatch, tmp_path):
    from comet_tracker.models.checkpoint import file_sha256, save_head
    from comet_tracker.models.comet_net import build_network
    from comet_tracker.track.tracker import load_tracker

    torch.manual_seed(0)
    path = tmp_path / "weights" / "test-head.safetensors"
    save_head(build_network("comet", "efficientnet_lite0"), path)
    digest = file_sha256(path)
    monkeypatch.setattr(zoo, "bundled_weight_path", lambda name: tmp_path / "weights" / name)
    good = zoo.ZooEntry("test-lite0", "test", "comet", "efficientnet_lite0", head_file="test-head.safetensors", head_sha256=digest)
    monkeypatch.setitem(zoo.ZOO, good.name, good)
    tr = load_tracker("test-lite0", backbone_runtime="torch")
    assert tr.name == "test-lite0" and tr.head is not None
    bad = zoo.ZooEntry("bad-lite0", "test", "comet", "efficientnet_lite0", head_file="test-head.safetensors", head_sha256="0" * 64)
    monkeypatch.setitem(zoo.ZOO, bad.name, bad)
    with pytest.raises(ValueError, match="sha256 mismatch"):
        load_tracker("bad-lite0")
    unrecorded = zoo.ZooEntry("nosha-lite0", "test", "comet", "efficientnet_lite0", head_file="test-head.safetensors")
    monkeypatch.setitem(zoo.ZOO, unrecorded.name, unrecorded)
    with pytest.raises(RuntimeError, match="no sha256"):
        load_tracker("nosha-lite0")
    wrong_variant = zoo.ZooEntry("atomish", "test", "atom", "efficientnet_lite0", head_file="test-head.safetensors", head_sha256=digest)
    monkeypatch.setitem(zoo.ZOO, wrong_variant.name, wrong_variant)
    with pytest.raises(ValueError, match="expects 'atom'"):
        load_tracker("atomish")


def test_sha256sums_format_is_checked(tmp_path):
    p = tmp_path / "SHA256SUMS"
    assert zoo.read_sha256sums(p) == {}
    p.write_text("a" * 64 + "  one.safetensors\n\n# comment\n" + "b" * 64 + " *two.bin\n")
    assert zoo.read_sha256sums(p) == {"one.safetensors": "a" * 64, "two.bin": "b" * 64}
    p.write_text("nothex  x.bin\n")
    with pytest.raises(ValueError, match="SHA256SUMS:1"):
        zoo.read_sha256sums(p)
