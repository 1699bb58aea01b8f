"""A discriminative scale filter (DSST-style), an online size estimate beside the IoU head.

Beyond the paper (``TrackerConfig.scale_filter``, off by default). The IoU head estimates the size
from features it learned offline; on video unlike its training data its preferred box can sit a
few percent inside (or outside) the target, and since every frame starts from the last box such a
bias compounds. A scale filter learns the target's own appearance online, from the first frame's
known box on, so it has no offline bias to carry; the tracker blends its scale with the head's.

Method (Danelljan et al.'s discriminative scale space tracker, on gradient-histogram features):

1. At the target's centre, ``scales`` patches are cut whose sides are the target's size times
   ``PADDING`` times ``step ** n``, ``n = -(scales-1)/2 .. (scales-1)/2``, each resampled to one model
   size (the padded target's aspect, ``MODEL_AREA`` px) by one affine warp of a grey ROI.
2. Each patch becomes one feature vector: 9-bin unsigned gradient-orientation histograms over
   ``CELL`` x ``CELL`` cells (magnitude-weighted, each cell L2-normalised and clipped at 0.2, as in HOG)
   plus the cell's mean intensity; the vectors are stacked over scales and weighted by a Hann window.
3. A 1-D correlation filter over the scale axis, per feature dimension, in the Fourier domain:
   numerator ``A = conj(G) F`` and denominator ``B = sum_d |F_d|^2`` with ``G`` the transform of a
   Gaussian peaked at the current scale; both are running averages with learning rate ``rate``.
4. In a new frame the response ``ifft(sum_d conj(A_d) Z_d / (B + lambda))`` peaks at the scale change;
   the peak's neighbours refine it by a parabola, so the estimate is not limited to the grid.

The same filter on an aspect axis (``axis="aspect"``: patch sides ``sqrt(step ** n)`` and
``1 / sqrt(step ** n)`` times the current ones, the ratio w/h changing at constant area) measures a
change of the target's shape; :class:`SizeFilter` reads it after the scale, at the scale filter's size
(``scale_filter_aspect_weight``).

Costs about 1.2 ms of CPU per axis on a frame that detects and updates (2-core AMD EPYC; each pass
is one bilinear remap of ``scales`` small patches, the features and one FFT of ``scales x D``;
``benchmarks/scale_filter_cost.py``).
"""
from __future__ import annotations

import functools
import math
from typing import Any, Literal, Optional

import cv2
import numpy as np
import torch

from .box_update import clamp_log
from .config import TrackerConfig

__all__ = ["ScaleFilter", "SizeFilter", "filtered_size", "fused_size", "make_scale_filter"]

PADDING = 1.5  # patch side / target side at the current scale: the target's edges and a ring of background
MODEL_AREA = 576.0  # px of the resampled patch (24 x 24 for a square target)
CELL = 4  # px of a histogram cell in the model patch
BINS = 9
LAMBDA = 1e-2
_BIN_OF_FLOOR = np.arange(-BINS - 1, BINS + 1) % BINS  # floor(angle * BINS / pi) + BINS + 1 -> its bin


