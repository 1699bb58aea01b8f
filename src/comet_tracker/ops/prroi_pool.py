"""Precise RoI Pooling (Jiang et al., IoU-Net) in plain PyTorch.

Semantics (docs/design.md §5.6; the contract of §6.2): feature sample ``(i, j)`` sits at the continuous
point ``(x=j, y=i)``; between samples the map is bilinearly interpolated and it is zero beyond one
cell outside the grid. Each output bin is the *mean of that continuous surface over the bin*:
``out[c,i,j] = (1/(bw*bh)) * integral over the bin of f_c(x, y) dx dy``, and 0 for zero-area bins.

The bilinear kernel is separable, so the integral factorises into two small matrices built from the
antiderivative ``K`` of the hat function: ``Ax[j, w] = K(xe_j - w) - K(xs_j - w)`` (and ``Ay``
likewise), and ``out = Ay @ F @ Ax^T / area``. ``K`` is C^1, so autograd through it gives the exact
gradient w.r.t. the features *and* the four roi coordinates (what IoU-guided box refinement needs).

The contraction is batched per image, never a per-roi copy of the map (docs/design.md §5.6): rois are
arranged as ``(B, n)`` (the network's grouped call does so already; the ``(K, 5)`` contract call
pads each image's rois to the largest count with empty boxes), then two batched matrix products run
on the map's own memory layout: ``F (B, C*H, W)`` against ``Ax`` over ``w`` gives
``(B, n*pw, C*H)``, whose per-roi slices ``(pw*C, H)`` meet ``Ay`` over ``h``. Neither step
permutes the large intermediate, which is what made a plain ``einsum`` slow (benchmarks/prroi_pool.py).
Runs on whatever device the inputs live on.
"""
from __future__ import annotations

from typing import Sequence, Union

import torch
from torch import Tensor, nn

__all__ = ["prroi_pool2d", "prroi_pool2d_grouped", "PrRoIPool2D"]

SizeLike = Union[int, Sequence[int]]


def _hat_integral(t: Tensor) -> Tensor:
    """Antiderivative ``K`` of the hat kernel ``max(0, 1-|t|)``, with ``K(-1) = 0`` and ``K(1) = 1``."""
    t = t.clamp(-1.0, 1.0)
    return torch.where(t <= 0, 0.5 * (t + 1.0) ** 2, 1.0 - 0.5 * (1.0 - t) ** 2)


def _bin_weights(start: Tensor, end: Tensor, bins: int, size: int) -> tuple[Tensor, Tensor]:
    """Integration weights ``(..., bins, size)`` of each bin over each feature sample, and bin extents.

    ``start``/``end`` are roi edges in feature units, shape ``(...)``. The weights are divided by the
    bin length, so a bin's output is the mean over the bin along this axis.
    """
    length = (end - start).clamp(min=0.0)
    step = length / bins  # (...)
    k = torch.arange(bins + 1, dtype=start.dtype, device=start.device)
    edges = start[..., None] + step[..., None] * k  # (..., bins+1)
    grid = torch.arange(size, dtype=start.dtype, device=start.device)
    cum = _hat_integral(edges[..., :, None] - grid)  # (..., bins+1, size)
    weights = cum[..., 1:, :] - cum[..., :-1, :]
    positive = step > 0
    inv = torch.where(positive, 1.0 / torch.where(positive, step, torch.ones_like(step)), torch.zeros_like(step))
    return weights * inv[..., None, None], positive


def _parse_size(output_size: SizeLike) -> tuple[int, int]:
    if isinstance(output_size, int):
        ph = pw = output_size
    else:
        try:
            ph, pw = (int(v) for v in output_size)
        except (TypeError, ValueError):
            raise ValueError(f"output_size: expected an int or (h, w), got {output_size!r}") from None
    if ph < 1 or pw < 1:
        raise ValueError(f"output_size: bins must be >= 1, got {(ph, pw)}")
    return ph, pw


def _check_features(features: Tensor) -> None:
    if not isinstance(features, Tensor) or features.dim() != 4:
        shape = tuple(features.shape) if isinstance(features, Tensor) else type(features).__name__
        raise ValueError(f"features: expected a tensor (B, C, H, W), got {shape}")
    if not features.is_floating_point():
        raise ValueError(f"features: expected a floating-point tensor, got {features.dtype}")


