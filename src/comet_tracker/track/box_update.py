"""From Algorithm 2's result to the tracker's new box (docs/design.md §2.2 step 6).

* :func:`refine_kwargs`: the arguments of :func:`~comet_tracker.track.refine.refine_boxes` that a
  ``TrackerConfig`` sets, so every caller (the tracker, re-detection, calibration) refines alike;
* :func:`predicted_iou`: the head's refinement score read as an IoU, what re-detection and the state
  evidence compare against thresholds;
* :func:`safeguarded_size`: the beyond-paper scale-drift safeguards on the refined size (with the
  defaults, the refined size itself, as in ATOM and Algorithm 2);
* :func:`size_change_pays`: ``size_update_margin``'s test of a size change against the head;
* :func:`clamp_log`: the per-frame bound on a log change of scale or aspect.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor

from ..geometry import CropTransform
from .config import TrackerConfig

__all__ = ["clamp_log", "refine_kwargs", "predicted_iou", "safeguarded_size", "size_change_pays"]


def refine_kwargs(cfg: TrackerConfig) -> dict[str, Any]:
    """The keyword arguments of :func:`refine_boxes` that a ``TrackerConfig`` sets (Algorithm 2's n, beta, K...)."""
    return dict(
        iterations=cfg.box_refinement_iter,
        step_length=cfg.box_refinement_step_length,
        step_decay=cfg.box_refinement_step_decay,
        cle_step=cfg.cle_step,
        cle_kind=cfg.cle_objective,
        top_k=cfg.iounet_k,
        maximal_aspect_ratio=cfg.maximal_aspect_ratio,
        rescore_after_last_step=cfg.rescore_after_last_step,
        topk_weighting=cfg.topk_weighting,
    )


def predicted_iou(score: float) -> float:
    """The head's refinement score in IoU units, clamped to [0, 1].

    The heads are trained on ``2 * IoU - 1`` targets (IoU-Net's [-1, 1] range, docs/decisions.md D7), so a score
    ``s`` means an IoU of ``(s + 1) / 2``; NaN (no box survived) maps to 0.
    """
    if not math.isfinite(score):
        return 0.0
    return min(1.0, max(0.0, 0.5 * (float(score) + 1.0)))


def safeguarded_size(old: np.ndarray, refined: np.ndarray, score: float, cfg: TrackerConfig) -> np.ndarray:
    """The new target size ``(w, h)`` from the refined box's size under the scale-drift safeguards.

    With the defaults it is ``refined`` itself (ATOM / Algorithm 2). Otherwise, in this order: scale
    ``refined`` by ``exp(size_bias_correction)`` (the head's measured shrink undone); keep ``old``
    when the predicted IoU is below ``min_size_update_iou``; interpolate in log space with weight
    ``size_update_rate`` (times the predicted IoU with ``size_update_iou_weighting``); bound the
    change of scale ``sqrt(w*h)`` by ``max_scale_change`` and of aspect ``w/h`` by
    ``max_aspect_change``. Every step works on logs, so the result is positive and finite whenever
    ``old`` is. (``size_update_margin`` is decided before, in ``Tracker._refine``: it needs the head.)
    """
    refined = np.asarray(refined, dtype=np.float64) * math.exp(float(cfg.size_bias_correction))
    old = np.asarray(old, dtype=np.float64)
    q = predicted_iou(score)
    if cfg.min_size_update_iou > 0.0 and q < cfg.min_size_update_iou:
        return old.copy()
    a = float(cfg.size_update_rate) * (q if cfg.size_update_iou_weighting else 1.0)
    if a >= 1.0 and cfg.max_scale_change == 0.0 and cfg.max_aspect_change == 0.0:
        return refined.copy()
    lo, lr = np.log(old), np.log(refined)
    d = a * (lr - lo)  # per-axis log change
    ds, da = 0.5 * (d[0] + d[1]), d[0] - d[1]  # log scale change, log aspect change
    ds = clamp_log(ds, 0.0, cfg.max_scale_change)
    da = clamp_log(da, 0.0, cfg.max_aspect_change)
    return np.exp(lo + np.array([ds + 0.5 * da, ds - 0.5 * da]))


def clamp_log(value: float, centre: float, factor: float) -> float:
    """A log quantity ``value`` kept within ``log(factor)`` of ``centre`` (``factor`` 0: no bound), the
    per-frame bounds of ``max_scale_change`` and ``max_aspect_change``."""
    if factor <= 0.0:
        return value
    m = math.log(factor)
    return min(centre + m, max(centre - m, value))


def size_change_pays(predict: Callable[[Tensor], Any], T: CropTransform, box: np.ndarray, previous: np.ndarray,
                     cfg: TrackerConfig, device: Any = "cpu") -> bool:
    """``size_update_margin``: whether the refined ``box`` (image px) beats the same centre at the
    ``previous`` size by at least the margin in predicted IoU (one forward pass of this frame's
    refinement ``predict`` on the two boxes, in crop ``T``)."""
    keep = np.concatenate([box[:2] + box[2:] / 2.0 - previous / 2.0, previous])
    both = torch.tensor(np.stack([T.box_to_crop(box), T.box_to_crop(keep)]), dtype=torch.float32, device=device)
    with torch.no_grad():
        iou, _ = predict(both)
    new, old = (0.5 * float(v) for v in iou.reshape(-1)[:2])  # 2 IoU - 1 units -> IoU differences
    return bool(new - old >= cfg.size_update_margin) or not math.isfinite(new - old)
