"""Training pairs from real photos and video frames by known random affine warps (dataset ``"warp"``).

Each generated "sequence" takes one real image (opencv-doc photos and clip frames, scikit-image's
sample photos, the caller's own images; procedural aerial ground with drawn vehicles, people and
boats where none exist), picks a small *textured* target box in it (the highest local gradient
energy among random candidates, 6-80 px by default), and renders ``frames`` views of it through a
smooth random path of affine warps (translation, rotation, scale, shear), plus blur, noise,
brightness/contrast drift and JPEG artefacts. The warp is known exactly, so the ground truth is
exact by construction: the axis-aligned box of the warped target outline, clipped to the frame.

Two modes:

* ``warp``: the whole image is warped, the target moves with it (camera motion over a still scene);
* ``paste``: the target patch (with a rectangular or elliptical matte) is pasted over a different
  image, or elsewhere in its own image (the original then stays as a perfect look-alike), and moves
  along its own path while the background moves along another; look-alike copies of the patch
  (colour-jittered, rescaled, rotated) move nearby as distractors.

``extra["warps"]`` holds the (N,2,3) source-to-frame affine of the target per frame and
``extra["source_box"]`` the target box in the source image, so anyone can check or reuse them.
Frames are rendered lazily and reproducibly from ``(WarpPairConfig, seed)``.

On-disk layout: none. The data is generated in memory, so there is no ``ROOT/`` tree to read; the
``root`` argument of :func:`load` is None or a TOML file of :class:`WarpPairConfig` fields.

This module holds the config, the plan of a sequence (every random draw, in a fixed order) with its
rendering, and the dataset API; the source images are found in :mod:`.warp_sources` and the affine
warps, paths and boxes are computed in :mod:`.warp_geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence as Seq

import cv2
import numpy as np

from ..config import ConfigError
from . import backgrounds as bg
from .generated import as_config, check_load_arguments, named_sequences, split_seed
from .sequence import Sequence
from .synth_raster import clip_convex_polygon
from .warp_geometry import affine, box_of_shape, fit_view, random_walk, random_walk_2d
from .warp_sources import PROCEDURAL_POOL, WarpSource, box_sums, image_sources, read_source, texture_integrals

__all__ = ["WarpPairConfig", "load", "make_sequence", "image_sources", "SOURCE_KINDS"]

SOURCE_KINDS = ("opencv_photos", "opencv_videos", "skimage", "extra")


@dataclass(frozen=True)
class WarpPairConfig:
    """Every knob of the warp-pair generator; a sequence is a pure function of ``(config, seed)``."""

    frames: int = 20  # >= 20 passes ATOM's sequence filter; any two frames make a pair
    width: int = 0  # output size; 0 = output_scale x the source size (longest side capped at max_side)
    height: int = 0
    output_scale: float = 0.6  # a view smaller than the source leaves room to move without borders
    max_side: int = 800
    sources: tuple[str, ...] = ("opencv_photos", "opencv_videos", "skimage")
    extra_paths: tuple[str, ...] = ()  # more images or folders (used when "extra" is in sources)
    video_frames: int = 8  # stills taken from each clip (every 25th frame)
    # target box, in output pixels at frame 0
    target_size: tuple[float, float] = (6.0, 80.0)  # sqrt of box area, log-uniform
    aspect_ratio: tuple[float, float] = (0.4, 2.5)  # width / height, log-uniform
    candidates: int = 128  # random boxes scored by texture and contrast with their surroundings
    texture_quantile: float = 0.85  # choose among the candidates scoring at least this quantile
    # warp path: per-frame random-walk steps (frames far apart differ more)
    translation: float = 0.01  # std of per-frame shift, fraction of the frame diagonal
    rotation_deg: float = 1.2
    scale: float = 0.012  # std of per-frame log-scale change
    shear: float = 0.004
    max_rotation_deg: float = 20.0
    scale_range: tuple[float, float] = (0.75, 1.35)  # relative to frame 0
    # pasted targets and look-alikes
    paste_probability: float = 0.35
    paste_same_image_probability: float = 0.3  # paste into its own image: the original stays as a look-alike
    ellipse_probability: float = 0.5  # pasted matte: ellipse inscribed in the box, else the box itself
    distractor_probability: float = 0.6  # in paste mode
    max_distractors: int = 4
    # image formation
    blur_probability: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    motion_blur_probability: float = 0.2
    motion_blur_length: tuple[float, float] = (2.0, 7.0)
    noise_probability: float = 0.6
    noise_sigma: tuple[float, float] = (1.0, 8.0)
    brightness: float = 0.25  # max relative gain change over a sequence
    contrast: float = 0.2
    jpeg_probability: float = 0.2
    jpeg_quality: tuple[int, int] = (40, 90)
    min_in_view_fraction: float = 0.1  # less of the target box inside the frame = out of view

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> None:
            raise ConfigError(f"WarpPairConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        if self.frames < 2:
            bad("frames", "at least 2")
        if (self.width == 0) != (self.height == 0) or self.width < 0 or (0 < self.width < 32) or (0 < self.height < 32):
            bad("width", "width and height both 0 (source size) or both >= 32")
        if self.max_side < 64:
            bad("max_side", ">= 64")
        if not 0.1 <= self.output_scale <= 1.0:
            bad("output_scale", "a fraction in [0.1, 1]")
        unknown = sorted(set(self.sources) - set(SOURCE_KINDS))
        if unknown:
            raise ConfigError(f"WarpPairConfig.sources: unknown {unknown}; known: {list(SOURCE_KINDS)}")
        for name in ("target_size", "aspect_ratio", "scale_range", "blur_sigma", "motion_blur_length", "noise_sigma"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                bad(name, "a range (lo, hi) with 0 < lo <= hi")
        if self.target_size[0] < 2:
            bad("target_size", "boxes of at least 2 pixels")
        if not 1 <= self.jpeg_quality[0] <= self.jpeg_quality[1] <= 100:
            bad("jpeg_quality", "qualities in [1, 100]")
        for name in (
            "texture_quantile",
            "paste_probability",
            "paste_same_image_probability",
            "ellipse_probability",
            "distractor_probability",
            "blur_probability",
            "motion_blur_probability",
            "noise_probability",
            "jpeg_probability",
            "min_in_view_fraction",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                bad(name, "a probability in [0, 1]")
        if self.candidates < 1 or self.max_distractors < 0 or self.video_frames < 1:
            bad("candidates", "candidates >= 1, max_distractors >= 0, video_frames >= 1")
        for name in ("translation", "rotation_deg", "scale", "shear", "brightness", "contrast"):
            if getattr(self, name) < 0:
                bad(name, "a non-negative number")

    @classmethod
    def clean(cls, **overrides: Any) -> "WarpPairConfig":
        """Warps only: no blur, noise, brightness change, JPEG, pasting or distractors."""
        base = dict(
            paste_probability=0.0,
            blur_probability=0.0,
            motion_blur_probability=0.0,
            noise_probability=0.0,
            brightness=0.0,
            contrast=0.0,
            jpeg_probability=0.0,
        )
        base.update(overrides)
        return cls(**base)


# --------------------------------------------------------------------------------------------------
# planning and rendering
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _TargetPath:
    """The target's own path through the frames: where its source centre lands, and how it is turned."""

    centre: np.ndarray  # (n, 2) frame position of the source box centre
    source_centre: np.ndarray  # (2,) the source box centre, in source pixels
    scale: float  # source-to-frame scale at log-scale 0
    angle0: float  # rotation at frame 0 (radians), which distractors start from
    angle: np.ndarray  # (n,) rotation per frame (radians)
    log_scale: np.ndarray  # (n,) log of the scale relative to ``scale``
    shear: np.ndarray  # (n,)
    diag: float  # frame diagonal, the unit of the translation steps

    def warp(self, k: int, shift: Optional[np.ndarray] = None) -> np.ndarray:
        """Source-to-frame affine of the target at frame ``k``, its centre moved by ``shift``."""
        centre = self.centre[k] if shift is None else self.centre[k] + shift
        return affine(centre, self.source_centre, self.scale * math.exp(self.log_scale[k]), self.angle[k], self.shear[k])


