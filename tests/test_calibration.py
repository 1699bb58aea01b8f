"""The head-calibration benchmark's library (comet_tracker.eval.calibration): rank statistics, boxes, protocol."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from comet_tracker.eval import calibration as cal

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ------------------------------------------------------------------ rank statistics
def test_rankdata_averages_ties():
    assert cal.rankdata([3.0, 1.0, 2.0]).tolist() == [3.0, 1.0, 2.0]
    assert cal.rankdata([10, 20, 20, 30]).tolist() == [1.0, 2.5, 2.5, 4.0]
    assert cal.rankdata([5, 5, 5]).tolist() == [2.0, 2.0, 2.0]
    assert cal.rankdata([2, 1, 2, 1, 3]).tolist() == [3.5, 1.5, 3.5, 1.5, 5.0]
    assert cal.rankdata([]).size == 0
    with pytest.raises(ValueError, match="NaN"):
        cal.rankdata([1.0, float("nan")])


def test_spearman_hand_computed():
    assert cal.spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert cal.spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # monotone but non-linear: ranks only
    assert cal.spearman([1, 2, 3, 4], [1, 8, 27, 1000]) == pytest.approx(1.0)
    # no ties: 1 - 6 sum d^2 / (n (n^2 - 1)); d = (0, -1, 1, 0, 0) -> 1 - 12/120 = 0.9
    assert cal.spearman([1, 2, 3, 4, 5], [1, 3, 2, 4, 5]) == pytest.approx(0.9)
    # ties in y: ranks (1, 2, 3.5, 5, 3.5); centred x (-2..2), centred y (-2, -1, .5, 2, .5):
    # r = 8 / sqrt(10 * 9.5)
    assert cal.spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) == pytest.approx(8.0 / math.sqrt(95.0))
    # ties in both: x ranks (1.5, 1.5, 3, 4), y ranks (1, 2.5, 2.5, 4): centred (-1, -1, .5, 1.5), (-1.5, 0, 0, 1.5)
    # r = (1.5 + 2.25) / sqrt(4.5 * 4.5)
    assert cal.spearman([0, 0, 1, 2], [0, 1, 1, 3]) == pytest.approx(3.75 / 4.5)


def test_spearman_undefined_and_errors():
    assert math.isnan(cal.spearman([1, 1, 1], [1, 2, 3]))  # constant sample
    assert math.isnan(cal.spearman([1], [2]))
    with pytest.raises(ValueError, match="length"):
        cal.spearman([1, 2], [1, 2, 3])


def test_spearman_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    for _ in range(5):
        a = rng.integers(0, 6, 40).astype(float)  # many ties
        b = a + rng.integers(0, 4, 40)
        assert cal.spearman(a, b) == pytest.approx(stats.spearmanr(a, b)[0], abs=1e-12)


# ------------------------------------------------------------------ boxes and frames
def test_jitter_gt_boxes_spans_a_range(rng):
    gt = np.array([50.0, 40.0, 20.0, 30.0])
    boxes, ious = cal.jitter_gt_boxes(gt, 400, rng, min_iou=0.1)
    assert boxes.shape == (400, 4) and ious.shape == (400,)
    assert np.all(boxes[:, 2:] > 0) and np.all(np.isfinite(boxes))
    assert (ious < 0.1).mean() < 0.01  # redrawn below min_iou (the best of 20 draws is kept)
    assert ious.min() < 0.3 and ious.max() > 0.9
    aspect = boxes[:, 2] / boxes[:, 3]
    assert aspect.std() > 0.05  # aspect jitter, not only scale
    again, _ = cal.jitter_gt_boxes(gt, 400, np.random.default_rng(0), min_iou=0.1)
    assert np.array_equal(boxes, again)  # the `rng` fixture is default_rng(0)


def test_config_rejects_bad_values():
    with pytest.raises(cal.CalibrationError, match="boxes"):
        cal.CalibrationConfig(boxes=1)
    with pytest.raises(cal.CalibrationError, match="frames_per_sequence"):
        cal.CalibrationConfig(frames_per_sequence=0)
    with pytest.raises(cal.CalibrationError, match="jitter"):
        cal.CalibrationConfig(jitter="gauss")  # type: ignore[arg-type]


def test_resolve_model_spec(tmp_path):
    assert cal.resolve_model_spec("comet-lite0") == ("comet-lite0", "comet-lite0")
    assert cal.resolve_model_spec("atom")[1] == "atom-lite0"
    with pytest.raises(cal.CalibrationError, match="unknown name"):
        cal.resolve_model_spec("no-such-model")
    with pytest.raises(cal.CalibrationError, match="not found"):
        cal.resolve_model_spec(str(tmp_path / "head.safetensors"))
    with pytest.raises(cal.CalibrationError, match="no head.safetensors"):
        cal.resolve_model_spec(str(tmp_path))
    ck = tmp_path / "run" / "checkpoints" / "step_00000200"
    ck.mkdir(parents=True)
    (ck / "head.safetensors").write_bytes(b"x")
    assert cal.resolve_model_spec(str(ck)) == ("run/step_00000200", str(ck / "head.safetensors"))


# ------------------------------------------------------------------ the protocol on a tiny folder dataset
def _write_sequence(root: Path, name: str, boxes: list[tuple[float, float, float, float]], seed: int) -> None:
    img_dir = root / name / "img"
    img_dir.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    rows = []
    for i, b in enumerate(boxes):
        img = rng.integers(30, 90, size=(120, 160, 3), dtype=np.uint8)
        if all(math.isfinite(v) for v in b):
            x, y, w, h = (int(round(v)) for v in b)
            cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), (230, 220, 60), thickness=-1)
            cv2.rectangle(img, (x + w // 4, y + h // 4), (x + w // 2, y + h // 2), (40, 40, 200), thickness=-1)
        cv2.imwrite(str(img_dir / f"{i + 1:06d}.jpg"), img)
        rows.append(",".join("NaN" if not math.isfinite(v) else f"{v:.2f}" for v in b))
    (root / name / "groundtruth.txt").write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib")
    _write_sequence(root, "rect", [(60, 50, 20, 16), (64, 52, 20, 16), (70, 48, 22, 17), (75, 55, 21, 16)], seed=1)
    nan = float("nan")
    _write_sequence(root, "absent", [(nan, nan, nan, nan)] * 3, seed=2)
    return root


@pytest.fixture(scope="module")
def lite_tracker():
    # torch backends: no ONNX export in the test run (the computation is the same)
    label, tracker = cal.load_model("comet-lite0", backbone_runtime="torch", head_backend="torch")
    yield label, tracker
    tracker.close()


@pytest.mark.slow
def test_protocol_on_tiny_dataset(tiny_data, lite_tracker):
    from comet_tracker.data import load_dataset

    label, tracker = lite_tracker
    assert label == "comet-lite0"
    seqs = load_dataset("folder", tiny_data)
    config = cal.CalibrationConfig(frames_per_sequence=2, boxes=8, seed=5)
    res = cal.calibrate_model(tracker, seqs, config, label=label, spec="comet-lite0")
    by_name = {s.name: s for s in res.sequences}
    assert by_name["absent"].skipped and "no frame with a visible target" in by_name["absent"].note
    rect = by_name["rect"]
    assert [f.frame for f in rect.frames] == [1, 3]  # evenly spaced after the reference (frame 0)
    for f in rect.frames:
        assert f.boxes.shape == (8, 4) and f.true_iou.shape == (8,) and f.pred_iou.shape == (8,)
        assert f.pred_cle is not None and f.pred_cle.shape == (8, 2) and f.true_cle.shape == (8, 2)
        assert f.refined is not None and f.refined.shape == (8, 4) and f.refined_iou.shape == (8,)
        for a in (f.boxes, f.true_iou, f.pred_iou, f.pred_cle, f.refined, f.refined_iou):
            assert np.all(np.isfinite(a))
        assert np.all((f.true_iou >= 0) & (f.true_iou <= 1)) and np.all((f.refined_iou >= 0) & (f.refined_iou <= 1))
    true = np.concatenate([f.true_iou for f in rect.frames])
    assert true.max() - true.min() > 0.4  # the candidates span a range of IoUs
    m = cal.summarize(rect.frames)
    assert m["frames"] == 2 and m["boxes"] == 16
    for key in ("spearman_pooled", "iou_mae", "start_iou", "top1_iou", "oracle_iou", "refined_iou", "refined_size_err", "cle_mae"):
        assert m[key] is not None and math.isfinite(m[key]), key
    assert m["start_iou"] <= m["oracle_iou"] and m["top1_iou"] <= m["oracle_iou"]
    assert sum(b["n"] for b in m["refine_by_start_iou"]) == 16
    table = cal.format_table([res])
    assert "rect" in table and "ALL" in table and "no frame with a visible target" in table
    d = cal.result_to_dict(res, per_frame=True)
    assert d["overall"]["frames"] == 2 and len(d["sequences"]) == 2

    # deterministic for a fixed seed (same crops, boxes, scores and refined boxes) ...
    again = cal.calibrate_model(tracker, seqs, config, label=label)
    for f, g in zip(rect.frames, {s.name: s for s in again.sequences}["rect"].frames):
        assert np.array_equal(f.boxes, g.boxes)
        assert np.array_equal(f.pred_iou, g.pred_iou)
        assert np.array_equal(f.refined, g.refined)
    # ... and another seed draws other boxes
    other = cal.calibrate_sequence(tracker, seqs[[s.name for s in seqs].index("rect")], cal.CalibrationConfig(
        frames_per_sequence=1, boxes=8, seed=6, refine=False))
    assert other.frames[0].refined is None
    assert not np.array_equal(other.frames[0].boxes, rect.frames[0].boxes)


def test_single_visible_frame_is_skipped(tmp_path, lite_tracker):
    from comet_tracker.data import load_dataset

    nan = float("nan")
    _write_sequence(tmp_path, "one", [(60, 50, 20, 16), (nan, nan, nan, nan)], seed=3)
    seq = load_dataset("folder", tmp_path)[0]
    r = cal.calibrate_sequence(lite_tracker[1], seq, cal.CalibrationConfig(frames_per_sequence=2, boxes=4))
    assert r.skipped and "only one frame" in r.note


def test_size_transfer_summary_reads_bias_and_gain():
    from comet_tracker.eval.size_transfer import START_LOG_AREAS, summarize_transfer

    # a refiner that removes 40 % of any start error and shrinks by 0.05 on top: gain 0.4, bias -0.05
    outs = [[0.6 * s - 0.05, 0.6 * s - 0.05] for s in START_LOG_AREAS]
    m = summarize_transfer(START_LOG_AREAS, outs)
    assert m["bias"] == pytest.approx(-0.05) and m["gain"] == pytest.approx(0.4)
    assert m["response"] == pytest.approx([0.6 * s - 0.05 for s in START_LOG_AREAS]) and m["samples"] == [2] * 5
    frozen = summarize_transfer(START_LOG_AREAS, [[s] for s in START_LOG_AREAS])  # the size never moves
    assert frozen["gain"] == pytest.approx(0.0) and frozen["bias"] == 0.0


@pytest.mark.slow
def test_size_transfer_on_tiny_dataset(tiny_data, lite_tracker):
    from comet_tracker.data import load_dataset
    from comet_tracker.eval.size_transfer import format_transfer, size_transfer, summarize_transfer

    label, tracker = lite_tracker
    seqs = load_dataset("folder", tiny_data)
    r = size_transfer(tracker, seqs, frames_per_sequence=2, repeats=2, seed=3, label=label)
    assert set(r.by_sequence) == {"rect"}  # the sequence without a visible frame is left out
    assert [len(v) for v in r.outputs] == [4] * len(r.starts)  # 2 frames x 2 repeats per start
    m = summarize_transfer(r.starts, r.outputs)
    assert all(math.isfinite(v) for v in m["response"]) and math.isfinite(m["bias"]) and math.isfinite(m["gain"])
    # Algorithm 2 moves a size towards the target's, never past the other side: outputs keep the starts' order
    assert m["response"][0] < m["response"][2] < m["response"][-1]
    assert "ALL" in format_transfer([r]) and "gain" in format_transfer([r])
    again = size_transfer(tracker, seqs, frames_per_sequence=2, repeats=2, seed=3, label=label)
    assert again.outputs == r.outputs  # deterministic for a seed
