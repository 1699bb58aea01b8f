"""The plan of one generated sequence: everything but the pixels, drawn from ``(SynthConfig, seed)``.

:class:`SequencePlan` draws, in a fixed order from one generator, the scene (class, background, tilt,
sun), the target (model, size, ground path), its distractors, the drone camera path, roads, occluders
and the image formation (blur, noise, JPEG, illumination, haze, clouds); it then fits the zoom path so
that the target's box stays in the configured size range. Each step is a method named for what it
draws, called from ``__init__`` in stream order: reordering the steps, or the draws inside one, changes
every sequence. Coordinate frames are those of :mod:`comet_tracker.data.synthetic`.

The ground truth and per-frame attributes computed from a plan are :mod:`.synth_labels`; the frames
:mod:`.synth_render`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Sequence as Seq

import numpy as np

from ..config import to_dict
from . import backgrounds as bg
from .synth_labels import occlusion_of
from .synth_motion import LANE_M, MOTION, headings_from_path, simulate_path, smooth, smooth_noise, smoothstep
from .synth_objects import CLASSES, ObjectModel, lookalike_model, make_model, project_vertices
from .synth_occluders import Occluder, bridge, tree
from .synth_raster import apply_homography

if TYPE_CHECKING:  # pragma: no cover
    from .synthetic import SynthConfig

__all__ = ["SequencePlan", "Actor", "CLASS_SCENES"]

# Which scenes suit which class (a boat needs water, a bus a road).
CLASS_SCENES = {
    "car": ("photo", "rural", "urban", "flat"),
    "truck": ("photo", "rural", "urban", "flat"),
    "bus": ("photo", "urban", "rural", "flat"),
    "person": ("photo", "park", "urban", "flat"),
    "boat": ("water", "flat"),
    "wakeboarder": ("water", "flat"),
}
_VEHICLES = ("car", "truck", "bus")


@dataclass
class Actor:
    """The target or a distractor: a model and its per-frame pose over frames ``-pre .. n + post``."""

    model: ObjectModel
    pos: np.ndarray  # (T,2) world-image px of the ground point (frames -pre .. n+post)
    heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,) m/s
    phase: Optional[np.ndarray]  # (T,) gait phase of walkers
    texture_offset: tuple[int, int]
    is_target: bool = False


def _choice(weights: dict[str, float], allowed: Seq[str], rng: np.random.Generator) -> str:
    names = [n for n in allowed if weights.get(n, 0.0) > 0]
    if not names:
        names = [n for n, w in weights.items() if w > 0]
    w = np.array([weights[n] for n in names], np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _texture_offset(rng: np.random.Generator) -> tuple[int, int]:
    return (int(rng.integers(0, 64)), int(rng.integers(0, 64)))


@lru_cache(maxsize=16)
def _aerial_photos(extra: tuple[str, ...], opencv_env: str) -> list[Path]:
    """The photo list, listed once per process (``opencv_env`` keys the cache on $COMET_OPENCV_DATA)."""
    return bg.aerial_photo_paths(extra)


def config_key(config: "SynthConfig") -> str:
    """The config as canonical JSON: with the seed and length, the key of a sequence's cached background."""
    return json.dumps(to_dict(config), sort_keys=True)


