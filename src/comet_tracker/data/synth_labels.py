"""Ground truth of a generated sequence, computed from its :class:`~.synth_plan.SequencePlan`.

Every mapping of the plan is exact, so the box of a frame is the axis-aligned box of the target's
projected part vertices, clipped to the frame (convex part hulls clipped exactly), in the project's
``xywh`` convention. Occlusion is measured by rasterising the target's outline and whatever is drawn
over it (occluders, distractors nearer the camera) on a fine grid in world-image pixels. The
sequence-level attribute flags use the UAV123/VisDrone names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from .synth_raster import apply_homography, clip_convex_polygon, convex_meets_boxes, part_hulls

if TYPE_CHECKING:  # pragma: no cover
    from .synth_occluders import Occluder
    from .synth_plan import SequencePlan

__all__ = ["Labels", "label_sequence", "occlusion_of", "sequence_attributes"]


@dataclass
class Labels:
    """Per-frame truth of one sequence (``n`` frames)."""

    boxes: np.ndarray  # (n,4) xywh clipped to the frame; NaN rows out of view
    visible: np.ndarray  # (n,) neither out of view nor fully occluded
    occlusion: np.ndarray  # (n,) fraction of the target hidden
    full_occlusion: np.ndarray  # (n,) bool
    out_of_view: np.ndarray  # (n,) bool
    truncation: np.ndarray  # (n,) fraction cut by the frame border
    actor_frame_boxes: list[np.ndarray]  # per actor (target first) (n,4) unclipped xyxy frame boxes
    distractor_boxes: list[np.ndarray]  # per frame (m,4) xywh boxes of the distractors in view
    distractor_count: np.ndarray  # (n,) distractors in view
    near_distractors: np.ndarray  # (n,) of those within 3 target sizes


def occlusion_of(
    plan: "SequencePlan", frames: np.ndarray, occluders: list["Occluder"], distractors: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(occluded fraction, fully hidden) of the target at ``frames``, by raster in world-image px."""
    frac = np.zeros(len(frames))
    full = np.zeros(len(frames), bool)
    if len(frames) == 0:
        return frac, full
    target = plan.target
    others = plan.distractors if distractors else []
    tv = plan.actor_vertices(target, frames)
    t_lo, t_hi = tv.min(axis=1), tv.max(axis=1)
    dv = [plan.actor_vertices(d, frames) for d in others]
    z = np.exp(plan.cam_logz[frames])
    # Only frames where some occluder polygon or later-drawn distractor's box meets the target's box.
    hit = np.zeros(len(frames), bool)
    occ_hits = [[convex_meets_boxes(p, t_lo, t_hi) for p in o.polys] for o in occluders]
    for oh in occ_hits:
        for h in oh:
            hit |= h
    ty = target.pos[frames + plan.pre, 1]
    for d, v in zip(others, dv):
        above = d.pos[frames + plan.pre, 1] > ty
        hit |= above & np.all(v.min(1) <= t_hi, axis=1) & np.all(v.max(1) >= t_lo, axis=1)
    for i in np.flatnonzero(hit):
        k = frames[i]
        layers: list[np.ndarray] = []
        for o, oh in zip(occluders, occ_hits):
            layers += [p for p, h in zip(o.polys, oh) if h[i]]
        ty = target.pos[k + plan.pre, 1]
        for d, v in zip(others, dv):
            if d.pos[k + plan.pre, 1] <= ty:
                continue  # drawn before the target
            if np.all(v[i].min(0) <= t_hi[i]) and np.all(v[i].max(0) >= t_lo[i]):
                layers += part_hulls(v[i], d.model)
        if layers:
            covered = _covered(part_hulls(tv[i], target.model), layers, t_lo[i], t_hi[i], float(z[i]))
            if covered is not None:
                frac[i], full[i] = covered
    return frac, full


def _covered(
    outline: list[np.ndarray], layers: list[np.ndarray], lo: np.ndarray, hi: np.ndarray, zoom: float
) -> tuple[float, bool] | None:
    """(fraction of ``outline`` under ``layers``, whether all of it and a ~1.5 frame-px rim is), on a grid
    of 24 cells across the target's box ``lo..hi``; None for an outline too thin to cover a cell."""
    size = float(max(hi - lo))
    cell = max(size / 24.0, 1e-3)
    dil = max(1, int(math.ceil(1.5 / (zoom * cell))))  # ~1.5 frame px must be hidden too
    origin = lo - (dil + 1) * cell
    gw = int(math.ceil((hi[0] - lo[0]) / cell)) + 2 * dil + 3
    gh = int(math.ceil((hi[1] - lo[1]) / cell)) + 2 * dil + 3
    tmask = np.zeros((gh, gw), np.uint8)
    omask = np.zeros((gh, gw), np.uint8)

    def raster(m: np.ndarray, polys: list[np.ndarray]) -> None:
        pts = [np.round(((p - origin) / cell - 0.5) * 16).astype(np.int32) for p in polys]
        for q in pts:  # one call each: a multi-polygon fillPoly is even-odd (overlaps become holes)
            cv2.fillPoly(m, [q], 1, cv2.LINE_8, shift=4)

    raster(tmask, outline)
    raster(omask, layers)
    area = int(tmask.sum())
    if area == 0:
        return None
    grown = cv2.dilate(tmask, np.ones((2 * dil + 1, 2 * dil + 1), np.uint8))
    return float((tmask & omask).sum()) / area, bool(np.all(omask[grown > 0]))


