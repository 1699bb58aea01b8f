"""Procedural aerial scenes: ground drawn from noise when no real background image exists.

:func:`procedural_scene` draws aerial-looking ground of one of ``SCENE_KINDS`` on its own (a fresh
machine has no photos): multi-octave noise fields, crop parcels, roads with lane markings, buildings
with shadows, trees, and water with waves and glints. Everything is a pure function of its ``numpy``
generator, so a scene is reproducible bit-for-bit from its seed; the order of the random draws is part
of that contract. :func:`draw_roads` is also used on its own, to lay roads along given routes.
:mod:`.backgrounds` re-exports the public names.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import cv2
import numpy as np

from .noise import fractal_noise

__all__ = ["SCENE_KINDS", "procedural_scene", "draw_roads"]

SCENE_KINDS: tuple[str, ...] = ("rural", "urban", "park", "water", "flat")


def _lerp(a, b, t: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float32)
    b = np.asarray(b, np.float32)
    return a + (b - a) * np.asarray(t, np.float32)[..., None]


def _u(rng: np.random.Generator, lo: float, hi: float) -> np.float32:
    return np.float32(rng.uniform(lo, hi))


def _cpts(points: np.ndarray) -> np.ndarray:
    """Continuous pixel coordinates -> OpenCV fixed-point (4 fractional bits) coordinates."""
    return np.round((np.asarray(points, np.float64) - 0.5) * 16.0).astype(np.int32)


def _ground_base(h: int, w: int, rng: np.random.Generator, gsd: float, palette: str) -> np.ndarray:
    if palette == "dry":
        c1 = np.array([150, 135, 105], np.float32) * _u(rng, 0.85, 1.1)
        c2 = np.array([120, 115, 80], np.float32) * _u(rng, 0.85, 1.1)
    elif palette == "lush":
        c1 = np.array([70, 100, 45], np.float32) * _u(rng, 0.8, 1.15)
        c2 = np.array([115, 125, 60], np.float32) * _u(rng, 0.8, 1.15)
    else:  # pavement
        c1 = np.array([120, 118, 112], np.float32) * _u(rng, 0.8, 1.15)
        c2 = np.array([100, 98, 95], np.float32) * _u(rng, 0.8, 1.15)
    t = np.clip(0.5 + 0.45 * fractal_noise(h, w, rng, max(8.0, 60 * gsd), octaves=3), 0, 1)
    img = _lerp(c1, c2, t)
    img *= (1.0 + 0.1 * fractal_noise(h, w, rng, max(4.0, 12 * gsd), octaves=4, persistence=0.6))[..., None]
    return img


def _fields(img: np.ndarray, rng: np.random.Generator, gsd: float) -> None:
    """Crop parcels on a rotated irregular grid, each with its own colour and furrow direction."""
    h, w = img.shape[:2]
    q = 4  # parcel labels at 1/4 resolution: parcels are tens of metres, their borders soft anyway
    hq, wq = max(2, h // q), max(2, w // q)
    ang = rng.uniform(0, math.pi)
    ca, sa = np.float32(math.cos(ang)), np.float32(math.sin(ang))
    yy, xx = np.mgrid[0:hq, 0:wq].astype(np.float32) * np.float32(q)
    u = xx * ca + yy * sa
    v = yy * ca - xx * sa
    pu, pv = rng.uniform(50, 150) * gsd, rng.uniform(40, 110) * gsd
    warp = fractal_noise(hq, wq, rng, max(4.0, 40 * gsd / q), octaves=2) * np.float32(4 * gsd)
    fu, fv = (u + warp) / np.float32(pu), (v - warp) / np.float32(pv)
    iu, iv = np.floor(fu).astype(np.int64), np.floor(fv).astype(np.int64)
    iu -= iu.min()
    iv -= iv.min()
    nu, nv = int(iu.max()) + 1, int(iv.max()) + 1
    palette = np.array(
        [[95, 120, 50], [140, 150, 70], [185, 165, 95], [125, 100, 70], [80, 105, 55], [160, 140, 110], [110, 130, 60]],
        np.float32,
    )
    labels = rng.integers(0, len(palette), (nu, nv))
    keep = (rng.random((nu, nv)) < 0.8).astype(np.float32) * 0.9  # some parcels stay as the base meadow
    colours = palette[labels] * rng.uniform(0.85, 1.15, (nu, nv, 1)).astype(np.float32)
    across = (rng.random((nu, nv)) < 0.5).astype(np.uint8)
    edge = np.minimum(np.abs(fu % 1.0 - 0.5), np.abs(fv % 1.0 - 0.5))
    hedge = (edge > 0.5 - 1.2 * gsd / min(pu, pv)).astype(np.float32) * 0.8
    col = cv2.resize(colours[iu, iv], (w, h), interpolation=cv2.INTER_LINEAR)
    mix = cv2.resize(keep[iu, iv], (w, h), interpolation=cv2.INTER_LINEAR)
    hedge = cv2.resize(hedge, (w, h), interpolation=cv2.INTER_LINEAR)
    dirs = cv2.resize(across[iu, iv], (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
    # Furrows: a stripe field along or across the parcel grid, full resolution.
    yf, xf = np.mgrid[0:h, 0:w].astype(np.float32)
    uf = xf * ca + yf * sa
    vf = yf * ca - xf * sa
    per = np.float32(2 * math.pi / max(1.6, rng.uniform(1.2, 3.5) * gsd))
    furrow = np.where(dirs, np.sin(uf * per), np.sin(vf * per))
    col *= (1.0 + 0.08 * furrow)[..., None]
    lum = img.mean(axis=2, keepdims=True)
    col *= img / np.maximum(lum, 1) * 0.3 + 0.7
    img[...] = _lerp(img, col, mix)
    img[...] = _lerp(img, np.array([55, 75, 40], np.float32), hedge)


def draw_roads(
    img: np.ndarray,
    routes: Sequence[np.ndarray],
    gsd: float,
    rng: np.random.Generator,
    lanes: int = 2,
    opacity: float = 1.0,
    mask: Optional[np.ndarray] = None,
) -> None:
    """Asphalt roads with shoulders, edge lines and a dashed centre line along polylines (in place).

    ``img`` is float32 HxWx3; ``routes``: (n,2) polylines in image pixels (continuous). ``mask``
    (uint8 HxW) receives 255 where road surface is drawn, so later scenery can keep off the roads.
    """
    h, w = img.shape[:2]
    routes = [np.asarray(r, np.float64) for r in routes if len(r) >= 2]
    if not routes:
        return
    asphalt = _rgb(np.array([70, 70, 72]) * rng.uniform(0.75, 1.35))
    shoulder = _rgb(np.array([150, 145, 135]) * rng.uniform(0.8, 1.1))
    paint = _rgb((235, 235, 225) if rng.random() < 0.8 else (230, 200, 60))
    width = max(1, int(lanes)) * 3.5 * gsd
    sh_layer = np.zeros((h, w), np.uint8)
    rd_layer = np.zeros((h, w), np.uint8)
    mark = np.zeros((h, w), np.uint8)
    thick_sh = max(1, int(round(width + 2.5 * gsd)))
    thick_rd = max(1, int(round(width)))
    line_w = 0.15 * gsd
    th = max(1, int(round(line_w)))
    for r in routes:
        pts = [_cpts(r)]
        cv2.polylines(sh_layer, pts, False, 255, thick_sh, cv2.LINE_AA, shift=4)
        cv2.polylines(rd_layer, pts, False, 255, thick_rd, cv2.LINE_AA, shift=4)
        edge = width / 2 - 0.4 * gsd
        cv2.polylines(
            mark,
            [_cpts(_offset_polyline(r, edge)), _cpts(_offset_polyline(r, -edge))],
            False,
            255,
            th,
            cv2.LINE_AA,
            shift=4,
        )
        cv2.polylines(
            mark, [_cpts(seg) for seg in _dashes(r, 3.0 * gsd, 6.0 * gsd)], False, 255, th, cv2.LINE_AA, shift=4
        )
    # Markings only show on the asphalt, fading out where they are much thinner than a pixel.
    mark = cv2.min(mark, rd_layer)
    _blend(img, shoulder, sh_layer, opacity)
    tex = 1.0 + 0.06 * fractal_noise(h, w, rng, max(3.0, 3 * gsd), octaves=2)
    _blend(img, asphalt[None, None, :] * tex[..., None], rd_layer, opacity)
    _blend(img, paint, mark, opacity * min(1.0, line_w) * 0.85)
    if mask is not None:
        np.maximum(mask, np.where(rd_layer > 80, 255, 0).astype(np.uint8), out=mask)


def _rgb(c) -> np.ndarray:
    return np.asarray(c, np.float32).reshape(3)


def _blend(img: np.ndarray, colour, alpha_u8: np.ndarray, opacity: float = 1.0) -> None:
    """``img += (colour - img) * alpha`` in place, on the bounding box of the non-zero alpha only."""
    ys, xs = np.nonzero(alpha_u8.any(axis=1))[0], np.nonzero(alpha_u8.any(axis=0))[0]
    if ys.size == 0 or opacity <= 0:
        return
    sl = (slice(ys[0], ys[-1] + 1), slice(xs[0], xs[-1] + 1))
    a = alpha_u8[sl].astype(np.float32) * np.float32(opacity / 255.0)
    dst = img[sl]
    src = colour[sl] if isinstance(colour, np.ndarray) and colour.ndim == 3 else np.asarray(colour, np.float32)
    dst += (src - dst) * a[..., None]


def _offset_polyline(r: np.ndarray, d: float) -> np.ndarray:
    t = np.gradient(r, axis=0)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    return r + d * n


def _dashes(r: np.ndarray, dash: float, gap: float) -> list[np.ndarray]:
    seg = np.linalg.norm(np.diff(r, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    starts = np.arange(0.0, s[-1], dash + gap)
    if starts.size == 0:
        return []
    ts = np.stack([starts, np.minimum(starts + dash / 2, s[-1]), np.minimum(starts + dash, s[-1])], axis=1)
    xy = np.stack([np.interp(ts, s, r[:, 0]), np.interp(ts, s, r[:, 1])], axis=-1)
    return list(xy)


def _trees(
    img: np.ndarray,
    rng: np.random.Generator,
    gsd: float,
    count: int,
    sun: np.ndarray,
    avoid: Optional[np.ndarray] = None,
    clustered: bool = True,
) -> None:
    """Tree crowns (lumpy clusters of discs with a sunlit side and leaf texture) and their shadows."""
    h, w = img.shape[:2]
    n_clusters = max(1, count // 12) if clustered else count
    centres = []
    for _ in range(n_clusters):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        k = int(rng.integers(4, 20)) if clustered else 1
        spread = rng.uniform(4, 15) * gsd
        pts = np.array([cx, cy]) + (rng.normal(0, spread, (k, 2)) if clustered else np.zeros((1, 2)))
        centres += [tuple(p) for p in pts]
    sdx, sdy = -sun[0] / max(sun[2], 0.2), -sun[1] / max(sun[2], 0.2)
    crowns = []
    for x, y in centres:
        if not (0 <= x < w and 0 <= y < h) or (avoid is not None and avoid[int(y), int(x)]):
            continue
        crowns.append((x, y, rng.uniform(1.5, 4.5) * gsd, rng.uniform(4, 12)))
    if not crowns:
        return
    shadow = np.zeros((h, w), np.uint8)
    crown_mask = np.zeros((h, w), np.uint8)
    for x, y, r, height in crowns:
        sx, sy = x + sdx * height * gsd * 0.5, y + sdy * height * gsd * 0.5
        cv2.circle(shadow, (int(sx * 16), int(sy * 16)), max(1, int(r * 16)), 255, -1, cv2.LINE_AA, shift=4)
    img *= (1.0 - np.float32(0.45 / 255.0) * shadow.astype(np.float32))[..., None]
    base = np.array([45, 70, 35], np.float32) * _u(rng, 0.75, 1.2)
    for x, y, r, _ in crowns:
        c = base * _u(rng, 0.8, 1.25)
        for _ in range(int(rng.integers(3, 7))):  # a lumpy crown of overlapping blobs
            bx, by = x + rng.normal(0, 0.3) * r, y + rng.normal(0, 0.3) * r
            br = r * rng.uniform(0.5, 0.8)
            shade = c * _u(rng, 0.85, 1.1)
            cv2.circle(
                img,
                (int(bx * 16), int(by * 16)),
                max(1, int(br * 16)),
                tuple(float(v) for v in shade),
                -1,
                cv2.LINE_AA,
                shift=4,
            )
            cv2.circle(crown_mask, (int(bx * 16), int(by * 16)), max(1, int(br * 16)), 255, -1, cv2.LINE_AA, shift=4)
            hx, hy = bx + sun[0] * br * 0.35, by + sun[1] * br * 0.35
            cv2.circle(
                img,
                (int(hx * 16), int(hy * 16)),
                max(1, int(br * 0.5 * 16)),
                tuple(float(v) for v in shade * 1.25),
                -1,
                cv2.LINE_AA,
                shift=4,
            )
    leaves = fractal_noise(h, w, rng, max(1.5, 0.6 * gsd), octaves=2)
    img *= (1.0 + np.float32(0.3 / 255.0) * crown_mask.astype(np.float32) * leaves)[..., None]


def _buildings(
    img: np.ndarray, rng: np.random.Generator, gsd: float, sun: np.ndarray, avoid: np.ndarray, density: float
) -> None:
    """Rectangular roofs on a rotated block grid with cast shadows; keeps off ``avoid`` (roads)."""
    h, w = img.shape[:2]
    ang = rng.uniform(0, math.pi / 2)
    ca, sa = math.cos(ang), math.sin(ang)
    step = rng.uniform(18, 35) * gsd
    n = int(math.hypot(w, h) / (2 * step)) + 2
    ii, jj = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    m = ii.size
    jit = rng.uniform(-0.1, 0.1, (m, 2))
    u, v = (ii + jit[:, 0]) * step, (jj + jit[:, 1]) * step
    x, y = w / 2 + u * ca - v * sa, h / 2 + u * sa + v * ca
    dims = rng.uniform(0.35, 0.85, (m, 2)) * step
    heights = rng.uniform(4, 25, m) * gsd
    keep = (rng.random(m) < density) & (x > -step) & (x < w + step) & (y > -step) & (y < h + step)
    rot = np.array([[ca, -sa], [sa, ca]])
    unit = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    polys, hts = [], []
    for k in np.flatnonzero(keep):
        poly = (unit * dims[k]) @ rot.T + (x[k], y[k])
        probe = np.vstack([poly, (x[k], y[k])])
        xi = np.clip(probe[:, 0].astype(int), 0, w - 1)
        yi = np.clip(probe[:, 1].astype(int), 0, h - 1)
        if avoid[yi, xi].any():
            continue
        polys.append(poly)
        hts.append(heights[k])
    if not polys:
        return
    sdx, sdy = -sun[0] / max(sun[2], 0.2), -sun[1] / max(sun[2], 0.2)
    shadow = np.zeros((h, w), np.uint8)
    hulls = []
    for poly, ht in zip(polys, hts):
        cast = np.vstack([poly, poly + (sdx * ht * 0.6, sdy * ht * 0.6)]).astype(np.float32)
        hulls.append(_cpts(cv2.convexHull(cast).reshape(-1, 2)))
    for hull in hulls:  # one call per polygon: a multi-polygon fillPoly is even-odd, overlaps become holes
        cv2.fillPoly(shadow, [hull], 255, cv2.LINE_AA, shift=4)
    img *= (1.0 - np.float32(0.5 / 255.0) * shadow.astype(np.float32))[..., None]
    roofs = np.array(
        [[150, 60, 50], [120, 120, 118], [90, 90, 95], [200, 200, 195], [110, 80, 60], [70, 90, 110], [170, 160, 140]],
        np.float32,
    )
    kinds = rng.random(len(polys))
    picks = rng.integers(0, len(roofs), len(polys))
    shades = rng.uniform(0.8, 1.15, len(polys))
    units = rng.random(len(polys))
    offs = rng.uniform(-0.2, 0.2, (len(polys), 2))
    sizes = rng.uniform(0.12, 0.25, len(polys))
    for k, poly in enumerate(polys):
        c = roofs[picks[k]] * shades[k]
        cv2.fillPoly(img, [_cpts(poly)], tuple(float(t) for t in c), cv2.LINE_AA, shift=4)
        if kinds[k] < 0.55:  # gable roof: one half darker
            mid_a, mid_b = (poly[0] + poly[3]) / 2, (poly[1] + poly[2]) / 2
            half = np.array([poly[0], poly[1], mid_b, mid_a])
            cv2.fillPoly(img, [_cpts(half)], tuple(float(t) for t in c * 0.78), cv2.LINE_AA, shift=4)
        else:  # flat roof: a lighter parapet and maybe a rooftop unit
            cv2.polylines(
                img,
                [_cpts(poly)],
                True,
                tuple(float(t) for t in np.minimum(c * 1.25, 255)),
                max(1, int(0.6 * gsd)),
                cv2.LINE_AA,
                shift=4,
            )
            if units[k] < 0.6:
                cen = poly.mean(0) + offs[k] * (poly[2] - poly[0])
                box = (poly - poly.mean(0)) * sizes[k] + cen
                cv2.fillPoly(img, [_cpts(box)], (185.0, 185.0, 185.0), cv2.LINE_AA, shift=4)


def _water(h: int, w: int, rng: np.random.Generator, gsd: float, sun: np.ndarray) -> np.ndarray:
    palette = np.array(
        [[35, 70, 100], [40, 95, 110], [55, 85, 70], [95, 105, 95], [25, 55, 85], [60, 110, 130]], np.float32
    )
    base = palette[int(rng.integers(0, len(palette)))] * _u(rng, 0.8, 1.2)
    deep = base * rng.uniform(0.7, 0.9)
    t = np.clip(0.5 + 0.4 * fractal_noise(h, w, rng, max(16.0, 150 * gsd), octaves=3), 0, 1)
    img = _lerp(base, deep, t)
    wind = rng.uniform(0, math.pi)
    waves = fractal_noise(
        h,
        w,
        rng,
        max(3.0, rng.uniform(1.5, 4.0) * gsd),
        octaves=3,
        persistence=0.6,
        stretch=rng.uniform(2.5, 5.0),
        angle=wind,
    )
    chop = rng.uniform(0.04, 0.12)
    img *= (1.0 + chop * waves)[..., None]
    # Sun glints: sparse bright crests where the wave field peaks.
    glint_level = rng.uniform(2.2, 3.2)
    g = np.clip(waves - glint_level * waves.std(), 0, None)
    if g.max() > 0:
        g = g / g.max()
        img += (g * rng.uniform(60, 140))[..., None]
    return img


def _shore(img: np.ndarray, rng: np.random.Generator, gsd: float, keep_clear: Sequence[np.ndarray]) -> None:
    """Land along one side of a water scene, placed beyond every ``keep_clear`` route."""
    h, w = img.shape[:2]
    ang = rng.uniform(0, 2 * math.pi)
    d = np.array([math.cos(ang), math.sin(ang)])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    proj = xx * d[0] + yy * d[1]
    limit = proj.max() - rng.uniform(0.05, 0.3) * (proj.max() - proj.min())
    for r in keep_clear:
        if len(r):
            limit = max(limit, float((np.asarray(r) @ d).max()) + 25 * gsd)
    if limit >= proj.max():
        return
    edge = proj + fractal_noise(h, w, rng, max(8.0, 40 * gsd), octaves=3) * 10 * gsd
    land = np.clip((edge - limit) / max(1.0, 1.5 * gsd), 0, 1)
    beach = np.clip((edge - limit) / max(1.0, 12 * gsd), 0, 1)
    sand = np.array([190, 175, 140], np.float32) * _u(rng, 0.85, 1.05)
    ground = _ground_base(h, w, rng, gsd, "lush" if rng.random() < 0.6 else "dry")
    land_img = _lerp(sand, ground, np.clip(beach * 2 - 0.3, 0, 1))
    foam = np.exp(-(((edge - limit) / max(1.0, 1.0 * gsd)) ** 2)) * 0.5
    img[...] = _lerp(img, land_img, land)
    img[...] = _lerp(img, np.float32(230), foam)


def procedural_scene(
    kind: str,
    width: int,
    height: int,
    rng: np.random.Generator,
    gsd: float = 4.0,
    routes: Sequence[np.ndarray] = (),
    sun: Sequence[float] = (0.5, -0.5, 0.7),
    flat_rgb: Optional[Sequence[float]] = None,
) -> np.ndarray:
    """An aerial-looking RGB uint8 ground image of ``width`` x ``height`` pixels.

    ``kind``: one of ``SCENE_KINDS``; ``gsd``: pixels per metre (sets road widths, roof and tree
    sizes); ``routes``: polylines (pixels) to lay roads along (rural/urban) or footpaths (park) and
    to keep dry (water: land is placed beyond them); ``sun``: unit vector towards the sun
    (x right, y down, z up) for shadows and highlights.
    """
    if kind not in SCENE_KINDS:
        raise ValueError(f"kind: expected one of {SCENE_KINDS}, got {kind!r}")
    h, w = int(height), int(width)
    if h < 1 or w < 1:
        raise ValueError(f"procedural_scene: size must be positive, got {w}x{h}")
    sun_v = np.asarray(sun, np.float64)
    sun_v = sun_v / max(np.linalg.norm(sun_v), 1e-9)
    if kind == "flat":
        c = np.asarray(flat_rgb if flat_rgb is not None else rng.uniform(60, 200, 3), np.float64)
        return np.broadcast_to(np.clip(c, 0, 255).astype(np.uint8), (h, w, 3)).copy()
    if kind == "water":
        img = _water(h, w, rng, gsd, sun_v)
        if rng.random() < 0.5:
            _shore(img, rng, gsd, routes)
    else:
        avoid = np.zeros((h, w), np.uint8)
        if kind == "rural":
            img = _ground_base(h, w, rng, gsd, "lush" if rng.random() < 0.7 else "dry")
            _fields(img, rng, gsd)
            extra = _random_roads(w, h, rng, int(rng.integers(0, 3)))
            draw_roads(img, list(routes) + extra, gsd, rng, lanes=int(rng.integers(1, 3)), mask=avoid)
            _trees(img, rng, gsd, int(w * h / (400 * gsd * gsd) * rng.uniform(0.1, 0.5)) + 5, sun_v, avoid > 0)
            if rng.random() < 0.5:
                _buildings(img, rng, gsd, sun_v, avoid, density=rng.uniform(0.02, 0.08))
        elif kind == "urban":
            img = _ground_base(h, w, rng, gsd, "pavement")
            grid = _grid_roads(w, h, rng, gsd)
            draw_roads(img, list(routes) + grid, gsd, rng, lanes=int(rng.integers(2, 4)), mask=avoid)
            _buildings(img, rng, gsd, sun_v, avoid, density=rng.uniform(0.45, 0.85))
            _trees(
                img,
                rng,
                gsd,
                int(w * h / (900 * gsd * gsd) * rng.uniform(0.05, 0.3)) + 3,
                sun_v,
                avoid > 0,
                clustered=False,
            )
        else:  # park
            img = _ground_base(h, w, rng, gsd, "lush")
            if rng.random() < 0.5:  # mowing stripes
                ang = rng.uniform(0, math.pi)
                yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
                stripes = np.sign(
                    np.sin((xx * math.cos(ang) + yy * math.sin(ang)) * math.pi / (rng.uniform(1.5, 3) * gsd))
                )
                img *= (1.0 + 0.05 * stripes)[..., None]
            paths = list(routes) + _random_roads(w, h, rng, int(rng.integers(1, 4)))
            path_c = np.array([185, 175, 150], np.float32) * _u(rng, 0.85, 1.1)
            for r in paths:
                layer = np.zeros((h, w), np.uint8)
                cv2.polylines(layer, [_cpts(r)], False, 255, max(1, int(rng.uniform(2, 4) * gsd)), cv2.LINE_AA, shift=4)
                _blend(img, path_c, layer)
                np.maximum(avoid, np.where(layer > 80, 255, 0).astype(np.uint8), out=avoid)
            _trees(img, rng, gsd, int(w * h / (300 * gsd * gsd) * rng.uniform(0.05, 0.3)) + 5, sun_v, avoid > 0)
    # Fine grain (gravel, grass blades, asphalt aggregate, ripples) at a few pixels and at ~0.3 m;
    # without it upsampled scenes look plastic next to real footage.
    amp = 0.025 if kind == "water" else 0.05
    grain = fractal_noise(h, w, rng, 2.0, octaves=1) + 0.8 * fractal_noise(h, w, rng, max(2.0, 0.3 * gsd), octaves=2)
    img *= (1.0 + np.float32(amp) * grain)[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _random_roads(w: int, h: int, rng: np.random.Generator, count: int) -> list[np.ndarray]:
    out = []
    for _ in range(count):
        a = rng.uniform(0, math.pi)
        c = np.array([rng.uniform(0, w), rng.uniform(0, h)])
        d = np.array([math.cos(a), math.sin(a)])
        L = math.hypot(w, h)
        t = np.linspace(-L, L, 32)[:, None]
        bend = rng.normal(0, 0.0006) * (t**2)
        nrm = np.array([-d[1], d[0]])
        out.append(c + t * d + bend * nrm)
    return out


def _grid_roads(w: int, h: int, rng: np.random.Generator, gsd: float) -> list[np.ndarray]:
    ang = rng.uniform(0, math.pi / 2)
    d1 = np.array([math.cos(ang), math.sin(ang)])
    d2 = np.array([-d1[1], d1[0]])
    spacing = rng.uniform(70, 160) * gsd
    L = math.hypot(w, h)
    centre = np.array([w / 2, h / 2])
    out = []
    t = np.linspace(-L, L, 8)[:, None]
    for d, nrm in ((d1, d2), (d2, d1)):
        k = int(L / spacing) + 1
        off = rng.uniform(0, spacing)
        for i in range(-k, k + 1):
            if rng.random() < 0.75:
                out.append(centre + (i * spacing + off) * nrm + t * d)
    return out