@functools.lru_cache(maxsize=16)
def _cell_offsets(n: int, h: int, w: int) -> np.ndarray:
    """(n*h*w,) int64: each pixel's first histogram slot, ``(patch * cells + cell) * BINS``, for patches (n, h, w)."""
    ch, cw = h // CELL, w // CELL
    cell = (np.arange(h) // CELL)[:, None] * cw + (np.arange(w) // CELL)[None, :]
    offsets = ((np.arange(n)[:, None, None] * (ch * cw) + cell) * BINS).ravel()
    offsets.setflags(write=False)  # cached and shared between calls
    return offsets


def _orientation_bins(angle: np.ndarray) -> np.ndarray:
    """float32 gradient angles in [-pi, pi] -> their unsigned orientation bins, ``floor(angle * BINS / pi)
    mod BINS`` (opposite gradients share a bin).

    By a table: an integer modulo costs more than the rest of the binning. The floor lies in
    ``-BINS - 1 .. BINS`` (at -pi the float32 product may round below -BINS)."""
    return _BIN_OF_FLOOR[np.floor(angle * np.float32(BINS / math.pi)).astype(np.intp) + (BINS + 1)]


def _features(patches: np.ndarray) -> np.ndarray:
    """Grey float32 patches (S, H, W), sides multiples of CELL -> (S, D): cell histograms and intensities.

    Vectorised for a per-frame budget: the gradient angle comes from torch's SIMD ``atan2`` (numpy's
    float32 one is ~10x slower on AVX2 CPUs), the cell means from one area resize. Every step gives
    the same bits wherever the arrays lie in memory (tests/test_scale_filter.py), so a tracker's boxes
    repeat exactly from process to process.
    """
    patches = np.ascontiguousarray(patches, dtype=np.float32)
    n, h, w = patches.shape
    gx = np.zeros_like(patches)
    gy = np.zeros_like(patches)
    np.subtract(patches[:, :, 2:], patches[:, :, :-2], out=gx[:, :, 1:-1])  # central differences
    np.subtract(patches[:, 2:, :], patches[:, :-2, :], out=gy[:, 1:-1, :])  # (the border stays 0)
    # sqrt(gx^2 + gy^2) in numpy, whose elementwise float32 ops round the same at any address; OpenCV's
    # cv2.magnitude was measured to differ in the last bit with the buffers' alignment, which made the
    # filter, and so the tracker's boxes, differ between processes on the same input
    mag = np.sqrt(gx * gx + gy * gy)
    angle = torch.atan2(torch.from_numpy(gy), torch.from_numpy(gx)).numpy()  # (-pi, pi]
    b = _orientation_bins(angle)
    ch, cw = h // CELL, w // CELL
    hist = np.bincount(_cell_offsets(n, h, w) + b.ravel(), weights=mag.ravel(), minlength=n * ch * cw * BINS)
    hist = hist.reshape(n, ch, cw, BINS).astype(np.float32)  # magnitude-weighted cell histograms
    hist /= np.sqrt((hist * hist).sum(axis=3, keepdims=True)) + 1e-3
    np.minimum(hist, 0.2, out=hist)
    grey = cv2.resize(patches.reshape(n * h, w), (cw, n * ch), interpolation=cv2.INTER_AREA)  # cell means
    return np.concatenate([hist.reshape(n, -1), grey.reshape(n, -1) / 255.0 - 0.5], axis=1)


class ScaleFilter:
    """The online scale filter of the module docstring, for one sequence."""

    def __init__(self, scales: int = 17, step: float = 1.02, rate: float = 0.025,
                 axis: Literal["scale", "aspect"] = "scale") -> None:
        if scales < 3 or scales % 2 == 0:
            raise ValueError(f"scales: expected an odd count >= 3, got {scales}")
        if not (step > 1.0 and math.isfinite(step)):
            raise ValueError(f"step: expected a factor > 1, got {step}")
        if not (0.0 < rate <= 1.0):
            raise ValueError(f"rate: expected a value in (0, 1], got {rate}")
        if axis not in ("scale", "aspect"):
            raise ValueError(f"axis: expected 'scale' or 'aspect', got {axis!r}")
        self.scales, self.step, self.rate, self.axis = int(scales), float(step), float(rate), axis
        self.exponents = np.arange(scales, dtype=np.float64) - (scales - 1) / 2.0
        sigma = math.sqrt(scales) / 4.0  # DSST's label width, in scale steps
        label = np.exp(-0.5 * (self.exponents / sigma) ** 2)
        self._G = np.fft.fft(np.roll(label, -(scales // 2)))  # peaked at index 0 = no change
        self._window = np.hanning(scales + 2)[1:-1].astype(np.float64)
        self._A: Optional[np.ndarray] = None
        self._B: Optional[np.ndarray] = None
        self._model_wh = (8, 8)
        self.size: Optional[np.ndarray] = None  # the size (w, h) the model was last fitted at

    def _side_factors(self) -> tuple[np.ndarray, np.ndarray]:
        """Each patch's factors on the (padded) width and height: both ``step ** n`` on the scale axis;
        ``sqrt(step ** n)`` and its inverse on the aspect axis (the ratio w/h changes by ``step ** n``
        at constant area)."""
        f = self.step ** self.exponents
        if self.axis == "scale":
            return f, f
        return np.sqrt(f), 1.0 / np.sqrt(f)

    def _sample(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> np.ndarray:
        """(scales, D) features of the patches about ``pos`` at ``size`` times each patch's factors."""
        mw, mh = self._model_wh
        fx, fy = self._side_factors()
        side = np.asarray(size, dtype=np.float64) * PADDING
        reach = 0.5 * side * np.array([fx.max(), fy.max()]) + 2.0
        h, w = image.shape[:2]
        x0, y0 = int(max(0, math.floor(pos[0] - reach[0]))), int(max(0, math.floor(pos[1] - reach[1])))
        x1, y1 = int(min(w, math.ceil(pos[0] + reach[0]))), int(min(h, math.ceil(pos[1] + reach[1])))
        if x1 - x0 < 2 or y1 - y0 < 2:
            roi = np.zeros((2, 2), dtype=np.float32)
            x0 = y0 = 0
        else:
            roi = image[y0:y1, x0:x1]
            roi = cv2.cvtColor(roi, cv2.COLOR_RGB2GRAY) if roi.ndim == 3 else roi
            roi = roi.astype(np.float32)
        # every patch's sampling grid, stacked, and one bilinear remap for all of them (one warpAffine
        # per patch cost more in call overhead than in pixels): model px (u, v) of patch k samples the
        # ROI at (sx_k u + ox_k, sy_k v + oy_k), the pixel-centre convention of a scaled crop
        sx, sy = side[0] * fx / mw, side[1] * fy / mh  # ROI px per model px
        ox = pos[0] - x0 - 0.5 * side[0] * fx + 0.5 * sx - 0.5
        oy = pos[1] - y0 - 0.5 * side[1] * fy + 0.5 * sy - 0.5
        n = len(fx)
        map_x = np.broadcast_to((sx[:, None, None] * np.arange(mw) + ox[:, None, None]).astype(np.float32), (n, mh, mw))
        map_y = np.broadcast_to((sy[:, None, None] * np.arange(mh)[:, None] + oy[:, None, None]).astype(np.float32), (n, mh, mw))
        patches = cv2.remap(roi, np.ascontiguousarray(map_x).reshape(n * mh, mw), np.ascontiguousarray(map_y).reshape(n * mh, mw),
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        x = _features(patches.reshape(n, mh, mw)).astype(np.float64)
        return (x - x.mean(axis=0, keepdims=True)) * self._window[:, None]

    def initialize(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> None:
        """Fit the filter on the first frame's box (centre ``pos``, size ``size``, image px)."""
        size = np.maximum(np.asarray(size, dtype=np.float64), 1.0)
        k = math.sqrt(MODEL_AREA / float(np.prod(size * PADDING)))
        self._model_wh = tuple(int(max(2, round(v * k / CELL))) * CELL for v in size * PADDING)
        self._A = self._B = None
        self.update(image, pos, size)

    def update(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> None:
        """Blend this frame's filter (target at ``pos``, ``size``) into the model with ``rate``."""
        F = np.fft.fft(self._sample(image, pos, size), axis=0)
        A = np.conj(self._G)[:, None] * F
        B = (F * np.conj(F)).real.sum(axis=1)
        if self._A is None or self._B is None:
            self._A, self._B = A, B
        else:
            self._A = (1.0 - self.rate) * self._A + self.rate * A
            self._B = (1.0 - self.rate) * self._B + self.rate * B
        self.size = np.asarray(size, dtype=np.float64).copy()

    def detect(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> float:
        """The change that the filter's response peaks at, about ``pos``: the factor on ``size`` (scale
        axis) or on its ratio w/h (aspect axis)."""
        if self._A is None or self._B is None:
            return 1.0
        Z = np.fft.fft(self._sample(image, pos, size), axis=0)
        resp = np.fft.ifft((np.conj(self._A) * Z).sum(axis=1) / (self._B + LAMBDA)).real
        i = int(np.argmax(resp))
        left, right = resp[(i - 1) % self.scales], resp[(i + 1) % self.scales]
        denom = left - 2.0 * resp[i] + right
        offset = 0.5 * (left - right) / denom if denom < 0 else 0.0
        n = (i if i <= self.scales // 2 else i - self.scales) + float(np.clip(offset, -0.5, 0.5))
        n = float(np.clip(n, self.exponents[0], self.exponents[-1]))
        return float(self.step ** n)


class SizeFilter:
    """A sequence's online size estimate: the scale filter and, with ``aspect_weight > 0``, an aspect
    filter of the same kind on the ratio w/h (at constant area), both fitted on the first frame's box."""

    def __init__(self, cfg: TrackerConfig) -> None:
        self.scale = ScaleFilter(cfg.scale_filter_scales, cfg.scale_filter_step, cfg.scale_filter_rate)
        self.aspect = (ScaleFilter(cfg.scale_filter_aspect_scales, cfg.scale_filter_step, cfg.scale_filter_rate, axis="aspect")
                       if cfg.scale_filter_aspect_weight > 0 else None)

    @property
    def axes(self) -> tuple[ScaleFilter, ...]:
        """The filters in use: the scale filter, then the aspect filter when there is one."""
        return (self.scale,) if self.aspect is None else (self.scale, self.aspect)

    def initialize(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> None:
        for f in self.axes:
            f.initialize(image, pos, size)

    def detect(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> tuple[float, float]:
        """(scale factor, aspect factor) about ``pos`` from ``size``; the aspect factor is 1 without its filter.

        The aspect is read at the size the scale filter found: a stretched patch also matches a zoomed
        target's edges along one axis, so on its own an aspect filter mistakes a zoom for a stretch."""
        scale = self.scale.detect(image, pos, size)
        aspect = self.aspect.detect(image, pos, np.asarray(size, dtype=np.float64) * scale) if self.aspect is not None else 1.0
        return scale, aspect

    def update(self, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> None:
        for f in self.axes:
            f.update(image, pos, size)


def fused_size(previous: np.ndarray, head_size: np.ndarray, factor: float, weight: float,
               max_scale_change: float = 0.0, aspect_factor: float = 1.0, aspect_weight: float = 0.0,
               max_aspect_change: float = 0.0) -> np.ndarray:
    """The target size from the head's ``head_size`` and the filters' factors on ``previous``.

    The scale ``sqrt(w*h)`` is the log-space blend ``weight * filter + (1 - weight) * head``, the aspect
    ``w/h`` likewise with ``aspect_weight`` and the aspect filter's ``aspect_factor`` (``aspect_weight``
    0: the head's aspect). With ``max_scale_change`` (``max_aspect_change``) the blended scale
    (aspect) stays within that factor of ``previous``'s.
    """
    previous = np.asarray(previous, dtype=np.float64)
    head_size = np.asarray(head_size, dtype=np.float64)
    log_prev = 0.5 * float(np.log(previous).sum())
    log_head = 0.5 * float(np.log(head_size).sum())
    log_scale = clamp_log(weight * (log_prev + math.log(factor)) + (1.0 - weight) * log_head, log_prev,
                          max_scale_change)
    size = head_size * math.exp(log_scale - log_head)
    if aspect_weight <= 0.0:
        return size
    aspect_prev = float(np.log(previous[0] / previous[1]))
    aspect_head = float(np.log(head_size[0] / head_size[1]))
    aspect = clamp_log(aspect_weight * (aspect_prev + math.log(aspect_factor)) + (1.0 - aspect_weight) * aspect_head,
                       aspect_prev, max_aspect_change)
    k = math.exp(0.5 * (aspect - aspect_head))  # at the blended scale: w *= k, h /= k
    return size * np.array([k, 1.0 / k])


def make_scale_filter(cfg: TrackerConfig, image: np.ndarray, pos: np.ndarray, size: np.ndarray) -> Optional[SizeFilter]:
    """The sequence's size filter fitted on the first frame, or None when ``cfg.scale_filter`` is off."""
    if cfg.scale_filter == "none":
        return None
    sf = SizeFilter(cfg)
    sf.initialize(image, pos, size)
    return sf


def filtered_size(st: Any, cfg: TrackerConfig, image: np.ndarray, previous: np.ndarray, learn: bool) -> np.ndarray:
    """One frame's size from the head's (``st.target_sz``, just refined from ``previous``) and the size
    filter's estimate at ``st.pos``; with ``learn`` (a confidently found frame) the filters are then
    updated at the new size."""
    factor, aspect = st.scale_filter.detect(image, st.pos, previous)
    size = fused_size(previous, st.target_sz, factor, cfg.scale_filter_weight, cfg.max_scale_change,
                      aspect, cfg.scale_filter_aspect_weight, cfg.max_aspect_change)
    if learn:
        st.scale_filter.update(image, st.pos, size)
    return size
