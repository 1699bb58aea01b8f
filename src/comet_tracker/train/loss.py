"""COMET's multitask loss ``L = L_IoU + lambda * L_CLE`` (paper Sec. 3.2, Eq. 1-2; docs/design.md §3.4).

* ``L_IoU``: mean squared error between predicted and target IoU, both in ``[-1, 1]``
  (target ``2 * IoU - 1``), averaged over every image, reference group and proposal.
* ``L_CLE``: smooth-L1 in the paper's piecewise form, ``0.5 d^2`` if ``|d| < 1`` else ``|d| - 0.5``
  (i.e. ``beta = 1``), on each of the two CLE components, averaged over every element.
* ``lambda`` (``lambda_cle``) balances the two; the paper uses 4.

Every reference group is regressed to the same test targets (docs/decisions.md D8): targets ``(B, N)`` and
``(B, N, 2)`` broadcast over the ``R`` groups of the predictions. Averaging over all elements (rather
than summing the CLE components per proposal) is this project's reading of the paper's per-proposal
formula (docs/decisions.md D17). Variants without a CLE head (A1-A3, atom) pass ``cle_pred=None`` and get
``L = L_IoU``.
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ..geometry import box_iou, center_location_error

__all__ = ["LossOutput", "comet_loss", "smooth_l1", "make_targets", "iou_stationarity", "LAMBDA_CLE"]

LAMBDA_CLE = 4.0  # paper Sec. 4.1: lambda = 4


class LossOutput(NamedTuple):
    """``(total, parts)``: the scalar to back-propagate and its named parts (``"iou"``, ``"cle"``) for logging."""

    total: Tensor
    parts: dict[str, Tensor]


def smooth_l1(d: Tensor, beta: float = 1.0) -> Tensor:
    """Elementwise smooth-L1 of a difference: ``0.5 d^2 / beta`` if ``|d| < beta`` else ``|d| - 0.5 beta``.

    With the paper's ``beta = 1`` this is exactly Eq. 2's ``0.5 d^2`` / ``|d| - 0.5``.
    """
    if not beta > 0:
        raise ValueError(f"beta: expected > 0, got {beta!r}")
    a = d.abs()
    return torch.where(a < beta, 0.5 * d * d / beta, a - 0.5 * beta)


def _shape(x: object) -> str:
    return str(tuple(x.shape)) if isinstance(x, Tensor) else type(x).__name__


def comet_loss(
    iou_pred: Tensor,
    cle_pred: Tensor | None,
    iou_target: Tensor,
    cle_target: Tensor | None,
    lambda_cle: float = LAMBDA_CLE,
) -> LossOutput:
    """The multitask loss and its parts.

    Args:
        iou_pred: ``(B, R, N)`` network IoU predictions (target space ``[-1, 1]``).
        cle_pred: ``(B, R, N, 2)`` CLE predictions, or ``None`` for variants without a CLE head.
        iou_target: ``(B, N)`` targets ``2 * IoU - 1``.
        cle_target: ``(B, N, 2)`` clamped normalised centre errors (may be ``None`` with ``cle_pred``).
        lambda_cle: the paper's ``lambda`` (4).

    Returns:
        ``LossOutput(total, {"iou": L_IoU, "cle": L_CLE})``; without a CLE head, ``parts`` has only
        ``"iou"`` and ``total = L_IoU``.
    """
    if not isinstance(iou_pred, Tensor) or iou_pred.dim() != 3:
        raise ValueError(f"iou_pred: expected a tensor (B, R, N), got {_shape(iou_pred)}")
    B, R, N = iou_pred.shape
    if not isinstance(iou_target, Tensor) or tuple(iou_target.shape) != (B, N):
        raise ValueError(f"iou_target: expected shape ({B}, {N}) to match iou_pred {tuple(iou_pred.shape)}, got {_shape(iou_target)}")
    if not (lambda_cle >= 0):
        raise ValueError(f"lambda_cle: expected a number >= 0, got {lambda_cle!r}")
    loss_iou = ((iou_pred - iou_target[:, None, :].to(iou_pred.dtype)) ** 2).mean()
    if cle_pred is None:
        return LossOutput(loss_iou, {"iou": loss_iou})
    if not isinstance(cle_pred, Tensor) or tuple(cle_pred.shape) != (B, R, N, 2):
        raise ValueError(f"cle_pred: expected shape ({B}, {R}, {N}, 2) to match iou_pred, got {_shape(cle_pred)}")
    if not isinstance(cle_target, Tensor) or tuple(cle_target.shape) != (B, N, 2):
        raise ValueError(f"cle_target: expected shape ({B}, {N}, 2), got {_shape(cle_target)}")
    loss_cle = smooth_l1(cle_pred - cle_target[:, None].to(cle_pred.dtype)).mean()
    return LossOutput(loss_iou + lambda_cle * loss_cle, {"iou": loss_iou, "cle": loss_cle})


def iou_stationarity(iou_at_gt: Tensor, gt_boxes: Tensor) -> Tensor:
    """Mean squared size-scaled gradient of the predicted IoU at the ground-truth box (beyond the paper).

    Algorithm 2 moves a box by ``beta * (g_x w, g_y h, g_w w, g_h h)``, the IoU gradient scaled by the
    box size. At the true box that step should be zero, because the true IoU peaks there; a head that
    regresses IoU well on random proposals can still slope at the target (a shrinking drift of the
    refined boxes is the typical symptom). This term, ``mean_{b,r} |g(G) * (w, h, w, h)|^2`` with ``g``
    the gradient of ``iou_at_gt`` with respect to ``gt_boxes``, is added to the loss with weight
    ``loss.lambda_stationarity`` (0 = the paper's loss). The graph is kept, so it trains the head.

    Args:
        iou_at_gt: ``(B, R)`` predicted IoU of each sample's ground-truth box under R modulations,
            computed from ``gt_boxes`` so that autograd can differentiate it; the gradient is that of
            their mean over R (the trainer passes R = 1: the reference GT's modulation, which is
            the one the tracker refines with).
        gt_boxes: ``(B, 1, 4)`` xywh boxes with ``requires_grad``.
    """
    if not gt_boxes.requires_grad:
        raise ValueError("gt_boxes: must require grad (the term is a gradient with respect to them)")
    (g,) = torch.autograd.grad(iou_at_gt.mean(-1).sum(), gt_boxes, create_graph=True)
    scale = gt_boxes[..., 2:].detach().repeat(1, 1, 2)
    return ((g * scale) ** 2).sum(-1).mean()


def make_targets(gt: Tensor, proposals: Tensor, cle_clamp: float = 1.0) -> tuple[Tensor, Tensor]:
    """Training targets of test proposals: ``(2 * IoU(gt, P) - 1 (B, N), clamped CLE (B, N, 2))``.

    Args:
        gt: ``(B, 4)`` xywh test ground truth in crop pixels (``G_{t+zeta}``).
        proposals: ``(B, N, 4)`` xywh test proposals in the same crop.
        cle_clamp: CLE targets are clipped to ``[-cle_clamp, cle_clamp]`` (docs/decisions.md D7: "normalised to
            [-1, 1]" read as clamping).
    """
    if not isinstance(gt, Tensor) or gt.dim() != 2 or gt.shape[-1] != 4:
        raise ValueError(f"gt: expected a tensor (B, 4) of xywh boxes, got {_shape(gt)}")
    if not isinstance(proposals, Tensor) or proposals.dim() != 3 or proposals.shape[-1] != 4:
        raise ValueError(f"proposals: expected a tensor (B, N, 4) of xywh boxes, got {_shape(proposals)}")
    if proposals.shape[0] != gt.shape[0]:
        raise ValueError(f"proposals: batch size {proposals.shape[0]} does not match gt's {gt.shape[0]}")
    if not bool((gt[:, 2:] > 0).all()):
        raise ValueError("gt: box width and height must be > 0 (CLE is normalised by the GT size)")
    g = gt[:, None, :].expand_as(proposals)
    iou_t = 2.0 * box_iou(g, proposals) - 1.0
    cle_t = center_location_error(g, proposals, clamp=cle_clamp)
    return iou_t, cle_t
