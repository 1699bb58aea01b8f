"""The background of a generated sequence: a real aerial photo (maybe with a road painted along the
target's route) or procedural ground drawn around everywhere the camera looks, and the 3x3 transform
from its pixels to world-image pixels.

Built on first use from its own generator stream (``seed``, ``0xB6``), so it never shifts the plan's
draws, and kept per process in a :class:`~comet_tracker.caches.BoundedCache` of
``COMET_SYNTH_CACHE`` entries (default 8), keyed on the sequence's seed, length and config.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..caches import BoundedCache
from . import backgrounds as bg
from .synth_raster import apply_homography

if TYPE_CHECKING:  # pragma: no cover
    from .synth_plan import SequencePlan

__all__ = ["CACHE_ENV", "sequence_background"]

CACHE_ENV = "COMET_SYNTH_CACHE"
_cache: BoundedCache[tuple, tuple[np.ndarray, np.ndarray]] = BoundedCache(
    8, env=CACHE_ENV, name="synthetic backgrounds"
)


def sequence_background(plan: "SequencePlan") -> tuple[np.ndarray, np.ndarray]:
    """(source image, 3x3 source->world-image transform) of ``plan``, built once per sequence and cached."""
    return _cache.get_or_create(plan.cache_key, lambda: _make_background(plan))


def _make_background(plan: "SequencePlan") -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([plan.seed, 0xB6]))
    # Roads follow the vehicles; water scenes keep land away from every boat's track.
    routes_w = [plan.to_world(r) for r in plan.routes_m] if plan.lay_roads or plan.scene == "water" else []
    if plan.scene == "photo":
        return _photo_background(plan, routes_w, rng)
    return _procedural_background(plan, routes_w, rng)


def _photo_background(
    plan: "SequencePlan", routes_w: list[np.ndarray], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The plan's photo, scaled and maybe mirrored about its centre; a road along the target's route if planned."""
    img = bg.load_image(plan.photo)
    ph, pw = img.shape[:2]
    s = plan.photo_scale
    fx, fy = plan.photo_flip
    # world = s * F * (p - centre)
    B = np.array([[s * fx, 0, -s * fx * pw / 2], [0, s * fy, -s * fy * ph / 2], [0, 0, 1.0]])
    if plan.lay_roads and routes_w:
        canvas = img.astype(np.float32)
        Binv = np.linalg.inv(B)
        routes_p = [apply_homography(Binv, r) for r in routes_w[:1]]  # the target's own road only
        bg.draw_roads(canvas, routes_p, plan.gsd / s, rng, lanes=plan.lanes, opacity=rng.uniform(0.55, 0.85))
        img = np.clip(canvas, 0, 255).astype(np.uint8)
    return img, B


def _view_bounds(plan: "SequencePlan") -> tuple[np.ndarray, np.ndarray]:
    """World-image bounds of everything any frame of the plan sees."""
    corners = np.array([[0, 0], [plan.W, 0], [plan.W, plan.H], [0, plan.H]], np.float64)
    inv = np.linalg.inv(plan.Hs)
    w = apply_homography(inv, np.repeat(corners[None], plan.n, axis=0)).reshape(-1, 2)
    return w.min(0), w.max(0)


def _procedural_background(
    plan: "SequencePlan", routes_w: list[np.ndarray], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A procedural scene over the camera's whole view path, at a resolution capped to a pixel budget."""
    lo, hi = _view_bounds(plan)
    margin = 0.05 * (hi - lo) + 8
    lo, hi = lo - margin, hi + margin
    extent = hi - lo
    # Canvas resolution: world px per canvas px, capped so a scene costs tens of milliseconds.
    zmax = float(np.exp(plan.cam_logz.max()))
    res = min(1.0, 0.75 * zmax) if plan.scene != "flat" else 0.0
    budget = 450_000
    if res > 0 and extent[0] * extent[1] * res * res > budget:
        res = math.sqrt(budget / (extent[0] * extent[1]))
    if plan.scene == "flat":
        cw = ch = 8
        res = cw / max(extent)
    else:
        cw, ch = max(8, int(math.ceil(extent[0] * res))), max(8, int(math.ceil(extent[1] * res)))
    to_canvas = np.array([[res, 0, -res * lo[0]], [0, res, -res * lo[1]], [0, 0, 1.0]])
    routes_c = [apply_homography(to_canvas, r) for r in routes_w]
    # Procedural ground is drawn in ground (un-foreshortened) pixels, then squashed by cos(tilt).
    ct = math.cos(plan.tilt)
    gh = max(8, int(round(ch / ct)))
    routes_g = [np.stack([r[:, 0], r[:, 1] / ct], 1) for r in routes_c]
    img = bg.procedural_scene(
        plan.scene, cw, gh, rng, gsd=plan.gsd * res, routes=routes_g, sun=plan.sun, flat_rgb=plan.config.flat_rgb
    )
    if gh != ch:
        img = cv2.resize(img, (cw, ch), interpolation=cv2.INTER_AREA)
    return img, np.linalg.inv(to_canvas)