def _tracing() -> bool:
    """Whether a graph is being captured (jit trace, torch.export, torch.compile): value checks that
    read tensor data would break the capture, so they run only eagerly."""
    if torch.jit.is_tracing():
        return True
    compiler = getattr(torch, "compiler", None)
    for probe in ("is_exporting", "is_compiling"):
        fn = getattr(compiler, probe, None)
        if fn is not None and fn():
            return True
    return False


def _check_scale(spatial_scale: float) -> float:
    s = float(spatial_scale)
    if not (s > 0 and s < float("inf")):
        raise ValueError(f"spatial_scale: expected a positive finite number, got {spatial_scale!r}")
    return s


def _pool_grouped(features: Tensor, boxes: Tensor, ph: int, pw: int, scale: float) -> Tensor:
    """Unchecked core: ``features (B, C, H, W)``, ``boxes (B, n, 4)`` xyxy input px -> ``(B, n, C, ph, pw)``."""
    B, C, H, W = features.shape
    n = boxes.shape[1]
    if B == 0 or n == 0:
        return features.new_zeros((B, n, C, ph, pw))
    b = boxes * scale
    ax, _ = _bin_weights(b[..., 0], b[..., 2], pw, W)  # (B, n, pw, W)
    ay, _ = _bin_weights(b[..., 1], b[..., 3], ph, H)  # (B, n, ph, H)
    # w first, against the map viewed (B, C*H, W) and transposed (a free view for bmm): the result's
    # rows are (roi, bin_x) and its columns (c, h), so each roi's slab is contiguous for the h step.
    g = torch.bmm(ax.reshape(B, n * pw, W), features.reshape(B, C * H, W).transpose(1, 2))
    out = torch.bmm(g.view(B * n, pw * C, H), ay.reshape(B * n, ph, H).transpose(1, 2))  # (B*n, pw*C, ph)
    return out.view(B, n, pw, C, ph).permute(0, 1, 3, 4, 2).contiguous()


def prroi_pool2d_grouped(
    features: Tensor, boxes: Tensor, output_size: SizeLike, spatial_scale: float
) -> Tensor:
    """PrRoIPool of ``boxes (B, n, 4)`` xyxy (input pixels) on their own image's map ``features (B, C, H, W)``.

    Returns ``(B, n, C, h, w)``. This is the fast path used by the network: two batched matrix
    products, no gather of feature maps.
    """
    _check_features(features)
    ph, pw = _parse_size(output_size)
    s = _check_scale(spatial_scale)
    if not isinstance(boxes, Tensor) or boxes.dim() != 3 or boxes.shape[-1] != 4:
        shape = tuple(boxes.shape) if isinstance(boxes, Tensor) else type(boxes).__name__
        raise ValueError(f"boxes: expected a tensor (B, n, 4) of x1, y1, x2, y2, got {shape}")
    if boxes.shape[0] != features.shape[0]:
        raise ValueError(f"boxes: batch size {boxes.shape[0]} does not match features batch {features.shape[0]}")
    if boxes.dtype != features.dtype:
        raise ValueError(f"boxes: dtype {boxes.dtype} differs from features dtype {features.dtype}")
    if boxes.device != features.device:
        raise ValueError(f"boxes: device {boxes.device} differs from features device {features.device}")
    if boxes.numel() and not _tracing() and not bool(torch.isfinite(boxes).all()):
        raise ValueError("boxes: coordinates must be finite (got NaN or inf)")
    return _pool_grouped(features, boxes, ph, pw, s)