class SequencePlan:
    """Everything about one sequence except the pixels (module docstring); world-image pixel units."""

    def __init__(self, config: "SynthConfig", seed: int, frames: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.n = int(frames)
        self.cache_key = (self.seed, self.n, config_key(config))
        self.W, self.H = config.width, config.height
        self.pre = int(3 * config.fps)  # history kept for wakes and convoys
        self.post = int(3 * config.fps)
        self.view_half = 0.5 * math.hypot(self.W, self.H)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5C0E]))
        self._choose_scene(rng)
        self._choose_view_and_light(rng)
        heading0 = self._choose_target_and_scale(rng)
        self._choose_ground_extent(rng)
        self._plan_target_path(rng, heading0)
        self._plan_distractors(rng)
        self._plan_camera(rng)
        self._plan_roads(rng)
        self._plan_occluders(rng)
        self._plan_optics(rng)
        self._plan_lighting(rng)
        self._fit_target_size()

    # ---------------------------------------------------------------------------------------------
    # scene
    def _choose_scene(self, rng: np.random.Generator) -> None:
        """The target's class, and a scene that suits it (a photo when one is installed)."""
        cfg = self.config
        self.cls = _choice(cfg.class_weights, CLASSES, rng)
        scene = _choice(cfg.scene_weights, CLASS_SCENES[self.cls], rng)
        self.photo: Optional[Path] = None
        if scene == "photo":
            photos = _aerial_photos(tuple(cfg.background_paths), os.environ.get(bg.OPENCV_DATA_ENV, ""))
            if photos:
                self.photo = photos[int(rng.integers(0, len(photos)))]
            else:  # a fresh machine without photos: procedural ground instead
                others = {k: v for k, v in cfg.scene_weights.items() if k != "photo" and v > 0}
                scene = (
                    _choice(others, CLASS_SCENES[self.cls], rng)
                    if others
                    else ("water" if self.cls in ("boat", "wakeboarder") else "rural")
                )
        self.scene = scene

    def _choose_view_and_light(self, rng: np.random.Generator) -> None:
        """Camera tilt (photos are oblique, procedural ground mostly near nadir), sun, shadows, wakes."""
        cfg = self.config
        t_lo, t_hi = cfg.tilt_deg
        if self.scene == "photo":
            t_lo, t_hi = max(t_lo, min(20.0, t_hi)), t_hi
        elif self.scene != "flat":
            t_hi = min(t_hi, max(t_lo, 35.0))
        self.tilt = math.radians(rng.uniform(t_lo, t_hi))
        sun_az, sun_el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(25, 70))
        self.sun = np.array(
            [math.cos(sun_az) * math.cos(sun_el), math.sin(sun_az) * math.cos(sun_el), math.sin(sun_el)]
        )
        self.shadow_alpha = rng.uniform(0.25, 0.55) if rng.random() < cfg.shadow_probability else 0.0
        self.ambient = rng.uniform(0.45, 0.65)
        self.wakes = rng.random() < cfg.wake_probability

    def _choose_target_and_scale(self, rng: np.random.Generator) -> float:
        """The target's model and starting size, which set the ground sampling distance; its first heading."""
        cfg = self.config
        self.target_model = make_model(self.cls, rng, cfg.target_rgb)
        lo = cfg.min_target_size
        hi = math.sqrt(cfg.max_target_area * self.W * self.H)
        self.size_range = (lo, hi)
        # People are smaller than vehicles at any one altitude: cap their size lower (log-uniform sizes).
        cap = max(lo * 1.6, hi * (0.6 if self.cls in ("person", "wakeboarder") else 1.0))
        s0 = math.exp(rng.uniform(math.log(lo * 1.2), math.log(cap / 1.25)))
        heading0 = rng.uniform(-math.pi, math.pi)
        unit = self.unit_size(self.target_model, heading0)
        self.gsd = s0 / unit  # world px per metre, with the camera starting at zoom 1
        return heading0

    def _choose_ground_extent(self, rng: np.random.Generator) -> None:
        """Whether the camera moves, and how far paths may roam: the photo's extent, or a few views."""
        cfg = self.config
        W, H = self.W, self.H
        # camera rotation range depends on tilt: an oblique photo cannot be spun around
        self.free_roll = self.tilt < math.radians(12) and self.scene != "photo"
        self.cam_motion = rng.random() < cfg.camera_motion_probability
        if self.scene == "photo":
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
            radius_px = rng.uniform(2.0, 4.0) * self.view_half
        self.radius_m = radius_px / self.gsd

    # ---------------------------------------------------------------------------------------------
    # target
    def _plan_target_path(self, rng: np.random.Generator, heading0: float) -> None:
        """The target's ground path over frames ``-pre .. n + post`` (a rider: behind its tow boat)."""
        cfg = self.config
        T = self.pre + self.n + self.post
        self.speed_scale = rng.uniform(*cfg.speed_scale)
        stop = rng.random() < cfg.stop_probability
        start = rng.uniform(-0.3, 0.3, 2) * self.radius_m
        cls = "boat" if self.cls == "wakeboarder" else self.cls
        p_m, h_m, v_m = simulate_path(
            rng, cls, T, cfg.fps, self.speed_scale, self.radius_m, start, heading0, cfg.turn_rate, stop
        )
        self.tow: Optional[tuple[np.ndarray, np.ndarray, np.ndarray]] = None
        if self.cls == "wakeboarder":
            self.tow = (p_m, h_m, v_m)
            p_m, h_m, v_m = self._tow_rider(rng, p_m, h_m, v_m)
        gait = self._gait(self.target_model, v_m, cfg.fps, rng)
        self.target = Actor(
            self.target_model, self.to_world(p_m), h_m, v_m, gait, _texture_offset(rng), is_target=True
        )
        self.target_ground = p_m

    def _tow_rider(
        self, rng: np.random.Generator, p_m: np.ndarray, h_m: np.ndarray, v_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rider follows the tow boat's track a rope length behind, swinging across the wake."""
        fps = self.config.fps
        T = len(p_m)
        rope = rng.uniform(15.0, 22.0)
        lag = np.clip(rope / np.maximum(v_m, 0.5) * fps, 0, self.pre).astype(int)
        idx = np.clip(np.arange(T) - lag, 0, T - 1)
        swing = rng.uniform(2.0, 8.0) * np.sin(
            2 * math.pi * np.arange(T) / (fps * rng.uniform(4, 9)) + rng.uniform(0, 6)
        )
        nrm = np.stack([-np.sin(h_m[idx]), np.cos(h_m[idx])], axis=1)
        rider = p_m[idx] + swing[:, None] * nrm
        rider_h = headings_from_path(smooth(rider, 2.0), h_m[idx])
        return rider, rider_h, v_m[idx]

    # ---------------------------------------------------------------------------------------------
    # distractors
    def _plan_distractors(self, rng: np.random.Generator) -> None:
        """The target's route (for roads), the tow boat, and look-alikes along, across and beside it."""
        cfg = self.config
        self.distractors: list[Actor] = []
        self.routes_m: list[np.ndarray] = [self._target_route()]
        self.crossing: Optional[tuple[int, np.ndarray, float]] = None
        if self.tow is not None:
            tp, th, tv = self.tow
            boat = make_model("boat", rng)
            self.distractors.append(Actor(boat, self.to_world(tp), th, tv, None, _texture_offset(rng)))
        if rng.random() < cfg.distractor_probability and cfg.max_distractors > 0:
            count = int(rng.integers(1, cfg.max_distractors + 1))
            for _ in range(count):
                self._add_distractor(rng)

    def _target_route(self) -> np.ndarray:
        """The target's route, extended straight past both ends so roads do not stop in view."""
        p_m, h_m = self.target_ground, self.target.heading
        T = len(p_m)
        step = max(1, int(self.config.fps // 3))
        ends = []
        for i, j, sgn in ((0, min(step, T - 1), -1.0), (T - 1, max(T - 1 - step, 0), 1.0)):
            d = p_m[i] - p_m[j]
            nd = float(np.linalg.norm(d))
            d = d / nd if nd > 1e-6 else np.array([math.cos(h_m[i]), math.sin(h_m[i])]) * sgn
            ends.append(p_m[i] + np.outer(np.linspace(150.0, 0.0, 4) if sgn < 0 else np.linspace(0.0, 150.0, 4), d))
        return np.vstack([ends[0][:-1], p_m[::step], ends[1][1:]])

    def _add_distractor(self, rng: np.random.Generator) -> None:
        """One distractor: a crosser, a convoy member, a parked look-alike or an independent wanderer."""
        cfg = self.config
        cls = self.cls if self.cls != "wakeboarder" else ("boat" if rng.random() < 0.6 else "wakeboarder")
        model = (
            lookalike_model(self.target_model, rng, cfg.lookalike_probability)
            if cls == self.cls
            else make_model(cls, rng)
        )
        L = max(model.length, 0.5)
        r = rng.random()
        off = _texture_offset(rng)
        cp = cfg.crossing_probability
        if r < cp:
            path, heading, vel = self._crossing_path(rng, cls, L)
        elif r < cp + (1 - cp) * 0.5:
            path, heading, vel = self._convoy_path(rng, cls, model, L)
        elif rng.random() < 0.5:
            path, heading, vel = self._parked_path(rng, cls)
        else:
            path, heading, vel = self._wanderer_path(rng, cls, L)
        gait = self._gait(model, vel, cfg.fps, rng)
        self.distractors.append(Actor(model, self.to_world(path), heading, vel, gait, off))

    def _crossing_path(
        self, rng: np.random.Generator, cls: str, L: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A straight path through (or near) the target's position at t_c. All crossers of a sequence
        share one crossing (a road across the target's), in either direction."""
        n, pre, fps = self.n, self.pre, self.config.fps
        p_m, h_m = self.target_ground, self.target.heading
        T = len(p_m)
        if self.crossing is None:
            tc = pre + int(rng.integers(int(0.15 * n), max(int(0.15 * n) + 1, int(0.9 * n))))
            ang = h_m[tc] + math.radians(rng.uniform(50, 130)) * (1 if rng.random() < 0.5 else -1)
            self.crossing = (tc, p_m[tc].copy(), ang)
            d = np.array([math.cos(ang), math.sin(ang)])
            self.routes_m.append(p_m[tc] + np.outer(np.linspace(-400, 400, 9), d))
        tc, q0, ang = self.crossing
        lane = LANE_M * 0.5 if cls in _VEHICLES else rng.uniform(-1.0, 1.0)
        if rng.random() < 0.5:
            ang, lane = ang + math.pi, -lane
        q = q0 + lane * np.array([-math.sin(ang), math.cos(ang)])
        mot = MOTION["boat" if cls == "wakeboarder" else cls]
        speed = rng.uniform(*mot["speed"]) * self.speed_scale
        delay = rng.uniform(-0.6, 0.6) * fps * max(1.0, L / 4.5)
        t = (np.arange(T) - tc - delay) / fps
        path = q + np.outer(t * speed, [math.cos(ang), math.sin(ang)])
        return path, np.full(T, ang), np.full(T, speed)

    def _convoy_path(
        self, rng: np.random.Generator, cls: str, model: ObjectModel, L: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Convoy / group: the target's own path, some lengths ahead or behind, maybe in another lane."""
        p_m, h_m, v_m = self.target_ground, self.target.heading, self.target.speed
        T = len(p_m)
        gap = rng.uniform(1.6, 6.0) * L * (1 if rng.random() < 0.5 else -1)
        v_mean = max(float(np.mean(v_m)), 0.3)
        shift = int(np.clip(round(gap / v_mean * self.config.fps), -self.pre + 1, self.post - 1))
        idx = np.clip(np.arange(T) + shift, 0, T - 1)
        if cls in ("person",):
            lateral = rng.uniform(-1.5, 1.5)
        elif cls in ("boat", "wakeboarder"):
            lateral = rng.uniform(-3, 3) * L
        else:
            lateral = LANE_M * int(rng.integers(-1, 2))
        nrm = np.stack([-np.sin(h_m[idx]), np.cos(h_m[idx])], axis=1)
        path = p_m[idx] + lateral * nrm
        if abs(shift) < 2 and abs(lateral) < 1e-6:  # would sit on the target: move a lane over
            path = path + 1.2 * (model.width + self.target_model.width) * nrm
        return path, h_m[idx].copy(), v_m[idx].copy()

    def _parked_path(self, rng: np.random.Generator, cls: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Parked / standing beside the target's route."""
        p_m, h_m = self.target_ground, self.target.heading
        T = len(p_m)
        ts = int(rng.integers(0, T))
        side = (1 if rng.random() < 0.5 else -1) * rng.uniform(1.0, 2.5) * (LANE_M if cls in _VEHICLES else 1.5)
        base = p_m[ts] + side * np.array([-math.sin(h_m[ts]), math.cos(h_m[ts])]) + rng.normal(0, 1.0, 2)
        ang = h_m[ts] + (0 if rng.random() < 0.7 else math.pi) + rng.normal(0, 0.05)
        if cls == "person":
            ang = rng.uniform(-math.pi, math.pi)
        return np.repeat(base[None], T, axis=0), np.full(T, ang), np.zeros(T)

    def _wanderer_path(
        self, rng: np.random.Generator, cls: str, L: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Independent wanderer starting somewhere near the target."""
        cfg = self.config
        p_m = self.target_ground
        start = p_m[self.pre] + rng.normal(0, 1, 2) * 6 * L
        return simulate_path(
            rng,
            "boat" if cls == "wakeboarder" else cls,
            len(p_m),
            cfg.fps,
            self.speed_scale,
            self.radius_m,
            start,
            rng.uniform(-math.pi, math.pi),
            cfg.turn_rate,
            rng.random() < cfg.stop_probability,
        )

    # ---------------------------------------------------------------------------------------------
    # camera
    def _plan_camera(self, rng: np.random.Generator) -> None:
        """The drone's path: altitude (zoom), roll, a lagging follow of the target, out-of-view swings."""
        cfg = self.config
        n, pre = self.n, self.pre
        p = self.target.pos[pre : pre + n]
        half = np.array([self.W, self.H], np.float64) / 2
        logz = self._plan_zoom(rng)
        theta = self._plan_roll(rng)
        # position: the drone follows the target with a lag and lets it wander off-centre
        drift = cfg.camera_drift * half
        o0 = rng.uniform(-1, 1, 2) * drift
        if self.cam_motion:
            c, shake = self._plan_follow(rng, p, o0, drift)
        else:
            c = np.repeat((p[0] - o0)[None], n, axis=0)
            shake = np.zeros((n, 2))
        c = self._plan_out_of_view(rng, c, logz)
        self.cam_center, self.cam_logz, self.cam_theta, self.cam_shake = c, logz, theta, shake
        self.persp = np.zeros(2)
        if rng.random() < cfg.perspective_probability:
            g = cfg.perspective_strength
            self.persp = rng.uniform(-g, g, 2) / np.array([self.W, self.H])
        self._build_homographies()

    def _plan_zoom(self, rng: np.random.Generator) -> np.ndarray:
        """Log zoom (frame px per world px, i.e. altitude) per frame; 0 at the start by construction of gsd."""
        cfg, n = self.config, self.n
        logz = np.zeros(n)
        if rng.random() < cfg.scale_change_probability and n > 2:
            f = rng.uniform(*cfg.scale_change_range)
            t0 = rng.uniform(0, 0.5) * n
            t1 = t0 + rng.uniform(0.3, 1.0) * (n - t0)
            logz += math.log(f) * smoothstep((np.arange(n) - t0) / max(t1 - t0, 1))
        if self.cam_motion:
            logz += 0.04 * smooth_noise(rng, n, cfg.fps)  # altitude wobble of a few percent
        return logz

    def _plan_roll(self, rng: np.random.Generator) -> np.ndarray:
        """Camera roll per frame: any start near nadir, a few degrees off level otherwise; maybe turning."""
        cfg, n, fps = self.config, self.n, self.config.fps
        roll0 = rng.uniform(-math.pi, math.pi) if self.free_roll else math.radians(rng.uniform(-6, 6))
        theta = np.full(n, roll0)
        if self.cam_motion and rng.random() < cfg.camera_rotation_probability:
            rate = math.radians(cfg.camera_rotation_deg_s) * (1.0 if self.free_roll else 0.3)
            omega = smooth_noise(rng, n, fps) * rate / fps
            omega += rng.uniform(-1, 1) * rate / fps
            theta = roll0 + np.cumsum(omega)
        return theta

    def _plan_follow(
        self, rng: np.random.Generator, p: np.ndarray, o0: np.ndarray, drift: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """View centres (n,2) following the target's image positions ``p``, and the per-frame shake.

        A critically damped follow (spring on position, damper on the velocity difference): the view
        lags behind turns and speed changes but has no steady offset at constant speed, as a pilot or
        gimbal keeps a fast target in view.
        """
        cfg, n, fps = self.config, self.n, self.config.fps
        lag = max(3.0, rng.uniform(*cfg.camera_lag_s) * fps)
        w = 1.0 / lag
        c = np.empty((n, 2))
        c[0] = p[0] - o0
        vt = np.gradient(p, axis=0) if n > 1 else np.zeros((n, 2))
        vc = vt[0].copy()
        for i in range(1, n):
            vc = vc + w * w * (p[i] - o0 - c[i - 1]) + 2 * w * (vt[i] - vc)
            c[i] = c[i - 1] + vc
        wander = smooth_noise(rng, (n, 2), 2 * fps) * drift * 0.5
        wander -= wander[0]
        c = c + wander
        shake = rng.normal(0, cfg.camera_shake_px, (n, 2))
        return c, shake

    def _plan_out_of_view(self, rng: np.random.Generator, c: np.ndarray, logz: np.ndarray) -> np.ndarray:
        """Maybe one excursion: the camera swings away until the target is off the frame, and back."""
        cfg, n, fps = self.config, self.n, self.config.fps
        self.ov_events: list[tuple[int, int]] = []
        if rng.random() < cfg.out_of_view_probability and n >= 20:
            L = int(rng.integers(cfg.out_of_view_frames[0], cfg.out_of_view_frames[1] + 1))
            L = min(L, max(1, n // 3))
            ramp = max(2, int(min(0.4 * fps, L)))
            start = int(rng.integers(max(5, int(0.15 * n)), max(max(5, int(0.15 * n)) + 1, n - L - 2 * ramp)))
            u = rng.normal(0, 1, 2)
            u /= np.linalg.norm(u) + 1e-12
            zoom = np.exp(logz)
            reach = (self.view_half + 2 * self.size_range[1] + 8) / zoom
            k = np.arange(n)
            prof = np.clip(np.minimum((k - start) / ramp, (start + 2 * ramp + L - k) / ramp), 0, 1)
            prof = smoothstep(prof)
            c = c - (u[None] * (reach * prof)[:, None])
            self.ov_events.append((start + ramp, start + ramp + L))
        return c

    def _build_homographies(self) -> None:
        """``Hs`` (n,3,3): world-image px -> frame px per frame, from the camera path."""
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

    def _fit_target_size(self) -> None:
        """Keep the target's box size in [min_target_size, sqrt(max_area)] by adjusting the zoom path."""
        lo, hi = self.size_range
        for _ in range(5):
            xyxy, _ = self.frame_boxes(self.target)
            size = np.sqrt(np.maximum((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1]), 1e-12))
            if np.all(size >= lo) and np.all(size <= hi):
                return
            corr = np.log(np.clip(size, lo * 1.02, hi * 0.98) / size)
            # Full correction where the size is out of range, a smooth blend into the neighbouring frames.
            corr = np.where(corr != 0, corr, smooth(corr, self.config.fps * 0.5))
            self.cam_logz = self.cam_logz + corr
            self._build_homographies()

    # ---------------------------------------------------------------------------------------------
    # roads and occluders
    def _plan_roads(self, rng: np.random.Generator) -> None:
        """Roads along the vehicles' routes (procedural ground; now and then painted onto a photo)."""
        self.lay_roads = self.cls in _VEHICLES and (
            self.scene in ("rural", "urban")
            or (self.scene == "photo" and rng.random() < self.config.photo_road_probability)
        )
        self.lanes = int(rng.integers(1, 4))

    def _plan_occluders(self, rng: np.random.Generator) -> None:
        cfg = self.config
        self.occluders: list[Occluder] = []
        if rng.random() < cfg.occlusion_probability and cfg.max_occlusions > 0:
            for _ in range(int(rng.integers(1, cfg.max_occlusions + 1))):
                self._add_occluder(rng, full=rng.random() < cfg.full_occlusion_probability)

    def _add_occluder(self, rng: np.random.Generator, full: bool) -> None:
        """A tree or bridge over the target's path at some frame ``te``, never over the first frames."""
        n = self.n
        if n < 12:
            return
        wv_all = self.actor_vertices(self.target, np.arange(n))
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
            first = occlusion_of(self, np.arange(min(6, n)), [occ], distractors=False)[0]
            if not np.any(first > 0):
                self.occluders.append(occ)
                return

    def _make_occluder(self, rng: np.random.Generator, full: bool, te: int, wv_all: np.ndarray) -> Occluder:
        """A tree (on land; always for people) or a bridge over the target at frame ``te``."""
        wv = wv_all[te]
        land = self.scene != "water"
        kind = "tree" if (land and (self.cls == "person" or rng.random() < 0.6)) else "bridge"
        # ~2 frame pixels to spare around a full occlusion, in world-image pixels at that frame's zoom
        margin = 2.0 / float(np.exp(self.cam_logz[te]))
        if kind == "tree":
            return tree(rng, wv, margin, full, self.sun, self.tilt, self.gsd)
        heading = self.target.heading[te + self.pre]
        span = 6 * math.hypot(self.W, self.H) / math.exp(self.cam_logz.min())
        return bridge(rng, wv, margin, full, heading, span, self.sun, self.tilt, self.gsd)

    # ---------------------------------------------------------------------------------------------
    # image formation
    def _plan_optics(self, rng: np.random.Generator) -> None:
        """Motion-blur exposure, defocus, sensor noise and JPEG quality (0 = off)."""
        cfg = self.config
        self.exposure = rng.uniform(*cfg.motion_blur_exposure) if rng.random() < cfg.motion_blur_probability else 0.0
        self.defocus = rng.uniform(*cfg.defocus_sigma) if rng.random() < cfg.defocus_probability else 0.0
        self.noise_sigma = rng.uniform(*cfg.noise_sigma) if rng.random() < cfg.noise_probability else 0.0
        self.jpeg = (
            int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
            if rng.random() < cfg.jpeg_probability
            else 0
        )

    def _plan_lighting(self, rng: np.random.Generator) -> None:
        """Per-frame gain (illumination events, auto-exposure), white balance, haze, gamma, cloud shadows."""
        cfg, n, fps = self.config, self.n, self.config.fps
        gain = np.ones(n)
        self.iv_event = False
        if rng.random() < cfg.illumination_probability and n > 2:
            self.iv_event = True
            s = cfg.illumination_strength
            for _ in range(int(rng.integers(1, 3))):
                amp = rng.uniform(0.4, 1.0) * s * (1 if rng.random() < 0.5 else -1)
                t0 = rng.uniform(0, 0.8) * n
                dur = rng.uniform(0.1, 4.0) * fps  # short ones are clouds over the sun, long ones dusk
                gain *= 1 + amp * smoothstep((np.arange(n) - t0) / max(dur, 1))
            gain *= 1 + 0.05 * s * smooth_noise(rng, n, fps)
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
    # geometry
    def to_world(self, p_m: np.ndarray) -> np.ndarray:
        """Ground metres (N,2) -> world-image px (foreshortened by the tilt)."""
        return np.stack([p_m[:, 0] * self.gsd, p_m[:, 1] * self.gsd * math.cos(self.tilt)], axis=1)

    def unit_size(self, model: ObjectModel, heading: float) -> float:
        """Box size (sqrt of area) of ``model`` at ``heading`` per unit gsd, at this plan's tilt."""
        v = project_vertices(model.local_vertices(), np.zeros((1, 2)), np.array([heading]), 1.0, self.tilt)[0]
        return float(math.sqrt(max(np.ptp(v[:, 0]) * np.ptp(v[:, 1]), 1e-9)))

    @staticmethod
    def _gait(model: ObjectModel, v: np.ndarray, fps: float, rng: np.random.Generator) -> Optional[np.ndarray]:
        if model.stride == 0.0:
            return None
        # One stride cycle per ~1.4 m walked; the phase advances with distance, so standing still freezes it.
        return rng.uniform(0, 2 * math.pi) + np.cumsum(v / fps) * (2 * math.pi / 1.4)

    def actor_vertices(self, a: Actor, frames: np.ndarray) -> np.ndarray:
        """World-image vertices (len(frames), V, 2) of actor ``a`` at sequence frames ``frames``."""
        idx = frames + self.pre
        local = a.model.local_vertices(None if a.phase is None else a.phase[idx])
        return project_vertices(local, a.pos[idx], a.heading[idx], self.gsd, self.tilt)

    def frame_boxes(self, a: Actor) -> tuple[np.ndarray, np.ndarray]:
        """Unclipped frame boxes (n,4) xyxy and frame vertices (n,V,2) of an actor."""
        wv = self.actor_vertices(a, np.arange(self.n))
        fv = apply_homography(self.Hs, wv)
        return np.concatenate([fv.min(axis=1), fv.max(axis=1)], axis=1), fv
