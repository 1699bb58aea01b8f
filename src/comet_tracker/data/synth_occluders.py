"""Occluders of generated sequences: tree crowns and bridges over the target's path (world-image pixels).

A *full* occluder is sized to cover the target's box at the chosen frame with about two frame pixels
to spare (the occlusion test also hides a 1.5 px rim, so no anti-aliased fringe can show through); a
partial one covers part of it. :class:`~comet_tracker.data.synth_plan.SequencePlan` picks the frame and
checks that the first frames stay clear; the drawing is :mod:`.synth_render`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Occluder", "tree", "bridge"]


@dataclass
class Occluder:
    kind: str  # "tree" or "bridge"
    polys: list[np.ndarray]  # world-image px
    colours: list[np.ndarray]
    shadow_offset: np.ndarray  # world-image px
    texture: float
    texture_offset: tuple[int, int]


def _box(wv: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre, extent and half diagonal of the box of vertices (V,2)."""
    centre = 0.5 * (wv.min(0) + wv.max(0))
    ext = wv.max(0) - wv.min(0)
    return centre, ext, 0.5 * float(np.hypot(*ext))


def _finish(
    rng: np.random.Generator,
    kind: str,
    polys: list[np.ndarray],
    colours: list[np.ndarray],
    height_m: float,
    texture: float,
    sun: np.ndarray,
    tilt: float,
    gsd: float,
) -> Occluder:
    """The occluder with its cast-shadow offset (``height_m`` along the sun) and texture anchor."""
    sx, sy = -sun[0] / max(sun[2], 0.25), -sun[1] / max(sun[2], 0.25)
    shadow = np.array([sx, sy * math.cos(tilt)]) * height_m * gsd
    return Occluder(kind, polys, colours, shadow, texture, (int(rng.integers(0, 64)), int(rng.integers(0, 64))))


def tree(
    rng: np.random.Generator, wv: np.ndarray, margin: float, full: bool, sun: np.ndarray, tilt: float, gsd: float
) -> Occluder:
    """A crown of lumpy discs over (``full``) or beside the target whose vertices are ``wv`` (V,2)."""
    centre, _, half_diag = _box(wv)
    R = (half_diag + margin) * rng.uniform(1.15, 1.9) if full else half_diag * rng.uniform(0.7, 1.3)
    if full:
        d = rng.normal(0, 1, 2)
        d /= np.linalg.norm(d) + 1e-12
        c0 = centre + d * rng.uniform(0, 1) * max(0.0, 0.97 * R - half_diag - margin)
    else:
        d = rng.normal(0, 1, 2)
        d /= np.linalg.norm(d) + 1e-12
        c0 = centre + d * (R + half_diag * rng.uniform(-0.6, 0.2))
    polys, colours = [], []
    base = np.array([45, 72, 38]) * rng.uniform(0.75, 1.25)
    disc_c = [(c0, R)]
    for _ in range(int(rng.integers(5, 12))):
        disc_c.append((c0 + rng.normal(0, 0.45, 2) * R, R * rng.uniform(0.35, 0.75)))
    t = np.linspace(0, 2 * math.pi, 20, endpoint=False)
    ring = np.stack([np.cos(t), np.sin(t)], 1)
    for i, (cc, rr) in enumerate(disc_c):
        lumps = 1 + (0.0 if i == 0 else 0.08) * np.sin(5 * t + rng.uniform(0, 6))  # the main disc stays round
        polys.append(cc + rr * ring * lumps[:, None])
        colours.append(base * rng.uniform(0.8, 1.15))
    for cc, rr in disc_c[:4]:  # sunlit crowns
        hc = cc + np.array([sun[0], sun[1] * math.cos(tilt)]) * 0.3 * rr
        polys.append(hc + 0.55 * rr * ring)
        colours.append(np.minimum(base * 1.35, 255))
    height_m = rng.uniform(5, 12)
    texture = rng.uniform(14, 22)
    return _finish(rng, "tree", polys, colours, height_m, texture, sun, tilt, gsd)


def bridge(
    rng: np.random.Generator,
    wv: np.ndarray,
    margin: float,
    full: bool,
    heading: float,
    span: float,
    sun: np.ndarray,
    tilt: float,
    gsd: float,
) -> Occluder:
    """A deck with rails, ``span`` px long, roughly across ``heading`` (the target's), over or beside it."""
    centre, ext, _ = _box(wv)
    hd = heading + math.radians(90 + rng.uniform(-30, 30))
    L_px = float(np.max(ext))
    width = L_px * (rng.uniform(1.4, 3.0) if full else rng.uniform(0.3, 0.7)) + 2 * margin
    d = np.array([math.cos(hd), math.sin(hd) * math.cos(tilt)])
    d /= np.linalg.norm(d)
    nrm = np.array([-d[1], d[0]])
    shift = 0.0 if full else (0.5 * width + 0.5 * L_px * rng.uniform(0.0, 0.8)) * (1 if rng.random() < 0.5 else -1)
    cc = centre + shift * nrm
    deck = np.array(
        [
            cc - d * span / 2 - nrm * width / 2,
            cc + d * span / 2 - nrm * width / 2,
            cc + d * span / 2 + nrm * width / 2,
            cc - d * span / 2 + nrm * width / 2,
        ]
    )
    rail = max(0.6, 0.05 * width)
    rail_a = np.array([deck[0], deck[1], deck[1] + nrm * rail, deck[0] + nrm * rail])
    rail_b = np.array([deck[3] - nrm * rail, deck[2] - nrm * rail, deck[2], deck[3]])
    concrete = np.array([150, 148, 142]) * rng.uniform(0.7, 1.15)
    polys = [deck, rail_a, rail_b]
    colours = [concrete, np.minimum(concrete * 1.3, 255), np.minimum(concrete * 1.3, 255)]
    height_m = rng.uniform(5, 9)
    texture = rng.uniform(6, 12)
    return _finish(rng, "bridge", polys, colours, height_m, texture, sun, tilt, gsd)