class _WarpPlan:
    """Every random draw of one warp sequence, in a fixed order from one generator, and its rendering.

    The constructor draws, in this order: the source, the mode, the base scale, the target box, the
    target's path, then (paste mode) the background and its camera path, the matte and the distractors,
    then the photometric plan. The order is the reproducibility contract: a sequence is the same for
    the same ``(config, seed, sources)``. Frames are rendered from the plan on demand (:meth:`render`).
    """

    def __init__(self, config: WarpPairConfig, seed: int, sources: list[WarpSource]) -> None:
        cfg = self.config = config
        self.seed = int(seed)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x3A]))
        self.n = cfg.frames
        self.source = self._pick_source(rng, sources)
        img = read_source(self.source)
        Hs, Ws = img.shape[:2]
        self.W, self.H = self._view_size(Ws, Hs)
        self.paste = rng.random() < cfg.paste_probability
        s0 = self._min_scale(Ws, Hs) * rng.uniform(1.0, 1.5)
        # target box: textured, sized in output pixels at frame 0
        size_out = math.exp(rng.uniform(math.log(cfg.target_size[0]), math.log(cfg.target_size[1])))
        size_out = min(size_out, max(cfg.target_size[0], 0.25 * min(self.W, self.H)))
        self.src_box = self._pick_box(rng, texture_integrals(self.source, img), size_out / s0, (Ws, Hs))  # x, y, w, h
        path = self._target_path(rng, s0)
        self.ellipse = False
        self.distractors: list[dict] = []
        if self.paste:
            self._plan_paste(rng, sources, path, size_out)
        else:
            self.bg_warps = np.array([fit_view(path.warp(k), (Ws, Hs), (self.W, self.H)) for k in range(self.n)])
            self.target_warps = self.bg_warps
            self.bg_source = self.source
        self._plan_photometric(rng)
        self._ground_truth()

    @staticmethod
    def _pick_source(rng: np.random.Generator, sources: list[WarpSource]) -> WarpSource:
        if sources:
            return sources[int(rng.integers(0, len(sources)))]
        i = int(rng.integers(0, PROCEDURAL_POOL))
        return WarpSource(f"procedural:{i}", None, i)

    def _view_size(self, Ws: int, Hs: int) -> tuple[int, int]:
        """Output size: the configured one, or a view smaller than the source (at least 240 px high)."""
        cfg = self.config
        if cfg.width:
            return cfg.width, cfg.height
        f = min(max(cfg.output_scale, min(1.0, 240.0 / min(Ws, Hs))), cfg.max_side / max(Ws, Hs))
        return max(32, int(round(Ws * f))), max(32, int(round(Hs * f)))

    def _min_scale(self, Ws: int, Hs: int) -> float:
        """Smallest base scale at which the source covers the whole output at every rotation and scale of
        the path, so no mirrored border ever shows (a mirrored border could duplicate the target)."""
        cfg, W, H = self.config, self.W, self.H
        max_rot = math.radians(cfg.max_rotation_deg)
        cover = max(
            max((W * abs(math.cos(a)) + H * abs(math.sin(a))) / Ws, (W * abs(math.sin(a)) + H * abs(math.cos(a))) / Hs)
            for a in (0.0, max_rot)
        )
        return cover * 1.05 / cfg.scale_range[0]

    def _target_path(self, rng: np.random.Generator, s0: float) -> _TargetPath:
        """Random walks of the target's rotation, scale, shear and position, from a random start."""
        cfg, n, W, H = self.config, self.n, self.W, self.H
        max_rot = math.radians(cfg.max_rotation_deg)
        diag = math.hypot(W, H)
        ang0 = math.radians(rng.uniform(-0.5, 0.5) * cfg.max_rotation_deg)
        angle = np.clip(ang0 + np.radians(random_walk(rng, n, cfg.rotation_deg)), -max_rot, max_rot)
        logs = np.clip(random_walk(rng, n, cfg.scale), math.log(cfg.scale_range[0]), math.log(cfg.scale_range[1]))
        shear = np.clip(random_walk(rng, n, cfg.shear), -0.2, 0.2)
        c0 = np.array([rng.uniform(0.2, 0.8) * W, rng.uniform(0.2, 0.8) * H])
        centre = c0 + random_walk_2d(rng, n, cfg.translation * diag)
        bx, by, bw, bh = self.src_box
        return _TargetPath(centre, np.array([bx + bw / 2, by + bh / 2]), s0, ang0, angle, logs, shear, diag)

    def _pick_background(self, rng: np.random.Generator, sources: list[WarpSource]) -> WarpSource:
        """Another image, or now and then the target's own image (whose original target then stays in
        view as a perfect look-alike); the next procedural scene where there is no other image."""
        others = [s for s in sources if s.name != self.source.name]
        if rng.random() < self.config.paste_same_image_probability:
            return self.source
        if others:
            return others[int(rng.integers(0, len(others)))]
        i = (self.source.index + 1) % PROCEDURAL_POOL
        return WarpSource(f"procedural:{i}", None, i)

    def _plan_paste(self, rng: np.random.Generator, sources: list[WarpSource], path: _TargetPath, size_out: float) -> None:
        """Paste mode: a background on its own camera path, the target moving over it, and look-alikes."""
        cfg, n, W, H = self.config, self.n, self.W, self.H
        self.bg_source = self._pick_background(rng, sources)
        bh_, bw_ = read_source(self.bg_source).shape[:2]
        bs = max(W / bw_, H / bh_) * 1.05 * rng.uniform(1.0, 1.5)
        cam = np.array([bw_ / 2, bh_ / 2])
        cam_path = random_walk_2d(rng, n, cfg.translation * path.diag)
        cam_ang = np.radians(random_walk(rng, n, cfg.rotation_deg * 0.5))
        self.bg_warps = np.array([
            fit_view(affine(np.array([W / 2, H / 2]) + cam_path[k], cam, bs, cam_ang[k], 0.0), (bw_, bh_), (W, H))
            for k in range(n)
        ])  # fmt: skip
        self.ellipse = rng.random() < cfg.ellipse_probability
        # The target moves on its own relative to the ground: path + its own rotation/scale.
        self.target_warps = np.array([path.warp(k, cam_path[k] * 0.5) for k in range(n)])
        self.colour_gain = np.ones(3)
        if rng.random() < cfg.distractor_probability and cfg.max_distractors > 0:
            for _ in range(int(rng.integers(1, cfg.max_distractors + 1))):
                self.distractors.append(self._distractor(rng, path, cam_path, size_out))

    def _distractor(self, rng: np.random.Generator, path: _TargetPath, cam_path: np.ndarray, size_out: float) -> dict:
        """A look-alike copy of the target: nearby, on a path of its own, rescaled, turned, colour-jittered."""
        cfg, n = self.config, self.n
        off = rng.normal(0, 1, 2)
        off *= rng.uniform(1.5, 5.0) * size_out / (np.linalg.norm(off) + 1e-12)
        d_path = path.centre + off + random_walk_2d(rng, n, cfg.translation * path.diag)
        d_scale = path.scale * rng.uniform(0.8, 1.25)
        d_ang = path.angle0 + math.radians(rng.uniform(-40, 40)) + np.radians(random_walk(rng, n, cfg.rotation_deg))
        dw = np.array([affine(d_path[k] + cam_path[k] * 0.5, path.source_centre, d_scale, d_ang[k], 0.0) for k in range(n)])
        return {"warps": dw, "gain": rng.uniform(0.85, 1.15, 3)}

    def _plan_photometric(self, rng: np.random.Generator) -> None:
        """Blur, motion blur, noise, JPEG quality, and the brightness and contrast drift over the frames."""
        cfg, n = self.config, self.n
        self.blur = rng.uniform(*cfg.blur_sigma) if rng.random() < cfg.blur_probability else 0.0
        self.motion_blur = rng.uniform(*cfg.motion_blur_length) if rng.random() < cfg.motion_blur_probability else 0.0
        self.noise = rng.uniform(*cfg.noise_sigma) if rng.random() < cfg.noise_probability else 0.0
        self.jpeg = (
            int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
            if rng.random() < cfg.jpeg_probability
            else 0
        )
        self.gain = 1.0 + np.clip(random_walk(rng, n, cfg.brightness / 4), -cfg.brightness, cfg.brightness)
        self.contrast = 1.0 + np.clip(random_walk(rng, n, cfg.contrast / 4), -cfg.contrast, cfg.contrast)
        self.gain *= 1.0 + rng.uniform(-cfg.brightness, cfg.brightness)
        self.motion_dir = rng.uniform(0, math.pi, n)

    def _pick_box(
        self, rng: np.random.Generator, integ: tuple[np.ndarray, np.ndarray], size: float, src_wh: tuple[int, int]
    ) -> np.ndarray:
        """A box that looks like an object: textured inside and different from its surroundings.

        Score = mean gradient magnitude inside + 2 x the smallest colour distance between the box and
        the four strips around it (each normalised by its median over the candidates); one of the
        candidates at or above ``texture_quantile`` is taken at random, so the choice is not always the
        single most salient spot.
        """
        cfg = self.config
        grad, rgb = integ
        Ws, Hs = src_wh
        k = cfg.candidates
        size = min(size, 0.45 * min(Ws, Hs))
        ar = np.exp(rng.uniform(math.log(cfg.aspect_ratio[0]), math.log(cfg.aspect_ratio[1]), k))
        w = np.clip(size * np.sqrt(ar), 2.0, 0.9 * Ws)
        h = np.clip(size / np.sqrt(ar), 2.0, 0.9 * Hs)
        # Keep half a box of context on every side where the image allows (and the view can follow).
        mx, my = np.minimum(0.5 * w, 0.5 * (Ws - w)), np.minimum(0.5 * h, 0.5 * (Hs - h))
        x = mx + rng.uniform(0, 1, k) * (Ws - w - 2 * mx)
        y = my + rng.uniform(0, 1, k) * (Hs - h - 2 * my)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        x1, y1 = np.minimum(np.ceil(x + w).astype(int), Ws), np.minimum(np.ceil(y + h).astype(int), Hs)
        area = np.maximum((x1 - x0) * (y1 - y0), 1)
        texture = box_sums(grad, x0, y0, x1, y1) / area
        inside = box_sums(rgb, x0, y0, x1, y1) / area[:, None]
        # Contrast with each of the four strips around the box; the weakest side counts, so a box
        # straddling one long edge (road/grass) scores low and a blob standing out on all sides high.
        bw, bh = np.maximum((x1 - x0) // 2, 1), np.maximum((y1 - y0) // 2, 1)
        sides = [
            (np.maximum(x0 - bw, 0), y0, x0, y1),
            (x1, y0, np.minimum(x1 + bw, Ws), y1),
            (x0, np.maximum(y0 - bh, 0), x1, y0),
            (x0, y1, x1, np.minimum(y1 + bh, Hs)),
        ]
        contrast = np.full(k, np.inf)
        for sx0, sy0, sx1, sy1 in sides:
            sa = (sx1 - sx0) * (sy1 - sy0)
            mean = box_sums(rgb, sx0, sy0, sx1, sy1) / np.maximum(sa, 1)[:, None]
            c = np.where(sa > 0, np.linalg.norm(inside - mean, axis=1), np.inf)  # no strip at the border
            contrast = np.minimum(contrast, c)
        contrast[~np.isfinite(contrast)] = 0.0
        score = texture / max(float(np.median(texture)), 1e-6) + 2.0 * contrast / max(float(np.median(contrast)), 1e-6)
        ok = np.flatnonzero(score >= np.quantile(score, cfg.texture_quantile))
        i = int(ok[int(rng.integers(0, len(ok)))])
        return np.array([x[i], y[i], w[i], h[i]])

    def _ground_truth(self) -> None:
        n, W, H = self.n, self.W, self.H
        boxes = np.full((n, 4), np.nan)
        full = np.zeros((n, 4))
        for k in range(n):
            b = box_of_shape(self.target_warps[k], self.src_box, self.ellipse)
            full[k] = b
            c = np.clip(b, [0, 0, 0, 0], [W, H, W, H])
            w, h = c[2] - c[0], c[3] - c[1]
            area = (b[2] - b[0]) * (b[3] - b[1])
            if w <= 0 or h <= 0 or (w * h) / area < self.config.min_in_view_fraction:
                continue
            if not self.ellipse and not np.allclose(c, b):
                # A clipped quadrilateral: clip the polygon itself for the exact box.
                x, y, bw, bh = self.src_box
                q = (
                    np.array([[x, y], [x + bw, y], [x + bw, y + bh], [x, y + bh]]) @ self.target_warps[k][:, :2].T
                    + self.target_warps[k][:, 2]
                )
                cl = clip_convex_polygon(q, 0.0, 0.0, float(W), float(H))
                if len(cl) < 3:
                    continue
                c = np.clip(np.r_[cl.min(0), cl.max(0)], 0, [W, H, W, H])  # rounding of the clip
                w, h = c[2] - c[0], c[3] - c[1]
                if w <= 0 or h <= 0:
                    continue
            boxes[k] = (c[0], c[1], w, h)
        self.boxes = boxes
        self.full_boxes = full
        self.distractor_boxes = []
        for k in range(n):
            rows = []
            for d in self.distractors:
                b = np.clip(box_of_shape(d["warps"][k], self.src_box, self.ellipse), 0, [W, H, W, H])
                if b[2] > b[0] and b[3] > b[1]:
                    rows.append((b[0], b[1], b[2] - b[0], b[3] - b[1]))
            self.distractor_boxes.append(np.array(rows, np.float64).reshape(-1, 4))

    # ---------------------------------------------------------------------------------------------
    def _matte(self, ss: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(patch RGB float32, alpha float32) of the target in source pixels, with 1 px of context."""
        img = read_source(self.source)
        x, y, w, h = self.src_box
        x0, y0 = int(math.floor(x)) - 1, int(math.floor(y)) - 1
        x1, y1 = int(math.ceil(x + w)) + 1, int(math.ceil(y + h)) + 1
        pad = cv2.copyMakeBorder(img, 2, 2, 2, 2, cv2.BORDER_REFLECT_101)
        patch = pad[y0 + 2 : y1 + 2, x0 + 2 : x1 + 2].astype(np.float32)
        ph, pw = patch.shape[:2]
        m = np.zeros((ph * ss, pw * ss), np.uint8)
        if self.ellipse:
            cx, cy = (x + w / 2 - x0) * ss, (y + h / 2 - y0) * ss
            cv2.ellipse(
                m,
                (int(round((cx - 0.5) * 16)), int(round((cy - 0.5) * 16))),
                (int(round(w / 2 * ss * 16)), int(round(h / 2 * ss * 16))),
                0,
                0,
                360,
                255,
                -1,
                cv2.LINE_8,
                shift=4,
            )
        else:
            q = np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h]]) - [x0, y0]
            pts = np.round((q * ss - 0.5) * 16).astype(np.int32)
            cv2.fillPoly(m, [pts], 255, cv2.LINE_8, shift=4)
        alpha = cv2.resize(m, (pw, ph), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        return patch, alpha, np.array([x0, y0], np.float64)

    def _paste(self, frame: np.ndarray, A: np.ndarray, gain: np.ndarray) -> None:
        """Composite the matted target patch through affine ``A`` (source -> frame), on its footprint only."""
        patch, alpha, origin = self._matte()
        T = np.array([[1, 0, origin[0]], [0, 1, origin[1]], [0, 0, 1.0]])
        M = (np.vstack([A, [0, 0, 1]]) @ T)[:2]  # patch pixel -> frame
        ph, pw = alpha.shape
        corners = np.array([[0, 0], [pw, 0], [pw, ph], [0, ph]], np.float64) @ M[:, :2].T + M[:, 2]
        W, H = self.W, self.H
        x0, y0 = np.floor(corners.min(0)).astype(int) - 1
        x1, y1 = np.ceil(corners.max(0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if x1 <= x0 or y1 <= y0:
            return
        Mr = M.copy()
        Mr[:, 2] -= (x0, y0)
        # premultiplied colour, so bilinear resampling does not pull the context pixels in
        rgba = np.dstack([patch * gain[None, None, :] * alpha[..., None], alpha * 255.0]).astype(np.float32)
        out = cv2.warpAffine(
            rgba, Mr, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
        a = out[..., 3:4] * np.float32(1.0 / 255.0)
        roi = frame[y0:y1, x0:x1]
        f = roi.astype(np.float32) * (1 - a) + out[..., :3]
        roi[...] = np.clip(f + 0.5, 0, 255).astype(np.uint8)

    def source_image(self) -> np.ndarray:
        """The (read-only) image the target was cut from."""
        return read_source(self.source)

    def render(self, k: int) -> np.ndarray:
        if not 0 <= k < self.n:
            raise IndexError(f"frame {k} out of range ({self.n} frames)")
        W, H = self.W, self.H
        bimg = read_source(self.bg_source)
        frame = cv2.warpAffine(
            bimg, self.bg_warps[k], (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101
        )
        if self.paste:
            for d in self.distractors:
                self._paste(frame, d["warps"][k], d["gain"])
            self._paste(frame, self.target_warps[k], np.ones(3))
        frng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xF1, k]))
        if self.motion_blur > 0:
            ang = self.motion_dir[k]
            L = self.motion_blur * frng.uniform(0.5, 1.0)
            r = int(math.ceil(L / 2)) + 1
            kern = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
            dx, dy = math.cos(ang) * L / 2, math.sin(ang) * L / 2
            cv2.line(
                kern,
                (int((r - dx) * 16), int((r - dy) * 16)),
                (int((r + dx) * 16), int((r + dy) * 16)),
                1.0,
                1,
                cv2.LINE_AA,
                shift=4,
            )
            if kern.sum() > 0:
                frame = cv2.filter2D(frame, -1, kern / kern.sum(), borderType=cv2.BORDER_REFLECT_101)
        if self.blur > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), self.blur * frng.uniform(0.7, 1.3))
        g, c = float(self.gain[k]), float(self.contrast[k])
        if g != 1.0 or c != 1.0:
            # contrast about mid-grey, then gain, via one lookup table
            x = np.arange(256, dtype=np.float64)
            lut = np.clip(((x - 128.0) * c + 128.0) * g + 0.5, 0, 255).astype(np.uint8)
            frame = cv2.LUT(frame, lut)
        if self.noise > 0:
            field = bg.noise_field(H + 64, W + 64)
            oy, ox = int(frng.integers(0, 64)), int(frng.integers(0, 64))
            frame = cv2.addWeighted(
                frame, 1.0, field[oy : oy + H, ox : ox + W], self.noise / 32.0, 0.0, dtype=cv2.CV_8U
            )
        if self.jpeg:
            ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg])
            if ok:
                frame = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        return frame


# --------------------------------------------------------------------------------------------------
# dataset API
# --------------------------------------------------------------------------------------------------
def _as_config(config: Any) -> WarpPairConfig:
    return as_config(config, WarpPairConfig, "warp.config")


def make_sequence(
    config: Optional[WarpPairConfig] = None,
    seed: int = 0,
    name: Optional[str] = None,
    sources: Optional[list[WarpSource]] = None,
) -> Sequence:
    """One lazily rendered warp sequence, fully determined by ``(config, seed)`` and the sources present."""
    cfg = _as_config(config)
    srcs = image_sources(cfg) if sources is None else sources
    plan = _WarpPlan(cfg, int(seed), srcs)
    attrs = {
        "seed": int(seed),
        "source": plan.source.name,
        "background": plan.bg_source.name,
        "mode": "paste" if plan.paste else "warp",
        "matte": "ellipse" if plan.ellipse else "box",
        "SOB": bool(plan.distractors),
        "OV": bool(np.any(~np.isfinite(plan.boxes).all(1))),
        "OB": bool(plan.blur > 0.6 or plan.motion_blur > 0),
        "IV": bool(np.ptp(plan.gain) > 0.1 or np.ptp(plan.contrast) > 0.1),
    }
    extra = {
        "warps": plan.target_warps.copy(),
        "source_box": plan.src_box.copy(),
        "distractors": plan.distractor_boxes,
        "source_image": plan.source_image,
        "matte": "ellipse" if plan.ellipse else "box",
        "render": plan.render,
        "generated": True,
        "seed": int(seed),
    }
    return Sequence(
        name=name or f"warp_{int(seed):010d}",
        frames=[],
        boxes=plan.boxes,
        dataset="warp",
        attributes=attrs,
        frame_attributes={"out_of_view": ~np.isfinite(plan.boxes).all(1)},
        extra=extra,
        loader=plan.render,
        num_frames=plan.n,
    )


def load(
    root: str | Path | None = None,
    split: Optional[str] = None,
    sequences: Optional[Seq[str]] = None,
    num_sequences: int = 200,
    seed: int = 0,
    config: Optional[WarpPairConfig] = None,
) -> list[Sequence]:
    """``num_sequences`` warp sequences (dataset ``"warp"``), lazily rendered.

    ``root``: None, or a TOML file of :class:`WarpPairConfig` fields (used when ``config`` is None).
    ``split`` (``train``/``val``/``test``, default ``train``) selects disjoint seed streams; names are
    ``warp_<split>_<seed>_<i>``; ``sequences`` keeps only those names. Without any real image on the
    machine the sources are procedural aerial scenes (so this works on a fresh install).
    """
    config, split = check_load_arguments(
        root, split, num_sequences, config, WarpPairConfig, what="warp pairs are generated"
    )
    cfg = _as_config(config)
    srcs = image_sources(cfg)
    # A seed stream of its own (0x3A + split), so no warp sequence shares a seed with a synthetic one.
    return named_sequences(
        "warp", "warp", split, seed, num_sequences, sequences,
        lambda i, name: make_sequence(cfg, split_seed(seed, i, split, stream=0x3A), name=name, sources=srcs),
    )