def _pool_rois(features: Tensor, idx: Tensor, boxes: Tensor, ph: int, pw: int, scale: float) -> Tensor:
    """Unchecked ``(K, 5)`` path: arrange rois per image and run the grouped core."""
    B = features.shape[0]
    K = idx.numel()
    counts = torch.bincount(idx, minlength=B)
    used = counts.nonzero().squeeze(1)
    if used.numel() < B:  # pool only the maps that have rois (one copy per used image, not per roi)
        features = features.index_select(0, used)
        remap = torch.full((B,), -1, dtype=torch.long, device=idx.device)
        remap[used] = torch.arange(used.numel(), device=idx.device)
        idx = remap[idx]
        counts = counts[used]
    nb = used.numel()
    n = int(counts.max())
    if nb * n <= 2 * K + 16:
        # Slot of each roi among its image's rois; empty slots keep zero boxes, which pool to 0.
        order = torch.argsort(idx, stable=True)
        starts = torch.cumsum(counts, 0) - counts
        slot = torch.empty_like(idx)
        slot[order] = torch.arange(K, device=idx.device) - starts[idx[order]]
        padded = boxes.new_zeros((nb, n, 4)).index_put((idx, slot), boxes)
        return _pool_grouped(features, padded, ph, pw, scale)[idx, slot]
    # Very unequal counts: padding would waste more than it saves, pool image by image instead.
    pieces, members = [], []
    for b in range(nb):
        sel = (idx == b).nonzero(as_tuple=True)[0]
        pieces.append(_pool_grouped(features[b : b + 1], boxes[sel][None], ph, pw, scale)[0])
        members.append(sel)
    perm = torch.cat(members)
    inverse = torch.empty_like(perm)
    inverse[perm] = torch.arange(K, device=perm.device)
    return torch.cat(pieces).index_select(0, inverse)


def prroi_pool2d(features: Tensor, rois: Tensor, output_size: SizeLike, spatial_scale: float) -> Tensor:
    """Precise RoI pooling (contract function).

    Args:
        features: ``(B, C, H, W)`` float map.
        rois: ``(K, 5)`` rows ``[batch_idx, x1, y1, x2, y2]`` in input-image pixels, same dtype/device.
        output_size: bins ``int`` or ``(h, w)``.
        spatial_scale: input pixels -> feature cells (1/8 for a stride-8 map).

    Returns:
        ``(K, C, h, w)``: each bin is the mean of the bilinearly interpolated map over the bin; zero-area
        (degenerate or inverted) bins give 0. Differentiable w.r.t. ``features`` and ``rois[:, 1:]``.
    """
    _check_features(features)
    ph, pw = _parse_size(output_size)
    s = _check_scale(spatial_scale)
    if not isinstance(rois, Tensor) or rois.dim() != 2 or rois.shape[1] != 5:
        shape = tuple(rois.shape) if isinstance(rois, Tensor) else type(rois).__name__
        raise ValueError(f"rois: expected a tensor (K, 5) of [batch_idx, x1, y1, x2, y2], got {shape}")
    if rois.dtype != features.dtype:
        raise ValueError(f"rois: dtype {rois.dtype} differs from features dtype {features.dtype}")
    if rois.device != features.device:
        raise ValueError(f"rois: device {rois.device} differs from features device {features.device}")
    B, C = features.shape[:2]
    K = rois.shape[0]
    if K == 0:
        return features.new_zeros((0, C, ph, pw))
    if not bool(torch.isfinite(rois).all()):
        raise ValueError("rois: coordinates must be finite (got NaN or inf)")
    idx = rois[:, 0].detach()
    if bool((idx != idx.round()).any()) or bool((idx < 0).any()) or bool((idx >= B).any()):
        raise ValueError(f"rois: column 0 must hold integer batch indices in [0, {B - 1}]")
    return _pool_rois(features, idx.long(), rois[:, 1:], ph, pw, s)


class PrRoIPool2D(nn.Module):
    """Module wrapper of :func:`prroi_pool2d` with fixed ``output_size`` and ``spatial_scale``."""

    def __init__(self, output_size: SizeLike, spatial_scale: float) -> None:
        super().__init__()
        self.output_size = _parse_size(output_size)
        self.spatial_scale = _check_scale(spatial_scale)

    def forward(self, features: Tensor, rois: Tensor) -> Tensor:
        return prroi_pool2d(features, rois, self.output_size, self.spatial_scale)

    def extra_repr(self) -> str:
        return f"output_size={self.output_size}, spatial_scale={self.spatial_scale}"
