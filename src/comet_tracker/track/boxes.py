"""The tracker's boxes in image pixels: the init box it starts from, the bounds on the target's centre,
the box it reports.

One continuous convention everywhere (``geometry.CropTransform``): a box is ``(x, y, w, h)`` with its
centre at ``(x + w/2, y + h/2)``; there is no ``(w-1)/2`` and no integer rounding of positions. The
tracker's own target may overhang the image (ATOM starts from the raw box and lets the centre leave
the image by 0.3 target sizes), but the reported box is always finite, inside the image and at
least 1 x 1 pixel.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState

__all__ = ["MIN_INIT_SIZE", "init_box_in_image", "clamp_to_image", "clamp_position", "output_box"]

MIN_INIT_SIZE = 1.0  # px: a smaller target box has no pixels to learn from


def init_box_in_image(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """The init box the tracker starts from: ``box`` itself for every real box, else an error or a cut.

    A box entirely outside the image is a ``ValueError`` naming it and the image size. A width or
    height below ``MIN_INIT_SIZE`` (1 px) is a ``ValueError`` naming the box: there is no
    target to learn (and sizes such as 1e-300 would under- and overflow the search-area arithmetic).
    A box reaching more than a whole image size beyond the image (``--init 0,0,1e30,1e30``) is cut
    to the image expanded by its own size on every side, which keeps the arithmetic finite; a box
    that overhangs the image by less, as ground truth of targets entering the view does, is kept as
    it is (ATOM starts from the raw box).
    """
    b = np.asarray(box, dtype=np.float64)
    if b[0] >= width or b[1] >= height or b[0] + b[2] <= 0 or b[1] + b[3] <= 0:
        raise ValueError(f"box_xywh: {b.tolist()} lies entirely outside the {width}x{height} image")
    if not (b[2] >= MIN_INIT_SIZE and b[3] >= MIN_INIT_SIZE):
        raise ValueError(
            f"box_xywh: width and height must be at least {MIN_INIT_SIZE:g} px, got {b.tolist()}"
        )
    x1, y1 = max(b[0], -float(width)), max(b[1], -float(height))
    x2, y2 = min(b[0] + b[2], 2.0 * width), min(b[1] + b[3], 2.0 * height)
    if (x1, y1, x2, y2) == (b[0], b[1], b[0] + b[2], b[1] + b[3]):
        return b
    return np.array([x1, y1, max(x2 - x1, MIN_INIT_SIZE), max(y2 - y1, MIN_INIT_SIZE)], dtype=np.float64)


def clamp_to_image(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """The box as reported: intersected with the image, keeping at least a 1 x 1 px box inside it."""
    x, y, w, h = (float(v) for v in box)
    vals = [x, y, w, h]
    if not all(math.isfinite(v) for v in vals):
        raise RuntimeError(f"internal error: non-finite box {vals}")
    x1 = min(max(x, 0.0), width - 1.0)
    y1 = min(max(y, 0.0), height - 1.0)
    x2 = min(max(x + w, x1 + 1.0), float(width))
    y2 = min(max(y + h, y1 + 1.0), float(height))
    return np.array([x1, y1, x2 - x1, y2 - y1], dtype=np.float64)


def clamp_position(st: "SequenceState", pos: np.ndarray) -> np.ndarray:
    """ATOM's ``update_state``: the centre may leave the image by at most 0.3 x the target size."""
    margin = 0.3 * st.target_sz
    lo = -margin
    hi = np.asarray(st.image_wh, dtype=np.float64) + margin
    return np.clip(pos, lo, hi)


def output_box(st: "SequenceState") -> np.ndarray:
    """The box to report for the state's target (``pos``, ``target_sz``): clamped into the image."""
    box = np.concatenate([st.pos - st.target_sz / 2.0, st.target_sz])
    return clamp_to_image(box, *st.image_wh)
