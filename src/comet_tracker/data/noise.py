"""Noise for generated imagery: multi-octave value noise and fixed per-process noise fields.

:func:`fractal_noise` is the texture of every procedural scene (ground, water, furrows, leaves); it is a
pure function of its ``numpy`` generator, so a scene built on it is reproducible bit-for-bit from its
seed. :func:`noise_field` and :func:`smooth_noise_field` are fixed int8 fields, identical on every run
and cached per process, from which sensor noise and object textures take shifted windows: far cheaper
than fresh Gaussian samples per frame. :mod:`.backgrounds` re-exports all three.
"""

from __future__ import annotations

import math
from typing import Optional

import cv2
import numpy as np

from ..caches import BoundedCache

__all__ = ["fractal_noise", "noise_field", "smooth_noise_field"]


def fractal_noise(
    height: int,
    width: int,
    rng: np.random.Generator,
    feature_px: float,
    octaves: int = 4,
    persistence: float = 0.5,
    stretch: float = 1.0,
    angle: float = 0.0,
) -> np.ndarray:
    """Multi-octave value noise (float32, roughly zero mean and unit variance).

    ``feature_px`` is the size of the coarsest blobs; each octave halves it (octaves finer than 1.5 px
    are dropped). ``stretch > 1`` elongates features along ``angle`` (radians): wind waves, furrows.
    Built as a pyramid (upsample, add the next octave), so the cost is about one full-size resize.
    """
    h, w = int(height), int(width)
    if h < 1 or w < 1:
        raise ValueError(f"fractal_noise: size must be positive, got {w}x{h}")
    if stretch != 1.0 or angle != 0.0:
        diag = int(math.ceil(math.hypot(w, h))) + 4
        base = fractal_noise(
            max(2, int(math.ceil(diag / stretch))), diag, rng, feature_px / stretch, octaves, persistence
        )
        big = cv2.resize(base, (diag, diag), interpolation=cv2.INTER_LINEAR)
        M = cv2.getRotationMatrix2D((diag / 2, diag / 2), math.degrees(angle), 1.0)
        M[:, 2] += (w / 2 - diag / 2, h / 2 - diag / 2)
        return cv2.warpAffine(big, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    sizes = [float(feature_px) / (2**i) for i in range(max(1, octaves))]
    sizes = [sz for sz in sizes if sz >= 1.5] or [1.5]
    acc: Optional[np.ndarray] = None
    amp, total = 1.0, 0.0
    for sz in sizes:
        gh, gw = int(math.ceil(h / sz)) + 3, int(math.ceil(w / sz)) + 3
        layer = rng.standard_normal((gh, gw), dtype=np.float32)
        if acc is None:
            acc = layer
        else:
            acc = cv2.resize(acc, (gw, gh), interpolation=cv2.INTER_CUBIC)
            acc += np.float32(amp) * layer
        total += amp * amp
        amp *= persistence
    assert acc is not None
    # The finest grid has one sample per ``sizes[-1]`` px; crop a random window of the upsampled grid.
    sz = sizes[-1]
    full = cv2.resize(
        acc, (int(round(acc.shape[1] * sz)), int(round(acc.shape[0] * sz))), interpolation=cv2.INTER_CUBIC
    )
    oy = int(rng.integers(0, max(1, full.shape[0] - h - int(sz))))
    ox = int(rng.integers(0, max(1, full.shape[1] - w - int(sz))))
    out = full[oy : oy + h, ox : ox + w]
    if out.shape != (h, w):
        out = cv2.resize(full, (w, h), interpolation=cv2.INTER_LINEAR)
    return out * np.float32(1.0 / math.sqrt(total))


# Both kinds of field share one cache: (height, width, key) and (height, width, 1000 + 10 sigma).
_noise_fields: BoundedCache[tuple[int, int, int], np.ndarray] = BoundedCache(16, name="noise fields")


def noise_field(height: int, width: int, key: int = 0) -> np.ndarray:
    """A fixed int8 HxWx3 field of N(0, 32^2) noise, cached per process; identical on every run.

    Sensor noise and object textures take shifted windows of it, which is far cheaper than drawing
    fresh Gaussian samples per frame and just as unstructured at these scales.
    """
    k = (int(height), int(width), int(key))

    def make() -> np.ndarray:
        rng = np.random.default_rng(0x5EED + key)
        f = np.clip(rng.standard_normal((k[0], k[1], 3), dtype=np.float32) * 32.0, -127, 127).astype(np.int8)
        f.setflags(write=False)
        return f

    return _noise_fields.get_or_create(k, make)


def smooth_noise_field(height: int, width: int, sigma: float = 2.0) -> np.ndarray:
    """Like :func:`noise_field` but low-passed (blob size ~``sigma`` px) and renormalised: foam, streaks."""

    def make() -> np.ndarray:
        base = noise_field(height, width, key=1).astype(np.float32)
        sm = cv2.GaussianBlur(base, (0, 0), sigma)
        sm *= 32.0 / max(float(sm.std()), 1e-6)
        f = np.clip(sm, -127, 127).astype(np.int8)
        f.setflags(write=False)
        return f

    return _noise_fields.get_or_create((int(height), int(width), 1000 + int(round(sigma * 10))), make)
