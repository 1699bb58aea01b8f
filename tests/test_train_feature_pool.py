"""The feature pool: rows are the processor's samples, validation is unchanged, builds resume, runs resume.

In-process training on ``configs/smoke.toml`` (generated data, 128 px crops, the bundled
EfficientNet-Lite0), with the torch backbone runtime so the reference features can be recomputed here.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from comet_tracker.geometry import box_iou
from comet_tracker.train.config import load_train_config
from comet_tracker.train.feature_pool import BOX_KEYS, FeaturePool, PoolDataset, ensure_pool
from comet_tracker.train.processing import PairDataset, PairProcessor
from comet_tracker.train.sampler import TRAIN_STREAM
from comet_tracker.train.trainer import build_pair_sampler, train

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.toml"
BASE = [
    ("schedule.epochs", 2),
    ("schedule.samples_per_epoch", 16),
    ("validation.samples", 8),
    ("runtime.num_workers", 0),
    ("runtime.backbone_runtime", "torch"),
    ("checkpoint.every_iterations", 0),
]
POOL = [("feature_pool.pairs", 12), ("feature_pool.dtype", "float32")]


def _cfg(*extra):
    return load_train_config(SMOKE, BASE + list(extra))


def _rows(out: Path) -> list[dict[str, str]]:
    with (out / "train_log.csv").open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def pooled_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pooled") / "run"
    train(_cfg(*POOL), out)
    return out


def test_pooled_validation_loss_equals_the_unpooled_one(pooled_run, tmp_path):
    plain = tmp_path / "plain"
    train(_cfg(("schedule.epochs", 1), ("schedule.samples_per_epoch", 4)), plain)
    first = [r for r in _rows(plain) if r["phase"] == "val" and r["step"] == "0"][0]
    pooled = [r for r in _rows(pooled_run) if r["phase"] == "val" and r["step"] == "0"][0]
    for k in ("loss", "loss_iou", "loss_cle"):
        assert float(pooled[k]) == pytest.approx(float(first[k]), rel=1e-4), k
    # and the pool really trained the head: validation loss falls
    vals = [float(r["loss"]) for r in _rows(pooled_run) if r["phase"] == "val"]
    assert vals[-1] < vals[0]


def test_pool_rows_are_the_training_stream_samples_with_their_features(pooled_run):
    cfg = _cfg(*POOL)
    pool = FeaturePool(pooled_run / "feature_pool" / "train")
    assert pool.complete and pool.rows == 12 and pool.done().all()
    data = build_pair_sampler(cfg, {})
    ds = PairDataset(data.train, PairProcessor(cfg.processing), cfg.seed, TRAIN_STREAM)
    from comet_tracker.train.trainer import _build_backbone

    backbone = _build_backbone(cfg, torch.device("cpu"))
    for row in (0, 7, 11):
        sample = ds[(0, row)]
        for k in BOX_KEYS:
            np.testing.assert_array_equal(pool.array(k)[row], sample[k].numpy(), err_msg=k)
        with torch.no_grad():
            feats = backbone(torch.stack([sample["ref_image"], sample["test_image"]]))
        for lvl, f in feats.items():
            np.testing.assert_allclose(pool.array(f"ref_{lvl}")[row], f[0].numpy(), atol=1e-4, rtol=1e-4)
            np.testing.assert_allclose(pool.array(f"test_{lvl}")[row], f[1].numpy(), atol=1e-4, rtol=1e-4)


def test_each_pass_visits_every_row_once_with_new_proposals(pooled_run):
    cfg = _cfg(*POOL)
    folder = pooled_run / "feature_pool" / "train"
    ds = PoolDataset(folder, cfg.seed, samples_per_epoch=16, processing=cfg.processing, num_reference_proposals=7)
    rows = [ds.row(e, i) for e in range(3) for i in range(16)]  # 48 samples = 4 passes of 12
    passes = [rows[k : k + 12] for k in range(0, 48, 12)]
    for p in passes:
        assert sorted(p) == list(range(12))
    assert len({tuple(p) for p in passes}) == 4  # a fresh order per pass
    a, b = ds[(0, 0)], ds[(0, 0)]
    assert torch.equal(a["proposals"], b["proposals"])  # a pure function of the key
    again = next((e, i) for e in range(3) for i in range(16) if (e, i) != (0, 0) and ds.row(e, i) == ds.row(0, 0))
    c = ds[again]
    assert torch.equal(a["test_box"], c["test_box"]) and torch.equal(a["ref_feats"]["block3"], c["ref_feats"]["block3"])
    assert not torch.equal(a["proposals"], c["proposals"])  # same row, new proposals
    assert torch.equal(a["ref_boxes"][0], c["ref_boxes"][0])  # the reference GT stays
    # targets are the proposals' IoU with the stored test box, as the processor defines them
    iou = box_iou(c["test_box"].numpy()[None].astype(np.float64), c["proposals"].numpy().astype(np.float64))
    np.testing.assert_allclose(c["iou_target"].numpy(), 2 * iou - 1, atol=1e-5)
    fixed = PoolDataset(folder, cfg.seed, samples_per_epoch=16, processing=None)
    stored = fixed[again]
    np.testing.assert_array_equal(stored["proposals"].numpy(), FeaturePool(folder).array("proposals")[ds.row(*again)])


def _fake_batches(keys: list[list[tuple[int, int]]], calls: list[int], fail_after: int | None = None):
    for n, batch in enumerate(keys):
        if fail_after is not None and n == fail_after:
            raise KeyboardInterrupt("killed mid-build")
        calls.extend(r for _, r in batch)
        rows = np.array([r for _, r in batch], dtype=np.float32)
        ones = torch.ones(len(batch))
        yield {
            "ref_feats": {"block3": torch.from_numpy(rows)[:, None, None, None] * torch.ones(len(batch), 2, 3, 3)},
            "test_feats": {"block3": -torch.from_numpy(rows)[:, None, None, None] * torch.ones(len(batch), 2, 3, 3)},
            "ref_boxes": ones[:, None, None] * torch.tensor([[10.0, 10, 5, 5], [11, 10, 5, 5]]),
            "proposals": ones[:, None, None] * torch.tensor([[12.0, 10, 5, 5]]),
            "iou_target": ones[:, None] * 0.5,
            "cle_target": ones[:, None, None] * torch.tensor([[0.1, 0.0]]),
            "test_box": torch.from_numpy(rows)[:, None] * torch.ones(len(batch), 4),
        }


def test_an_interrupted_build_keeps_its_rows_and_finishes_the_rest(tmp_path):
    key = {"kind": "train", "seed": 0}
    calls: list[int] = []
    with pytest.raises(KeyboardInterrupt):
        ensure_pool(tmp_path / "p", key, 10, "float16", 3, lambda k: _fake_batches(k, calls, fail_after=2))
    first = list(calls)
    assert first == list(range(9))  # rows 0-2 (the shaping batch), then 3-5 and 6-8
    assert not FeaturePool(tmp_path / "p").complete
    calls.clear()
    pool = ensure_pool(tmp_path / "p", key, 10, "float16", 3, lambda k: _fake_batches(k, calls))
    assert calls == [9]  # only the missing row is computed
    assert pool.complete and pool.done().all()
    np.testing.assert_array_equal(pool.array("ref_block3")[:, 0, 0, 0], np.arange(10, dtype=np.float16))
    np.testing.assert_array_equal(pool.array("test_box")[:, 0], np.arange(10, dtype=np.float32))
    calls.clear()
    ensure_pool(tmp_path / "p", key, 10, "float16", 3, lambda k: _fake_batches(k, calls))
    assert calls == []  # complete: nothing rebuilt


def test_a_pool_of_other_inputs_is_refused(tmp_path):
    ensure_pool(tmp_path / "p", {"seed": 0, "processing": {"output_size": 128}}, 4, "float16", 4, lambda k: _fake_batches(k, []))
    with pytest.raises(ValueError, match=r"processing\.output_size"):
        ensure_pool(tmp_path / "p", {"seed": 0, "processing": {"output_size": 288}}, 4, "float16", 4, lambda k: _fake_batches(k, []))
    with pytest.raises(ValueError, match="holds 4 float16 rows"):
        ensure_pool(tmp_path / "p", {"seed": 0, "processing": {"output_size": 128}}, 8, "float16", 4, lambda k: _fake_batches(k, []))


def test_a_resumed_pooled_run_equals_an_uninterrupted_one(pooled_run, tmp_path):
    out = tmp_path / "run"
    pool = str(pooled_run / "feature_pool")  # an existing pool of the same inputs is reused as it is
    before = (pooled_run / "feature_pool" / "train" / "ref_block3.npy").stat().st_mtime_ns
    train(_cfg(*POOL, ("feature_pool.path", pool), ("schedule.epochs", 1)), out)
    train(_cfg(*POOL, ("feature_pool.path", pool)), out, resume=True)
    assert (pooled_run / "feature_pool" / "train" / "ref_block3.npy").stat().st_mtime_ns == before
    from safetensors.torch import load_file

    ref, got = load_file(str(pooled_run / "head.safetensors")), load_file(str(out / "head.safetensors"))
    for k in ref:
        assert torch.equal(ref[k], got[k]), k


def test_pool_config_is_checked():
    from comet_tracker.config import ConfigError

    with pytest.raises(ConfigError, match="feature_pool.pairs"):
        _cfg(("feature_pool.pairs", -1))
    with pytest.raises(ConfigError, match="dtype"):
        _cfg(("feature_pool.dtype", "int8"))



def test_a_run_of_a_version_without_the_pool_section_still_resumes(tmp_path):
    import json

    out = tmp_path / "old"
    cfg = _cfg(("schedule.epochs", 1), ("schedule.samples_per_epoch", 4), ("validation.samples", 0))
    train(cfg, out)
    saved = json.loads((out / "config.json").read_text())
    del saved["feature_pool"]  # written by a version that had no [feature_pool]
    (out / "config.json").write_text(json.dumps(saved))
    train(load_train_config(SMOKE, BASE + [("schedule.epochs", 2), ("schedule.samples_per_epoch", 4), ("validation.samples", 0)]), out, resume=True)
    assert [r["step"] for r in _rows(out) if r["phase"] == "train"][-1] == "2"
    with pytest.raises(ValueError, match="feature_pool"):  # a real change of the pool is still refused
        train(load_train_config(SMOKE, BASE + [("schedule.epochs", 3), ("schedule.samples_per_epoch", 4), ("validation.samples", 0),
                                               ("feature_pool.pairs", 4)]), out, resume=True)
