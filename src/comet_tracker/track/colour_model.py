"""A colour model of the target for re-detection's coarse search (``redetect_colour_tiles``, beyond the paper).

Re-detection's template search (:func:`comet_tracker.track.redetection.template_candidates`) matches
grey pixels, so it misses a target whose shape has changed while it was hidden: a surfer who turned in
the waves, a rider who jumped. Its colours change much less. This model keeps a colour histogram of
the target's box and, on a lost frame, proposes the places whose colours are more typical of the
target than of the frame as a whole, a discriminative colour model in the manner of
distractor-aware colour trackers:

    L(c)  = p_target(c) / (p_target(c) + p_frame(c))      per quantised RGB colour c
    S(x)  = mean of L over a target-sized box at x
            -  the largest such mean of the four boxes beside it (left, right, above, below)

``p_target`` is the normalised histogram of the target's box (its first look, blended with later
confidently tracked looks at :data:`UPDATE_RATE`), ``p_frame`` that of the whole downscaled frame
being searched. ``S`` is high on a compact blob of target colours and low on a large area of them (a
field of the target's colour, whose edges and corners still have a box of that colour beside
them), and the peaks of ``S`` away from the lost position are the candidates.
Like every re-detection candidate they only propose a place: the classifier and the head must confirm
it before the tracker jumps there. The search runs at the scale that gives the target a short side of
:data:`WORKING_SIDE` px, on at most :data:`MAX_WORKING_PIXELS` pixels, so it costs about a
millisecond per frame.
"""
from __future__ import annotations

import math
from typing import Optional

import cv2
import numpy as np

__all__ = ["BINS", "UPDATE_RATE", "WORKING_SIDE", "MAX_WORKING_PIXELS", "ColourModel", "box_pixels", "downscale"]

BINS = 16  # levels per RGB channel (16 x 16 x 16 colours)
UPDATE_RATE = 0.2  # weight of a newer confident look in the target's histogram
WORKING_SIDE = 8.0  # px: the search runs at the scale that gives the target's short side this length
MAX_WORKING_PIXELS = 60_000  # and never more pixels than this (about 330 x 185), which bounds its cost
_SHIFT = 8 - int(math.log2(BINS))


def _colour_index(img: np.ndarray) -> np.ndarray:
    """The quantised colour (``0 .. BINS**3 - 1``) of every pixel of an RGB ``uint8`` image."""
    q = (img >> _SHIFT).astype(np.int32)
    return (q[..., 0] * BINS + q[..., 1]) * BINS + q[..., 2]


def _histogram(index: np.ndarray) -> np.ndarray:
    """The normalised histogram of a colour-index array (uniform when it is empty)."""
    h = np.bincount(index.ravel(), minlength=BINS ** 3).astype(np.float64)
    total = h.sum()
    return h / total if total > 0 else np.full(BINS ** 3, 1.0 / BINS ** 3)


def box_pixels(img: np.ndarray, box: np.ndarray, min_side: int = 2) -> Optional[np.ndarray]:
    """The pixels of ``box`` (xywh, whole pixels outward) inside ``img``, or None when fewer than
    ``min_side x min_side`` remain."""
    H, W = img.shape[:2]
    x0, y0 = int(math.floor(max(box[0], 0))), int(math.floor(max(box[1], 0)))
    x1, y1 = int(math.ceil(min(box[0] + box[2], W))), int(math.ceil(min(box[1] + box[3], H)))
    if x1 - x0 < min_side or y1 - y0 < min_side:
        return None
    return img[y0:y1, x0:x1]


def downscale(img: np.ndarray, scale: float) -> np.ndarray:
    """``img`` resized by about ``scale`` (<= 1): halved by pixel averaging while that stays above
    ``scale`` (OpenCV's fast path), then bilinear for the rest; a general area resize of a 1280 x 720
    frame costs ten times as much."""
    out = img
    while out.shape[1] * 0.5 >= img.shape[1] * scale and min(out.shape[:2]) >= 4:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
    W, H = max(1, round(img.shape[1] * scale)), max(1, round(img.shape[0] * scale))
    return out if out.shape[1] == W else cv2.resize(out, (W, H), interpolation=cv2.INTER_LINEAR)


