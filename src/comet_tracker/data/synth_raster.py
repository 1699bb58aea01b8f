"""Polygons in frame and world-image pixels: homographies, exact clipping and overlap tests, part hulls,
blur kernels, and the anti-aliased compositing every generated object, occluder and wake is drawn with.

Rendering is done in a small super-sampled patch around the polygons and averaged down (``INTER_AREA``),
which gives true area-coverage anti-aliasing at a cost of a fraction of a millisecond per object.
(The rasterisation moved here from :mod:`comet_tracker.data.synth_objects`, which still re-exports
``render_layer`` and ``clip_convex_polygon``; the geometry helpers were private to the generator.)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Optional, Sequence

import cv2
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .synth_objects import ObjectModel

__all__ = [
    "apply_homography",
    "clip_convex_polygon",
    "convex_meets_boxes",
    "line_kernel",
    "part_hulls",
    "render_layer",
]


# --------------------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------------------
def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a (3,3) homography to (..., 2) points, or (N,3,3) homographies to (N,V,2) points."""
    x, y = pts[..., 0], pts[..., 1]
    if H.ndim == 2:
        qx = H[0, 0] * x + H[0, 1] * y + H[0, 2]
        qy = H[1, 0] * x + H[1, 1] * y + H[1, 2]
        if H[2, 0] != 0 or H[2, 1] != 0 or H[2, 2] != 1:
            w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
            qx, qy = qx / w, qy / w
        return np.stack([qx, qy], axis=-1)
    h = H[:, :, :, None]  # (N,3,3,1) against (N,V)
    qx = h[:, 0, 0] * x + h[:, 0, 1] * y + h[:, 0, 2]
    qy = h[:, 1, 0] * x + h[:, 1, 1] * y + h[:, 1, 2]
    if np.any(H[:, 2, :2]) or np.any(H[:, 2, 2] != 1):
        w = h[:, 2, 0] * x + h[:, 2, 1] * y + h[:, 2, 2]
        qx, qy = qx / w, qy / w
    return np.stack([qx, qy], axis=-1)


