"""Global (camera) motion between consecutive frames, so the search region follows a moving camera.

ATOM and COMET search a window around the target's last position. When a drone yaws, pitches or
shakes, the whole image moves between two frames, and a small target can jump further than the
window reaches, or onto a look-alike, before the tracker even looks. :class:`CameraMotionEstimator`
measures that image motion and the tracker moves its search centre with it before localising
(``TrackerConfig.camera_motion_compensation``).

Method (a few ms per 1280x720 frame on one core; ``benchmarks/camera_motion.py`` measures it):

1. Both frames are downscaled so the longer side is ``max_side`` pixels and converted to grey: a
   nearest-neighbour resize of the colour frame to twice that size, grey, then a 2x area average
   (each output pixel averages 4 samples of its source block: less anti-aliasing than one area
   resize of the full grey frame, at under half its cost; the motion errors of
   ``benchmarks/camera_motion.py`` did not change).
2. Up to ``max_corners`` Shi-Tomasi corners are found in the previous frame, outside the target's box
   grown by ``target_margin`` (the target's own motion is not the camera's). The points that were
   RANSAC inliers of the last estimate are carried over as the next frame's corners (they are
   corners by construction, at known positions); only when fewer than half of ``max_corners``
   remain outside the target's box are corners detected again.
3. A global shift of the whole frame is measured by phase correlation and used as the starting
   point of the flow, so large jumps (a fast yaw, dropped frames) are found too.
   The corners are then followed into the current frame with pyramidal Lucas-Kanade optical flow (``window``
   px, ``levels`` pyramid levels: some 40 px of motion at the downscaled size); points whose flow
   fails are dropped, and with ``backward_check`` (off: it doubles the cost, and RANSAC already
   rejects the outliers) also those that, tracked back, land more than ``max_backward_error`` px
   from where they started.
4. A 4-degree-of-freedom similarity (translation, rotation, uniform scale) is fitted with RANSAC
   (``ransac_threshold`` px at the downscaled size). It is accepted only with at least
   ``min_inliers`` inliers that are at least ``min_inlier_ratio`` of the tracked points, and a
   plausible scale change. Otherwise, when the phase correlation's peak response reaches
   ``phase_min_response`` (a fast pan that leaves too few corners in view of both frames), its
   translation alone is the estimate (``inliers == 0``); failing that the estimate is ``None`` and
   the tracker does not compensate.

The result maps previous-frame pixel coordinates to current-frame ones (full resolution, 2x3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

__all__ = ["CameraMotionEstimator", "MotionEstimate", "apply_motion"]


@dataclass(frozen=True)
class MotionEstimate:
    """One frame's camera motion: ``matrix`` (2x3, previous -> current pixels) and its support."""

    matrix: np.ndarray
    inliers: int
    tracked: int

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:, 2].copy()

    @property
    def scale(self) -> float:
        return float(math.hypot(self.matrix[0, 0], self.matrix[1, 0]))


