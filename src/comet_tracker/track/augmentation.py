"""ATOM's first-frame augmentation (docs/design.md §5.1): the image samples the classifier starts from.

One expanded patch around the target gives the identity crop, shifted crops, a flip, blurs and
rotations, each cut so that the content moves by a known integer shift; the classifier's labels
follow the shifts. (The feature-dropout copies are made later, on the features, by
:meth:`comet_tracker.track.classifier.OnlineClassifier.initialize`.)
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from .config import AugmentationConfig

__all__ = ["augmented_crops"]


def _cut_window(img: np.ndarray, x0: int, y0: int, size: int) -> np.ndarray:
    """``size x size`` window with top-left ``(x0, y0)``; outside pixels replicate the border."""
    H, W = img.shape[:2]
    ys = np.clip(np.arange(y0, y0 + size), 0, H - 1)
    xs = np.clip(np.arange(x0, x0 + size), 0, W - 1)
    if 0 <= y0 and y0 + size <= H and 0 <= x0 and x0 + size <= W:
        return img[y0 : y0 + size, x0 : x0 + size]
    return img[ys][:, xs]


def _gaussian_kernel(sigma: float) -> np.ndarray:
    """A normalised 1-D Gaussian of ``sigma`` px, cut at 2 sigma (float32, for ``cv2.sepFilter2D``)."""
    half = int(math.ceil(2.0 * sigma))
    t = np.arange(-half, half + 1, dtype=np.float64)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)


def augmented_crops(
    patch: np.ndarray,
    crop_size: int,
    aug: AugmentationConfig,
    random_shift_factor: float,
    generator: torch.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """ATOM's first-frame image samples from an expanded patch centred on the target.

    ``patch`` is the ``(S, S, 3)`` float32 crop covering ``augmentation_expansion_factor`` times the
    search region at the crop's resolution. Each transform (identity, shifts, relative shifts, flip,
    blurs, rotations about the patch centre, in that order) acts on the whole patch; then a
    ``crop_size`` window is cut from its centre, offset so that the content moves by the transform's
    integer shift ``(dx, dy)``. Flip, blur and rotation samples each draw a random shift, uniform in
    ``+-random_shift_factor * crop_size / 2`` (truncated towards zero). Pairs are ``(x, y)`` ordered.

    Returns ``(crops (N, crop, crop, 3) float32, shifts (N, 2) float32 = (dx, dy) crop px)``.
    """
    S = patch.shape[0]
    centre = (S - crop_size + 1) // 2  # top-left of the centred window

    def rand_shift() -> tuple[int, int]:
        u = torch.rand(2, generator=generator, dtype=torch.float64).numpy()
        return tuple(int(v) for v in (u - 0.5) * crop_size * random_shift_factor)  # type: ignore[return-value]

    crops: list[np.ndarray] = []
    shifts: list[tuple[int, int]] = []

    def add(img: np.ndarray, shift: tuple[int, int]) -> None:
        dx, dy = int(shift[0]), int(shift[1])
        crops.append(np.ascontiguousarray(_cut_window(img, centre - dx, centre - dy, crop_size)))
        shifts.append((dx, dy))

    add(patch, (0, 0))
    for s in aug.shift:
        add(patch, (int(s[0]), int(s[1])))
    for s in aug.relative_shift:
        add(patch, (int(s[0] * crop_size / 2), int(s[1] * crop_size / 2)))
    if aug.fliplr:
        add(np.ascontiguousarray(patch[:, ::-1]), rand_shift())
    for sx, sy in aug.blur:
        blurred = cv2.sepFilter2D(patch, -1, _gaussian_kernel(sx), _gaussian_kernel(sy), borderType=cv2.BORDER_REPLICATE)
        add(blurred, rand_shift())
    for angle in aug.rotate:
        # OpenCV's pixel-index centre (S-1)/2 is the continuous centre S/2 of the patch.
        R = cv2.getRotationMatrix2D(((S - 1) / 2.0, (S - 1) / 2.0), float(angle), 1.0)
        rotated = cv2.warpAffine(patch, R, (S, S), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        add(rotated, rand_shift())
    return np.stack(crops).astype(np.float32, copy=False), np.asarray(shifts, dtype=np.float32)