def convex_meets_boxes(poly: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Separating-axis test of one convex polygon (n,2) against many boxes (lo, hi: (N,2)) -> (N,) bool."""
    hit = np.all(poly.min(0) <= hi, axis=1) & np.all(poly.max(0) >= lo, axis=1)
    if not hit.any():
        return hit
    corners = np.stack([lo, np.stack([hi[:, 0], lo[:, 1]], 1), hi, np.stack([lo[:, 0], hi[:, 1]], 1)], 1)  # (N,4,2)
    edges = np.roll(poly, -1, axis=0) - poly
    for e in edges:
        axis = np.array([-e[1], e[0]])
        if not np.any(axis):
            continue
        pp = poly @ axis
        bp = corners @ axis
        hit &= (bp.min(1) <= pp.max()) & (bp.max(1) >= pp.min())
    return hit


def part_hulls(verts: np.ndarray, model: "ObjectModel") -> list[np.ndarray]:
    """The convex hull of each part of ``model`` from its projected vertices (V,2): the object's outline."""
    hulls = []
    for a, b in model.part_ranges:
        pts = verts[a:b].astype(np.float32)
        hulls.append(cv2.convexHull(pts).reshape(-1, 2).astype(np.float64))
    return hulls


def clip_convex_polygon(poly: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (n,2) to the rectangle ``[x0,x1] x [y0,y1]``."""
    pts = [tuple(p) for p in poly]
    for axis, bound, keep_greater in ((0, x0, True), (0, x1, False), (1, y0, True), (1, y1, False)):
        if not pts:
            break
        res = []
        for i, cur in enumerate(pts):
            prev = pts[i - 1]
            cin = cur[axis] >= bound if keep_greater else cur[axis] <= bound
            pin = prev[axis] >= bound if keep_greater else prev[axis] <= bound
            if cin != pin:
                t = (bound - prev[axis]) / (cur[axis] - prev[axis])
                res.append((prev[0] + t * (cur[0] - prev[0]), prev[1] + t * (cur[1] - prev[1])))
            if cin:
                res.append(cur)
        pts = res
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def line_kernel(dx: float, dy: float, max_length: float = 8.0) -> Optional[np.ndarray]:
    """Normalised anti-aliased line kernel for a blur of (dx, dy) pixels; None below one pixel.

    Lengths are capped at ``max_length``: OpenCV switches to a DFT beyond 11x11 kernels, ten times slower.
    """
    length = math.hypot(dx, dy)
    if length < 1.0:
        return None
    if length > max_length:
        dx, dy = dx * max_length / length, dy * max_length / length
        length = max_length
    r = int(math.ceil(length / 2)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    p0 = (int(round((r - dx / 2) * 16)), int(round((r - dy / 2) * 16)))
    p1 = (int(round((r + dx / 2) * 16)), int(round((r + dy / 2) * 16)))
    cv2.line(k, p0, p1, 1.0, 1, cv2.LINE_AA, shift=4)
    s = float(k.sum())
    return k / s if s > 0 else None


# --------------------------------------------------------------------------------------------------
# rasterisation
# --------------------------------------------------------------------------------------------------
def _supersample_for(w: int, h: int) -> int:
    area = w * h
    if area <= 48 * 48:
        return 4
    if area <= 160 * 160:
        return 2
    return 1


def _erode_convex(polys: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Move every edge of convex polygons (P,n,2) inwards by ``dx * |nx| + dy * |ny|`` (n: unit normal).

    OpenCV's scan-line fill lights the pixels from ``round(x_left)`` to ``round(x_right)`` on rows
    ``round(y_min)..round(y_max)``: the pixel-centre rule grown by about half a pixel. Eroding first
    cancels that growth (dx = 0.5, dy = 0.25 measured best against an exact centre test), so rendered
    shapes are not fatter than their ground-truth box. Polygons with a vanishing edge are returned
    unchanged (they are at most a pixel across, where the growth hardly matters).
    """
    p = polys
    n = p.shape[1]
    nxt = np.r_[1:n, 0]
    prv = np.r_[n - 1, 0 : n - 1]
    px, py = p[..., 0], p[..., 1]
    ex, ey = px[:, nxt] - px, py[:, nxt] - py
    area2 = np.sum(px * py[:, nxt] - px[:, nxt] * py, axis=1)
    length = np.sqrt(ex * ex + ey * ey)
    ok = (np.abs(area2) > 1e-9) & np.all(length > 1e-9, axis=1)
    inv = np.where(area2 >= 0, 1.0, -1.0)[:, None] / np.maximum(length, 1e-9)
    nx, ny = ey * inv, -ex * inv  # outward unit normals
    c = nx * px + ny * py - (dx * np.abs(nx) + dy * np.abs(ny))
    nx0, ny0, c0 = nx[:, prv], ny[:, prv], c[:, prv]
    det = nx0 * ny - ny0 * nx
    ok &= np.all(np.abs(det) > 1e-9, axis=1)
    det = np.where(np.abs(det) > 1e-9, det, 1.0)
    qx, qy = (c0 * ny - ny0 * c) / det, (nx0 * c - c0 * nx) / det
    ok &= np.all((qx[:, nxt] - qx) * ex + (qy[:, nxt] - qy) * ey > 0, axis=1)  # no edge turned around
    out = np.stack([qx, qy], axis=-1)
    return np.where(ok[:, None, None], out, p)


def _fixed_point(polys: Sequence[np.ndarray], origin: np.ndarray, ss: int, erode: bool = True) -> list[np.ndarray]:
    """Float polygons -> OpenCV int32 points with 4 fractional bits; ``erode``: exact pixel-centre rule.

    Polygons are processed in batches of equal vertex count, in their original order.
    """
    out: list[Optional[np.ndarray]] = [None] * len(polys)
    groups: dict[int, list[int]] = {}
    for i, p in enumerate(polys):
        groups.setdefault(len(p), []).append(i)
    for n, idx in groups.items():
        # Continuous coordinate u (pixel j covers [j, j+1)) is OpenCV coordinate u - 0.5.
        q = (np.stack([polys[i] for i in idx]) - origin) * ss - 0.5
        if erode and ss > 1 and n >= 3:
            q = _erode_convex(q, 0.5, 0.25)
        q = np.round(q * 16.0).astype(np.int32)
        for j, i in enumerate(idx):
            out[i] = q[j]
    return out  # type: ignore[return-value]


def _coverage(polys: Sequence[np.ndarray], origin: np.ndarray, ss: int, line: int, size: tuple[int, int]) -> np.ndarray:
    """uint8 coverage (255 = covered) of the union of ``polys`` over a ``size`` patch, super-sampled ``ss`` times."""
    pw, ph = size
    sh = np.zeros((ph * ss, pw * ss), np.uint8)
    for q in _fixed_point(polys, origin, ss, erode=False):  # one call each: multi-polygon fills are even-odd
        cv2.fillPoly(sh, [q], 255, line, shift=4)
    return cv2.resize(sh, (pw, ph), interpolation=cv2.INTER_AREA) if ss > 1 else sh


def _premultiplied_rgba(
    polys: Sequence[np.ndarray],
    cols: np.ndarray,
    silhouette: Optional[Sequence[np.ndarray]],
    origin: np.ndarray,
    ss: int,
    line: int,
    size: tuple[int, int],
) -> np.ndarray:
    """The faces painted in order into a ``size`` patch: colour premultiplied by coverage, coverage in alpha."""
    pw, ph = size
    if silhouette is not None and ss > 1:
        # Faces as they come (their half-pixel growth is hidden under the next face), coverage
        # from the exactly filled outline, and colour cut to that coverage (premultiplied).
        rgba = np.zeros((ph * ss, pw * ss, 4), np.uint8)
        for q, c in zip(_fixed_point(polys, origin, ss, erode=False), cols):
            cv2.fillPoly(rgba, [q], (float(c[0]), float(c[1]), float(c[2]), 0.0), line, shift=4)
        alpha = np.zeros((ph * ss, pw * ss), np.uint8)
        for q in _fixed_point(silhouette, origin, ss):
            cv2.fillPoly(alpha, [q], 255, line, shift=4)
        rgba = cv2.bitwise_and(rgba, rgba, mask=alpha)
        rgba[..., 3] = alpha
    else:
        # One RGBA canvas: each face is a single fill of (r, g, b, 255).
        rgba = np.zeros((ph * ss, pw * ss, 4), np.uint8)
        for q, c in zip(_fixed_point(polys, origin, ss), cols):
            cv2.fillPoly(rgba, [q], (float(c[0]), float(c[1]), float(c[2]), 255.0), line, shift=4)
    if ss > 1:
        rgba = cv2.resize(rgba, (pw, ph), interpolation=cv2.INTER_AREA)
    return rgba


def render_layer(
    frame: np.ndarray,
    polys: Sequence[np.ndarray],
    colours: Sequence[np.ndarray] | np.ndarray,
    shadow_polys: Sequence[np.ndarray] = (),
    shadow_alpha: float = 0.0,
    kernel: Optional[np.ndarray] = None,
    texture: float = 0.0,
    noise: Optional[np.ndarray] = None,
    silhouette: Optional[Sequence[np.ndarray]] = None,
) -> None:
    """Composite polygons (frame pixel coordinates, painter's order) onto ``frame`` in place.

    Coverage is computed by super-sampling a patch around the polygons and averaging it down, so edge
    pixels get the exact fractional area. ``shadow_polys`` darken the frame by the fraction
    ``shadow_alpha`` before the object is drawn. ``kernel`` (odd square, sums to 1) motion-blurs colour
    and coverage together. ``texture`` scales ``noise`` (an int8 field of N(0, 32^2), at least
    patch-sized, anchored to the object so its texture does not crawl) added inside the object.
    ``silhouette``: convex polygons whose union is the outline of ``polys`` (an object's part hulls);
    when given, only they need the exact fill rule, which is much cheaper than applying it to every face.
    """
    H, W = frame.shape[:2]
    all_pts = list(polys) + list(shadow_polys)
    if not all_pts:
        return
    stacked = np.concatenate(all_pts, axis=0)
    pad = 1 + (kernel.shape[0] // 2 if kernel is not None else 0)
    mn, mx = stacked.min(axis=0), stacked.max(axis=0)
    x0 = max(int(math.floor(mn[0])) - pad, -pad)
    y0 = max(int(math.floor(mn[1])) - pad, -pad)
    x1 = min(int(math.ceil(mx[0])) + pad, W + pad)
    y1 = min(int(math.ceil(mx[1])) + pad, H + pad)
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if cx0 >= cx1 or cy0 >= cy1:
        return
    pw, ph = x1 - x0, y1 - y0
    ss = _supersample_for(pw, ph)
    if ss == 1 and kernel is None:
        _render_large(frame, polys, colours, shadow_polys, shadow_alpha, texture, noise, (cx0, cy0, cx1, cy1), (x0, y0))
        return
    # Without super-sampling (big patches, e.g. a bridge across the frame) OpenCV's own AA does the edges.
    line = cv2.LINE_8 if ss > 1 else cv2.LINE_AA
    origin = np.array([x0, y0], dtype=np.float64)
    roi = frame[cy0:cy1, cx0:cx1]
    sl = (slice(cy0 - y0, cy1 - y0), slice(cx0 - x0, cx1 - x0))
    out = roi.astype(np.float32)

    if len(shadow_polys) and shadow_alpha > 0:
        a = _coverage(shadow_polys, origin, ss, line, (pw, ph))
        out *= (1.0 - np.float32(shadow_alpha / 255.0) * a[sl].astype(np.float32))[..., None]

    if len(polys):
        rgba = _premultiplied_rgba(polys, np.asarray(colours, np.float64), silhouette, origin, ss, line, (pw, ph))
        patch = rgba.astype(np.float32)
        col_f = patch[..., :3]
        a = patch[..., 3] * np.float32(1.0 / 255.0)
        if texture > 0 and noise is not None and noise.shape[0] >= ph and noise.shape[1] >= pw:
            # Luminance texture (one noise channel on all three): colour speckle looks like sensor noise.
            col_f += np.float32(texture / 32.0) * noise[:ph, :pw, :1].astype(np.float32) * a[..., None]
        if kernel is not None:
            col_f = cv2.filter2D(col_f, -1, kernel, borderType=cv2.BORDER_CONSTANT)
            a = cv2.filter2D(a, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        col_f, a = col_f[sl], a[sl]
        out = out * (1.0 - a)[..., None] + col_f
    np.clip(out, 0, 255, out=out)
    roi[...] = (out + 0.5).astype(np.uint8)


def _render_large(
    frame: np.ndarray,
    polys,
    colours,
    shadow_polys,
    shadow_alpha: float,
    texture: float,
    noise: Optional[np.ndarray],
    clip: tuple[int, int, int, int],
    patch_origin: tuple[int, int],
) -> None:
    """Big opaque layers (a bridge across the frame, a tree crown): draw straight into the frame.

    OpenCV's anti-aliased fill blends edges with what is underneath, which is the same compositing as
    the super-sampled path for opaque shapes, at a fraction of the cost of float arithmetic on the
    whole frame.
    """
    cx0, cy0, cx1, cy1 = clip
    roi = frame[cy0:cy1, cx0:cx1]
    origin = np.array([cx0, cy0], np.float64)
    if len(shadow_polys) and shadow_alpha > 0:
        m = np.zeros(roi.shape[:2], np.uint8)
        for q in _fixed_point(shadow_polys, origin, 1, erode=False):
            cv2.fillPoly(m, [q], 255, cv2.LINE_AA, shift=4)
        dark = cv2.convertScaleAbs(roi, alpha=1.0 - shadow_alpha)
        w2 = m.astype(np.float32)
        roi[...] = cv2.blendLinear(roi, dark, 255.0 - w2, w2)
    if not len(polys):
        return
    fixed = _fixed_point(polys, origin, 1)
    for q, c in zip(fixed, np.asarray(colours, np.float64)):
        cv2.fillPoly(roi, [q], (float(c[0]), float(c[1]), float(c[2])), cv2.LINE_AA, shift=4)
    if texture > 0 and noise is not None:
        ox, oy = cx0 - patch_origin[0], cy0 - patch_origin[1]
        nz = noise[oy : oy + roi.shape[0], ox : ox + roi.shape[1]]
        if nz.shape[:2] == roi.shape[:2]:
            m = np.zeros(roi.shape[:2], np.uint8)
            for q in fixed:
                cv2.fillPoly(m, [q], 255, cv2.LINE_8, shift=4)
            lum = cv2.merge([np.ascontiguousarray(nz[..., 0])] * 3)  # luminance texture, as above
            textured = cv2.addWeighted(roi, 1.0, lum, texture / 32.0, 0.0, dtype=cv2.CV_8U)
            cv2.copyTo(textured, m, roi)
