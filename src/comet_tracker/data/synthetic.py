"""Procedural aerial small-object sequences with exact ground truth (dataset ``"synthetic"``).

A sequence is fully described by ``(SynthConfig, seed)`` and rendered lazily: creating it plans
everything cheap (object models, ground trajectories of the target and its look-alike distractors,
the drone camera path, occluders, illumination curves) and computes the ground truth analytically;
``Sequence.loader(k)`` then renders frame ``k`` alone, bit-for-bit reproducibly, without touching
frames ``0..k-1``.

Scene model, in three coordinate frames:

* *ground*: metres on a flat ground plane (x right, y towards the camera, z up); objects are 3-D part
  models (:mod:`comet_tracker.data.synth_objects`) moving along smooth paths with turns, speed
  changes and stops;
* *world image*: an orthographic view of the ground tilted ``tilt`` from nadir, at ``gsd`` pixels per
  metre: ``(x, y cos t - z sin t) * gsd``. Backgrounds (real aerial photos, or procedural rural,
  urban, park and water scenes) live here;
* *frame*: a drone camera maps world-image pixels to frame pixels with a per-frame similarity
  (translation, rotation, zoom = altitude change) and an optional small projective part.

Because every mapping is exact, the ground-truth box of a frame is the axis-aligned box of the
target's projected part vertices, clipped to the frame (convex part hulls clipped exactly), in the
project's ``xywh`` convention (covers ``[x, x+w)``). Anti-aliased rendering draws exactly that shape.

Challenges (each with its own probability/strength in :class:`SynthConfig`): camera motion and
shake, altitude (scale) change, object turns/speed changes/stops, look-alike distractors (some
driving alongside, some crossing the target's path, some parked), partial and full occlusion by trees
and bridges, out-of-view stretches, object and camera motion blur, defocus, sensor noise, JPEG
artefacts, global and gradual illumination change, moving cloud shadows and haze.

Per-frame truth is in ``frame_attributes``: ``occlusion`` (fraction of the target hidden),
``full_occlusion``, ``out_of_view``, ``truncation`` (fraction cut by the frame border),
``distractors`` (look-alikes in view), ``near_distractors`` (within 3 target sizes). A fully occluded
target keeps its exact box with ``visible`` False; an out-of-view target has a NaN row. Under motion
blur the box is that of the object at mid-exposure (the smear extends past it, as in real footage).

On-disk layout: none for :func:`load` (generated in memory, no ``ROOT/`` tree; ``root`` is None or
a TOML file of :class:`SynthConfig` fields). :func:`write_folder_dataset` and ``comet-tracker synth``
write ``ROOT/<seq>/img/000001.jpg``, ``ROOT/<seq>/groundtruth.txt``, ``ROOT/<seq>/attributes.json``
and ``ROOT/<seq>/frame_attributes.json``, readable by the ``folder`` dataset.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Optional, Sequence as Seq

import cv2
import numpy as np

from ..config import ConfigError, load_config, to_dict
from . import backgrounds as bg
from .generated import as_config, check_load_arguments, named_sequences, split_seed
from .sequence import Sequence
from .synth_objects import (
    CLASSES,
    ObjectModel,
    clip_convex_polygon,
    lookalike_model,
    make_model,
    project_vertices,
    render_layer,
    shade_colours,
    visible_faces,
)

__all__ = [
    "SynthConfig",
    "SCENES",
    "make_sequence",
    "load",
    "write_folder_dataset",
    "run_synth",
    "sequence_seed",
]

SCENES: tuple[str, ...] = ("photo",) + bg.SCENE_KINDS

# Which scenes suit which class (a boat needs water, a bus a road).
_CLASS_SCENES = {
    "car": ("photo", "rural", "urban", "flat"),
    "truck": ("photo", "rural", "urban", "flat"),
    "bus": ("photo", "urban", "rural", "flat"),
    "person": ("photo", "park", "urban", "flat"),
    "boat": ("water", "flat"),
    "wakeboarder": ("water", "flat"),
}

# Motion per class: speed range (m/s), acceleration (m/s^2), heading noise (deg/s), turn events
# (degrees, seconds), and whether heading can only change while moving (vehicles, boats).
_MOTION = {
    "car": dict(speed=(3.0, 17.0), accel=2.5, wander=2.0, turn=(45.0, 100.0), turn_s=(2.0, 4.0), rolling=True),
    "truck": dict(speed=(3.0, 14.0), accel=1.2, wander=1.5, turn=(40.0, 95.0), turn_s=(3.0, 5.0), rolling=True),
    "bus": dict(speed=(3.0, 12.0), accel=1.2, wander=1.5, turn=(40.0, 95.0), turn_s=(3.0, 5.0), rolling=True),
    "person": dict(speed=(0.6, 2.0), accel=1.0, wander=12.0, turn=(30.0, 150.0), turn_s=(0.5, 2.0), rolling=False),
    "boat": dict(speed=(2.0, 12.0), accel=0.8, wander=2.5, turn=(20.0, 120.0), turn_s=(3.0, 8.0), rolling=True),
    "wakeboarder": dict(speed=(6.0, 12.0), accel=0.8, wander=2.0, turn=(20.0, 90.0), turn_s=(3.0, 8.0), rolling=True),
}
_LANE_M = 3.5


def _default_classes() -> dict[str, float]:
    return {"car": 3.0, "truck": 1.0, "bus": 0.5, "person": 2.0, "boat": 1.5, "wakeboarder": 1.0}


def _default_scenes() -> dict[str, float]:
    return {"photo": 0.35, "rural": 0.2, "urban": 0.2, "park": 0.15, "water": 0.15, "flat": 0.0}


@dataclass(frozen=True)
class SynthConfig:
    """Every knob of the generator. A sequence is a pure function of ``(SynthConfig, seed)``.

    Probabilities are per sequence unless stated; ``(lo, hi)`` pairs are uniform ranges.
    """

    # frames
    width: int = 640
    height: int = 360
    frames: int = 150
    fps: float = 30.0
    # targets: class mix, size as sqrt of GT-box area in pixels, up to ``max_target_area`` of the frame
    class_weights: dict[str, float] = field(default_factory=_default_classes)
    min_target_size: float = 4.0
    max_target_area: float = 0.01
    target_rgb: Optional[tuple[int, int, int]] = None  # paint the target one flat colour (tests, debugging)
    # scenes
    scene_weights: dict[str, float] = field(default_factory=_default_scenes)
    background_paths: tuple[str, ...] = ()  # extra real aerial photos (files or folders) for "photo" scenes
    photo_scale: tuple[float, float] = (1.2, 3.0)  # photo pixels -> world pixels magnification
    photo_road_probability: float = 0.15  # lay a road along a vehicle's path on a photo
    flat_rgb: Optional[tuple[int, int, int]] = None  # colour of "flat" scenes (random when unset)
    tilt_deg: tuple[float, float] = (0.0, 50.0)  # camera tilt from nadir (photos use >= 20 degrees)
    shadow_probability: float = 0.85
    wake_probability: float = 1.0  # boats and riders leave foam wakes
    # camera
    camera_motion_probability: float = 0.85
    camera_lag_s: tuple[float, float] = (0.2, 1.5)  # drone follows the target with this time constant
    camera_drift: float = 0.3  # how far the target wanders from the view centre, fraction of half-view
    camera_rotation_probability: float = 0.4
    camera_rotation_deg_s: float = 8.0
    camera_shake_px: float = 1.0
    perspective_probability: float = 0.0
    perspective_strength: float = 0.15  # max keystone, fraction of scale change across the frame
    # altitude change
    scale_change_probability: float = 0.4
    scale_change_range: tuple[float, float] = (0.6, 1.7)
    # object motion
    speed_scale: tuple[float, float] = (0.5, 1.3)
    turn_rate: float = 0.12  # turn events per second
    stop_probability: float = 0.15
    # look-alike distractors
    distractor_probability: float = 0.75
    max_distractors: int = 6
    lookalike_probability: float = 0.6  # a distractor copies the target's colours
    crossing_probability: float = 0.35  # share of distractors whose path crosses the target's
    # occlusion
    occlusion_probability: float = 0.35
    full_occlusion_probability: float = 0.5  # share of occlusion events that hide the target fully
    max_occlusions: int = 2
    # out of view
    out_of_view_probability: float = 0.15
    out_of_view_frames: tuple[int, int] = (8, 40)
    min_in_view_fraction: float = 0.1  # less of the target's box than this inside the frame = out of view
    # image formation
    motion_blur_probability: float = 0.35
    motion_blur_exposure: tuple[float, float] = (0.3, 1.0)  # shutter-open fraction of a frame interval
    defocus_probability: float = 0.2
    defocus_sigma: tuple[float, float] = (0.4, 1.2)
    noise_probability: float = 0.8
    noise_sigma: tuple[float, float] = (1.0, 6.0)
    jpeg_probability: float = 0.3
    jpeg_quality: tuple[int, int] = (35, 90)
    illumination_probability: float = 0.4
    illumination_strength: float = 0.35  # max relative brightness change of an illumination event
    cloud_shadow_probability: float = 0.2
    haze_probability: float = 0.3
    haze_strength: tuple[float, float] = (0.05, 0.3)
    colour_jitter: float = 0.06  # per-channel white-balance spread

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> None:
            raise ConfigError(f"SynthConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        if self.width < 32 or self.height < 32:
            bad("width" if self.width < 32 else "height", "at least 32 pixels")
        if self.frames < 1:
            bad("frames", "at least 1")
        if not self.fps > 0:
            bad("fps", "a positive number")
        for name in ("class_weights", "scene_weights"):
            weights = getattr(self, name)
            known = CLASSES if name == "class_weights" else SCENES
            unknown = sorted(set(weights) - set(known))
            if unknown:
                raise ConfigError(f"SynthConfig.{name}: unknown names {unknown}; known: {list(known)}")
            if any(v < 0 for v in weights.values()) or sum(weights.values()) <= 0:
                bad(name, "non-negative weights with a positive sum")
        if not 1.0 <= self.min_target_size:
            bad("min_target_size", ">= 1 pixel")
        if not 0 < self.max_target_area <= 0.25:
            bad("max_target_area", "a fraction in (0, 0.25]")
        if math.sqrt(self.max_target_area * self.width * self.height) < 1.5 * self.min_target_size:
            bad("max_target_area", "room for targets at least 1.5x min_target_size")
        for name in ("target_rgb", "flat_rgb"):
            v = getattr(self, name)
            if v is not None and (len(v) != 3 or any(not 0 <= c <= 255 for c in v)):
                bad(name, "three integers in [0, 255]")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_probability") or f.name in ("camera_drift", "min_in_view_fraction"):
                if not 0.0 <= v <= 1.0:
                    bad(f.name, "a probability in [0, 1]")
            if isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
                if v[0] > v[1] or v[0] < 0:
                    bad(f.name, "a range (lo, hi) with 0 <= lo <= hi")
        if self.photo_scale[0] <= 0 or self.scale_change_range[0] <= 0 or self.speed_scale[1] <= 0:
            bad("photo_scale", "positive scales")
        if self.tilt_deg[1] > 75:
            bad("tilt_deg", "tilts of at most 75 degrees")
        if not 1 <= self.jpeg_quality[0] <= self.jpeg_quality[1] <= 100:
            bad("jpeg_quality", "qualities in [1, 100]")
        if self.max_distractors < 0 or self.max_occlusions < 0:
            bad("max_distractors", "non-negative counts")
        if self.out_of_view_frames[0] < 1:
            bad("out_of_view_frames", "at least 1 frame")

    @classmethod
    def clean(cls, **overrides: Any) -> "SynthConfig":
        """No challenges at all: static camera, no distractors, occluders, blur, noise or lighting changes.

        A starting point for tests and for switching on one challenge at a time.
        """
        base = dict(
            camera_motion_probability=0.0,
            camera_shake_px=0.0,
            camera_rotation_probability=0.0,
            scale_change_probability=0.0,
            stop_probability=0.0,
            distractor_probability=0.0,
            occlusion_probability=0.0,
            out_of_view_probability=0.0,
            motion_blur_probability=0.0,
            defocus_probability=0.0,
            noise_probability=0.0,
            jpeg_probability=0.0,
            illumination_probability=0.0,
            cloud_shadow_probability=0.0,
            haze_probability=0.0,
            colour_jitter=0.0,
            perspective_probability=0.0,
        )
        base.update(overrides)
        return cls(**base)


def sequence_seed(seed: int, index: int, split: str = "train") -> int:
    """The 32-bit seed of sequence ``index`` of a dataset drawn with ``seed`` (splits never share seeds)."""
    return split_seed(seed, index, split)


# --------------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------------
def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge replication (sigma in samples)."""
    if sigma <= 0.3 or len(x) < 3:
        return x
    r = int(3 * sigma) + 1
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= k.sum()
    pad = [(r, r)] + [(0, 0)] * (x.ndim - 1)
    xp = np.pad(x, pad, mode="edge")
    if x.ndim == 1:
        return np.convolve(xp, k, mode="valid")
    return np.stack([np.convolve(xp[:, i], k, mode="valid") for i in range(x.shape[1])], axis=1)


