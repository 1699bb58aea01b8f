"""Upsampling of the classifier's score map to the crop resolution (docs/design.md §5.4).

Localisation needs the coarse score map (18 x 18 for a 288 crop) at crop resolution. The map is
periodic (it comes from a circular correlation), so ATOM interpolates it trigonometrically:
:func:`fourier_upsample` zero-pads its spectrum, and :func:`fourier_upsample_matrix` is the same
operation as one small matrix per axis, which is what the classifier uses per frame.
:func:`bicubic_upsample` is the alternative of ``score_interpolation = "bicubic"``, with the same
index mapping and periodicity.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["fourier_upsample", "fourier_upsample_matrix", "bicubic_upsample"]


def _nyquist_pad(S: Tensor, out_h: int, out_w: int, in_h: int, in_w: int) -> Tensor:
    """Zero-pad an ``rfft2`` spectrum ``(..., in_h, in_w//2+1)`` to ``(..., out_h, out_w//2+1)``.

    Nyquist terms of even sizes are split evenly between +N/2 and -N/2, so the interpolant is real
    and passes through the original samples.
    """
    cw = in_w // 2 + 1
    out = S.new_zeros(S.shape[:-2] + (out_h, out_w // 2 + 1))
    if in_w % 2 == 0:
        S = torch.cat([S[..., :, : cw - 1], 0.5 * S[..., :, cw - 1 :]], dim=-1)
    pos = (in_h + 1) // 2  # rows 0..pos-1 are non-negative frequencies (Nyquist excluded when even)
    out[..., :pos, :cw] = S[..., :pos, :]
    neg = in_h - pos  # negative frequencies (and the Nyquist row when in_h is even)
    if neg:
        out[..., out_h - neg :, :cw] = S[..., pos:, :]
    if in_h % 2 == 0:
        nyq = S[..., in_h // 2, :]
        out[..., in_h // 2, :cw] = 0.5 * nyq
        out[..., out_h - in_h // 2, :cw] = 0.5 * nyq
    return out


def fourier_upsample(scores: Tensor, out_size: tuple[int, int]) -> Tensor:
    """Trigonometric interpolation of a periodic map ``(..., H, W)`` to ``(..., Ho, Wo)``.

    Output index ``m`` sits at input position ``m * H / Ho``; values at coinciding positions are kept.
    """
    H, W = scores.shape[-2:]
    Ho, Wo = out_size
    if Ho < H or Wo < W:
        raise ValueError(f"out_size: expected at least the input size {(H, W)}, got {out_size}")
    S = torch.fft.rfft2(scores)
    P = _nyquist_pad(S, Ho, Wo, H, W)
    return torch.fft.irfft2(P, s=(Ho, Wo)) * (Ho * Wo / (H * W))


def fourier_upsample_matrix(n_in: int, n_out: int, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> Tensor:
    """The ``(n_out, n_in)`` matrix of 1-D trigonometric interpolation, as :func:`fourier_upsample` does it.

    :func:`fourier_upsample` is linear and separable (zero-padding an ``rfft2`` spectrum, Nyquist
    terms split evenly, is the tensor product of the same 1-D operation along each axis, and so is
    its ``Ho Wo / (H W)`` scale), so ``fourier_upsample(s, (Ho, Wo)) = Ry @ s @ Rx^T`` with
    ``Ry = fourier_upsample_matrix(H, Ho)`` and ``Rx = fourier_upsample_matrix(W, Wo)``: the same map,
    up to float rounding, for a fraction of the FFT cost on an 18 x 18 -> 288 x 288 score map.
    Built (in float64) by interpolating the unit vectors.
    """
    if n_out < n_in or n_in < 1:
        raise ValueError(f"n_out: expected at least n_in = {n_in}, got {n_out}")
    eye = torch.eye(n_in, dtype=torch.float64)
    S = torch.fft.rfft(eye, dim=0)  # (n_in//2+1, n_in): spectra of the unit vectors, one per column
    if n_in % 2 == 0:
        S[-1] = 0.5 * S[-1]  # the Nyquist term, half at +n/2 and half (implicitly) at -n/2
    P = torch.zeros(n_out // 2 + 1, n_in, dtype=torch.complex128)
    P[: S.shape[0]] = S
    R = torch.fft.irfft(P, n=n_out, dim=0) * (n_out / n_in)
    return R.to(dtype=dtype, device=device)


def bicubic_upsample(scores: Tensor, out_size: tuple[int, int]) -> Tensor:
    """Bicubic interpolation with the same index mapping and periodicity as :func:`fourier_upsample`."""
    H, W = scores.shape[-2:]
    Ho, Wo = out_size
    lead = scores.shape[:-2]
    x = scores.reshape(1, -1, H, W)
    padded = F.pad(x, (2, 2, 2, 2), mode="circular")
    ys = torch.arange(Ho, dtype=scores.dtype, device=scores.device) * (H / Ho) + 2
    xs = torch.arange(Wo, dtype=scores.dtype, device=scores.device) * (W / Wo) + 2
    gy = 2.0 * ys / (H + 3) - 1.0
    gx = 2.0 * xs / (W + 3) - 1.0
    grid = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), dim=-1)[None]
    out = F.grid_sample(padded, grid, mode="bicubic", padding_mode="border", align_corners=True)
    return out.reshape(*lead, Ho, Wo)
