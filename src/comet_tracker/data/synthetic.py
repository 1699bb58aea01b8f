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

This module is the generator's public face (the config, the dataset reader, the folder writer and
``run_synth``); the work is done by

* :mod:`.synth_plan`: ``SequencePlan``, every random draw of a sequence (scene, target, distractors,
  camera path, roads, occluders, image formation), in named steps in stream order;
* :mod:`.synth_motion` (paths and smoothed noise), :mod:`.synth_occluders` (trees, bridges) and
  :mod:`.synth_objects` (the part models), which the plan draws from;
* :mod:`.synth_labels`: the ground truth and attribute flags computed from a plan;
* :mod:`.synth_render`: ``SequenceRenderer``, frame ``k`` of a plan, on the cached background of
  :mod:`.synth_background`, drawn with the polygon tools of :mod:`.synth_raster`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Sequence as Seq

import cv2
import numpy as np

from ..config import ConfigError, load_config, to_dict
from . import backgrounds as bg
from .generated import as_config, check_load_arguments, named_sequences, split_seed
from .sequence import Sequence
from .synth_labels import label_sequence, sequence_attributes
from .synth_objects import CLASSES
from .synth_plan import SequencePlan
from .synth_render import SequenceRenderer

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
    plan = SequencePlan(cfg, int(seed), n)
    labels = label_sequence(plan)
    render = SequenceRenderer(plan, labels.actor_frame_boxes)
    fa = {
        "occlusion": labels.occlusion.astype(np.float32),
        "full_occlusion": labels.full_occlusion.copy(),
        "out_of_view": labels.out_of_view.copy(),
        "truncation": labels.truncation.astype(np.float32),
        "distractors": labels.distractor_count.astype(np.int32),
        "near_distractors": labels.near_distractors.astype(np.int32),
    }
    extra = {
        "class": plan.cls,
        "fps": cfg.fps,
        "seed": int(seed),
        "distractors": labels.distractor_boxes,
        "boxes_exact": labels.boxes.copy(),
        "render": render,
        "generated": True,
    }
    return Sequence(
        name=name or f"synth_{int(seed):010d}",
        frames=[],
        boxes=labels.boxes,
        visible=labels.visible,
        dataset="synthetic",
        attributes=sequence_attributes(plan, labels),
        frame_attributes=fa,
        extra=extra,
        loader=render,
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
