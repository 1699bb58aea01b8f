"""Algorithm 2 (COMET's online refinement) on analytic IoU / CLE predictors."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from comet_tracker.geometry import box_iou, center_error, center_location_error
from comet_tracker.track.refine import cle_objective, jitter_boxes, refine_boxes

GT = torch.tensor([100.0, 80.0, 40.0, 30.0], dtype=torch.float64)


def analytic(gt: torch.Tensor = GT, with_cle: bool = True):
    """A perfect predictor: ``2*IoU - 1`` (the network's target space) and the exact CLE."""

    def predict(boxes: torch.Tensor):
        iou = 2.0 * box_iou(boxes, gt.to(boxes.dtype)) - 1.0
        cle = center_location_error(gt.to(boxes.dtype), boxes) if with_cle else None
        return iou, cle

    return predict


def start_boxes(n: int = 10, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base = GT + torch.tensor([9.0, -7.0, 8.0, -5.0], dtype=torch.float64)
    return jitter_boxes(base, n - 1, 0.1, 0.5, g)


def test_iou_rises_and_centre_error_falls_over_five_steps():
    predict = analytic()
    boxes = start_boxes()
    iou0 = box_iou(boxes, GT).mean().item()
    err0 = center_error(boxes, GT).mean().item()
    ious, errs = [iou0], [err0]
    b = boxes
    for _ in range(5):  # one iteration at a time, to watch the trajectory
        r = refine_boxes(predict, b, iterations=1, top_k=10, maximal_aspect_ratio=100.0)
        b = r.boxes
        ious.append(box_iou(b, GT).mean().item())
        errs.append(center_error(b, GT).mean().item())
    assert ious[-1] > ious[0] + 0.1
    assert errs[-1] < 0.7 * errs[0]
    assert all(b2 >= b1 - 1e-9 for b1, b2 in zip(ious, ious[1:])), ious
    # and the full call (5 iterations, top-3 mean) ends close to the target
    r = refine_boxes(predict, boxes, iterations=5)
    assert r.box is not None
    assert box_iou(r.box, GT).item() > iou0 + 0.1
    assert center_error(r.box, GT).item() < err0


def test_cle_descent_alone_reduces_the_centre_error():
    predict = analytic()
    boxes = start_boxes()
    norm0 = center_location_error(GT, boxes).norm(dim=1)

    def cle_only(b):
        iou, cle = predict(b)
        return iou.detach() * 0 + iou.detach(), cle  # no IoU gradient: only the CLE step moves boxes

    r = refine_boxes(cle_only, boxes, iterations=5, cle_step=1.0, top_k=10)
    norm1 = center_location_error(GT, r.boxes).norm(dim=1)
    assert bool((norm1 < norm0).all())
    # A step of about the target width is the Newton-like jump of docs/decisions.md D5.
    r = refine_boxes(cle_only, boxes, iterations=5, cle_step=35.0, top_k=10)
    assert center_error(r.boxes, GT).max().item() < 0.2 * center_error(boxes, GT).max().item()


def test_each_iteration_is_the_two_separate_updates_of_algorithm_2():
    # A smooth predictor with non-trivial gradients for both heads.
    a = torch.tensor([0.3, -0.2, 0.1, 0.05], dtype=torch.float64)

    def predict(b):
        iou = torch.tanh((b * a).sum(1) / 50.0) + 0.01 * (b[:, 2] * b[:, 3]).sqrt()
        cle = torch.stack([torch.sin(b[:, 0] / 30.0) + b[:, 2] / 100.0, torch.cos(b[:, 1] / 40.0) * b[:, 3] / 50.0], 1)
        return iou, cle

    b0 = start_boxes(4)
    beta, beta_c = 0.7, 1.3
    r = refine_boxes(predict, b0, iterations=1, step_length=beta, cle_step=beta_c, top_k=4, maximal_aspect_ratio=100.0)

    x = b0.clone().requires_grad_(True)
    iou, cle = predict(x)
    (gi,) = torch.autograd.grad(iou.sum(), x, retain_graph=True)
    (gc,) = torch.autograd.grad(0.5 * (cle**2).sum(), x)
    b1 = b0 + beta * gi * b0[:, 2:].repeat(1, 2)  # IoU ascent, all four scaled by (w, h)
    scale = torch.cat([b1[:, 2:], torch.ones_like(b1[:, 2:])], 1)  # CLE: x, y scaled; w, h raw
    b2 = b1 - beta_c * gc * scale
    torch.testing.assert_close(r.boxes, b2)


def test_variant_without_cle_head_is_atoms_iou_ascent():
    predict = analytic(with_cle=False)
    boxes = start_boxes()
    r = refine_boxes(predict, boxes, iterations=5)
    assert r.box is not None and box_iou(r.box, GT).item() > box_iou(boxes[0], GT).item()
    x = boxes.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(predict(x)[0].sum(), x)
    one = refine_boxes(predict, boxes, iterations=1, top_k=10, maximal_aspect_ratio=100.0)
    torch.testing.assert_close(one.boxes, boxes + g * boxes[:, 2:].repeat(1, 2))


def test_topk_uses_last_in_loop_scores_unless_rescored():
    calls = []

    def predict(b):
        calls.append(b.detach().clone())
        return 2.0 * box_iou(b, GT) - 1.0, None

    boxes = start_boxes()
    r = refine_boxes(predict, boxes, iterations=3)
    assert len(calls) == 3
    # scores belong to the boxes of the third forward pass (one step stale, docs/decisions.md D10)
    torch.testing.assert_close(r.scores, (2.0 * box_iou(calls[-1], GT) - 1.0))
    calls.clear()
    r2 = refine_boxes(predict, boxes, iterations=3, rescore_after_last_step=True)
    assert len(calls) == 4
    torch.testing.assert_close(r2.scores, 2.0 * box_iou(r2.boxes, GT) - 1.0)


def test_top_k_mean_and_iou_weighting():
    boxes = torch.tensor([[0, 0, 10, 10], [2, 0, 10, 10], [4, 0, 10, 10], [50, 50, 10, 10]], dtype=torch.float64)
    scores = torch.tensor([0.9, 0.5, -0.5, 0.95], dtype=torch.float64)

    def fixed(b):
        return scores.clone(), None

    r = refine_boxes(fixed, boxes, iterations=0, top_k=3)
    torch.testing.assert_close(r.box, boxes[[3, 0, 1]].mean(0))
    assert r.score == pytest.approx(float(scores[[3, 0, 1]].mean()))
    rw = refine_boxes(fixed, boxes, iterations=0, top_k=3, topk_weighting="iou")
    w = (scores[[3, 0, 1]] + 1) / 2 + 1e-6
    torch.testing.assert_close(rw.box, (boxes[[3, 0, 1]] * w[:, None]).sum(0) / w.sum())


def test_aspect_ratio_filter_and_all_rejected():
    boxes = torch.tensor([[0, 0, 70, 10], [0, 0, 10, 10], [0, 0, 10, 61]], dtype=torch.float64)

    def fixed(b):
        return torch.full((b.shape[0],), 0.5, dtype=b.dtype), None

    r = refine_boxes(fixed, boxes, iterations=0, top_k=3, maximal_aspect_ratio=6.0)
    assert r.keep.tolist() == [False, True, False]
    torch.testing.assert_close(r.box, boxes[1])
    r = refine_boxes(fixed, boxes[[0, 2]], iterations=0, maximal_aspect_ratio=6.0)
    assert r.box is None and math.isnan(r.score)


def test_sizes_clamped_and_nonfinite_predictions_contained():
    def shrinking(b):
        return -(b[:, 2] + b[:, 3]) * 10.0, None  # pushes w, h towards zero

    r = refine_boxes(shrinking, start_boxes(), iterations=5, top_k=10, maximal_aspect_ratio=1e9)
    assert bool((r.boxes[:, 2:] >= 1.0).all())

    def exploding(b):
        out = (b[:, 0] ** 2) * 1e300  # float64 overflow -> inf gradients for every box
        return out, None

    b0 = start_boxes()
    r = refine_boxes(exploding, b0, iterations=2)
    assert bool(torch.isfinite(r.boxes).all())


def test_jitter_boxes_follow_atom_ranges():
    box = torch.tensor([50.0, 60.0, 20.0, 45.0], dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    b = jitter_boxes(box, 2000, 0.1, 0.5, g)
    assert b.shape == (2001, 4)
    torch.testing.assert_close(b[0], box)
    side = math.sqrt(20 * 45)
    centre = b[1:, :2] + b[1:, 2:] / 2
    dc = centre - (box[:2] + box[2:] / 2)
    assert float(dc.abs().max()) <= 0.05 * side + 1e-9
    assert float(dc.abs().max()) > 0.04 * side  # the full range is used
    assert float(b[1:, 2:].min()) >= 20.0 / 3 - 1e-9  # minimal edge min(w, h)/3
    assert float((b[1:, 2] - 20).max()) <= 0.25 * side + 1e-9
    assert jitter_boxes(box, 0, 0.1, 0.5).shape == (1, 4)


def test_cle_objectives():
    cle = torch.tensor([[0.2, -0.4], [-0.1, 0.3]])
    assert cle_objective(cle).item() == pytest.approx(0.5 * (0.04 + 0.16 + 0.01 + 0.09))
    assert cle_objective(cle, "l1").item() == pytest.approx(1.0)
    assert cle_objective(cle, "sum").item() == pytest.approx(0.0, abs=1e-7)
    with pytest.raises(ValueError, match="cle_objective"):
        cle_objective(cle, "bogus")  # type: ignore[arg-type]


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="boxes"):
        refine_boxes(analytic(), torch.zeros(4), iterations=1)
    with pytest.raises(ValueError, match="top_k"):
        refine_boxes(analytic(), start_boxes(), top_k=0)


def test_float32_matches_float64_path():
    boxes = start_boxes()
    r64 = refine_boxes(analytic(), boxes, iterations=5)
    r32 = refine_boxes(analytic(GT.float()), boxes.float(), iterations=5)
    np.testing.assert_allclose(r32.box.numpy(), r64.box.numpy(), atol=1e-2)
