"""COMET's online box refinement: the paper's Algorithm 2 (docs/design.md §4.3), on a generic predictor.

Given the classifier's rough box ``B_e`` in test-crop coordinates::

    B_c = [B_e, Jitt(B_e) x 9]                        N = 10 boxes, xywh top-left
    repeat n = 5 times:
        IoU, CLE = predict(B_c)                        ONE forward pass
        g_I = d sum(IoU) / dB_c                        gradient ascent on the IoU ...
        B_c <- B_c + beta   * (g_I,x w, g_I,y h, g_I,w w, g_I,h h)
        g_C = d E_CLE / dB_c,  E_CLE = sum 1/2 |CLE|^2   ... and descent on the CLE (docs/decisions.md D5)
        B_c <- B_c - beta_c * (g_C,x w, g_C,y h, g_C,w, g_C,h)
    B_pred = mean of the K = 3 boxes with the best IoU

Both gradients are taken on the graph of the same forward pass (two ``autograd.grad`` calls, the
first keeping the graph), and the two updates are applied one after the other exactly as written in
Algorithm 2: the IoU step scales all four coordinates by the box's current size, then the CLE step
scales only x and y, by the size of the box after the IoU step (its "current" size at that line),
and takes the raw w, h gradient (docs/decisions.md D6). ``cle_step`` is ``beta_c`` (D5, default = beta = 1).
Variants without a CLE head (``predict`` returns ``cle=None``) do the IoU ascent alone, which is
ATOM's refinement.

``predict_fn(boxes (N, 4)) -> (iou (N,), cle (N, 2) or None)`` is any differentiable function of
the boxes -- the COMET head with its fixed modulation and this frame's test features, or an
analytic function in the tests. IoU values are whatever the predictor outputs (the network's
``2*IoU - 1`` target space); only their order and gradients matter.

A predictor may also offer the gradients in closed form: an object with a method
``value_and_box_grad(boxes, *, cle_kind, iou_grad, cle_grad) -> (iou, cle, g_iou, g_cle)``
(:class:`~comet_tracker.models.box_gradients.BoundBoxGradientHead` for the COMET and ATOM heads).
Then each iteration is that one call instead of a forward pass and two autograd backward passes;
the values and gradients are the same up to float rounding, so the algorithm is unchanged.
``closed_form=False`` forces autograd (the reference path).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal, Optional

import torch
from torch import Tensor

__all__ = ["PredictFn", "RefineResult", "jitter_boxes", "refine_boxes", "cle_objective"]

PredictFn = Callable[[Tensor], tuple[Tensor, Optional[Tensor]]]
CleObjective = Literal["half_squared_norm", "l1", "sum"]


@dataclass
class RefineResult:
    """Outcome of :func:`refine_boxes`.

    Attributes:
        box: the final ``(4,)`` xywh box (mean of the top K), or ``None`` when every box was rejected
            (aspect ratio or non-finite values): the caller keeps its previous estimate.
        score: mean predicted IoU of the top K (predictor's units), NaN when ``box`` is None.
        boxes: all ``(N, 4)`` refined boxes after clamping, before the aspect filter.
        scores: their ``(N,)`` IoU scores used for ranking.
        keep: ``(N,)`` bool mask of the boxes that passed the filter.
    """

    box: Optional[Tensor]
    score: float
    boxes: Tensor
    scores: Tensor
    keep: Tensor


def jitter_boxes(
    box: Tensor,
    num: int,
    pos_factor: float,
    size_factor: float,
    generator: Optional[torch.Generator] = None,
) -> Tensor:
    """ATOM's initial box set (docs/design.md §5.5): ``box`` followed by ``num`` uniformly jittered copies.

    Each copy's centre moves by ``U(-0.5, 0.5) * pos_factor * sqrt(w h)`` and its width and height
    change additively by ``U(-0.5, 0.5) * size_factor * sqrt(w h)``, never below ``min(w, h) / 3``.
    Returns ``(1 + num, 4)`` xywh.
    """
    box = box.reshape(4)
    if num <= 0:
        return box[None].clone()
    side = torch.sqrt(box[2] * box[3])
    u = torch.rand(num, 4, generator=generator, dtype=torch.float64).to(box.device, box.dtype) - 0.5
    factor = torch.stack([pos_factor * side, pos_factor * side, size_factor * side, size_factor * side])
    delta = u * factor
    min_edge = torch.minimum(box[2], box[3]) / 3.0
    size = (box[2:] + delta[:, 2:]).clamp(min=float(min_edge))
    center = box[:2] + box[2:] / 2 + delta[:, :2]
    jittered = torch.cat([center - size / 2, size], dim=1)
    return torch.cat([box[None], jittered], dim=0)


def cle_objective(cle: Tensor, kind: CleObjective = "half_squared_norm") -> Tensor:
    """Scalar CLE objective minimised by the descent step (docs/decisions.md D5).

    ``half_squared_norm``: ``sum 1/2 |CLE|^2`` (default: its gradient pulls every box towards the
    predicted centre whatever the sign of the error); ``l1``: ``sum |CLE|``; ``sum``: ``sum CLE``
    (back-propagating ones as ATOM does for the IoU; moves boxes the wrong way when CLE < 0, kept
    only to reproduce that reading).
    """
    if kind == "half_squared_norm":
        return 0.5 * (cle**2).sum()
    if kind == "l1":
        return cle.abs().sum()
    if kind == "sum":
        return cle.sum()
    raise ValueError(f"cle_objective: unknown {kind!r}; expected half_squared_norm, l1 or sum")


def _check_outputs(iou: Tensor, cle: Optional[Tensor], n: int) -> None:
    if iou.shape != (n,):
        raise ValueError(f"predict_fn: expected {n} IoU values for {n} boxes, got shape {tuple(iou.shape)}")
    if cle is not None and tuple(cle.shape) != (n, 2):
        raise ValueError(f"predict_fn: expected CLE of shape ({n}, 2), got {tuple(cle.shape)}")


def refine_boxes(
    predict_fn: PredictFn,
    boxes: Tensor,
    *,
    iterations: int = 5,
    step_length: float = 1.0,
    step_decay: float = 1.0,
    cle_step: float = 1.0,
    cle_kind: CleObjective = "half_squared_norm",
    top_k: int = 3,
    maximal_aspect_ratio: float = 6.0,
    min_size: float = 1.0,
    rescore_after_last_step: bool = False,
    topk_weighting: Literal["mean", "iou"] = "mean",
    closed_form: bool = True,
) -> RefineResult:
    """Algorithm 2 on ``boxes (N, 4)`` xywh; see the module docstring.

    Args:
        predict_fn: differentiable ``boxes -> (iou (N,), cle (N, 2) | None)``.
        iterations: ``n`` (5). With 0, the boxes are only scored.
        step_length: ``beta`` of the IoU ascent (1).
        step_decay: both steps are multiplied by this after every iteration (1: constant).
        cle_step: step of the CLE descent (docs/decisions.md D5; 0 disables it).
        cle_kind: the CLE objective (:func:`cle_objective`).
        top_k: ``K`` (3).
        maximal_aspect_ratio: boxes with ``w/h`` outside ``(1/r, r)`` are dropped.
        min_size: w and h are clamped to at least this after every step (1 crop pixel).
        rescore_after_last_step: rank by a forward pass on the final boxes (docs/decisions.md D10) instead of the
            scores of the last in-loop pass (Algorithm 2 / ATOM).
        topk_weighting: ``mean`` (plain mean of the top K, docs/decisions.md D9) or ``iou`` (weights = IoU scores
            mapped to ``[0, 1]`` as ``(s + 1) / 2``, the network's target space).
        closed_form: use the predictor's ``value_and_box_grad`` when it has one (see the module
            docstring); False always differentiates ``predict_fn`` with autograd.
    """
    if boxes.dim() != 2 or boxes.shape[-1] != 4 or boxes.shape[0] < 1:
        raise ValueError(f"boxes: expected (N, 4) xywh with N >= 1, got {tuple(boxes.shape)}")
    if iterations < 0 or top_k < 1:
        raise ValueError(f"iterations must be >= 0 and top_k >= 1, got {iterations} and {top_k}")
    b = boxes.detach().clone()
    beta, beta_c = float(step_length), float(cle_step)
    scores: Optional[Tensor] = None
    value_and_grad: Optional[Callable[..., Any]] = getattr(predict_fn, "value_and_box_grad", None) if closed_form else None
    with torch.enable_grad():
        for _ in range(iterations):
            x = b.detach().requires_grad_(value_and_grad is None)
            g_iou = g_cle = None
            if value_and_grad is not None:
                iou, cle, g_iou, g_cle = value_and_grad(
                    x, cle_kind=cle_kind, iou_grad=beta != 0.0, cle_grad=beta_c != 0.0
                )
                iou = iou.reshape(-1)
                _check_outputs(iou, cle, x.shape[0])
                scores = iou.detach()
                g_iou = g_iou.to(x.dtype) if g_iou is not None else None
                g_cle = g_cle.to(x.dtype) if g_cle is not None else None
            else:
                iou, cle = predict_fn(x)
                iou = iou.reshape(-1)
                _check_outputs(iou, cle, x.shape[0])
                scores = iou.detach()
                use_cle = cle is not None and beta_c != 0.0 and cle.requires_grad
                if iou.requires_grad and beta != 0.0:
                    (g_iou,) = torch.autograd.grad(iou.sum(), x, retain_graph=use_cle, allow_unused=True)
                if use_cle:
                    (g_cle,) = torch.autograd.grad(cle_objective(cle, cle_kind), x, allow_unused=True)
            with torch.no_grad():
                nb = x.detach()
                if g_iou is not None:
                    nb = nb + beta * g_iou * nb[:, 2:].repeat(1, 2)
                if g_cle is not None:
                    scale = torch.cat([nb[:, 2:], torch.ones_like(nb[:, 2:])], dim=1)
                    nb = nb - beta_c * g_cle * scale
                nb[:, 2:] = nb[:, 2:].clamp(min=min_size)
                # A predictor that blows up on one box must not poison the others (or the next pass).
                bad = ~torch.isfinite(nb).all(dim=1, keepdim=True)
                nb = torch.where(bad, x.detach(), nb)  # (no host sync)
            b = nb
            beta *= step_decay
            beta_c *= step_decay
    if scores is None or rescore_after_last_step:
        with torch.no_grad():
            scores = predict_fn(b)[0].reshape(-1).detach()
        _check_outputs(scores, None, b.shape[0])
    b = b.detach()
    b[:, 2:] = b[:, 2:].clamp(min=min_size)
    aspect = b[:, 2] / b[:, 3]
    keep = (aspect < maximal_aspect_ratio) & (aspect > 1.0 / maximal_aspect_ratio)
    keep &= torch.isfinite(b).all(dim=1) & torch.isfinite(scores)
    if not bool(keep.any()):
        return RefineResult(None, float("nan"), b, scores, keep)
    kb, ks = b[keep], scores[keep]
    k = min(top_k, kb.shape[0])
    top_scores, idx = torch.topk(ks, k)
    top = kb[idx]
    if topk_weighting == "iou":
        weights = ((top_scores + 1.0) / 2.0).clamp(min=0.0) + 1e-6
        box = (top * weights[:, None]).sum(0) / weights.sum()
    elif topk_weighting == "mean":
        box = top.mean(0)
    else:
        raise ValueError(f"topk_weighting: expected 'mean' or 'iou', got {topk_weighting!r}")
    return RefineResult(box, float(top_scores.mean()), b, scores, keep)