def label_sequence(plan: "SequencePlan") -> Labels:
    """Boxes, visibility, occlusion, truncation and distractor truth of every frame of ``plan``."""
    xyxy, fv = plan.frame_boxes(plan.target)
    full_area = np.maximum((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1]), 1e-12)
    boxes, truncation, out_of_view = _clipped_boxes(plan, xyxy, fv, full_area)
    frac, full = occlusion_of(plan, np.arange(plan.n), plan.occluders)
    frac[out_of_view] = 0.0
    full &= ~out_of_view
    actor_boxes, distractor_boxes, counts, near = _distractor_truth(plan, xyxy, full_area)
    return Labels(
        boxes=boxes,
        visible=~out_of_view & ~full,
        occlusion=frac,
        full_occlusion=full,
        out_of_view=out_of_view,
        truncation=truncation,
        actor_frame_boxes=actor_boxes,
        distractor_boxes=distractor_boxes,
        distractor_count=counts,
        near_distractors=near,
    )


def _clipped_boxes(
    plan: "SequencePlan", xyxy: np.ndarray, fv: np.ndarray, full_area: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The target's box per frame clipped to the frame (NaN out of view), truncation and out-of-view."""
    n, W, H = plan.n, plan.W, plan.H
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
        for hull in part_hulls(fv[k], plan.target.model):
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
        if w <= 0.0 or h <= 0.0 or 1.0 - truncation[k] < plan.config.min_in_view_fraction:
            out_of_view[k] = True
            continue
        boxes[k] = (lo_pt[0], lo_pt[1], w, h)
    return boxes, truncation, out_of_view


def _distractor_truth(
    plan: "SequencePlan", xyxy: np.ndarray, full_area: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """Every actor's unclipped frame boxes (target first), the distractor boxes in view per frame, and
    per frame the number of distractors in view and of those near the target (within 3 target sizes)."""
    n, W, H = plan.n, plan.W, plan.H
    counts = np.zeros(n, int)
    near = np.zeros(n, int)
    actor_boxes = [xyxy]
    t_c = 0.5 * (xyxy[:, :2] + xyxy[:, 2:])
    t_s = np.sqrt(full_area)
    per_actor = []
    for d in plan.distractors:
        dxy, _ = plan.frame_boxes(d)
        actor_boxes.append(dxy)
        inside = (dxy[:, 2] > 0) & (dxy[:, 3] > 0) & (dxy[:, 0] < W) & (dxy[:, 1] < H)
        counts += inside
        dist = np.linalg.norm(0.5 * (dxy[:, :2] + dxy[:, 2:]) - t_c, axis=1)
        near += inside & (dist < 3 * t_s)
        c = np.clip(dxy, 0, [W, H, W, H])
        per_actor.append((inside, np.stack([c[:, 0], c[:, 1], c[:, 2] - c[:, 0], c[:, 3] - c[:, 1]], 1)))
    in_view = [np.array([b[k] for ins, b in per_actor if ins[k]], np.float64).reshape(-1, 4) for k in range(n)]
    return actor_boxes, in_view, counts, near


def sequence_attributes(plan: "SequencePlan", labels: Labels) -> dict[str, Any]:
    """Sequence-level attribute flags (UAV123/VisDrone names) and metadata."""
    n, W, H = plan.n, plan.W, plan.H
    b = labels.boxes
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
    corners = np.array([[0, 0], [W, 0], [W, H], [0, H]], np.float64)
    ground = apply_homography(np.linalg.inv(plan.Hs[0]), corners)
    seen = apply_homography(plan.Hs, np.repeat(ground[None], n, axis=0))
    cam_shift = float(np.max(np.linalg.norm(seen - corners[None], axis=2)))
    heading = plan.target.heading[plan.pre : plan.pre + n]
    flags = {
        "CM": bool(plan.cam_motion and cam_shift > 0.02 * math.hypot(W, H)),
        "SV": bool(len(ratio) and (ratio.max() > 2.0 or ratio.min() < 0.5)),
        "ARC": bool(len(aspect_ratio) and (aspect_ratio.max() > 2.0 or aspect_ratio.min() < 0.5)),
        "LR": bool(np.any(area[ok] < 400)),
        "SO": bool(ok.any() and np.median(area[ok]) < 900),
        "FM": bool(len(motion) and motion.max() > 20),
        "POC": bool(np.any((labels.occlusion > 0.1) & ~labels.full_occlusion)),
        "FOC": bool(np.any(labels.full_occlusion)),
        "LO": bool(np.any(labels.occlusion >= 0.5)),
        "OV": bool(np.any(labels.out_of_view)),
        "SOB": bool(np.any(labels.near_distractors > 0)),
        "IV": bool(plan.iv_event or plan.clouds is not None),
        "OB": bool(plan.exposure > 0 or plan.defocus > 0.6),
        "VC": bool(np.ptp(heading) > math.radians(60) or np.ptp(plan.cam_theta) > math.radians(30)),
        "BC": bool(plan.scene in ("photo", "urban") or np.any(labels.distractor_count > 2)),
        "LT": bool(n > 1000),
    }
    meta = {
        "seed": plan.seed,
        "class": plan.cls,
        "scene": plan.scene,
        "photo": plan.photo.name if plan.photo else None,
        "tilt_deg": round(math.degrees(plan.tilt), 2),
        "gsd_px_per_m": round(plan.gsd, 4),
        "distractors": len(plan.distractors),
        "occluders": [o.kind for o in plan.occluders],
        "noise_sigma": round(plan.noise_sigma, 3),
        "jpeg_quality": plan.jpeg,
        "motion_blur_exposure": round(plan.exposure, 3),
    }
    return {**flags, **meta}
