"""Affine geometry of warp pairs: the warps, their smooth random paths, and the boxes they map.

Every warp is a 2x3 source-to-frame affine built from a centre, scale, rotation and shear; paths
are smoothed Gaussian random walks, so frames far apart differ more than neighbours; the ground-truth
box is the exact axis-aligned box of the warped target outline (its corners, or its inscribed ellipse).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["affine", "box_of_shape", "random_walk", "random_walk_2d", "fit_view"]


def affine(centre_out: np.ndarray, centre_src: np.ndarray, scale: float, angle: float, shear: float) -> np.ndarray:
    """2x3 affine: p_out = centre_out + s R(angle) Sh(shear) (p_src - centre_src)."""
    c, s = math.cos(angle), math.sin(angle)
    L = scale * np.array([[c, -s], [s, c]]) @ np.array([[1.0, shear], [0.0, 1.0]])
    t = centre_out - L @ centre_src
    return np.hstack([L, t[:, None]])


def box_of_shape(A: np.ndarray, box: np.ndarray, ellipse: bool) -> np.ndarray:
    """xyxy box of the warped source box (its 4 corners) or of its inscribed ellipse (analytic)."""
    x, y, w, h = box
    L, t = A[:, :2], A[:, 2]
    if ellipse:
        c = L @ np.array([x + w / 2, y + h / 2]) + t
        ex = math.hypot(L[0, 0] * w / 2, L[0, 1] * h / 2)
        ey = math.hypot(L[1, 0] * w / 2, L[1, 1] * h / 2)
        return np.array([c[0] - ex, c[1] - ey, c[0] + ex, c[1] + ey])
    corners = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]])
    q = corners @ L.T + t
    return np.r_[q.min(0), q.max(0)]


def random_walk(rng: np.random.Generator, n: int, std: float, smooth: float = 3.0) -> np.ndarray:
    """Cumulative sum of smoothed Gaussian steps, starting at 0."""
    steps = rng.normal(0.0, std, n)
    if n > 3 and smooth > 0:
        r = int(3 * smooth)
        k = np.exp(-0.5 * (np.arange(-r, r + 1) / smooth) ** 2)
        k /= k.sum()
        # Smoothing shrinks the step variance; scale back so ``std`` stays the per-frame spread.
        steps = np.convolve(np.pad(steps, r, mode="edge"), k, mode="valid") / math.sqrt(float((k**2).sum()))
    out = np.cumsum(steps)
    return out - out[0]


def fit_view(A: np.ndarray, src_wh: tuple[int, int], out_wh: tuple[int, int]) -> np.ndarray:
    """Shift an affine so the whole output frame maps inside the source image (no mirrored borders)."""
    W, H = out_wh
    Ws, Hs = src_wh
    L, t = A[:, :2], A[:, 2].copy()
    Linv = np.linalg.inv(L)
    corners = np.array([[0, 0], [W, 0], [W, H], [0, H]], np.float64)
    for _ in range(6):
        src = (corners - t) @ Linv.T
        lo = np.minimum(src.min(0), [0, 0])
        hi = np.maximum(src.max(0) - [Ws, Hs], [0, 0])
        shift = -lo - hi  # move the view window inside, in source coordinates
        if np.allclose(shift, 0):
            break
        t = t - L @ shift
    return np.hstack([L, t[:, None]])


def random_walk_2d(rng: np.random.Generator, n: int, std: float) -> np.ndarray:
    """(n, 2) path of two independent :func:`random_walk` s (x drawn first, then y)."""
    return np.stack([random_walk(rng, n, std), random_walk(rng, n, std)], 1)
