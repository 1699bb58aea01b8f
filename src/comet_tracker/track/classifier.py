"""ATOM's online target classifier (docs/design.md §5.1-5.4), complete.

The classifier scores every position of the stride-16 feature map of the search crop with a
*factorised convolution*: a 1x1 projection ``P`` to ``compressed_dim`` (64) channels, then one
``kernel_size`` (4x4) filter ``f``::

    s = f * (P^T x),      x = 'power 2' normalised block4 features (unit RMS per sample)

It is trained online by weighted least squares against Gaussian labels centred on the target::

    sum_j w_j || mlu(f * z_j) - y_j ||^2  +  filter_reg ||f||^2  (+ projection_reg ||P||^2 in frame 1)

* Frame 1: 30 samples (23 augmented crops + 7 feature-dropout copies), joint Gauss-Newton over ``f``
  and ``P`` (6 steps x 10 preconditioned Fletcher-Reeves CG iterations), then ``P`` is frozen.
* Later frames: a 250-slot sample memory (first-frame samples never replaced and kept at >= 25 %
  of the weight) and filter-only CG (5 Polak-Ribiere iterations every 10th frame and on
  hard-negative frames).
* Localisation: the 18x18 score map is upsampled to the crop resolution (trigonometric
  interpolation via ``torch.fft``, or bicubic) and the advanced localisation rules decide between
  ``normal``, ``hard_negative``, ``uncertain`` and ``not_found``.

Efficiency: the convolutions inside the solvers run in the Fourier domain. A memory sample's
spectrum is computed once, when it is stored; the filter then acts on all stored samples with one
batched complex matrix product per frequency (``bmm``), and the projection of frame 1 is folded into
the filter spectrum (a 1x1 convolution commutes with the FFT). This is the same "same" correlation
as :func:`apply_filter` (checked by the tests) at a fraction of the cost of ``conv2d`` with a single
output channel, which is what makes the 250-sample update affordable on a laptop CPU.

This module keeps the classifier. Around it: :mod:`.spectral` (``SpectralCorrelator``, the Fourier-domain
correlation), :mod:`.score_upsampling` (the score map at crop resolution), :mod:`.augmentation`
(``augmented_crops``, the first-frame image samples) and :mod:`.optim` (the Gauss-Newton / CG solvers);
the public names of the first three are re-exported here.

Geometry: displacements are in crop pixels ``(dx, dy)`` of the target centre from the crop centre.
Score cell ``z0 = (H-1)/2 + 0.5*(k+1 mod 2)`` (9 for an 18-cell map and a 4x4 kernel) is zero
displacement, and one cell is ``stride`` crop pixels; labels and localisation use this one rule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Literal, Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .augmentation import augmented_crops
from .config import TrackerConfig
from .optim import CGState, Vars, conjugate_gradient, gauss_newton_cg, tdot
from .score_upsampling import bicubic_upsample, fourier_upsample, fourier_upsample_matrix
from .spectral import SpectralCorrelator

__all__ = [
    "Flag",
    "Localization",
    "OnlineClassifier",
    "score_activation",
    "normalize_features",
    "apply_filter",
    "SpectralCorrelator",
    "fourier_upsample",
    "fourier_upsample_matrix",
    "bicubic_upsample",
    "gaussian_label",
    "cosine_window",
    "update_sample_weights",
    "augmented_crops",
]

Flag = Literal["normal", "hard_negative", "uncertain", "not_found"]


# --------------------------------------------------------------------------------------------------
# elementary operations
# --------------------------------------------------------------------------------------------------
def score_activation(name: str, alpha: float) -> Callable[[Tensor], Tensor]:
    """Pointwise activation by name: ``none``, ``relu``, ``elu`` (alpha) or ATOM's ``mlu``.

    ``mlu(r) = r`` for ``r >= 0`` and ``alpha * (exp(r/alpha) - 1)`` below: a smooth, bounded-below
    version of the identity, so negative scores are penalised less than positive errors.
    """
    if name == "none":
        return lambda x: x
    if name == "relu":
        return F.relu
    if name == "elu":
        return lambda x: F.elu(x, alpha)
    if name == "mlu":
        return lambda x: F.elu(F.leaky_relu(x, 1.0 / alpha), alpha)
    raise ValueError(f"activation: unknown name {name!r}; expected none, relu, elu or mlu")


def normalize_features(x: Tensor, power: float = 2.0) -> Tensor:
    """Divide each sample by its ``power``-mean magnitude (ATOM's 'power 2': unit RMS), per sample."""
    n = x.shape[1] * x.shape[2] * x.shape[3]
    norm = (x.abs().pow(power).sum(dim=(1, 2, 3), keepdim=True) / n + 1e-10).pow(1.0 / power)
    return x / norm


def apply_filter(z: Tensor, f: Tensor) -> Tensor:
    """ATOM's "same" correlation of samples ``z (N, C, H, W)`` with filters ``f (K, C, kh, kw)``.

    Pads ``kh//2`` / ``kw//2`` on every side and, for even kernels, drops the extra last row and
    column, so the output is ``(N, K, H, W)``.
    """
    kh, kw = f.shape[-2:]
    out = F.conv2d(z, f, padding=(kh // 2, kw // 2))
    return out[..., : z.shape[-2], : z.shape[-1]]


def cosine_window(size: tuple[int, int], device: torch.device | str = "cpu") -> Tensor:
    """Separable Hann window ``(H, W)`` that is zero-free (sampled at half-cell offsets)."""
    def hann(n: int) -> Tensor:
        k = (torch.arange(n, dtype=torch.float32, device=device) + 0.5) / n
        return 0.5 - 0.5 * torch.cos(2.0 * math.pi * k)

    return hann(size[0])[:, None] * hann(size[1])[None, :]


def gaussian_label(size: tuple[int, int], sigma: float, center: Tensor) -> Tensor:
    """Gaussians of peak 1 on an ``(H, W)`` grid, centred at fractional indices ``center (N, 2)`` = (row, col)."""
    rows = torch.arange(size[0], dtype=center.dtype, device=center.device)
    cols = torch.arange(size[1], dtype=center.dtype, device=center.device)
    gy = torch.exp(-0.5 * ((rows[None, :] - center[:, 0:1]) / sigma) ** 2)
    gx = torch.exp(-0.5 * ((cols[None, :] - center[:, 1:2]) / sigma) ** 2)
    return gy[:, :, None] * gx[:, None, :]


def update_sample_weights(
    weights: Tensor,
    previous_replace_index: Optional[int],
    num_stored: int,
    num_init: int,
    learning_rate: float,
    init_samples_minimum_weight: float,
) -> int:
    """ATOM's ``update_sample_weights`` (docs/design.md §5.3), in place; returns the slot to overwrite.

    The replaced slot is the lowest-weight one after the first-frame samples (the first empty slot
    until the memory is full, then the oldest). The new sample gets weight ``lr`` (first update:
    all others are first scaled by ``1/(1-lr)``) or the previous new weight ``/(1-lr)``; weights are
    renormalised, and the first-frame samples are raised back to ``init_samples_minimum_weight`` in
    total when they fell below it.
    """
    lr = float(learning_rate)
    min_w = init_samples_minimum_weight if init_samples_minimum_weight > 0 else None
    start = 0 if min_w is None else num_init
    if num_stored == 0 or lr == 1.0:
        weights.zero_()
        weights[0] = 1.0
        return 0
    # First minimum (ties resolved to the lowest index, i.e. the first empty slot).
    tail = weights[start:]
    r = int(torch.nonzero(tail == tail.min())[0, 0]) + start
    if previous_replace_index is None:
        weights /= 1.0 - lr
        weights[r] = lr
    else:
        weights[r] = weights[previous_replace_index] / (1.0 - lr)
    weights /= weights.sum()
    if min_w is not None and float(weights[:num_init].sum()) < min_w:
        weights /= min_w + weights[num_init:].sum()
        weights[:num_init] = min_w / num_init
    return r


# --------------------------------------------------------------------------------------------------
# the classifier
# --------------------------------------------------------------------------------------------------
@dataclass
class Localization:
    """Result of :meth:`OnlineClassifier.localize`.

    Attributes:
        flag: ``normal``, ``hard_negative``, ``uncertain`` or ``not_found``.
        displacement: ``(dx, dy)`` crop pixels of the chosen peak from the crop centre.
        score: the highest raw score (the tracker's confidence).
        second_score: the highest score outside the target neighbourhood (0 when not computed).
        score_map: the upsampled, centred score map (zero displacement at ``size // 2``), for diagnostics.
    """

    flag: Flag
    displacement: tuple[float, float]
    score: float
    second_score: float = 0.0
    score_map: Optional[Tensor] = field(default=None, repr=False)


class OnlineClassifier:
    """ATOM's online classifier for one sequence: first-frame fit, scoring, localisation, memory, updates.

    Args:
        config: the tracker config (classifier fields).
        in_channels: channels of the classifier feature map (block4 of the backbone).
        feature_size: ``(H, W)`` of that map for the crop (18x18 for a 288 crop at stride 16).
        stride: crop pixels per feature cell (16).
        generator: the tracker's random generator (filter / projection init, dropout).
        device: where every tensor lives.
    """

    def __init__(
        self,
        config: TrackerConfig,
        in_channels: int,
        feature_size: tuple[int, int],
        stride: float,
        generator: torch.Generator,
        device: torch.device | str = "cpu",
    ) -> None:
        self.cfg = config
        self.device = torch.device(device)
        self.gen = generator
        self.in_channels = int(in_channels)
        self.H, self.W = int(feature_size[0]), int(feature_size[1])
        self.stride = float(stride)
        kh, kw = config.kernel_size
        self.kernel_size = (int(kh), int(kw))
        self.out_channels = config.compressed_dim if config.use_projection_matrix else self.in_channels
        if config.use_projection_matrix and config.proj_init_method == "pca" and self.out_channels > self.in_channels:
            raise ValueError(
                f"compressed_dim ({self.out_channels}) exceeds the {self.in_channels} feature channels; "
                "proj_init_method='pca' cannot make more directions than channels"
            )
        # Zero displacement (target at the crop centre) sits at this fractional score index.
        self.zero_index = (
            (self.H - 1) / 2 + 0.5 * ((kh + 1) % 2),
            (self.W - 1) / 2 + 0.5 * ((kw + 1) % 2),
        )
        self.correlator = SpectralCorrelator((self.H, self.W), self.kernel_size)
        self.response_act = score_activation(config.response_activation, config.response_activation_alpha)
        self.projection_act = score_activation(config.projection_activation, config.projection_activation_alpha)
        self.feature_window = cosine_window((self.H, self.W), self.device) if config.feature_window else None
        self.output_window = cosine_window((self.H, self.W), self.device) if config.window_output else None
        self.sigma = 0.0
        self._upsample_cache: dict[tuple[int, int], tuple[Tensor, Tensor, tuple[float, float]]] = {}
        self.projection: Optional[Tensor] = None  # (Cout, Cin, 1, 1)
        self.filter: Optional[Tensor] = None  # (1, Cout, kh, kw)
        self.cg_state = CGState()
        # sample memory
        M = config.sample_memory_size
        self.memory_size = M
        self.mem_spectra = torch.zeros(self.correlator.bins, M, self.out_channels, dtype=torch.complex64, device=self.device)
        self.mem_labels = torch.zeros(M, self.H, self.W, device=self.device)
        self.mem_weights = torch.zeros(M, device=self.device)
        self.num_init_samples = 0
        self.num_stored = 0
        self.previous_replace_index: Optional[int] = None

    # ------------------------------------------------------------------ features and labels
    def prepare(self, features: Tensor) -> Tensor:
        """Raw backbone map ``(N, C, H, W)`` -> normalised (and optionally windowed) classifier input."""
        if features.dim() != 4 or features.shape[1] != self.in_channels or tuple(features.shape[-2:]) != (self.H, self.W):
            raise ValueError(
                f"features: expected (N, {self.in_channels}, {self.H}, {self.W}), got {tuple(features.shape)}"
            )
        x = normalize_features(features.float(), self.cfg.normalize_power)
        if self.feature_window is not None:
            x = x * self.feature_window
        return x

    def project(self, x: Tensor, projection: Optional[Tensor] = None) -> Tensor:
        """``P^T x`` (1x1 convolution) and the projection activation; identity without a projection."""
        P = self.projection if projection is None else projection
        if P is None:
            return x
        return self.projection_act(F.conv2d(x, P))

    def label(self, displacement: Tensor) -> Tensor:
        """Gaussian labels ``(N, H, W)`` for target displacements ``(N, 2)`` = ``(dx, dy)`` crop px."""
        center = torch.stack(
            [self.zero_index[0] + displacement[:, 1] / self.stride, self.zero_index[1] + displacement[:, 0] / self.stride],
            dim=1,
        )
        return gaussian_label((self.H, self.W), self.sigma, center)

    # ------------------------------------------------------------------ frame 1
    def initialize(self, x: Tensor, displacements: Tensor, base_target_area: float) -> None:
        """Fit the classifier to the first-frame samples.

        Args:
            x: prepared features (:meth:`prepare`) of the image-level samples ``(N, C, H, W)``;
                sample 0 is the identity crop. The dropout copies are added here.
            displacements: target displacement of each sample ``(N, 2)`` in crop pixels.
            base_target_area: target area in crop pixels^2 (sets the label sigma).
        """
        cfg = self.cfg
        self.sigma = cfg.output_sigma_factor * math.sqrt(base_target_area) / self.stride
        x = x.detach().float()
        displacements = displacements.to(self.device, torch.float32)
        aug = cfg.augmentation
        if cfg.use_augmentation and aug.dropout_count > 0:
            keep = (torch.rand(aug.dropout_count, self.in_channels, 1, 1, generator=self.gen) >= aug.dropout_prob)
            mask = keep.to(self.device, torch.float32) / (1.0 - aug.dropout_prob)
            x = torch.cat([x, x[0:1] * mask], dim=0)
            displacements = torch.cat([displacements, displacements[0:1].expand(aug.dropout_count, 2)], dim=0)
        n = x.shape[0]
        if n >= self.memory_size:
            raise ValueError(f"{n} first-frame samples do not fit a sample memory of {self.memory_size}")
        y = self.label(displacements)
        w = torch.full((n,), 1.0 / n, device=self.device)

        kh, kw = self.kernel_size
        numel = self.out_channels * kh * kw
        if cfg.filter_init_method == "randn":
            f = torch.randn(1, self.out_channels, kh, kw, generator=self.gen).to(self.device) / numel
        else:
            f = torch.zeros(1, self.out_channels, kh, kw, device=self.device)
        if cfg.use_projection_matrix:
            P = self._init_projection(x)
        else:
            P = None

        if P is not None and cfg.update_projection_matrix and cfg.init_GN_iter > 0:
            f, P = self._joint_fit(x, y, w, f, P)
        self.projection = P
        self.filter = f

        z = self.project(x)
        self.mem_spectra.zero_()
        self.mem_labels.zero_()
        self.mem_weights.zero_()
        self.mem_spectra[:, :n] = self.correlator.spectra(z)
        self.mem_labels[:n] = y
        self.mem_weights[:n] = w
        self.num_init_samples = n
        self.num_stored = n
        self.previous_replace_index = None
        self.cg_state.reset()
        if P is not None and cfg.update_projection_matrix and cfg.init_GN_iter > 0:
            self.train(cfg.post_init_CG_iter)
        else:
            self.train(cfg.init_CG_iter)

    def _init_projection(self, x: Tensor) -> Tensor:
        C = self.in_channels
        if self.cfg.proj_init_method == "pca":
            mat = x.permute(1, 0, 2, 3).reshape(C, -1)
            mat = mat - mat.mean(dim=1, keepdim=True)
            cov = mat @ mat.T / max(1, mat.shape[1] - 1)
            eigvals, eigvecs = torch.linalg.eigh(cov)  # ascending
            top = eigvecs[:, torch.argsort(eigvals, descending=True)[: self.out_channels]]
            return top.T.contiguous().reshape(self.out_channels, C, 1, 1)
        P = torch.randn(self.out_channels, C, 1, 1, generator=self.gen) / math.sqrt(C)
        return P.to(self.device)

    def joint_residual_fn(
        self, x: Tensor, y: Tensor, w: Tensor, spectral: Optional[bool] = None
    ) -> Callable[[Vars], Tensor]:
        """Frame 1's residual vector as a function of ``(filter, projection)`` (docs/design.md §5.2).

        ``sqrt(w_j) (act(f * P^T x_j) - y_j)``, then ``sqrt(filter_reg) f`` and ``sqrt(projection_reg) P``.
        With ``spectral`` (default when the projection has no activation) the projection is folded
        into the filter spectrum, since a 1x1 channel mixing commutes with the FFT; otherwise the
        spatial convolutions are used. Both give the same residuals.
        """
        cfg = self.cfg
        sw = w.sqrt().view(-1, 1, 1)
        sf, sp = math.sqrt(cfg.filter_reg), math.sqrt(cfg.projection_reg)
        act = self.response_act
        corr = self.correlator
        if spectral is None:
            spectral = cfg.projection_activation == "none"
        if spectral:
            X = corr.spectra(x)  # (bins, N, Cin), fixed for the whole solve

            def scores(v: Vars) -> Tensor:
                fc = corr.filter_spectrum(v[0])  # (bins, Cout)
                q = fc @ v[1].flatten(1).to(fc.dtype)  # (bins, Cin)
                return corr.correlate_spectrum(X, q)
        else:
            def scores(v: Vars) -> Tensor:
                return apply_filter(self.projection_act(F.conv2d(x, v[1])), v[0])[:, 0]

        def residuals(v: Vars) -> Tensor:
            r = sw * (act(scores(v)) - y)
            return torch.cat([r.flatten(), sf * v[0].flatten(), sp * v[1].flatten()])

        return residuals

    def _joint_fit(self, x: Tensor, y: Tensor, w: Tensor, f: Tensor, P: Tensor) -> tuple[Tensor, Tensor]:
        """Frame 1's Gauss-Newton over the filter and the projection (docs/design.md §5.2)."""
        cfg = self.cfg

        def precondition(v: Vars) -> Vars:
            return (v[0] / cfg.filter_reg if cfg.filter_reg > 0 else v[0],
                    v[1] / cfg.projection_reg if cfg.projection_reg > 0 else v[1])

        f, P = gauss_newton_cg(
            self.joint_residual_fn(x, y, w),
            (f, P),
            cfg.init_CG_iter // cfg.init_GN_iter,
            cfg.init_GN_iter,
            precondition=precondition,
            ip=tdot,
            fletcher_reeves=True,
            standard_alpha=cfg.standard_alpha,
        )
        return f, P

    # ------------------------------------------------------------------ per frame
    def scores(self, z: Tensor, filt: Optional[Tensor] = None) -> Tensor:
        """Raw scores ``(H, W)`` of one projected sample ``z (1, Cout, H, W)`` (no activation), with
        ``filt`` or, by default, the current filter (``filter_update_delay`` scores with an older one)."""
        s = apply_filter(z, self.filter if filt is None else filt)[0, 0]
        if self.output_window is not None:
            s = s * self.output_window
        return s

    def upsample(self, scores: Tensor, crop_size: int) -> tuple[Tensor, float]:
        """Score map at ``score_upsample_factor`` x crop resolution, centred (zero displacement at ``size//2``).

        Returns ``(map (Ho, Wo), crop_px_per_cell)``.
        """
        Ho = max(self.H, int(round(self.cfg.score_upsample_factor * crop_size)))
        Wo = max(self.W, int(round(self.cfg.score_upsample_factor * crop_size * self.W / self.H)))
        zy = self.zero_index[0] * Ho / self.H
        zx = self.zero_index[1] * Wo / self.W
        self._frac = (zy - round(zy), zx - round(zx))
        shift = (Ho // 2 - int(round(zy)), Wo // 2 - int(round(zx)))
        if self.cfg.score_interpolation == "fourier":
            # fourier_upsample + roll as two small products with the rolled interpolation matrices
            cached = self._upsample_cache.get((Ho, Wo))
            if cached is None or cached[0].dtype != scores.dtype or cached[0].device != scores.device:
                Ry = torch.roll(fourier_upsample_matrix(self.H, Ho, scores.dtype, scores.device), shift[0], dims=0)
                Rx = torch.roll(fourier_upsample_matrix(self.W, Wo, scores.dtype, scores.device), shift[1], dims=0)
                cached = (Ry.contiguous(), Rx.t().contiguous(), self._frac)
                self._upsample_cache[(Ho, Wo)] = cached
            up = cached[0] @ scores @ cached[1]
        else:
            up = torch.roll(bicubic_upsample(scores, (Ho, Wo)), shifts=shift, dims=(0, 1))
        return up, self.H * self.stride / Ho

    def cell_displacements(self, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """``(dy, dx)`` grids ``shape`` of each cell of the map :meth:`upsample` just returned, in cells
        from zero displacement (multiply by its ``crop_px_per_cell`` for crop px)."""
        cy, cx = self._zero_cell(shape)
        dy = np.arange(shape[0], dtype=np.float64) - cy
        dx = np.arange(shape[1], dtype=np.float64) - cx
        return np.broadcast_to(dy[:, None], shape), np.broadcast_to(dx[None, :], shape)

    def _zero_cell(self, shape: tuple[int, int]) -> tuple[float, float]:
        """``(row, column)`` of zero displacement in the map :meth:`upsample` just returned (``shape``)."""
        return shape[0] // 2 + self._frac[0], shape[1] // 2 + self._frac[1]

    def localize(self, scores: Tensor, target_size_crop: tuple[float, float], crop_size: int,
                 weak_below: Optional[float] = None, weak_flag: Flag = "not_found") -> Localization:
        """ATOM's ``localize_advanced`` (docs/design.md §5.4) on the upsampled map; ``target_size_crop = (w, h)`` crop px.

        A peak at or above ``target_not_found_threshold`` but below ``weak_below`` (the tracker's
        ``weak_peak_ratio`` of the target's typical peak; None: no such check) gets ``weak_flag``
        (``not_found``, or ``uncertain``: the tracker moves there but neither learns nor resizes)."""
        cfg = self.cfg
        up, px = self.upsample(scores, crop_size)
        Ho, Wo = up.shape
        cy, cx = self._zero_cell((Ho, Wo))

        def peak(m: Tensor) -> tuple[float, int, int]:
            idx = int(torch.argmax(m))
            return float(m.reshape(-1)[idx]), idx // Wo, idx % Wo

        s1, r1, c1 = peak(up)
        d1 = ((c1 - cx) * px, (r1 - cy) * px)
        if not math.isfinite(s1):
            return Localization("not_found", (0.0, 0.0), 0.0, 0.0, up)
        if not cfg.advanced_localization:
            return Localization("normal", d1, s1, 0.0, up)
        if s1 < cfg.target_not_found_threshold:
            return Localization("not_found", d1, s1, 0.0, up)
        if weak_below is not None and s1 < weak_below:
            return Localization(weak_flag, d1, s1, 0.0, up)
        nh = cfg.target_neighborhood_scale * target_size_crop[1] / px
        nw = cfg.target_neighborhood_scale * target_size_crop[0] / px
        top, bottom = max(int(round(r1 - nh / 2)), 0), min(int(round(r1 + nh / 2 + 1)), Ho)
        left, right = max(int(round(c1 - nw / 2)), 0), min(int(round(c1 + nw / 2 + 1)), Wo)
        masked = up.clone()
        masked[top:bottom, left:right] = 0.0
        s2, r2, c2 = peak(masked)
        d2 = ((c2 - cx) * px, (r2 - cy) * px)
        if s2 > cfg.distractor_threshold * s1:
            n1, n2 = math.hypot(*d1), math.hypot(*d2)
            limit = cfg.displacement_scale * math.sqrt(Ho * Wo) / 2 * px
            if n2 > limit and n1 < limit:
                return Localization("hard_negative", d1, s1, s2, up)
            if n2 < limit and n1 > limit:
                return Localization("hard_negative", d2, s1, s2, up)
            return Localization("uncertain", d1, s1, s2, up)
        if s2 > cfg.hard_negative_threshold * s1 and s2 > cfg.target_not_found_threshold:
            return Localization("hard_negative", d1, s1, s2, up)
        return Localization("normal", d1, s1, s2, up)

    # ------------------------------------------------------------------ memory and training
    def update_memory(self, z: Tensor, displacement: tuple[float, float], hard_negative: bool = False) -> int:
        """Store one projected sample ``z (1, Cout, H, W)`` with its label; returns the slot used."""
        lr = self.cfg.hard_negative_learning_rate if hard_negative else self.cfg.learning_rate
        slot = update_sample_weights(
            self.mem_weights,
            self.previous_replace_index,
            self.num_stored,
            self.num_init_samples,
            lr,
            self.cfg.init_samples_minimum_weight,
        )
        self.previous_replace_index = slot
        d = torch.tensor([displacement], dtype=torch.float32, device=self.device)
        self.mem_spectra[:, slot] = self.correlator.spectra(z.float())[:, 0]
        self.mem_labels[slot] = self.label(d)[0]
        self.num_stored = min(self.num_stored + 1, self.memory_size)
        return slot

    def memory_normal_equations(self) -> tuple[Vars, Callable[[Vars], Vars]]:
        """``b = -J^T r`` and ``v -> J^T J v`` of the filter-only memory problem at the current filter.

        Residuals: ``sqrt(w_j) (act(f * z_j) - y_j)`` over the stored samples, and ``sqrt(filter_reg) f``.
        The scores are linear in the filter (``L f``), so ``J = diag(d) L`` (plus the regulariser) with
        ``d = sqrt(w) act'(L f)``: autograd's vector-Jacobian product of ``L`` gives ``L^T``, and ``L``
        itself is its Jacobian-vector product. Both are exact, and cheaper than differentiating twice.
        """
        n = self.num_stored
        spectra = self.mem_spectra[:, :n]
        w = self.mem_weights[:n]
        y = self.mem_labels[:n]
        corr = self.correlator
        reg = self.cfg.filter_reg

        def linear(f: Tensor) -> Tensor:
            return corr.correlate(spectra, f)

        f0 = self.filter.detach()
        with torch.enable_grad():
            fx = f0.clone().requires_grad_(True)
            s = linear(fx)  # graph kept: its backward is L^T
            sd = s.detach().requires_grad_(True)
            a = self.response_act(sd)
            (da,) = torch.autograd.grad(a.sum(), sd)  # pointwise derivative act'(s)

        def linear_t(u: Tensor) -> Tensor:
            with torch.enable_grad():
                return torch.autograd.grad(s, fx, u, retain_graph=True)[0]

        sw = w.sqrt().view(-1, 1, 1)
        d = sw * da
        r = sw * (a.detach() - y)
        b = (-(linear_t(d * r) + reg * f0),)
        d2 = d * d

        def normal(v: Vars) -> Vars:
            return (linear_t(d2 * linear(v[0])) + reg * v[0],)

        return b, normal

    def train(self, num_iter: int) -> None:
        """Filter-only CG on the sample memory (``ConvProblem``, docs/design.md §5.2), ``num_iter`` iterations."""
        if num_iter <= 0 or self.filter is None or self.num_stored == 0:
            return
        b, normal = self.memory_normal_equations()
        (df,) = conjugate_gradient(
            normal,
            b,
            num_iter,
            fletcher_reeves=self.cfg.fletcher_reeves,
            standard_alpha=self.cfg.standard_alpha,
            state=self.cg_state,
            forget_factor=self.cfg.direction_forget_factor,
        )
        self.filter = (self.filter.detach() + df).detach()

    def frame_update(
        self, sample: Optional[Tensor], displacement: tuple[float, float], hard_negative: bool, cg_iter: int
    ) -> Optional[Tensor]:
        """End of a tracked frame: store ``sample`` (if any, :meth:`update_memory`), then ``cg_iter``
        filter CG iterations (:meth:`train`); returns the filter after them. The tracker runs it now
        or queues it on a worker thread (``overlap_stages``) as this bound method, so a
        re-initialisation of the tracker cannot redirect it to another sequence's classifier."""
        if sample is not None:
            self.update_memory(sample, displacement, hard_negative=hard_negative)
        if cg_iter > 0:
            self.train(cg_iter)
        return self.filter

    def training_loss(self) -> float:
        """Current value of the memory objective (diagnostics and tests)."""
        n = self.num_stored
        s = self.correlator.correlate(self.mem_spectra[:, :n], self.filter)
        r = self.mem_weights[:n].view(-1, 1, 1) * (self.response_act(s) - self.mem_labels[:n]) ** 2
        return float(r.sum() + self.cfg.filter_reg * (self.filter**2).sum())
