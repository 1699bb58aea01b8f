"""Procedural small aerial objects: 3-D part models, their exact projection and their shading.

An object (car, truck, bus, person, boat, wakeboarder) is a handful of convex *parts*; each part is a
frustum between a bottom polygon at height ``z0`` and a top polygon (same vertex count) at ``z1``, in
metres in the object's own frame (x forward, y to the right, z up). The camera model of
:mod:`comet_tracker.data.synth_plan` is an orthographic view tilted by ``tilt`` from nadir followed by a
2-D homography, so

* the silhouette of a part is exactly the convex hull of its projected vertices, and the silhouette of
  an object is the union of its part hulls; the axis-aligned box of the projected vertices is
  therefore the *exact* ground-truth box of what is drawn (no mask estimation, no guesswork), and
* drawing, per part in increasing height, only the faces turned towards the viewer is a correct
  hidden-surface removal for these shapes.

Drawing them (anti-aliased compositing, exact clipping) is :mod:`comet_tracker.data.synth_raster`;
``render_layer`` and ``clip_convex_polygon`` are re-exported here for the modules that import them from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .synth_raster import clip_convex_polygon, render_layer

__all__ = [
    "CLASSES",
    "Part",
    "ObjectModel",
    "make_model",
    "lookalike_model",
    "project_vertices",
    "visible_faces",
    "render_layer",
    "shade_colours",
    "clip_convex_polygon",
]

CLASSES: tuple[str, ...] = ("car", "truck", "bus", "person", "boat", "wakeboarder")

# Paint colours (RGB) with rough real-world frequencies: most cars are white, grey, black or silver.
_CAR_COLOURS = (
    ((235, 235, 232), 0.24),
    ((30, 30, 32), 0.18),
    ((128, 130, 134), 0.15),
    ((185, 187, 190), 0.13),
    ((150, 25, 25), 0.07),
    ((30, 55, 120), 0.07),
    ((25, 70, 45), 0.03),
    ((210, 180, 40), 0.03),
    ((110, 80, 50), 0.04),
    ((215, 110, 30), 0.03),
    ((90, 130, 170), 0.03),
)
_CARGO_COLOURS = (
    ((225, 225, 222), 0.35),
    ((160, 162, 165), 0.15),
    ((40, 80, 150), 0.1),
    ((170, 40, 35), 0.1),
    ((40, 110, 60), 0.08),
    ((200, 150, 40), 0.08),
    ((120, 90, 60), 0.07),
    ((60, 60, 62), 0.07),
)
_BUS_COLOURS = (
    ((230, 230, 228), 0.35),
    ((220, 180, 30), 0.2),
    ((190, 40, 35), 0.15),
    ((40, 90, 160), 0.15),
    ((50, 130, 70), 0.15),
)
_SHIRT_COLOURS = (
    ((235, 235, 235), 0.18),
    ((25, 25, 28), 0.18),
    ((40, 60, 130), 0.12),
    ((170, 30, 30), 0.1),
    ((60, 120, 60), 0.07),
    ((230, 200, 40), 0.07),
    ((120, 120, 125), 0.1),
    ((230, 110, 140), 0.05),
    ((240, 120, 30), 0.05),
    ((90, 60, 120), 0.04),
    ((140, 190, 220), 0.04),
)
_PANTS_COLOURS = (
    ((35, 45, 75), 0.35),
    ((25, 25, 28), 0.3),
    ((110, 100, 80), 0.15),
    ((140, 140, 145), 0.1),
    ((170, 150, 120), 0.1),
)
_SKIN_COLOURS = (((230, 190, 160), 0.3), ((200, 150, 110), 0.3), ((150, 100, 70), 0.25), ((90, 60, 45), 0.15))
_HAIR_COLOURS = (((25, 20, 18), 0.5), ((70, 45, 30), 0.25), ((150, 110, 60), 0.1), ((190, 190, 190), 0.15))
_HULL_COLOURS = (
    ((240, 240, 238), 0.55),
    ((30, 60, 130), 0.12),
    ((170, 35, 35), 0.1),
    ((30, 30, 35), 0.08),
    ((220, 120, 30), 0.05),
    ((60, 120, 80), 0.05),
    ((200, 200, 60), 0.05),
)
_VEST_COLOURS = (((240, 90, 20), 0.3), ((230, 220, 40), 0.25), ((220, 40, 40), 0.2), ((40, 90, 200), 0.25))
_GLASS = np.array((38, 48, 58), dtype=np.float64)


def _pick(
    palette: Sequence[tuple[tuple[int, int, int], float]], rng: np.random.Generator, jitter: float = 0.08
) -> np.ndarray:
    weights = np.array([w for _, w in palette], dtype=np.float64)
    i = int(rng.choice(len(palette), p=weights / weights.sum()))
    base = np.array(palette[i][0], dtype=np.float64)
    # Multiplicative jitter per channel keeps hues plausible; additive jitter lets near-black vary.
    c = base * (1.0 + rng.uniform(-jitter, jitter, 3)) + rng.uniform(-8, 8, 3)
    return np.clip(c, 0, 255)


# --------------------------------------------------------------------------------------------------
# polygons in the object frame (metres, x forward, y right)
# --------------------------------------------------------------------------------------------------
def _rounded_rect(
    length: float, width: float, radius: float, cx: float = 0.0, cy: float = 0.0, steps: int = 2
) -> np.ndarray:
    """Convex rounded rectangle as a polygon (clockwise in image coordinates, y pointing right)."""
    r = float(min(radius, 0.49 * length, 0.49 * width))
    hx, hy = length / 2 - r, width / 2 - r
    pts = []
    corners = ((hx, hy, 0.0), (-hx, hy, 0.5 * math.pi), (-hx, -hy, math.pi), (hx, -hy, 1.5 * math.pi))
    for ox, oy, a0 in corners:
        for s in range(steps + 1):
            a = a0 + 0.5 * math.pi * s / steps
            pts.append((cx + ox + r * math.cos(a), cy + oy + r * math.sin(a)))
    return np.array(pts, dtype=np.float64)


def _ellipse(a: float, b: float, cx: float = 0.0, cy: float = 0.0, n: int = 10) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.stack([cx + a * np.cos(t), cy + b * np.sin(t)], axis=1)


def _hull_shape(length: float, width: float, bow: float = 0.35) -> np.ndarray:
    """Boat hull outline: square-ish stern, parallel sides, a pointed bow over the front ``bow`` fraction."""
    half_l, half_w = length / 2, width / 2
    start = half_l - bow * length
    pts = [(-half_l, -0.85 * half_w), (-half_l + 0.15 * width, -half_w), (start, -half_w)]
    for s in (0.35, 0.65, 0.88):
        x = start + s * (half_l - start)
        pts.append((x, -half_w * math.sqrt(max(0.0, 1.0 - s * s)) * 0.98 - 0.0))
    pts.append((half_l, 0.0))
    right = [(x, -y) for x, y in reversed(pts[1:-1])]
    pts = pts + right + [(-half_l, 0.85 * half_w)]
    return np.array(pts, dtype=np.float64)


# --------------------------------------------------------------------------------------------------
# parts and models
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """A convex frustum: ``bottom`` (n,2) at height ``z0`` joined to ``top`` (n,2) at ``z1`` (metres)."""

    bottom: np.ndarray
    top: np.ndarray
    z0: float
    z1: float
    top_rgb: np.ndarray
    side_rgb: np.ndarray
    # walking people: this part's vertices move along x by ``swing * stride(phase)``
    swing: float = 0.0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross is slow for small arrays (axis juggling); this is the same formula for (n,3) rows.
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


class ObjectModel:
    """A rigid (or walking) object made of :class:`Part` frustums, with precomputed vertex/face tables.

    ``vertices`` is (V, 3) in metres; ``faces`` is a list of ``(vertex indices, outward normal (3,),
    base colour, part index)`` in drawing order (parts by increasing height, sides before the top).
    """

    def __init__(self, cls: str, parts: Sequence[Part], texture: float, stride: float = 0.0) -> None:
        if cls not in CLASSES:
            raise ValueError(f"cls: expected one of {CLASSES}, got {cls!r}")
        self.cls = cls
        self.parts = tuple(sorted(parts, key=lambda p: (p.z0, p.z1)))
        self.texture = float(texture)
        self.stride = float(stride)
        verts, swings, faces, part_ranges = [], [], [], []
        for pi, p in enumerate(self.parts):
            n = len(p.bottom)
            if p.top.shape != p.bottom.shape:
                raise ValueError("part top and bottom polygons must have the same vertex count")
            base = sum(len(v) for v in verts)
            b3 = np.c_[p.bottom, np.full(n, p.z0)]
            t3 = np.c_[p.top, np.full(n, p.z1)]
            verts.append(np.vstack([b3, t3]))
            swings += [p.swing] * (2 * n)
            part_ranges.append((base, base + 2 * n))
            centre = verts[-1].mean(0)
            # Side face i joins bottom edge (i, i+1) to the top edge above it; outward normal by cross product.
            nb = np.roll(b3, -1, axis=0)
            nrm = _cross(nb - b3, t3 - b3)
            alt = _cross(np.roll(t3, -1, axis=0) - nb, t3 - nb)
            degenerate = np.linalg.norm(nrm, axis=1) < 1e-12
            nrm[degenerate] = alt[degenerate]
            norm = np.linalg.norm(nrm, axis=1)
            face_c = (b3 + nb + t3 + np.roll(t3, -1, axis=0)) / 4
            flip = np.einsum("ij,ij->i", nrm, face_c - centre) < 0
            nrm[flip] *= -1
            side_rgb = np.asarray(p.side_rgb, np.float64)
            for i in range(n):
                if norm[i] < 1e-12:
                    continue
                j = (i + 1) % n
                faces.append(
                    (np.array((base + i, base + j, base + n + j, base + n + i)), nrm[i] / norm[i], side_rgb, pi)
                )
            faces.append(
                (np.arange(base + n, base + 2 * n), np.array([0.0, 0.0, 1.0]), np.asarray(p.top_rgb, np.float64), pi)
            )
        verts = np.vstack(verts)
        self.vertices = np.array(verts, dtype=np.float64)
        self.swing = np.array(swings, dtype=np.float64)
        self.faces = faces
        self.part_ranges = tuple(part_ranges)
        self.face_normals = np.stack([f[1] for f in faces])
        self.face_rgb = np.stack([f[2] for f in faces])
        xy = self.vertices[:, :2]
        self.length = float(np.ptp(xy[:, 0]))
        self.width = float(np.ptp(xy[:, 1]))
        self.height = float(self.vertices[:, 2].max())

    def local_vertices(self, phase: np.ndarray | float | None = None) -> np.ndarray:
        """(V,3) vertices, or (N,V,3) for an array of gait phases (legs and arms swing for walkers)."""
        if phase is None or self.stride == 0.0 or not np.any(self.swing):
            return self.vertices
        ph = np.asarray(phase, dtype=np.float64)
        dx = self.stride * np.sin(ph)[..., None] * self.swing
        v = np.broadcast_to(self.vertices, ph.shape + self.vertices.shape).copy()
        v[..., 0] += dx
        return v


def make_model(cls: str, rng: np.random.Generator, flat_rgb: Optional[Sequence[float]] = None) -> ObjectModel:
    """A random instance of class ``cls`` with its own colours and proportions.

    ``flat_rgb`` paints every face one colour (no shading, no texture): for exact-mask tests and debugging.
    """
    builders = {
        "car": _car,
        "truck": _truck,
        "bus": _bus,
        "person": _person,
        "boat": _boat,
        "wakeboarder": _wakeboarder,
    }
    if cls not in builders:
        raise ValueError(f"cls: expected one of {CLASSES}, got {cls!r}")
    model = builders[cls](rng)
    if flat_rgb is not None:
        c = np.asarray(flat_rgb, dtype=np.float64)
        parts = [Part(p.bottom, p.top, p.z0, p.z1, c, c, p.swing) for p in model.parts]
        model = ObjectModel(cls, parts, texture=0.0, stride=model.stride)
        model.flat = True
    return model


def lookalike_model(model: ObjectModel, rng: np.random.Generator, similarity: float) -> ObjectModel:
    """A same-class object; with probability ``similarity`` it keeps ``model``'s colours (a hard distractor).

    Shapes always differ a little (own proportions), as two cars of one colour do in real footage.
    """
    other = make_model(model.cls, rng)
    if getattr(model, "flat", False) or rng.random() >= similarity:
        return other
    # Copy colours part by part where the part structure matches, with a slight shade change.
    shade = rng.uniform(0.9, 1.1)
    parts = []
    src = model.parts
    for i, p in enumerate(other.parts):
        q = src[min(i, len(src) - 1)]
        same_kind = np.allclose(p.side_rgb, p.top_rgb) == np.allclose(q.side_rgb, q.top_rgb)
        top = np.clip(q.top_rgb * shade, 0, 255) if same_kind else p.top_rgb
        side = np.clip(q.side_rgb * shade, 0, 255) if same_kind else p.side_rgb
        parts.append(Part(p.bottom, p.top, p.z0, p.z1, top, side, p.swing))
    return ObjectModel(other.cls, parts, other.texture, other.stride)


def _car(rng: np.random.Generator) -> ObjectModel:
    kind = rng.choice(["sedan", "hatch", "suv", "van", "pickup"], p=[0.4, 0.2, 0.2, 0.1, 0.1])
    L = {
        "sedan": rng.uniform(4.3, 4.9),
        "hatch": rng.uniform(3.7, 4.2),
        "suv": rng.uniform(4.4, 5.0),
        "van": rng.uniform(4.8, 5.4),
        "pickup": rng.uniform(5.0, 5.6),
    }[kind]
    W = rng.uniform(1.7, 1.95)
    body = _pick(_CAR_COLOURS, rng)
    roof = body if rng.random() < 0.85 else np.array((25.0, 25.0, 28.0))
    z_body = {"suv": 1.0, "van": 1.05, "pickup": 1.0}.get(kind, 0.85)
    z_roof = {"sedan": 1.45, "hatch": 1.5, "suv": 1.75, "van": 1.95, "pickup": 1.8}[kind]
    parts = [Part(_rounded_rect(L, W, 0.45), _rounded_rect(L - 0.12, W - 0.1, 0.4), 0.3, z_body, body, body)]
    # Glasshouse: a frustum whose sloping sides are the windows, seen from above as a dark ring.
    if kind == "van":
        c_len, c_off, r_len, r_off = 0.82 * L, -0.05 * L, 0.74 * L, -0.08 * L
    elif kind == "pickup":
        c_len, c_off, r_len, r_off = 0.36 * L, 0.1 * L, 0.26 * L, 0.08 * L
    elif kind == "hatch":
        c_len, c_off, r_len, r_off = 0.62 * L, -0.1 * L, 0.45 * L, -0.16 * L
    else:
        c_len, c_off, r_len, r_off = 0.55 * L, -0.06 * L, 0.34 * L, -0.08 * L
    parts.append(
        Part(
            _rounded_rect(c_len, W - 0.16, 0.3, c_off),
            _rounded_rect(r_len, W - 0.42, 0.2, r_off),
            z_body,
            z_roof,
            roof,
            _GLASS * rng.uniform(0.8, 1.3),
        )
    )
    if kind == "pickup":  # open bed: a low dark tray behind the cab
        bed_len = 0.36 * L
        bed = _rounded_rect(bed_len, W - 0.2, 0.05, -0.3 * L)
        parts.append(Part(bed, bed, z_body, z_body + 0.02, body * 0.45, body * 0.6))
    return ObjectModel("car", parts, texture=rng.uniform(2, 5))


def _truck(rng: np.random.Generator) -> ObjectModel:
    cab_l, W = rng.uniform(1.9, 2.5), rng.uniform(2.3, 2.55)
    box_l = rng.uniform(5.0, 11.5)
    L = cab_l + 0.3 + box_l
    cab = _pick(_CAR_COLOURS[:6], rng)
    cargo = _pick(_CARGO_COLOURS, rng)
    x_cab = L / 2 - cab_l / 2
    x_box = -L / 2 + box_l / 2
    z_box = rng.uniform(3.2, 4.0)
    parts = [
        Part(
            _rounded_rect(cab_l, W, 0.3, x_cab), _rounded_rect(cab_l - 0.15, W - 0.1, 0.25, x_cab), 0.5, 1.9, cab, cab
        ),
        Part(
            _rounded_rect(cab_l - 0.15, W - 0.1, 0.25, x_cab),
            _rounded_rect(cab_l - 0.5, W - 0.3, 0.2, x_cab - 0.15),
            1.9,
            2.9,
            cab,
            _GLASS * rng.uniform(0.8, 1.2),
        ),
        Part(
            _rounded_rect(box_l, W + 0.05, 0.08, x_box),
            _rounded_rect(box_l, W + 0.05, 0.08, x_box),
            0.9,
            z_box,
            cargo,
            cargo * 0.92,
        ),
    ]
    return ObjectModel("truck", parts, texture=rng.uniform(3, 7))


def _bus(rng: np.random.Generator) -> ObjectModel:
    L, W = rng.uniform(10.0, 13.0), 2.55
    body = _pick(_BUS_COLOURS, rng)
    rr = _rounded_rect(L, W, 0.35)
    parts = [
        Part(rr, rr, 0.3, 1.15, body, body),
        Part(rr, rr, 1.15, 2.55, body, _GLASS * rng.uniform(0.8, 1.2)),
        Part(rr, _rounded_rect(L - 0.1, W - 0.08, 0.32), 2.55, 3.05, body * 1.03, body),
        Part(
            _rounded_rect(2.2, 1.6, 0.2, rng.uniform(-0.3, 0.1) * L),
            _rounded_rect(2.0, 1.4, 0.2, rng.uniform(-0.3, 0.1) * L),
            3.05,
            3.35,
            np.full(3, 200.0),
            np.full(3, 170.0),
        ),
    ]
    return ObjectModel("bus", parts, texture=rng.uniform(3, 6))


def _person_parts(
    rng: np.random.Generator, shirt: np.ndarray, pants: np.ndarray, scale: float, sideways: bool
) -> list[Part]:
    skin, hair = _pick(_SKIN_COLOURS, rng, 0.05), _pick(_HAIR_COLOURS, rng, 0.1)
    s = scale
    # Sideways stance (board riders) puts the feet apart along the direction of travel.
    foot_off = (0.22 * s, 0.0) if sideways else (0.0, 0.11 * s)
    legs = []
    for sign in (-1.0, 1.0):
        cx, cy = sign * foot_off[0], sign * foot_off[1]
        leg = _rounded_rect(0.16 * s, 0.14 * s, 0.05 * s, cx, cy, steps=1)
        legs.append(Part(leg, leg, 0.0, 0.85 * s, pants * 0.9, pants, swing=0.0 if sideways else sign))
    torso_w, torso_d = (0.24 * s, 0.44 * s) if not sideways else (0.44 * s, 0.24 * s)
    torso_b = _ellipse(torso_d / 2 if sideways else 0.13 * s, torso_w / 2 if sideways else 0.22 * s, n=8)
    torso_t = torso_b * 0.9
    arms = []
    for sign in (-1.0, 1.0):
        if sideways:
            arm = _rounded_rect(0.1 * s, 0.1 * s, 0.03 * s, 0.0, sign * 0.24 * s, steps=1)
        else:
            arm = _rounded_rect(0.1 * s, 0.1 * s, 0.03 * s, 0.0, sign * 0.27 * s, steps=1)
        arms.append(Part(arm, arm, 0.8 * s, 1.42 * s, shirt * 0.95, shirt * 0.95, swing=0.0 if sideways else -sign))
    head = _ellipse(0.1 * s, 0.09 * s, n=8)
    return (
        legs
        + arms
        + [
            Part(torso_b, torso_t, 0.85 * s, 1.48 * s, shirt, shirt),
            Part(head * 0.85, head * 0.95, 1.48 * s, 1.58 * s, skin, skin),
            Part(head * 0.95, head * 0.8, 1.58 * s, 1.75 * s, hair, skin),
        ]
    )


def _person(rng: np.random.Generator) -> ObjectModel:
    scale = rng.uniform(0.85, 1.08)
    parts = _person_parts(rng, _pick(_SHIRT_COLOURS, rng), _pick(_PANTS_COLOURS, rng), scale, sideways=False)
    return ObjectModel("person", parts, texture=rng.uniform(2, 5), stride=0.22 * scale)


def _wakeboarder(rng: np.random.Generator) -> ObjectModel:
    scale = rng.uniform(0.9, 1.05)
    vest = _pick(_VEST_COLOURS, rng)
    suit = _pick((((30, 30, 34), 0.6), ((40, 50, 80), 0.4)), rng)
    parts = _person_parts(rng, vest, suit, scale, sideways=True)
    board_c = _pick(_VEST_COLOURS + (((240, 240, 240), 0.5),), rng)
    board = _rounded_rect(1.4, 0.43, 0.2)
    parts.append(Part(board, board, 0.0, 0.04, board_c, board_c * 0.8))
    return ObjectModel("wakeboarder", parts, texture=rng.uniform(2, 5))


def _boat(rng: np.random.Generator) -> ObjectModel:
    kind = rng.choice(["speedboat", "cabin", "fishing"], p=[0.45, 0.35, 0.2])
    L = {"speedboat": rng.uniform(5.0, 8.0), "cabin": rng.uniform(7.0, 12.0), "fishing": rng.uniform(8.0, 15.0)}[kind]
    W = L * rng.uniform(0.3, 0.38)
    hull = _pick(_HULL_COLOURS, rng)
    deck = (
        np.array((235.0, 233.0, 228.0))
        if rng.random() < 0.6
        else np.array((175.0, 130.0, 85.0)) * rng.uniform(0.85, 1.1)
    )
    z_deck = rng.uniform(0.6, 1.0) * (L / 8.0) ** 0.5
    parts = [Part(_hull_shape(0.9 * L, 0.7 * W), _hull_shape(L, W), 0.0, z_deck, deck, hull)]
    cab_len = {"speedboat": 0.22, "cabin": 0.4, "fishing": 0.3}[kind] * L
    cab_x = {"speedboat": 0.02, "cabin": -0.02, "fishing": 0.12}[kind] * L
    cab_h = {"speedboat": 0.8, "cabin": 1.3, "fishing": 2.0}[kind]
    cab_top = np.array((240.0, 240.0, 238.0)) * rng.uniform(0.85, 1.0)
    parts.append(
        Part(
            _rounded_rect(cab_len, 0.7 * W, 0.25, cab_x),
            _rounded_rect(0.75 * cab_len, 0.6 * W, 0.2, cab_x - 0.05 * cab_len),
            z_deck,
            z_deck + cab_h,
            cab_top,
            _GLASS * rng.uniform(0.8, 1.3),
        )
    )
    if kind != "cabin":  # outboard motor on the transom
        eng = _rounded_rect(0.5, 0.45, 0.1, -L / 2 + 0.05)
        parts.append(Part(eng, eng * 0.9, z_deck * 0.4, z_deck + 0.5, np.full(3, 35.0), np.full(3, 55.0)))
    return ObjectModel("boat", parts, texture=rng.uniform(2, 5))


# --------------------------------------------------------------------------------------------------
# projection
# --------------------------------------------------------------------------------------------------
def project_vertices(local: np.ndarray, pos: np.ndarray, heading: np.ndarray, gsd: float, tilt: float) -> np.ndarray:
    """World-image coordinates of object vertices.

    ``local``: (V,3) or (N,V,3) metres; ``pos``: (N,2) ground position of the object origin in world
    px (already foreshortened, i.e. ``(x, y*cos(tilt))``); ``heading``: (N,) radians in the ground
    plane (0 = +x, pi/2 = +y, image-down); ``gsd``: world px per metre; ``tilt``: radians from nadir.
    Returns (N,V,2). The mapping is the orthographic projection ``(X, Y cos t - Z sin t)``.
    """
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 2)
    h = np.asarray(heading, dtype=np.float64).reshape(-1)
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    lx, ly, lz = local[..., 0], local[..., 1], local[..., 2]
    gx = c * lx - s * ly
    gy = s * lx + c * ly
    ct, st = math.cos(tilt), math.sin(tilt)
    x = pos[:, :1] + gsd * gx
    y = pos[:, 1:2] + gsd * (gy * ct - lz * st)
    return np.stack([x, y], axis=-1)


def visible_faces(model: ObjectModel, heading: float, tilt: float) -> np.ndarray:
    """Boolean mask over ``model.faces`` of faces turned towards the viewer at this heading and tilt."""
    n = model.face_normals
    c, s = math.cos(heading), math.sin(heading)
    ny = s * n[:, 0] + c * n[:, 1]
    # View direction (towards the camera) in ground coordinates is (0, sin t, cos t).
    return ny * math.sin(tilt) + n[:, 2] * math.cos(tilt) > 1e-6


def shade_colours(model: ObjectModel, heading: float, sun: np.ndarray, ambient: float) -> np.ndarray:
    """(F,3) Lambertian face colours at ``heading`` under a unit sun vector (ground coordinates, z up)."""
    n = model.face_normals
    c, s = math.cos(heading), math.sin(heading)
    lam = (c * n[:, 0] - s * n[:, 1]) * sun[0] + (s * n[:, 0] + c * n[:, 1]) * sun[1] + n[:, 2] * sun[2]
    k = ambient + (1.0 - ambient) * 1.15 * np.maximum(lam, 0.0)
    return np.clip(model.face_rgb * k[:, None], 0, 255)
