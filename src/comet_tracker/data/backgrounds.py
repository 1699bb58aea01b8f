"""Background imagery for generated training data: real photo/video sources, noise and procedural scenes.

Real sources are found at run time and never downloaded:

* Debian's ``opencv-doc`` samples (``/usr/share/doc/opencv-doc/examples/data``, or the folder named by
  the environment variable ``COMET_OPENCV_DATA``): the aerial photos ``aero1.jpg``/``aero3.jpg``,
  other photos, and the clips ``vtest.avi``, ``Megamind.avi``, ``tree.avi``;
* the sample photos shipped inside scikit-image (read straight from its package folder, so nothing
  is fetched even where ``pooch`` is installed); scikit-image is optional;
* any image files or folders the caller names.

When none exist (a fresh machine), :func:`procedural_scene` (:mod:`.aerial_scenes`) draws
aerial-looking ground on its own, from the noise of :mod:`.noise`. This module is the one place the
generators import background imagery from: it finds and decodes the real sources and re-exports the
noise and scene functions, so ``backgrounds.procedural_scene`` and friends keep their names.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Iterable, Optional, Sequence

import cv2
import numpy as np

from ..caches import BoundedCache
from .aerial_scenes import SCENE_KINDS, draw_roads, procedural_scene
from .noise import fractal_noise, noise_field, smooth_noise_field
from .sequence import read_image

__all__ = [
    "OPENCV_DATA_ENV",
    "SCENE_KINDS",
    "opencv_data_dir",
    "skimage_data_dir",
    "aerial_photo_paths",
    "photo_paths",
    "video_paths",
    "image_files",
    "load_image",
    "load_video_frames",
    "fractal_noise",
    "noise_field",
    "smooth_noise_field",
    "procedural_scene",
    "draw_roads",
]

OPENCV_DATA_ENV = "COMET_OPENCV_DATA"
DEFAULT_OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")

AERIAL_PHOTO_NAMES: tuple[str, ...] = ("aero1.jpg", "aero3.jpg")
# Natural, textured opencv-doc photos (calibration boards, logos, text and digit sheets left out).
OPENCV_PHOTO_NAMES: tuple[str, ...] = AERIAL_PHOTO_NAMES + (
    "building.jpg",
    "home.jpg",
    "stuff.jpg",
    "leuvenA.jpg",
    "leuvenB.jpg",
    "baboon.jpg",
    "fruits.jpg",
    "messi5.jpg",
    "box_in_scene.png",
    "graf1.png",
    "starry_night.jpg",
    "apple.jpg",
    "orange.jpg",
    "butterfly.jpg",
    "squirrel_cls.jpg",
    "ela_original.jpg",
    "basketball1.png",
    "Blender_Suzanne1.jpg",
    "rubberwhale1.png",
    "aloeL.jpg",
    "smarties.png",
    "licenseplate_motion.jpg",
    "HappyFish.jpg",
)
OPENCV_VIDEO_NAMES: tuple[str, ...] = ("vtest.avi", "Megamind.avi", "tree.avi")
SKIMAGE_PHOTO_NAMES: tuple[str, ...] = (
    "astronaut.png",
    "coffee.png",
    "chelsea.png",
    "rocket.jpg",
    "camera.png",
    "brick.png",
    "grass.png",
    "gravel.png",
    "coins.png",
    "moon.png",
    "hubble_deep_field.jpg",
    "ihc.png",
    "retina.jpg",
    "motorcycle_left.png",
)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


# --------------------------------------------------------------------------------------------------
# real sources
# --------------------------------------------------------------------------------------------------
def opencv_data_dir() -> Optional[Path]:
    """The opencv-doc sample folder (``$COMET_OPENCV_DATA`` overrides the Debian location), or None."""
    env = os.environ.get(OPENCV_DATA_ENV)
    d = Path(env) if env else DEFAULT_OPENCV_DATA
    return d if d.is_dir() else None


def skimage_data_dir() -> Optional[Path]:
    """scikit-image's bundled sample folder, located without importing scikit-image, or None."""
    try:
        spec = importlib.util.find_spec("skimage")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        d = Path(loc) / "data"
        if d.is_dir():
            return d
    return None


def _existing(folder: Optional[Path], names: Iterable[str]) -> list[Path]:
    if folder is None:
        return []
    return [folder / n for n in names if (folder / n).is_file()]


def image_files(paths: Iterable[str | Path]) -> list[Path]:
    """Image files named by ``paths`` (files, or folders searched one level deep), sorted per folder.

    A path that does not exist raises ``FileNotFoundError`` naming it: a typo in a config must not
    silently fall back to other backgrounds.
    """
    out: list[Path] = []
    for p in paths:
        p = Path(p).expanduser()
        if p.is_file():
            out.append(p)
        elif p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
        else:
            raise FileNotFoundError(f"background image or folder not found: {p}")
    return out


def aerial_photo_paths(extra: Sequence[str | Path] = ()) -> list[Path]:
    """Real aerial photos: opencv-doc's ``aero1/aero3`` plus the caller's files and folders."""
    return _existing(opencv_data_dir(), AERIAL_PHOTO_NAMES) + image_files(extra)


def photo_paths(opencv: bool = True, skimage: bool = True, extra: Sequence[str | Path] = ()) -> list[Path]:
    """General textured photos for warp pairs, in a fixed order (so seeds mean the same thing)."""
    out: list[Path] = []
    if opencv:
        out += _existing(opencv_data_dir(), OPENCV_PHOTO_NAMES)
    if skimage:
        out += _existing(skimage_data_dir(), SKIMAGE_PHOTO_NAMES)
    return out + image_files(extra)


def video_paths() -> list[Path]:
    """opencv-doc sample clips that exist here."""
    return _existing(opencv_data_dir(), OPENCV_VIDEO_NAMES)


# Decoded files are keyed on their path and modification time, so an edited file is read again.
_images: BoundedCache[tuple[str, float], np.ndarray] = BoundedCache(64, name="background images")
_video_stills: BoundedCache[tuple[str, int, int], tuple[np.ndarray, ...]] = BoundedCache(8, name="video stills")


def _read_image(path: str) -> np.ndarray:
    img = read_image(path)
    img.setflags(write=False)
    return img


def load_image(path: str | Path) -> np.ndarray:
    """RGB uint8 image, cached per process (read-only array; copy before drawing on it)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"background image not found: {p}")
    return _images.get_or_create((str(p), p.stat().st_mtime), lambda: _read_image(str(p)))


def _read_video_frames(path: str, count: int, step: int) -> tuple[np.ndarray, ...]:
    cap = cv2.VideoCapture(path)
    frames: list[np.ndarray] = []
    try:
        index = 0
        while len(frames) < count:
            if index % step == 0:
                ok, bgr = cap.read()
                if not ok:
                    break
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                rgb.setflags(write=False)
                frames.append(rgb)
            elif not cap.grab():
                break
            index += 1
    finally:
        cap.release()
    return tuple(frames)


def load_video_frames(path: str | Path, count: int = 10, step: int = 25) -> tuple[np.ndarray, ...]:
    """Every ``step``-th frame of a clip (at most ``count``), RGB, cached per process.

    Reading is sequential from the start, which is exact and deterministic for any codec, unlike seeking.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"video not found: {p}")
    if count < 1 or step < 1:
        raise ValueError(f"load_video_frames: count and step must be >= 1, got {count}, {step}")
    key = (str(p), int(count), int(step))
    frames = _video_stills.get_or_create(key, lambda: _read_video_frames(*key))
    if not frames:
        raise ValueError(f"could not decode any frame of video: {p}")
    return frames
