"""The online classifier's correlations in the Fourier domain (docs/design.md §5.2, "Efficiency").

ATOM's solvers correlate one filter with every stored sample, many times per update. Here a
sample's spectrum is computed once, when it is stored, and a filter then acts on all stored samples
with one batched complex matrix product per frequency (``bmm``) and one inverse FFT: the same "same"
correlation as :func:`comet_tracker.track.classifier.apply_filter` (checked by the tests) at a
fraction of the cost of ``conv2d`` with a single output channel. The two autograd functions give
that product an adjoint that does not copy the stored spectra, so Gauss-Newton's second-order
products stay cheap as well.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SpectralCorrelator"]


class _SpectralMatVec(torch.autograd.Function):
    """``S[k, n] = sum_c X[k, n, c] q[k, c]`` for fixed sample spectra ``X (bins, N, C)``.

    The product is computed as ``q^T X^T``, a row vector times the transposed view of ``X``, which BLAS
    reads in place. Its adjoint with respect to ``q`` is computed as
    a batched *vector-matrix* product on ``X`` as stored (``conj(conj(gS)^T X)``), which avoids the
    conjugate-transposed copy of ``X`` that the generic ``bmm`` backward makes: that copy, 30 MB for
    a full memory, would otherwise dominate every conjugate-gradient iteration. The backward is made
    of differentiable operations, so Gauss-Newton's second-order products work through it.
    """

    @staticmethod
    def forward(ctx, X: Tensor, q: Tensor) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(X, q)
        # as a row vector times the transposed view, X^T is read in place by one transposed BLAS call;
        # the column form bmm(X, q[..., None]) runs 4-5x slower on complex operands (torch CPU)
        return torch.bmm(q.resolve_conj().unsqueeze(1).contiguous(), X.transpose(1, 2)).squeeze(1)

    @staticmethod
    def backward(ctx, gS: Tensor):  # type: ignore[override]
        X, q = ctx.saved_tensors
        gX = gq = None
        if ctx.needs_input_grad[1]:
            gq = _SpectralVecMat.apply(X, gS)
        if ctx.needs_input_grad[0]:
            gX = gS.unsqueeze(-1) * q.conj().unsqueeze(1)
        return gX, gq


class _SpectralVecMat(torch.autograd.Function):
    """``G[k, c] = sum_n conj(X[k, n, c]) g[k, n]``: the adjoint of :class:`_SpectralMatVec` in ``q``."""

    @staticmethod
    def forward(ctx, X: Tensor, g: Tensor) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(X, g)
        # (gradients arrive as strided views; a contiguous operand keeps bmm on its batched path)
        return torch.bmm(g.conj().resolve_conj().unsqueeze(1).contiguous(), X).squeeze(1).conj()

    @staticmethod
    def backward(ctx, gG: Tensor):  # type: ignore[override]
        X, g = ctx.saved_tensors
        gX = gg = None
        if ctx.needs_input_grad[1]:
            gg = _SpectralMatVec.apply(X, gG)
        if ctx.needs_input_grad[0]:
            gX = g.unsqueeze(-1) * gG.conj().unsqueeze(1)
        return gX, gg


class SpectralCorrelator:
    """:func:`apply_filter` in the Fourier domain, for many fixed samples and a changing filter.

    A sample ``z (C, H, W)`` is zero-padded to ``(H + kh - 1, W + kw - 1)`` (``kh//2`` rows before,
    the rest after), where circular correlation equals the "same" correlation on the first ``H x W``
    outputs. Its spectrum is stored as ``(bins, C)``; correlating a filter with ``n`` stored samples is
    one batched ``(bins, n, C) @ (bins, C, 1)`` product and one inverse FFT.
    """

    def __init__(self, feature_size: tuple[int, int], kernel_size: tuple[int, int]) -> None:
        self.H, self.W = int(feature_size[0]), int(feature_size[1])
        self.kh, self.kw = int(kernel_size[0]), int(kernel_size[1])
        self.Hp = self.H + self.kh - 1
        self.Wp = self.W + self.kw - 1
        self.pad = (self.kw // 2, self.kw - 1 - self.kw // 2, self.kh // 2, self.kh - 1 - self.kh // 2)
        self.bins = self.Hp * (self.Wp // 2 + 1)

    def spectra(self, z: Tensor) -> Tensor:
        """``z (N, C, H, W)`` real -> ``(bins, N, C)`` complex spectra of the padded samples."""
        Z = torch.fft.rfft2(F.pad(z, self.pad))  # (N, C, Hp, Wp//2+1)
        # contiguous: bmm copies every non-contiguous batch matrix, on every call
        return Z.flatten(2).permute(2, 0, 1).contiguous()

    def filter_spectrum(self, f: Tensor) -> Tensor:
        """Conjugate spectrum ``(bins, C)`` of a filter ``(1, C, kh, kw)`` placed at the top-left."""
        fp = F.pad(f[0], (0, self.Wp - self.kw, 0, self.Hp - self.kh))
        return torch.fft.rfft2(fp).flatten(1).transpose(0, 1).conj()

    def correlate_spectrum(self, spectra: Tensor, filt_conj: Tensor) -> Tensor:
        """Scores ``(N, H, W)`` of stored ``spectra (bins, N, C)`` under a conjugate filter spectrum ``(bins, C)``."""
        S = _SpectralMatVec.apply(spectra, filt_conj)  # (bins, N)
        n = spectra.shape[1]
        S = S.reshape(self.Hp, self.Wp // 2 + 1, n).permute(2, 0, 1)
        s = torch.fft.irfft2(S, s=(self.Hp, self.Wp))
        return s[:, : self.H, : self.W]

    def correlate(self, spectra: Tensor, f: Tensor) -> Tensor:
        """:func:`apply_filter` of the samples behind ``spectra`` with ``f (1, C, kh, kw)``: ``(N, H, W)``."""
        return self.correlate_spectrum(spectra, self.filter_spectrum(f))