def _smooth_noise(rng: np.random.Generator, shape: int | tuple[int, ...], sigma: float) -> np.ndarray:
    """Stationary Gaussian-smoothed noise of unit standard deviation along axis 0 (sigma in samples).

    Drawn longer than needed and cut, so the ends are as random as the middle (edge padding would
    let one end sample dominate a wide kernel and turn the noise into a drift).
    """
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    if sigma <= 0.3:
        return rng.standard_normal(shape)
    r = int(3 * sigma) + 1
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= math.sqrt(float((k**2).sum()))
    raw = rng.standard_normal((shape[0] + 2 * r,) + shape[1:])
    if raw.ndim == 1:
        return np.convolve(raw, k, mode="valid")
    return np.stack([np.convolve(raw[:, i], k, mode="valid") for i in range(raw.shape[1])], axis=1)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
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


def _convex_meets_boxes(poly: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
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


def _line_kernel(dx: float, dy: float, max_length: float = 8.0) -> Optional[np.ndarray]:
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


def _choice(weights: dict[str, float], allowed: Seq[str], rng: np.random.Generator) -> str:
    names = [n for n in allowed if weights.get(n, 0.0) > 0]
    if not names:
        names = [n for n, w in weights.items() if w > 0]
    w = np.array([weights[n] for n in names], np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


# --------------------------------------------------------------------------------------------------
# motion
# --------------------------------------------------------------------------------------------------
def _simulate_path(
    rng: np.random.Generator,
    cls: str,
    n: int,
    fps: float,
    speed_scale: float,
    radius: float,
    start: np.ndarray,
    heading0: float,
    turn_rate: float,
    stop: bool,
    speed: Optional[float] = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground path (n,2) metres, heading (n,), speed (n,) m/s: smooth turns, speed changes, one optional stop.

    The object steers back towards the origin beyond ``radius`` metres, so it stays over the background.
    """
    m = _MOTION[cls]
    dt = 1.0 / fps
    lo, hi = m["speed"]
    v_target = speed if speed is not None else rng.uniform(lo, hi) * speed_scale
    v = v_target * rng.uniform(0.7, 1.0)
    # All randomness drawn up front (fast, and the draw order cannot depend on the path).
    u_speed = rng.random(n)
    new_speed = rng.uniform(lo, hi, n) * speed_scale
    u_turn = rng.random(n)
    turn_ang = np.radians(rng.uniform(m["turn"][0], m["turn"][1], n)) * np.where(rng.random(n) < 0.5, 1.0, -1.0)
    turn_dur = rng.uniform(m["turn_s"][0], m["turn_s"][1], n)
    gauss = rng.standard_normal(n)
    stop_at = int(rng.integers(int(0.2 * n), max(int(0.2 * n) + 1, int(0.8 * n)))) if stop else -1
    stop_len = int(rng.uniform(1.0, 4.0) * fps)
    h = float(heading0)
    px, py = float(start[0]), float(start[1])
    out = np.empty((n, 4))
    wander = math.radians(m["wander"])
    ou = math.sqrt(2 * dt / 1.5) * wander
    accel = m["accel"] * dt
    rolling = m["rolling"]
    omega_noise = 0.0
    turn_left, turn_omega = 0.0, 0.0
    p_change = 0.08 * dt  # speed-change events per second
    p_turn = turn_rate * dt
    r_in, r_span = 0.75 * radius, 0.25 * radius + 1e-9
    for i in range(n):
        if u_speed[i] < p_change:
            v_target = new_speed[i]
        target = 0.0 if 0 <= stop_at <= i < stop_at + stop_len else v_target
        v = max(0.0, v + min(max(target - v, -accel), accel))
        # Ornstein-Uhlenbeck wander of the turn rate, plus discrete turn events.
        omega_noise += -omega_noise * dt / 1.5 + ou * gauss[i]
        if turn_left <= 0 and u_turn[i] < p_turn:
            turn_left, turn_omega = turn_dur[i], turn_ang[i] / turn_dur[i]
        omega = omega_noise
        if turn_left > 0:
            omega += turn_omega
            turn_left -= dt
        dist = math.hypot(px, py)
        if dist > r_in:
            # Steer back towards the origin, harder the further out.
            err = (math.atan2(-py, -px) - h + math.pi) % (2 * math.pi) - math.pi
            omega += min(1.0, (dist - r_in) / r_span) * err * 0.8
        if rolling:
            # Vehicles and boats turn with bounded curvature: not at all when standing still.
            omega *= min(1.0, v / 2.0)
        h += omega * dt
        px += v * dt * math.cos(h)
        py += v * dt * math.sin(h)
        out[i] = (px, py, h, v)
    return out[:, :2].copy(), out[:, 2].copy(), out[:, 3].copy()


def _headings_from_path(p: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    d = np.gradient(p, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    still = np.linalg.norm(d, axis=1) < 1e-3
    h[still] = fallback[still]
    return np.unwrap(h)


# --------------------------------------------------------------------------------------------------
# the plan of one sequence
# --------------------------------------------------------------------------------------------------
@dataclass
class _Actor:
    model: ObjectModel
    pos: np.ndarray  # (T,2) world-image px of the ground point (frames -pre .. n+post)
    heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,) m/s
    phase: Optional[np.ndarray]  # (T,) gait phase of walkers
    texture_offset: tuple[int, int]
    is_target: bool = False


@dataclass
class _Occluder:
    kind: str  # "tree" or "bridge"
    polys: list[np.ndarray]  # world-image px
    colours: list[np.ndarray]
    shadow_offset: np.ndarray  # world-image px
    texture: float
    texture_offset: tuple[int, int]


class _Plan:
    """Everything about one sequence except the pixels; ``render(k)`` makes frame ``k``."""

    def __init__(self, config: SynthConfig, seed: int, frames: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.n = int(frames)
        self.cache_key = (self.seed, self.n, _config_key(config))
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5C0E]))
        cfg = config
        W, H = cfg.width, cfg.height
        self.W, self.H = W, H
        n, fps = self.n, cfg.fps
        self.pre = int(3 * fps)  # history kept for wakes and convoys
        self.post = int(3 * fps)
        T = self.pre + n + self.post
        self.cls = _choice(cfg.class_weights, CLASSES, rng)
        scene = _choice(cfg.scene_weights, _CLASS_SCENES[self.cls], rng)
        self.photo: Optional[Path] = None
        if scene == "photo":
            photos = _aerial_photos(tuple(cfg.background_paths), os.environ.get(bg.OPENCV_DATA_ENV, ""))
            if photos:
                self.photo = photos[int(rng.integers(0, len(photos)))]
            else:  # a fresh machine without photos: procedural ground instead
                others = {k: v for k, v in cfg.scene_weights.items() if k != "photo" and v > 0}
                scene = (
                    _choice(others, _CLASS_SCENES[self.cls], rng)
                    if others
                    else ("water" if self.cls in ("boat", "wakeboarder") else "rural")
                )
        self.scene = scene
        t_lo, t_hi = cfg.tilt_deg
        if scene == "photo":
            t_lo, t_hi = max(t_lo, min(20.0, t_hi)), t_hi
        elif scene != "flat":
            t_hi = min(t_hi, max(t_lo, 35.0))
        self.tilt = math.radians(rng.uniform(t_lo, t_hi))
        sun_az, sun_el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(25, 70))
        self.sun = np.array(
            [math.cos(sun_az) * math.cos(sun_el), math.sin(sun_az) * math.cos(sun_el), math.sin(sun_el)]
        )
        self.shadow_alpha = rng.uniform(0.25, 0.55) if rng.random() < cfg.shadow_probability else 0.0
        self.ambient = rng.uniform(0.45, 0.65)
        self.wakes = rng.random() < cfg.wake_probability

        # target model and size -> ground sampling distance
        self.target_model = make_model(self.cls, rng, cfg.target_rgb)
        lo = cfg.min_target_size
        hi = math.sqrt(cfg.max_target_area * W * H)
        self.size_range = (lo, hi)
        # People are smaller than vehicles at any one altitude: cap their size lower (log-uniform sizes).
        cap = max(lo * 1.6, hi * (0.6 if self.cls in ("person", "wakeboarder") else 1.0))
        s0 = math.exp(rng.uniform(math.log(lo * 1.2), math.log(cap / 1.25)))
        heading0 = rng.uniform(-math.pi, math.pi)
        unit = self._unit_size(self.target_model, heading0)
        self.gsd = s0 / unit  # world px per metre, with the camera starting at zoom 1

        # camera rotation range depends on tilt: an oblique photo cannot be spun around
        self.free_roll = self.tilt < math.radians(12) and scene != "photo"
        self.cam_motion = rng.random() < cfg.camera_motion_probability
        view_half = 0.5 * math.hypot(W, H)
        if scene == "photo":
            img = bg.load_image(self.photo)
            ph, pw = img.shape[:2]
            need = max(W / pw, H / ph) * 1.15
            self.photo_scale = max(rng.uniform(*cfg.photo_scale), need)
            self.photo_flip = (1.0 if rng.random() < 0.5 else -1.0, 1.0)
            self.photo_half_world = (0.5 * pw * self.photo_scale, 0.5 * ph * self.photo_scale)
            half_world = 0.5 * min(pw, ph) * self.photo_scale
            radius_px = max(0.3 * half_world, half_world - 0.5 * min(W, H))
        else:
            # Procedural ground is drawn around wherever the camera goes: only keep paths from wandering far.
            radius_px = rng.uniform(2.0, 4.0) * view_half
        radius_m = radius_px / self.gsd
        speed_scale = rng.uniform(*cfg.speed_scale)
        stop = rng.random() < cfg.stop_probability

        # target path (ground metres) over frames -pre .. n+post
        start = rng.uniform(-0.3, 0.3, 2) * radius_m
        p_m, h_m, v_m = _simulate_path(
            rng,
            "boat" if self.cls == "wakeboarder" else self.cls,
            T,
            fps,
            speed_scale,
            radius_m,
            start,
            heading0,
            cfg.turn_rate,
            stop,
        )
        self.tow: Optional[tuple[np.ndarray, np.ndarray, np.ndarray]] = None
        if self.cls == "wakeboarder":
            # The rider follows the tow boat's track a rope length behind, swinging across the wake.
            rope = rng.uniform(15.0, 22.0)
            lag = np.clip(rope / np.maximum(v_m, 0.5) * fps, 0, self.pre).astype(int)
            idx = np.clip(np.arange(T) - lag, 0, T - 1)
            swing = rng.uniform(2.0, 8.0) * np.sin(
                2 * math.pi * np.arange(T) / (fps * rng.uniform(4, 9)) + rng.uniform(0, 6)
            )
            nrm = np.stack([-np.sin(h_m[idx]), np.cos(h_m[idx])], axis=1)
            rider = p_m[idx] + swing[:, None] * nrm
            rider_h = _headings_from_path(_smooth(rider, 2.0), h_m[idx])
            self.tow = (p_m, h_m, v_m)
            p_m, h_m, v_m = rider, rider_h, v_m[idx]
        gait = self._gait(self.target_model, v_m, fps, rng)
        self.target = _Actor(
            self.target_model,
            self._to_world(p_m),
            h_m,
            v_m,
            gait,
            (int(rng.integers(0, 64)), int(rng.integers(0, 64))),
            is_target=True,
        )
        self.target_ground = p_m

        # distractors
        self.distractors: list[_Actor] = []
        # The target's route, extended straight past both ends so roads do not stop in view.
        step = max(1, int(fps // 3))
        ends = []
        for i, j, sgn in ((0, min(step, T - 1), -1.0), (T - 1, max(T - 1 - step, 0), 1.0)):
            d = p_m[i] - p_m[j]
            nd = float(np.linalg.norm(d))
            d = d / nd if nd > 1e-6 else np.array([math.cos(h_m[i]), math.sin(h_m[i])]) * sgn
            ends.append(p_m[i] + np.outer(np.linspace(150.0, 0.0, 4) if sgn < 0 else np.linspace(0.0, 150.0, 4), d))
        self.routes_m: list[np.ndarray] = [np.vstack([ends[0][:-1], p_m[::step], ends[1][1:]])]
        self.crossing: Optional[tuple[int, np.ndarray, float]] = None
        if self.tow is not None:
            tp, th, tv = self.tow
            boat = make_model("boat", rng)
            self.distractors.append(
                _Actor(boat, self._to_world(tp), th, tv, None, (int(rng.integers(0, 64)), int(rng.integers(0, 64))))
            )
        if rng.random() < cfg.distractor_probability and cfg.max_distractors > 0:
            count = int(rng.integers(1, cfg.max_distractors + 1))
            for _ in range(count):
                self._add_distractor(rng, p_m, h_m, v_m, radius_m, speed_scale)

        # camera path
        self._plan_camera(rng, view_half)

        # roads along the vehicles' routes (procedural ground; now and then painted onto a photo)
        self.lay_roads = self.cls in ("car", "truck", "bus") and (
            scene in ("rural", "urban") or (scene == "photo" and rng.random() < cfg.photo_road_probability)
        )
        self.lanes = int(rng.integers(1, 4))

        # occluders
        self.occluders: list[_Occluder] = []
        if rng.random() < cfg.occlusion_probability and cfg.max_occlusions > 0:
            for _ in range(int(rng.integers(1, cfg.max_occlusions + 1))):
                self._add_occluder(rng, full=rng.random() < cfg.full_occlusion_probability)

        # image formation
        self._plan_image(rng)
        # ground truth and per-frame attributes
        self._ground_truth()

    # ---------------------------------------------------------------------------------------------
    def _to_world(self, p_m: np.ndarray) -> np.ndarray:
        return np.stack([p_m[:, 0] * self.gsd, p_m[:, 1] * self.gsd * math.cos(self.tilt)], axis=1)

    def _unit_size(self, model: ObjectModel, heading: float) -> float:
        v = project_vertices(model.local_vertices(), np.zeros((1, 2)), np.array([heading]), 1.0, self.tilt)[0]
        return float(math.sqrt(max(np.ptp(v[:, 0]) * np.ptp(v[:, 1]), 1e-9)))

    @staticmethod
    def _gait(model: ObjectModel, v: np.ndarray, fps: float, rng: np.random.Generator) -> Optional[np.ndarray]:
        if model.stride == 0.0:
            return None
        # One stride cycle per ~1.4 m walked; the phase advances with distance, so standing still freezes it.
        return rng.uniform(0, 2 * math.pi) + np.cumsum(v / fps) * (2 * math.pi / 1.4)

    def _add_distractor(
        self,
        rng: np.random.Generator,
        p_m: np.ndarray,
        h_m: np.ndarray,
        v_m: np.ndarray,
        radius_m: float,
        speed_scale: float,
    ) -> None:
        cfg = self.config
        n, pre, fps = self.n, self.pre, cfg.fps
        T = len(p_m)
        cls = self.cls if self.cls != "wakeboarder" else ("boat" if rng.random() < 0.6 else "wakeboarder")
        model = (
            lookalike_model(self.target_model, rng, cfg.lookalike_probability)
            if cls == self.cls
            else make_model(cls, rng)
        )
        L = max(model.length, 0.5)
        r = rng.random()
        off = (int(rng.integers(0, 64)), int(rng.integers(0, 64)))
        if r < cfg.crossing_probability:
            # Crossing: a straight path through (or near) the target's position at t_c. All crossers
            # of a sequence share one crossing (a road across the target's), in either direction.
            if self.crossing is None:
                tc = pre + int(rng.integers(int(0.15 * n), max(int(0.15 * n) + 1, int(0.9 * n))))
                ang = h_m[tc] + math.radians(rng.uniform(50, 130)) * (1 if rng.random() < 0.5 else -1)
                self.crossing = (tc, p_m[tc].copy(), ang)
                d = np.array([math.cos(ang), math.sin(ang)])
                self.routes_m.append(p_m[tc] + np.outer(np.linspace(-400, 400, 9), d))
            tc, q0, ang = self.crossing
            lane = _LANE_M * 0.5 if cls in ("car", "truck", "bus") else rng.uniform(-1.0, 1.0)
            if rng.random() < 0.5:
                ang, lane = ang + math.pi, -lane
            q = q0 + lane * np.array([-math.sin(ang), math.cos(ang)])
            mot = _MOTION["boat" if cls == "wakeboarder" else cls]
            speed = rng.uniform(*mot["speed"]) * speed_scale
            delay = rng.uniform(-0.6, 0.6) * fps * max(1.0, L / 4.5)
            t = (np.arange(T) - tc - delay) / fps
            path = q + np.outer(t * speed, [math.cos(ang), math.sin(ang)])
            heading = np.full(T, ang)
            vel = np.full(T, speed)
        elif r < cfg.crossing_probability + (1 - cfg.crossing_probability) * 0.5:
            # Convoy / group: the target's own path, some lengths ahead or behind, maybe in another lane.
            gap = rng.uniform(1.6, 6.0) * L * (1 if rng.random() < 0.5 else -1)
            v_mean = max(float(np.mean(v_m)), 0.3)
            shift = int(np.clip(round(gap / v_mean * fps), -pre + 1, self.post - 1))
            idx = np.clip(np.arange(T) + shift, 0, T - 1)
            if cls in ("person",):
                lateral = rng.uniform(-1.5, 1.5)
            elif cls in ("boat", "wakeboarder"):
                lateral = rng.uniform(-3, 3) * L
            else:
                lateral = _LANE_M * int(rng.integers(-1, 2))
            nrm = np.stack([-np.sin(h_m[idx]), np.cos(h_m[idx])], axis=1)
            path = p_m[idx] + lateral * nrm
            heading = h_m[idx].copy()
            vel = v_m[idx].copy()
            if abs(shift) < 2 and abs(lateral) < 1e-6:  # would sit on the target: move a lane over
                path = path + 1.2 * (model.width + self.target_model.width) * nrm
        elif rng.random() < 0.5:
            # Parked / standing beside the target's route.
            ts = int(rng.integers(0, T))
            side = (
                (1 if rng.random() < 0.5 else -1)
                * rng.uniform(1.0, 2.5)
                * (_LANE_M if cls in ("car", "truck", "bus") else 1.5)
            )
            base = p_m[ts] + side * np.array([-math.sin(h_m[ts]), math.cos(h_m[ts])]) + rng.normal(0, 1.0, 2)
            ang = h_m[ts] + (0 if rng.random() < 0.7 else math.pi) + rng.normal(0, 0.05)
            if cls == "person":
                ang = rng.uniform(-math.pi, math.pi)
            path = np.repeat(base[None], T, axis=0)
            heading = np.full(T, ang)
            vel = np.zeros(T)
        else:
            # Independent wanderer starting somewhere near the target.
            start = p_m[pre] + rng.normal(0, 1, 2) * 6 * L
            path, heading, vel = _simulate_path(
                rng,
                "boat" if cls == "wakeboarder" else cls,
                T,
                fps,
                speed_scale,
                radius_m,
                start,
                rng.uniform(-math.pi, math.pi),
                cfg.turn_rate,
                rng.random() < cfg.stop_probability,
            )
        gait = self._gait(model, vel, fps, rng)
        self.distractors.append(_Actor(model, self._to_world(path), heading, vel, gait, off))

    def _plan_camera(self, rng: np.random.Generator, view_half: float) -> None:
        cfg = self.config
        n, pre, fps, W, H = self.n, self.pre, cfg.fps, self.W, self.H
        p = self.target.pos[pre : pre + n]
        half = np.array([W, H], np.float64) / 2
        # zoom (frame px per world px) = altitude; starts at 1 by construction of gsd
        logz = np.zeros(n)
        if rng.random() < cfg.scale_change_probability and n > 2:
            f = rng.uniform(*cfg.scale_change_range)
            t0 = rng.uniform(0, 0.5) * n
            t1 = t0 + rng.uniform(0.3, 1.0) * (n - t0)
            logz += math.log(f) * _smoothstep((np.arange(n) - t0) / max(t1 - t0, 1))
        if self.cam_motion:
            logz += 0.04 * _smooth_noise(rng, n, fps)  # altitude wobble of a few percent
        # rotation
        roll0 = rng.uniform(-math.pi, math.pi) if self.free_roll else math.radians(rng.uniform(-6, 6))
        theta = np.full(n, roll0)
        if self.cam_motion and rng.random() < cfg.camera_rotation_probability:
            rate = math.radians(cfg.camera_rotation_deg_s) * (1.0 if self.free_roll else 0.3)
            omega = _smooth_noise(rng, n, fps) * rate / fps
            omega += rng.uniform(-1, 1) * rate / fps
            theta = roll0 + np.cumsum(omega)
        # position: the drone follows the target with a lag and lets it wander off-centre
        drift = cfg.camera_drift * half / 1.0
        o0 = rng.uniform(-1, 1, 2) * drift
        if self.cam_motion:
            # A critically damped follow (spring on position, damper on the velocity difference): the
            # view lags behind turns and speed changes but has no steady offset at constant speed,
            # as a pilot or gimbal keeps a fast target in view.
            lag = max(3.0, rng.uniform(*cfg.camera_lag_s) * fps)
            w = 1.0 / lag
            c = np.empty((n, 2))
            c[0] = p[0] - o0
            vt = np.gradient(p, axis=0) if n > 1 else np.zeros((n, 2))
            vc = vt[0].copy()
            for i in range(1, n):
                vc = vc + w * w * (p[i] - o0 - c[i - 1]) + 2 * w * (vt[i] - vc)
                c[i] = c[i - 1] + vc
            wander = _smooth_noise(rng, (n, 2), 2 * fps) * drift * 0.5
            wander -= wander[0]
            c = c + wander
            shake = rng.normal(0, cfg.camera_shake_px, (n, 2))
        else:
            c = np.repeat((p[0] - o0)[None], n, axis=0)
            shake = np.zeros((n, 2))
        # out-of-view excursions: the camera swings away until the target is off the frame
        self.ov_events: list[tuple[int, int]] = []
        if rng.random() < cfg.out_of_view_probability and n >= 20:
            L = int(rng.integers(cfg.out_of_view_frames[0], cfg.out_of_view_frames[1] + 1))
            L = min(L, max(1, n // 3))
            ramp = max(2, int(min(0.4 * fps, L)))
            start = int(rng.integers(max(5, int(0.15 * n)), max(max(5, int(0.15 * n)) + 1, n - L - 2 * ramp)))
            u = rng.normal(0, 1, 2)
            u /= np.linalg.norm(u) + 1e-12
            zoom = np.exp(logz)
            reach = (view_half + 2 * self.size_range[1] + 8) / zoom
            prof = np.zeros(n)
            k = np.arange(n)
            prof = np.clip(np.minimum((k - start) / ramp, (start + 2 * ramp + L - k) / ramp), 0, 1)
            prof = _smoothstep(prof)
            c = c - (u[None] * (reach * prof)[:, None])
            self.ov_events.append((start + ramp, start + ramp + L))
        self.cam_center, self.cam_logz, self.cam_theta, self.cam_shake = c, logz, theta, shake
        self.persp = np.zeros(2)
        if rng.random() < cfg.perspective_probability:
            g = cfg.perspective_strength
            self.persp = rng.uniform(-g, g, 2) / np.array([W, H])
        self._build_homographies()

    def _build_homographies(self) -> None:
        n, W, H = self.n, self.W, self.H
        z = np.exp(self.cam_logz)
        th = self.cam_theta
        c, s = np.cos(th) * z, np.sin(th) * z
        Hs = np.zeros((n, 3, 3))
        Hs[:, 0, 0], Hs[:, 0, 1] = c, -s
        Hs[:, 1, 0], Hs[:, 1, 1] = s, c
        cx, cy = self.cam_center[:, 0].copy(), self.cam_center[:, 1].copy()
        if self.scene == "photo":
            # Keep the view on the photo where it fits: beyond it there is only a mirror image.
            hx, hy = self.photo_half_world
            ax = (W / 2 * np.abs(np.cos(th)) + H / 2 * np.abs(np.sin(th))) / z
            ay = (W / 2 * np.abs(np.sin(th)) + H / 2 * np.abs(np.cos(th))) / z
            cx = np.where(ax < hx, np.clip(cx, -hx + ax, hx - ax), 0.0)
            cy = np.where(ay < hy, np.clip(cy, -hy + ay, hy - ay), 0.0)
        Hs[:, 0, 2] = W / 2 + self.cam_shake[:, 0] - (c * cx - s * cy)
        Hs[:, 1, 2] = H / 2 + self.cam_shake[:, 1] - (s * cx + c * cy)
        Hs[:, 2, 2] = 1.0
        if np.any(self.persp):
            # Keystone about the frame centre: K = T(c) P T(-c), P = [[1,0,0],[0,1,0],[px,py,1]].
            px, py = self.persp
            K = np.array(
                [
                    [1 + px * W / 2, py * W / 2, -(px * W / 2) * W / 2 - (py * W / 2) * H / 2],
                    [px * H / 2, 1 + py * H / 2, -(px * H / 2) * W / 2 - (py * H / 2) * H / 2],
                    [px, py, 1 - px * W / 2 - py * H / 2],
                ]
            )
            Hs = np.einsum("ij,njk->nik", K, Hs)
        self.Hs = Hs

    # ---------------------------------------------------------------------------------------------
    def _actor_vertices(self, a: _Actor, frames: np.ndarray) -> np.ndarray:
        """World-image vertices (len(frames), V, 2) of actor ``a`` at sequence frames ``frames``."""
        idx = frames + self.pre
        local = a.model.local_vertices(None if a.phase is None else a.phase[idx])
        return project_vertices(local, a.pos[idx], a.heading[idx], self.gsd, self.tilt)

    def _frame_boxes(self, a: _Actor) -> tuple[np.ndarray, np.ndarray]:
        """Unclipped frame boxes (n,4) xyxy and frame vertices (n,V,2) of an actor."""
        wv = self._actor_vertices(a, np.arange(self.n))
        fv = _apply_h(self.Hs, wv)
        return np.concatenate([fv.min(axis=1), fv.max(axis=1)], axis=1), fv

    def _enforce_size(self) -> None:
        """Keep the target's box size in [min_target_size, sqrt(max_area)] by adjusting the zoom path."""
        lo, hi = self.size_range
        for _ in range(5):
            xyxy, _ = self._frame_boxes(self.target)
            size = np.sqrt(np.maximum((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1]), 1e-12))
            if np.all(size >= lo) and np.all(size <= hi):
                return
            corr = np.log(np.clip(size, lo * 1.02, hi * 0.98) / size)
            # Full correction where the size is out of range, a smooth blend into the neighbouring frames.
            corr = np.where(corr != 0, corr, _smooth(corr, self.config.fps * 0.5))
            self.cam_logz = self.cam_logz + corr
            self._build_homographies()

    def _add_occluder(self, rng: np.random.Generator, full: bool) -> None:
        """A tree or bridge over the target's path at some frame ``te``, never over the first frames."""
        n = self.n
        if n < 12:
            return
        wv_all = self._actor_vertices(self.target, np.arange(n))
        centres = 0.5 * (wv_all.min(1) + wv_all.max(1))
        half_diags = 0.5 * np.hypot(*(wv_all.max(1) - wv_all.min(1)).T)
        # Candidate frames: far enough along the path that a crown over it cannot reach frames 0..5.
        lo_t, hi_t = max(6, int(0.15 * n)), max(7, int(0.9 * n))
        start = centres[: min(6, n)]
        dist = np.min(np.linalg.norm(centres[lo_t:hi_t, None] - start[None], axis=2), axis=1)
        cand = lo_t + np.flatnonzero(dist > 3.6 * half_diags[lo_t:hi_t] + 2)
        for _ in range(3):
            if len(cand) == 0:
                return
            occ = self._make_occluder(rng, full, int(cand[int(rng.integers(0, len(cand)))]), wv_all)
            first = self._occlusion_of(np.arange(min(6, n)), [occ], distractors=False)[0]
            if not np.any(first > 0):
                self.occluders.append(occ)
                return

    def _make_occluder(self, rng: np.random.Generator, full: bool, te: int, wv_all: np.ndarray) -> "_Occluder":
        pre = self.pre
        wv = wv_all[te]
        centre = 0.5 * (wv.min(0) + wv.max(0))
        ext = wv.max(0) - wv.min(0)
        half_diag = 0.5 * float(np.hypot(*ext))
        land = self.scene != "water"
        kind = "tree" if (land and (self.cls == "person" or rng.random() < 0.6)) else "bridge"
        sx, sy = -self.sun[0] / max(self.sun[2], 0.25), -self.sun[1] / max(self.sun[2], 0.25)
        if kind == "tree":
            # A full-occlusion crown covers the target at te with ~2 frame pixels to spare (the
            # occlusion test also hides a 1.5 px rim, so no anti-aliased fringe can show through).
            margin = 2.0 / float(np.exp(self.cam_logz[te]))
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
                hc = cc + np.array([self.sun[0], self.sun[1] * math.cos(self.tilt)]) * 0.3 * rr
                polys.append(hc + 0.55 * rr * ring)
                colours.append(np.minimum(base * 1.35, 255))
            height_m = rng.uniform(5, 12)
            texture = rng.uniform(14, 22)
        else:
            hd = self.target.heading[te + pre] + math.radians(90 + rng.uniform(-30, 30))
            L_px = float(np.max(ext))
            margin = 2.0 / float(np.exp(self.cam_logz[te]))
            width = L_px * (rng.uniform(1.4, 3.0) if full else rng.uniform(0.3, 0.7)) + 2 * margin
            length = 6 * math.hypot(self.W, self.H) / math.exp(self.cam_logz.min())
            d = np.array([math.cos(hd), math.sin(hd) * math.cos(self.tilt)])
            d /= np.linalg.norm(d)
            nrm = np.array([-d[1], d[0]])
            shift = (
                0.0 if full else (0.5 * width + 0.5 * L_px * rng.uniform(0.0, 0.8)) * (1 if rng.random() < 0.5 else -1)
            )
            cc = centre + shift * nrm
            deck = np.array(
                [
                    cc - d * length / 2 - nrm * width / 2,
                    cc + d * length / 2 - nrm * width / 2,
                    cc + d * length / 2 + nrm * width / 2,
                    cc - d * length / 2 + nrm * width / 2,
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
        shadow = np.array([sx, sy * math.cos(self.tilt)]) * height_m * self.gsd
        return _Occluder(kind, polys, colours, shadow, texture, (int(rng.integers(0, 64)), int(rng.integers(0, 64))))

    # ---------------------------------------------------------------------------------------------
    def _part_hulls(self, verts: np.ndarray, model: ObjectModel) -> list[np.ndarray]:
        hulls = []
        for a, b in model.part_ranges:
            pts = verts[a:b].astype(np.float32)
            hulls.append(cv2.convexHull(pts).reshape(-1, 2).astype(np.float64))
        return hulls

    def _occlusion_of(
        self, frames: np.ndarray, occluders: list[_Occluder], distractors: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(occluded fraction, fully hidden) of the target at ``frames``, by raster in world-image px."""
        frac = np.zeros(len(frames))
        full = np.zeros(len(frames), bool)
        if len(frames) == 0:
            return frac, full
        tv = self._actor_vertices(self.target, frames)
        t_lo, t_hi = tv.min(axis=1), tv.max(axis=1)
        dv = [self._actor_vertices(d, frames) for d in self.distractors] if distractors else []
        z = np.exp(self.cam_logz[frames])
        # Only frames where some occluder polygon or later-drawn distractor's box meets the target's box.
        hit = np.zeros(len(frames), bool)
        occ_hits = [[_convex_meets_boxes(p, t_lo, t_hi) for p in o.polys] for o in occluders]
        for oh in occ_hits:
            for h in oh:
                hit |= h
        ty = self.target.pos[frames + self.pre, 1]
        for d, v in zip(self.distractors if distractors else [], dv):
            above = d.pos[frames + self.pre, 1] > ty
            hit |= above & np.all(v.min(1) <= t_hi, axis=1) & np.all(v.max(1) >= t_lo, axis=1)
        for i in np.flatnonzero(hit):
            k = frames[i]
            layers: list[np.ndarray] = []
            for o, oh in zip(occluders, occ_hits):
                layers += [p for p, h in zip(o.polys, oh) if h[i]]
            ty = self.target.pos[k + self.pre, 1]
            for d, v in zip(self.distractors if distractors else [], dv):
                if d.pos[k + self.pre, 1] <= ty:
                    continue  # drawn before the target
                if np.all(v[i].min(0) <= t_hi[i]) and np.all(v[i].max(0) >= t_lo[i]):
                    layers += self._part_hulls(v[i], d.model)
            if not layers:
                continue
            size = float(max(t_hi[i] - t_lo[i]))
            cell = max(size / 24.0, 1e-3)
            dil = max(1, int(math.ceil(1.5 / (z[i] * cell))))  # ~1.5 frame px must be hidden too
            origin = t_lo[i] - (dil + 1) * cell
            gw = int(math.ceil((t_hi[i][0] - t_lo[i][0]) / cell)) + 2 * dil + 3
            gh = int(math.ceil((t_hi[i][1] - t_lo[i][1]) / cell)) + 2 * dil + 3
            tmask = np.zeros((gh, gw), np.uint8)
            omask = np.zeros((gh, gw), np.uint8)

            def raster(m: np.ndarray, polys: list[np.ndarray]) -> None:
                pts = [np.round(((p - origin) / cell - 0.5) * 16).astype(np.int32) for p in polys]
                for q in pts:  # one call each: a multi-polygon fillPoly is even-odd (overlaps become holes)
                    cv2.fillPoly(m, [q], 1, cv2.LINE_8, shift=4)

            raster(tmask, self._part_hulls(tv[i], self.target.model))
            raster(omask, layers)
            area = int(tmask.sum())
            if area == 0:
                continue
            frac[i] = float((tmask & omask).sum()) / area
            grown = cv2.dilate(tmask, np.ones((2 * dil + 1, 2 * dil + 1), np.uint8))
            full[i] = bool(np.all(omask[grown > 0]))
        return frac, full

    def _ground_truth(self) -> None:
        self._enforce_size()
        n, W, H = self.n, self.W, self.H
        xyxy, fv = self._frame_boxes(self.target)
        full_area = np.maximum((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1]), 1e-12)
        boxes = np.full((n, 4), np.nan)
        truncation = np.zeros(n)
        out_of_view = np.zeros(n, bool)
        for k in range(n):
            x0, y0, x1, y1 = xyxy[k]
            if x0 >= 0 and y0 >= 0 and x1 <= W and y1 <= H:
                boxes[k] = (x0, y0, x1 - x0, y1 - y0)
                continue
            if x1 <= 0 or y1 <= 0 or x0 >= W or y0 >= H:
                out_of_view[k] = True
                truncation[k] = 1.0
                continue
            # Exact clipped box: the union of each convex part hull clipped to the frame.
            lo_pt, hi_pt = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
            for hull in self._part_hulls(fv[k], self.target.model):
                c = clip_convex_polygon(hull, 0.0, 0.0, float(W), float(H))
                if len(c):
                    lo_pt, hi_pt = np.minimum(lo_pt, c.min(0)), np.maximum(hi_pt, c.max(0))
            if not np.all(np.isfinite(lo_pt)):
                out_of_view[k] = True
                truncation[k] = 1.0
                continue
            lo_pt, hi_pt = np.maximum(lo_pt, 0.0), np.minimum(hi_pt, (W, H))  # rounding of the clip
            w, h = hi_pt - lo_pt
            truncation[k] = 1.0 - (w * h) / full_area[k]
            # A sliver (less than min_in_view_fraction of the box) at the border counts as out of view.
            if w <= 0.0 or h <= 0.0 or 1.0 - truncation[k] < self.config.min_in_view_fraction:
                out_of_view[k] = True
                continue
            boxes[k] = (lo_pt[0], lo_pt[1], w, h)
        frac, full = self._occlusion_of(np.arange(n), self.occluders)
        frac[out_of_view] = 0.0
        full &= ~out_of_view
        self.boxes = boxes
        self.visible = ~out_of_view & ~full
        self.occlusion = frac
        self.full_occlusion = full
        self.out_of_view = out_of_view
        self.truncation = truncation
        # distractor boxes in view, near-distractor counts
        counts = np.zeros(n, int)
        near = np.zeros(n, int)
        self.actor_frame_boxes = [xyxy]
        t_c = 0.5 * (xyxy[:, :2] + xyxy[:, 2:])
        t_s = np.sqrt(full_area)
        per_actor = []
        for d in self.distractors:
            dxy, _ = self._frame_boxes(d)
            self.actor_frame_boxes.append(dxy)
            inside = (dxy[:, 2] > 0) & (dxy[:, 3] > 0) & (dxy[:, 0] < W) & (dxy[:, 1] < H)
            counts += inside
            dist = np.linalg.norm(0.5 * (dxy[:, :2] + dxy[:, 2:]) - t_c, axis=1)
            near += inside & (dist < 3 * t_s)
            c = np.clip(dxy, 0, [W, H, W, H])
            per_actor.append((inside, np.stack([c[:, 0], c[:, 1], c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]], 1)))
        self.distractor_boxes = [
            np.array([b[k] for ins, b in per_actor if ins[k]], np.float64).reshape(-1, 4) for k in range(n)
        ]
        self.distractor_count = counts
        self.near_distractors = near

    # ---------------------------------------------------------------------------------------------
    def _plan_image(self, rng: np.random.Generator) -> None:
        cfg, n, fps = self.config, self.n, self.config.fps
        self.exposure = rng.uniform(*cfg.motion_blur_exposure) if rng.random() < cfg.motion_blur_probability else 0.0
        self.defocus = rng.uniform(*cfg.defocus_sigma) if rng.random() < cfg.defocus_probability else 0.0
        self.noise_sigma = rng.uniform(*cfg.noise_sigma) if rng.random() < cfg.noise_probability else 0.0
        self.jpeg = (
            int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
            if rng.random() < cfg.jpeg_probability
            else 0
        )
        gain = np.ones(n)
        self.iv_event = False
        if rng.random() < cfg.illumination_probability and n > 2:
            self.iv_event = True
            s = cfg.illumination_strength
            for _ in range(int(rng.integers(1, 3))):
                amp = rng.uniform(0.4, 1.0) * s * (1 if rng.random() < 0.5 else -1)
                t0 = rng.uniform(0, 0.8) * n
                dur = rng.uniform(0.1, 4.0) * fps  # short ones are clouds over the sun, long ones dusk
                gain *= 1 + amp * _smoothstep((np.arange(n) - t0) / max(dur, 1))
            gain *= 1 + 0.05 * s * _smooth_noise(rng, n, fps)
        exposure = rng.uniform(1 - 1.5 * cfg.colour_jitter, 1 + 1.5 * cfg.colour_jitter)  # camera auto-exposure offset
        lim = cfg.illumination_strength
        self.gain = np.clip(gain * exposure, 1 - 1.3 * lim - 0.1, 1 + 1.3 * lim + 0.1)
        self.white = 1 + rng.normal(0, cfg.colour_jitter, 3) if cfg.colour_jitter > 0 else np.ones(3)
        self.haze = rng.uniform(*cfg.haze_strength) if rng.random() < cfg.haze_probability else 0.0
        self.haze_rgb = np.array([200.0, 210.0, 220.0]) * rng.uniform(0.85, 1.1)
        self.gamma = rng.uniform(0.85, 1.15) if cfg.colour_jitter > 0 else 1.0
        self.clouds = None
        if rng.random() < cfg.cloud_shadow_probability:
            size = max(self.W, self.H) * rng.uniform(0.6, 1.5)
            wind = rng.normal(0, 1, 2)
            wind *= rng.uniform(0.3, 2.0) / (np.linalg.norm(wind) + 1e-12)
            tex = bg.fractal_noise(48, 48, rng, 16.0, octaves=3)
            self.clouds = (size, wind, rng.uniform(0.15, 0.45), tex, rng.uniform(-0.3, 0.5))

    # ---------------------------------------------------------------------------------------------
    # background source
    def background(self) -> tuple[np.ndarray, np.ndarray]:
        """(source image, 3x3 source->world-image transform), built once per sequence and cached."""
        key = self.cache_key
        with _bg_lock:
            hit = _bg_cache.get(key)
            if hit is not None:
                _bg_cache.move_to_end(key)
                return hit
        made = self._make_background()
        with _bg_lock:
            _bg_cache[key] = made
            while len(_bg_cache) > _bg_cache_size():
                _bg_cache.popitem(last=False)
        return made

    def _view_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        corners = np.array([[0, 0], [self.W, 0], [self.W, self.H], [0, self.H]], np.float64)
        inv = np.linalg.inv(self.Hs)
        w = _apply_h(inv, np.repeat(corners[None], self.n, axis=0)).reshape(-1, 2)
        return w.min(0), w.max(0)

    def _make_background(self) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xB6]))
        # Roads follow the vehicles; water scenes keep land away from every boat's track.
        routes_w = [self._to_world(r) for r in self.routes_m] if self.lay_roads or self.scene == "water" else []
        if self.scene == "photo":
            img = bg.load_image(self.photo)
            ph, pw = img.shape[:2]
            s = self.photo_scale
            fx, fy = self.photo_flip
            # world = s * F * (p - centre)
            B = np.array([[s * fx, 0, -s * fx * pw / 2], [0, s * fy, -s * fy * ph / 2], [0, 0, 1.0]])
            if self.lay_roads and routes_w:
                canvas = img.astype(np.float32)
                Binv = np.linalg.inv(B)
                routes_p = [_apply_h(Binv, r) for r in routes_w[:1]]  # the target's own road only
                bg.draw_roads(canvas, routes_p, self.gsd / s, rng, lanes=self.lanes, opacity=rng.uniform(0.55, 0.85))
                img = np.clip(canvas, 0, 255).astype(np.uint8)
            return img, B
        lo, hi = self._view_bounds()
        margin = 0.05 * (hi - lo) + 8
        lo, hi = lo - margin, hi + margin
        extent = hi - lo
        # Canvas resolution: world px per canvas px, capped so a scene costs tens of milliseconds.
        zmax = float(np.exp(self.cam_logz.max()))
        res = min(1.0, 0.75 * zmax) if self.scene != "flat" else 0.0
        budget = 450_000
        if res > 0 and extent[0] * extent[1] * res * res > budget:
            res = math.sqrt(budget / (extent[0] * extent[1]))
        if self.scene == "flat":
            cw = ch = 8
            res = cw / max(extent)
        else:
            cw, ch = max(8, int(math.ceil(extent[0] * res))), max(8, int(math.ceil(extent[1] * res)))
        to_canvas = np.array([[res, 0, -res * lo[0]], [0, res, -res * lo[1]], [0, 0, 1.0]])
        routes_c = [_apply_h(to_canvas, r) for r in routes_w]
        # Procedural ground is drawn in ground (un-foreshortened) pixels, then squashed by cos(tilt).
        ct = math.cos(self.tilt)
        gh = max(8, int(round(ch / ct)))
        routes_g = [np.stack([r[:, 0], r[:, 1] / ct], 1) for r in routes_c]
        sun_g = self.sun
        flat = self.config.flat_rgb
        img = bg.procedural_scene(
            self.scene, cw, gh, rng, gsd=self.gsd * res, routes=routes_g, sun=sun_g, flat_rgb=flat
        )
        if gh != ch:
            img = cv2.resize(img, (cw, ch), interpolation=cv2.INTER_AREA)
        return img, np.linalg.inv(to_canvas)

    # ---------------------------------------------------------------------------------------------
    # rendering
    def render(self, k: int) -> np.ndarray:
        if not 0 <= k < self.n:
            raise IndexError(f"frame {k} out of range ({self.n} frames)")
        W, H = self.W, self.H
        Hk = self.Hs[k]
        src, B = self.background()
        M = Hk @ B
        affine = abs(M[2, 0]) < 1e-12 and abs(M[2, 1]) < 1e-12
        if affine:
            frame = cv2.warpAffine(
                src, M[:2] / M[2, 2], (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
            )
        else:
            frame = cv2.warpPerspective(src, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        frng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xF0, k]))
        noise = bg.noise_field(H + 64, W + 64)
        # wakes first: they lie on the water under every boat
        actors = [self.target] + self.distractors
        boxes = self.actor_frame_boxes
        margin = 0.5 * max(W, H)
        in_view = [
            i
            for i, b in enumerate(boxes)
            if b[k, 2] > -margin and b[k, 3] > -margin and b[k, 0] < W + margin and b[k, 1] < H + margin
        ]
        for i in in_view:
            if self.wakes and actors[i].model.cls in ("boat", "wakeboarder"):
                self._draw_wake(frame, actors[i], k)
        order = sorted(in_view, key=lambda i: actors[i].pos[k + self.pre, 1])
        for i in order:
            self._draw_actor(frame, actors[i], k, boxes[i][k])
        for o in self.occluders:
            self._draw_occluder(frame, o, k)
        # camera blur: the background's image velocity at the frame centre
        if self.exposure > 0 or self.defocus > 0:
            kern = None
            if self.exposure > 0:
                v = self._image_velocity(np.array([[W / 2, H / 2]]), k, world=False)[0]
                kern = _line_kernel(*(v * self.exposure))
            if kern is not None:
                frame = cv2.filter2D(frame, -1, kern, borderType=cv2.BORDER_REFLECT_101)
            if self.defocus > 0:
                frame = cv2.GaussianBlur(frame, (0, 0), self.defocus)
        frame = self._tone(frame, k)
        if self.noise_sigma > 0:
            oy, ox = int(frng.integers(0, 64)), int(frng.integers(0, 64))
            win = noise[oy : oy + H, ox : ox + W]
            sigma = self.noise_sigma * frng.uniform(0.9, 1.1)
            frame = cv2.addWeighted(frame, 1.0, win, sigma / 32.0, 0.0, dtype=cv2.CV_8U)
        if self.jpeg:
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg])
            if ok:
                frame = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return frame

    def _image_velocity(self, pts: np.ndarray, k: int, world: bool) -> np.ndarray:
        """Frame-pixel displacement per frame of points fixed in the world (given in frame or world px)."""
        k0, k1 = max(0, k - 1), min(self.n - 1, k + 1)
        if k1 == k0:
            return np.zeros_like(pts)
        wp = pts if world else _apply_h(np.linalg.inv(self.Hs[k]), pts)
        return (_apply_h(self.Hs[k1], wp) - _apply_h(self.Hs[k0], wp)) / (k1 - k0)

    def _draw_actor(self, frame: np.ndarray, a: _Actor, k: int, box: np.ndarray) -> None:
        idx = k + self.pre
        model = a.model
        Hk = self.Hs[k]
        # Skip objects whose body and shadow (at most a few heights long) are all off the frame.
        reach = 2 + (3.0 * model.height * self.gsd * float(np.exp(self.cam_logz[k])) if self.shadow_alpha > 0 else 0.0)
        if box[2] < -reach or box[3] < -reach or box[0] > self.W + reach or box[1] > self.H + reach:
            return
        local = model.local_vertices(None if a.phase is None else a.phase[idx])
        wv = project_vertices(local, a.pos[idx : idx + 1], a.heading[idx : idx + 1], self.gsd, self.tilt)[0]
        fv = _apply_h(Hk, wv)
        h = float(a.heading[idx])
        vis = np.flatnonzero(visible_faces(model, h, self.tilt))
        flat = getattr(model, "flat", False)
        c, s = math.cos(h), math.sin(h)
        polys = [fv[model.faces[i][0]] for i in vis]
        colours = (model.face_rgb if flat else shade_colours(model, h, self.sun, self.ambient))[vis]
        shadows: list[np.ndarray] = []
        if self.shadow_alpha > 0 and not flat:
            sdx, sdy = -self.sun[0] / max(self.sun[2], 0.25), -self.sun[1] / max(self.sun[2], 0.25)
            lx, ly, lz = local[..., 0], local[..., 1], local[..., 2]
            gx = c * lx - s * ly + lz * sdx
            gy = s * lx + c * ly + lz * sdy
            sw = np.stack([a.pos[idx, 0] + self.gsd * gx, a.pos[idx, 1] + self.gsd * gy * math.cos(self.tilt)], 1)
            sf = _apply_h(Hk, sw)
            for lo_i, hi_i in model.part_ranges:
                shadows.append(cv2.convexHull(sf[lo_i:hi_i].astype(np.float32)).reshape(-1, 2).astype(np.float64))
        kern = None
        if self.exposure > 0:
            # Object blur: its own motion relative to the ground under it (the camera part is global).
            k0, k1 = max(0, k - 1), min(self.n - 1, k + 1)
            if k1 > k0:
                p0 = _apply_h(Hk, a.pos[k0 + self.pre][None])[0]
                p1 = _apply_h(Hk, a.pos[k1 + self.pre][None])[0]
                v = (p1 - p0) / (k1 - k0)
                kern = _line_kernel(*(v * self.exposure))
        hulls = [
            cv2.convexHull(fv[lo_i:hi_i].astype(np.float32)).reshape(-1, 2).astype(np.float64)
            for lo_i, hi_i in model.part_ranges
        ]
        ox, oy = a.texture_offset
        # Paint, dirt and reflections vary over a few pixels; per-pixel noise would look like sandpaper.
        tex = bg.smooth_noise_field(self.H + 64, self.W + 64, 1.0)[oy:, ox:]
        render_layer(frame, polys, colours, shadows, self.shadow_alpha, kern, model.texture, tex, silhouette=hulls)

    def _draw_wake(self, frame: np.ndarray, a: _Actor, k: int) -> None:
        """Foam trail behind a boat (or a rider's spray) from its own recent track, plus the Kelvin arms."""
        idx = k + self.pre
        fps = self.config.fps
        rider = a.model.cls == "wakeboarder"
        life = (1.2 if rider else 2.5) * fps
        hist = int(min(self.pre + k, life))
        if hist < 4 or a.speed[idx] < 1.0:
            return
        steps = np.arange(idx, idx - hist - 1, -2)  # newest first
        head = np.stack([np.cos(a.heading[steps]), np.sin(a.heading[steps])], 1)
        nrm = np.stack([-head[:, 1], head[:, 0]], 1)
        ct = math.cos(self.tilt)
        back = (0.1 if rider else 0.45) * a.model.length
        to_img = np.array([1.0, ct]) * self.gsd
        stern = a.pos[steps] - back * head * to_img
        age = (idx - steps) / life
        beam = 0.5 if rider else a.model.width
        half = 0.5 * beam * (0.6 + 1.6 * age)
        left = stern + (half[:, None] * nrm) * to_img
        right = stern - (half[:, None] * nrm) * to_img
        Hk = self.Hs[k]
        lf, rf = _apply_h(Hk, left), _apply_h(Hk, right)
        arms_f = []
        if not rider:
            spread = np.cumsum(np.r_[0.0, np.diff(age)] * life / fps * a.speed[steps]) * math.tan(math.radians(19.5))
            spread = np.maximum(spread, half)
            arms_f = [_apply_h(Hk, stern + sgn * (spread[:, None] * nrm) * to_img) for sgn in (1, -1)]
        allp = np.vstack([lf, rf] + arms_f)
        W, H = self.W, self.H
        x0, y0 = np.floor(allp.min(0)).astype(int) - 2
        x1, y1 = np.ceil(allp.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        off = np.array([x0, y0], np.float64)
        fx = lambda p: np.round((p - off - 0.5) * 16).astype(np.int32)  # noqa: E731
        strength = 0.55 if rider else 0.8
        lq, rq = fx(lf), fx(rf)
        for i in range(len(steps) - 2, -1, -1):  # oldest first, so fresher foam lies on top
            level = int(255 * strength * (1 - age[i]) ** 2)
            if level <= 0:
                continue
            quad = np.array([lq[i], lq[i + 1], rq[i + 1], rq[i]])
            cv2.fillConvexPoly(mask, quad, level, cv2.LINE_AA, shift=4)
        for arm in arms_f:
            q = fx(arm)
            for g0 in range(0, len(q) - 1, 4):
                level = int(255 * 0.4 * (1 - age[g0]) ** 1.5)
                if level > 0:
                    cv2.polylines(mask, [q[g0 : g0 + 5]], False, level, 1, cv2.LINE_AA, shift=4)
        alpha = mask.astype(np.float32) * np.float32(1.0 / 255.0)
        ox, oy = a.texture_offset
        foam_noise = bg.smooth_noise_field(self.H + 64, self.W + 64)
        nz = foam_noise[oy : oy + mask.shape[0], ox : ox + mask.shape[1], 0]
        if nz.shape == alpha.shape:
            alpha *= np.clip(0.7 + nz.astype(np.float32) / 48.0, 0.15, 1.0)  # foam breaks up into streaks
        roi = frame[y0:y1, x0:x1].astype(np.float32)
        foam = np.array([236, 240, 242], np.float32)
        roi += (foam - roi) * alpha[..., None]
        frame[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)

    def _draw_occluder(self, frame: np.ndarray, o: _Occluder, k: int) -> None:
        Hk = self.Hs[k]
        polys = [_apply_h(Hk, p) for p in o.polys]
        allp = np.vstack(polys)
        if (
            allp[:, 0].max() < -40
            or allp[:, 1].max() < -40
            or allp[:, 0].min() > self.W + 40
            or allp[:, 1].min() > self.H + 40
        ):
            return
        shadows = []
        if self.shadow_alpha > 0:
            shadows = [_apply_h(Hk, p + o.shadow_offset) for p in (o.polys[:1] if o.kind == "bridge" else o.polys)]
        ox, oy = o.texture_offset
        # Leaf clumps and concrete stains are blotchy, not pixel noise: a low-passed field.
        blotches = bg.smooth_noise_field(self.H + 64, self.W + 64, 1.5)
        render_layer(frame, polys, o.colours, shadows, self.shadow_alpha, None, o.texture, blotches[oy:, ox:])

    def _tone(self, frame: np.ndarray, k: int) -> np.ndarray:
        g = float(self.gain[k])
        if g == 1.0 and self.haze == 0 and np.all(self.white == 1.0) and self.gamma == 1.0 and self.clouds is None:
            return frame
        if self.clouds is not None:
            size, wind, strength, tex, bias = self.clouds
            gh, gw = max(2, self.H // 8), max(2, self.W // 8)
            ys, xs = np.mgrid[0:gh, 0:gw].astype(np.float64)
            pts = np.stack([(xs + 0.5) * self.W / gw, (ys + 0.5) * self.H / gh], -1).reshape(-1, 2)
            wp = _apply_h(np.linalg.inv(self.Hs[k]), pts) - wind * k
            u = (wp / size * tex.shape[0]) % tex.shape[0]
            mx, my = u[:, 0].astype(np.float32).reshape(gh, gw), u[:, 1].astype(np.float32).reshape(gh, gw)
            c = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            shade = 1.0 - strength * _smoothstep((c + bias) * 2.0)
            gmap = cv2.resize(shade.astype(np.float32), (self.W, self.H), interpolation=cv2.INTER_LINEAR)
            gm = np.clip(gmap * 128.0, 0, 255).astype(np.uint8)
            frame = cv2.multiply(frame, cv2.merge([gm, gm, gm]), scale=1.0 / 128.0)
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = np.empty((256, 1, 3), np.uint8)
        for ch in range(3):
            y = np.power(x, self.gamma) * g * self.white[ch]
            y = y * (1 - self.haze) + self.haze * self.haze_rgb[ch] / 255.0
            lut[:, 0, ch] = np.clip(y * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return cv2.LUT(frame, lut)

    # ---------------------------------------------------------------------------------------------
    def attributes(self) -> dict[str, Any]:
        """Sequence-level attribute flags (UAV123/VisDrone names) and metadata."""
        n = self.n
        b = self.boxes
        ok = np.isfinite(b).all(1)
        area = b[:, 2] * b[:, 3]
        first = np.flatnonzero(ok)[0] if ok.any() else 0
        ratio = area[ok] / max(area[first], 1e-9)
        aspect = (b[:, 2] / np.maximum(b[:, 3], 1e-9))[ok]
        aspect_ratio = aspect / max(aspect[0], 1e-9) if len(aspect) else np.ones(1)
        centres = b[:, :2] + b[:, 2:] / 2
        motion = np.linalg.norm(np.diff(centres, axis=0), axis=1) if n > 1 else np.zeros(1)
        motion = motion[np.isfinite(motion)]
        # Camera motion as seen in the image: how far the frame corners' ground points travel.
        corners = np.array([[0, 0], [self.W, 0], [self.W, self.H], [0, self.H]], np.float64)
        ground = _apply_h(np.linalg.inv(self.Hs[0]), corners)
        seen = _apply_h(self.Hs, np.repeat(ground[None], n, axis=0))
        cam_shift = float(np.max(np.linalg.norm(seen - corners[None], axis=2)))
        heading = self.target.heading[self.pre : self.pre + n]
        flags = {
            "CM": bool(self.cam_motion and cam_shift > 0.02 * math.hypot(self.W, self.H)),
            "SV": bool(len(ratio) and (ratio.max() > 2.0 or ratio.min() < 0.5)),
            "ARC": bool(len(aspect_ratio) and (aspect_ratio.max() > 2.0 or aspect_ratio.min() < 0.5)),
            "LR": bool(np.any(area[ok] < 400)),
            "SO": bool(ok.any() and np.median(area[ok]) < 900),
            "FM": bool(len(motion) and motion.max() > 20),
            "POC": bool(np.any((self.occlusion > 0.1) & ~self.full_occlusion)),
            "FOC": bool(np.any(self.full_occlusion)),
            "LO": bool(np.any(self.occlusion >= 0.5)),
            "OV": bool(np.any(self.out_of_view)),
            "SOB": bool(np.any(self.near_distractors > 0)),
            "IV": bool(self.iv_event or self.clouds is not None),
            "OB": bool(self.exposure > 0 or self.defocus > 0.6),
            "VC": bool(np.ptp(heading) > math.radians(60) or np.ptp(self.cam_theta) > math.radians(30)),
            "BC": bool(self.scene in ("photo", "urban") or np.any(self.distractor_count > 2)),
            "LT": bool(n > 1000),
        }
        meta = {
            "seed": self.seed,
            "class": self.cls,
            "scene": self.scene,
            "photo": self.photo.name if self.photo else None,
            "tilt_deg": round(math.degrees(self.tilt), 2),
            "gsd_px_per_m": round(self.gsd, 4),
            "distractors": len(self.distractors),
            "occluders": [o.kind for o in self.occluders],
            "noise_sigma": round(self.noise_sigma, 3),
            "jpeg_quality": self.jpeg,
            "motion_blur_exposure": round(self.exposure, 3),
        }
        return {**flags, **meta}


@lru_cache(maxsize=16)
def _aerial_photos(extra: tuple[str, ...], opencv_env: str) -> list[Path]:
    """The photo list, listed once per process (``opencv_env`` keys the cache on $COMET_OPENCV_DATA)."""
    return bg.aerial_photo_paths(extra)


_bg_cache: "OrderedDict[tuple, tuple[np.ndarray, np.ndarray]]" = OrderedDict()
_bg_lock = threading.Lock()


def _bg_cache_size() -> int:
    try:
        return max(1, int(os.environ.get("COMET_SYNTH_CACHE", "8")))
    except ValueError:
        return 8


def _config_key(config: SynthConfig) -> str:
    return json.dumps(to_dict(config), sort_keys=True)


# --------------------------------------------------------------------------------------------------
# dataset API
# --------------------------------------------------------------------------------------------------
def _as_config(config: Any) -> SynthConfig:
    """``None`` -> defaults; a mapping (e.g. a TOML table of training options) -> checked SynthConfig."""
    return as_config(config, SynthConfig, "synthetic.config")


def make_sequence(
    config: Optional[SynthConfig] = None, seed: int = 0, frames: Optional[int] = None, name: Optional[str] = None
) -> Sequence:
    """One lazily rendered sequence, fully determined by ``(config, seed)`` (and its length).

    ``frames`` overrides ``config.frames``. Planning costs a few milliseconds; frame ``k`` is rendered
    on demand by ``seq.frame(k)``. ``seq.extra["render"]`` is the same renderer (index -> RGB).
    """
    cfg = _as_config(config)
    n = cfg.frames if frames is None else int(frames)
    if n < 1:
        raise ValueError(f"frames: expected at least 1, got {frames}")
    if n != cfg.frames:
        # The length shapes the whole plan (event times, stops), so it is part of the description.
        cfg = dataclasses.replace(cfg, frames=n)
    plan = _Plan(cfg, int(seed), n)
    attrs = plan.attributes()
    fa = {
        "occlusion": plan.occlusion.astype(np.float32),
        "full_occlusion": plan.full_occlusion.copy(),
        "out_of_view": plan.out_of_view.copy(),
        "truncation": plan.truncation.astype(np.float32),
        "distractors": plan.distractor_count.astype(np.int32),
        "near_distractors": plan.near_distractors.astype(np.int32),
    }
    extra = {
        "class": plan.cls,
        "fps": cfg.fps,
        "seed": int(seed),
        "distractors": plan.distractor_boxes,
        "boxes_exact": plan.boxes.copy(),
        "render": plan.render,
        "generated": True,
    }
    return Sequence(
        name=name or f"synth_{int(seed):010d}",
        frames=[],
        boxes=plan.boxes,
        visible=plan.visible,
        dataset="synthetic",
        attributes=attrs,
        frame_attributes=fa,
        extra=extra,
        loader=plan.render,
        num_frames=n,
    )


def load(
    root: str | Path | None = None,
    split: Optional[str] = None,
    sequences: Optional[Seq[str]] = None,
    num_sequences: int = 100,
    seed: int = 0,
    frames: Optional[int] = None,
    config: Optional[SynthConfig] = None,
) -> list[Sequence]:
    """``num_sequences`` generated sequences (dataset ``"synthetic"``), lazily rendered.

    ``root`` is None, or a TOML file of :class:`SynthConfig` fields (used when ``config`` is None).
    ``split`` (``train``/``val``/``test``, default ``train``) selects disjoint seed streams; sequence
    ``i`` has seed ``sequence_seed(seed, i, split)`` and name ``synth_<split>_<seed>_<i>``.
    ``sequences`` keeps only those names. ``frames`` overrides ``config.frames``.
    """
    config, split = check_load_arguments(
        root, split, num_sequences, config, SynthConfig, what="synthetic data is generated",
        root_hint=" (to read sequences written by 'comet-tracker synth', use the 'folder' dataset)",
    )
    cfg = _as_config(config)
    return named_sequences(
        "synth", "synthetic", split, seed, num_sequences, sequences,
        lambda i, name: make_sequence(cfg, sequence_seed(seed, i, split), frames, name=name),
    )


def _json_ready(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [_json_ready(x) for x in v.tolist()]
    if isinstance(v, (np.bool_,)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return None if not math.isfinite(float(v)) else round(float(v), 4)
    if isinstance(v, (list, tuple)):
        return [_json_ready(x) for x in v]
    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    return v


def write_folder_dataset(
    out_dir: str | Path,
    num_sequences: int,
    seed: int = 0,
    frames: Optional[int] = None,
    config: Optional[SynthConfig] = None,
    jpeg_quality: int = 95,
    progress: bool = False,
) -> list[Path]:
    """Render sequences into the ``folder`` dataset layout; returns the sequence folders.

    Each ``<out>/<name>/`` gets ``img/000001.jpg ...``, ``groundtruth.txt`` (``x,y,w,h`` with two
    decimals; ``nan,nan,nan,nan`` where the target is not visible, i.e. out of view or fully
    occluded), ``attributes.json`` (attribute flags, class, scene, seed and the resolved config: what
    the folder reader exposes as ``Sequence.attributes``) and ``frame_attributes.json`` (per-frame
    occlusion, out-of-view, truncation, distractor counts and boxes, visibility, and the exact boxes
    including fully occluded frames).
    """
    cfg = _as_config(config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seqs = load(None, num_sequences=num_sequences, seed=seed, frames=frames, config=cfg)
    written = []
    it = seqs
    if progress:
        try:
            from tqdm import tqdm

            it = tqdm(seqs, desc="synth", unit="seq")
        except ImportError:  # pragma: no cover
            pass
    for s in it:
        d = out / s.name
        (d / "img").mkdir(parents=True, exist_ok=True)
        for k in range(len(s)):
            rgb = s.frame(k)
            path = d / "img" / f"{k + 1:06d}.jpg"
            if not cv2.imwrite(
                str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
            ):
                raise OSError(f"could not write frame {path}")
        rows = []
        for box, vis in zip(s.boxes, s.visible):
            rows.append("nan,nan,nan,nan" if not vis else ",".join(f"{v:.2f}" for v in box))
        (d / "groundtruth.txt").write_text("\n".join(rows) + "\n")
        # attributes.json: flat flags and metadata, exactly what the folder reader puts in
        # Sequence.attributes; frame_attributes.json: per-frame truth too bulky for that.
        meta = {
            **s.attributes,
            "generator": "comet_tracker.data.synthetic",
            "frames": len(s),
            "config": to_dict(dataclasses.replace(cfg, frames=len(s))),
        }
        (d / "attributes.json").write_text(json.dumps(_json_ready(meta), indent=1) + "\n")
        per_frame = {
            **{k: v for k, v in s.frame_attributes.items()},
            "visible": s.visible,
            "boxes_exact": s.extra["boxes_exact"],
            "distractor_boxes": s.extra["distractors"],
        }
        (d / "frame_attributes.json").write_text(json.dumps(_json_ready(per_frame)) + "\n")
        written.append(d)
    return written


def run_synth(
    output: str | Path,
    sequences: int = 10,
    frames: Optional[int] = None,
    seed: int = 0,
    config: Optional[SynthConfig | str | Path] = None,
    labels: Optional[dict[str, str]] = None,
) -> list[Path]:
    """``comet-tracker synth``: write ``sequences`` generated sequences into ``output`` (the ``folder``
    layout, :func:`write_folder_dataset`, with a progress bar) and print what was written.

    ``config``: a :class:`SynthConfig` or a TOML file of its fields (default: ``SynthConfig()``);
    ``frames`` overrides its ``frames``. ``labels`` names the arguments in messages (the CLI: its flags).
    Returns the sequence folders.
    """
    name_of = dict(labels or {})
    if isinstance(config, SynthConfig):
        cfg = config
    else:
        cfg = load_config(SynthConfig, config) if config else SynthConfig()
    if sequences < 1:
        raise ValueError(f"{name_of.get('sequences', 'sequences')}: expected at least 1, got {sequences}")
    if frames is not None and frames < 1:
        raise ValueError(f"{name_of.get('frames', 'frames')}: expected at least 1, got {frames}")
    dirs = write_folder_dataset(output, sequences, seed, frames, cfg, progress=True)
    n = frames or cfg.frames
    print(f"wrote {len(dirs)} sequences x {n} frames ({cfg.width}x{cfg.height}) to {output}")
    return dirs
