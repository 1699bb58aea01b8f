"""Where warp pairs come from: the source images of the ``"warp"`` dataset and their texture integrals.

A source is a real image (an opencv-doc or scikit-image photo, a still of an opencv-doc clip, or one
of the caller's files), found through :mod:`.backgrounds` in a fixed order so that a seed means the
same image on every run, or, on a machine without any, one of ``PROCEDURAL_POOL`` procedural aerial
scenes with drawn vehicles, people and boats. Decoded and drawn images and their integral images
(texture and colour of any box in O(1), for choosing a target) are cached per process, because every
sequence of a dataset draws from the same few sources.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import cv2
import numpy as np

from ..caches import BoundedCache
from . import backgrounds as bg
from .synth_objects import make_model, project_vertices, shade_colours, visible_faces
from .synth_raster import render_layer

if TYPE_CHECKING:  # pragma: no cover
    from .warp_pairs import WarpPairConfig

__all__ = ["WarpSource", "PROCEDURAL_POOL", "image_sources", "read_source", "texture_integrals", "box_sums"]


@dataclass(frozen=True)
class WarpSource:
    """One image a warp sequence can cut its target from or move over (a cache key, so frozen)."""

    name: str
    path: Optional[Path]  # image or video file; None for procedural
    index: int  # video still index, or procedural scene seed


def image_sources(config: WarpPairConfig) -> list[WarpSource]:
    """The real images this config draws from, in a fixed order; empty on a machine without any."""
    out: list[WarpSource] = []
    if "opencv_photos" in config.sources:
        out += [WarpSource(p.name, p, 0) for p in bg.photo_paths(opencv=True, skimage=False)]
    if "opencv_videos" in config.sources:
        for p in bg.video_paths():
            out += [WarpSource(f"{p.name}#{i}", p, i) for i in range(config.video_frames)]
    if "skimage" in config.sources:
        out += [WarpSource(f"skimage:{p.name}", p, 0) for p in bg.photo_paths(opencv=False, skimage=True)]
    if "extra" in config.sources and config.extra_paths:
        out += [WarpSource(p.name, p, 0) for p in bg.image_files(config.extra_paths)]
    return out


PROCEDURAL_POOL = 24  # procedural scenes drawn from (all of them stay cached)
_procedural_sources: BoundedCache[int, np.ndarray] = BoundedCache(PROCEDURAL_POOL, name="procedural warp sources")


def _procedural_source(index: int) -> np.ndarray:
    """Aerial ground with a scattering of drawn vehicles, people and boats (the offline fallback), cached."""
    return _procedural_sources.get_or_create(index, lambda: _draw_procedural_source(index))


def _draw_procedural_source(index: int) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence([index, 0xA11]))
    kind = ("rural", "urban", "park", "water")[index % 4]
    w, h = 640, 480
    gsd = rng.uniform(2.0, 6.0)
    img = bg.procedural_scene(kind, w, h, rng, gsd=gsd)
    classes = ("boat",) if kind == "water" else ("car", "truck", "bus", "person")
    sun = np.array([0.4, 0.3, 0.87])
    for _ in range(int(rng.integers(8, 20))):
        model = make_model(str(rng.choice(classes)), rng)
        pos = np.array([[rng.uniform(20, w - 20), rng.uniform(20, h - 20)]])
        heading = float(rng.uniform(-math.pi, math.pi))
        tilt = 0.3
        verts = project_vertices(model.local_vertices(), pos, np.array([heading]), gsd, tilt)[0]
        vis = np.flatnonzero(visible_faces(model, heading, tilt))
        polys = [verts[model.faces[i][0]] for i in vis]
        cols = shade_colours(model, heading, sun, 0.55)[vis]
        render_layer(img, polys, cols)
    img.setflags(write=False)
    return img


def read_source(src: WarpSource) -> np.ndarray:
    """The (read-only, cached) RGB image of ``src``: a photo, a clip's still, or a procedural scene."""
    if src.path is None:
        return _procedural_source(src.index)
    if src.path.suffix.lower() in (".avi", ".mp4", ".mov", ".mkv"):
        frames = bg.load_video_frames(src.path, count=max(src.index + 1, 1))
        return frames[min(src.index, len(frames) - 1)]
    return bg.load_image(src.path)


# keyed on the whole source and the image shape (two photos may share a file name)
_integral_images: BoundedCache[tuple, tuple[np.ndarray, np.ndarray]] = BoundedCache(
    64, name="warp-pair integral images"
)


def texture_integrals(src: WarpSource, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integral images of gradient magnitude and of RGB: texture and contrast of any box in O(1); cached."""
    return _integral_images.get_or_create((src, img.shape), lambda: _make_integrals(img))


def _make_integrals(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    grad = cv2.integral(np.sqrt(gx * gx + gy * gy), sdepth=cv2.CV_64F)
    rgb = cv2.integral(img, sdepth=cv2.CV_64F)
    return grad, rgb


def box_sums(integ: np.ndarray, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray) -> np.ndarray:
    """Sums over the boxes ``[x0, x1) x [y0, y1)`` (integer arrays) from an integral image, in O(1) each."""
    return integ[y1, x1] - integ[y0, x1] - integ[y1, x0] + integ[y0, x0]