def apply_motion(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points ``(..., 2)`` mapped by a 2x3 affine matrix."""
    p = np.asarray(points, dtype=np.float64)
    return p @ matrix[:, :2].T + matrix[:, 2]


class CameraMotionEstimator:
    """Estimates the camera motion between consecutive frames (module docstring)."""

    def __init__(self, max_side: int = 256, max_corners: int = 80, min_inliers: int = 12,
                 min_inlier_ratio: float = 0.3, ransac_threshold: float = 1.0, target_margin: float = 2.0,
                 backward_check: bool = False, max_backward_error: float = 1.0, max_scale_change: float = 1.1,
                 window: int = 11, levels: int = 3, phase_min_response: float = 0.3) -> None:
        if max_side < 32:
            raise ValueError(f"max_side: expected at least 32 px, got {max_side}")
        if max_corners < 4 or min_inliers < 3:
            raise ValueError(f"max_corners >= 4 and min_inliers >= 3 expected, got {max_corners}, {min_inliers}")
        self.max_side = int(max_side)
        self.max_corners = int(max_corners)
        self.min_inliers = int(min_inliers)
        self.min_inlier_ratio = float(min_inlier_ratio)
        self.ransac_threshold = float(ransac_threshold)
        self.target_margin = float(target_margin)
        self.backward_check = bool(backward_check)
        self.max_backward_error = float(max_backward_error)
        self.window = int(window)
        self.levels = int(levels)
        self.max_scale_change = float(max_scale_change)
        self.phase_min_response = float(phase_min_response)
        self._prev: Optional[np.ndarray] = None
        self._points: Optional[np.ndarray] = None  # the last inliers, in the previous frame's small pixels
        self._window: Optional[np.ndarray] = None
        self._scale = 1.0
        self.last: Optional[MotionEstimate] = None

    def _small_grey(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        self._scale = min(1.0, self.max_side / float(max(h, w)))
        size = (max(1, int(round(w * self._scale))), max(1, int(round(h * self._scale))))
        if self._scale < 0.5:  # nearest to twice the size, then a 2x area average (module docstring)
            image = cv2.resize(image, (2 * size[0], 2 * size[1]), interpolation=cv2.INTER_NEAREST)
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        if grey.shape[1] != size[0] or grey.shape[0] != size[1]:
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        return grey

    def reset(self, image: np.ndarray) -> None:
        """Start a new sequence at ``image`` (RGB uint8)."""
        self._prev = self._small_grey(image)
        self._points = None
        self.last = None

    def _translation_only(self, shift: np.ndarray, response: float) -> Optional[MotionEstimate]:
        """A pure translation from the phase correlation (working px), if its peak is sharp enough."""
        if not (math.isfinite(float(response)) and response >= self.phase_min_response and np.all(np.isfinite(shift))):
            return None
        m = np.array([[1.0, 0.0, float(shift[0]) / self._scale], [0.0, 1.0, float(shift[1]) / self._scale]])
        return MotionEstimate(m, 0, 0)

    def _corner_mask(self, shape: tuple[int, ...], target_box: Optional[np.ndarray]) -> np.ndarray:
        """255 where corners may be taken: everywhere but the target's box (working pixels) grown by ``target_margin``."""
        mask = np.full(shape, 255, dtype=np.uint8)
        if target_box is not None and np.all(np.isfinite(target_box)):
            x, y, w, h = (float(v) * self._scale for v in target_box)
            cx, cy = x + w / 2, y + h / 2
            hw, hh = max(w, 4.0) * self.target_margin / 2, max(h, 4.0) * self.target_margin / 2
            x0, y0 = max(0, int(cx - hw)), max(0, int(cy - hh))
            x1, y1 = min(mask.shape[1], int(math.ceil(cx + hw))), min(mask.shape[0], int(math.ceil(cy + hh)))
            if x1 > x0 and y1 > y0:
                mask[y0:y1, x0:x1] = 0
        return mask

    def estimate(self, image: np.ndarray, target_box: Optional[np.ndarray] = None) -> Optional[MotionEstimate]:
        """Motion from the previous frame to ``image``; ``target_box`` (xywh, previous frame) is masked.

        When the flow cannot confirm a motion, the phase correlation's translation alone (if its
        peak is sharp: ``phase_min_response``); ``None`` (still advancing to ``image``) when neither
        can be trusted. ``last`` holds the same result.
        """
        cur = self._small_grey(image)
        prev, self._prev = self._prev, cur
        carried, self._points = self._points, None
        self.last = None
        if prev is None or prev.shape != cur.shape:
            return None
        s = self._scale
        mask = self._corner_mask(prev.shape, target_box)
        p0 = None
        if carried is not None:
            xi = np.clip(carried[:, 0].astype(np.int64), 0, mask.shape[1] - 1)
            yi = np.clip(carried[:, 1].astype(np.int64), 0, mask.shape[0] - 1)
            keep = carried[mask[yi, xi] > 0]  # never the target's own points
            if len(keep) >= max(self.min_inliers, self.max_corners // 2):
                p0 = keep.reshape(-1, 1, 2).astype(np.float32)
        if p0 is None:
            min_dist = max(4.0, 0.6 * math.sqrt(prev.size / max(self.max_corners, 1)))
            p0 = cv2.goodFeaturesToTrack(prev, self.max_corners, 0.01, min_dist, mask=mask, blockSize=5)
        if p0 is None or len(p0) < self.min_inliers:
            return None  # a frame without texture to follow: phase correlation means nothing there either
        # a global shift first (phase correlation of the whole frames), so jumps larger than the
        # flow's reach (fast yaw, dropped frames) start the flow near the answer
        # (at half the working size: the guess only has to land within the flow's reach)
        prev_half, cur_half = cv2.pyrDown(prev), cv2.pyrDown(cur)
        if self._window is None or self._window.shape != prev_half.shape:
            self._window = cv2.createHanningWindow((prev_half.shape[1], prev_half.shape[0]), cv2.CV_32F)
        (dx, dy), response = cv2.phaseCorrelate(prev_half.astype(np.float32), cur_half.astype(np.float32), self._window)
        shift = 2.0 * np.array([dx, dy], dtype=np.float32)
        # when the flow cannot confirm a motion, a sharp phase-correlation peak alone still gives the
        # translation (a fast pan that leaves few corners in view of both frames)
        fallback = self._translation_only(shift, response)  # returned (and kept in ``last``) by fail()

        def fail() -> Optional[MotionEstimate]:
            self.last = fallback
            return fallback

        lk = dict(winSize=(self.window, self.window), maxLevel=self.levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 0.03))
        guess = (p0 + shift).astype(np.float32)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, guess, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **lk)
        if p1 is None:
            return fail()
        ok = st.reshape(-1) == 1
        if self.backward_check:
            back, st_b, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
            ok &= (st_b.reshape(-1) == 1) & (np.linalg.norm((back - p0).reshape(-1, 2), axis=1) <= self.max_backward_error)
        a, b = p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        if len(a) < self.min_inliers:
            return fail()
        m, inl = cv2.estimateAffinePartial2D(a, b, method=cv2.RANSAC, ransacReprojThreshold=self.ransac_threshold,
                                             maxIters=200, confidence=0.99)
        if m is None or inl is None:
            return fail()
        n_in = int(inl.sum())
        if n_in < self.min_inliers or n_in < self.min_inlier_ratio * len(a):
            return fail()
        m = m.astype(np.float64)
        scale = math.hypot(m[0, 0], m[1, 0])
        if not (1.0 / self.max_scale_change <= scale <= self.max_scale_change) or not np.all(np.isfinite(m)):
            return None
        full = m.copy()
        full[:, 2] /= s  # the linear part is scale-free; translations back to full-resolution pixels
        h_s, w_s = cur.shape
        pts = b[inl.reshape(-1) == 1]
        inside = (pts[:, 0] >= 0) & (pts[:, 0] < w_s) & (pts[:, 1] >= 0) & (pts[:, 1] < h_s)
        self._points = pts[inside].astype(np.float32)
        self.last = MotionEstimate(full, n_in, int(len(a)))
        return self.last