class ColourModel:
    """The target's colour histogram and the whole-frame search of the module docstring."""

    def __init__(self, target_hist: np.ndarray) -> None:
        self.target_hist = np.asarray(target_hist, dtype=np.float64)

    @classmethod
    def from_box(cls, img: np.ndarray, box: np.ndarray) -> Optional["ColourModel"]:
        """The model of the target in ``box`` (xywh) of the RGB frame ``img``; None when the box has too few pixels."""
        pixels = box_pixels(img, box)
        return None if pixels is None else cls(_histogram(_colour_index(pixels)))

    def update(self, img: np.ndarray, box: np.ndarray, rate: float = UPDATE_RATE) -> None:
        """Blend a confidently tracked look (``box`` of ``img``) into the target's histogram."""
        pixels = box_pixels(img, box)
        if pixels is not None:
            self.target_hist = (1.0 - rate) * self.target_hist + rate * _histogram(_colour_index(pixels))

    def score_map(self, img: np.ndarray, target_wh: tuple[float, float]) -> tuple[np.ndarray, float]:
        """``S`` (module docstring) over ``img`` at the working scale, and that scale (working px per image px)."""
        H, W = img.shape[:2]
        w, h = (max(1.0, float(v)) for v in target_wh)
        sc = min(1.0, WORKING_SIDE / min(w, h), math.sqrt(MAX_WORKING_PIXELS / float(W * H)))
        small = downscale(img, sc)
        sc = small.shape[1] / W
        index = _colour_index(small)
        p_frame = _histogram(index)
        likelihood = (self.target_hist / np.maximum(self.target_hist + p_frame, 1e-12)).astype(np.float32)
        L = likelihood[index]
        bw, bh = max(1, round(w * sc)), max(1, round(h * sc))
        centre = cv2.blur(L, (bw, bh), borderType=cv2.BORDER_REFLECT)
        # the target-sized boxes beside this one, left, right, above and below (edge-padded)
        pad = np.pad(centre, ((bh, bh), (bw, bw)), mode="edge")
        Hs, Ws = centre.shape
        beside = np.maximum(np.maximum(pad[bh:bh + Hs, :Ws], pad[bh:bh + Hs, 2 * bw:2 * bw + Ws]),
                            np.maximum(pad[:Hs, bw:bw + Ws], pad[2 * bh:2 * bh + Hs, bw:bw + Ws]))
        return centre - beside, sc

    def candidates(self, img: np.ndarray, target_wh: tuple[float, float], lost_pos: np.ndarray, tiles: int,
                   exclude: float, min_apart: float, reach: Optional[float] = None) -> list[np.ndarray]:
        """Up to ``tiles`` places ``(x, y)`` (image px), best first, where ``S`` peaks above 0: at least
        ``exclude`` px from ``lost_pos`` (the normal pass searches there), within ``reach`` px of it
        when given, and ``min_apart`` px from each other."""
        if tiles <= 0:
            return []
        S, sc = self.score_map(img, target_wh)
        yy, xx = np.ogrid[:S.shape[0], :S.shape[1]]
        d2 = (xx - lost_pos[0] * sc) ** 2 + (yy - lost_pos[1] * sc) ** 2
        S = np.where(d2 < (exclude * sc) ** 2, -1.0, S)
        if reach is not None:
            S = np.where(d2 > (reach * sc) ** 2, -1.0, S)
        nms = max(1, round(max(min_apart * sc, max(target_wh) * sc)))
        out: list[np.ndarray] = []
        while len(out) < tiles:
            py, px = divmod(int(np.argmax(S)), S.shape[1])
            if not S[py, px] > 0.0:
                break
            out.append(np.array([(px + 0.5) / sc, (py + 0.5) / sc]))
            S[max(0, py - nms):py + nms + 1, max(0, px - nms):px + nms + 1] = -1.0
        return out
