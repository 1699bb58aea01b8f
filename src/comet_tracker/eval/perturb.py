"""Deterministic perturbations of any benchmark, for robustness figures: ``eval --perturb KIND=VALUE``.

Each perturbation changes a sequence's frames and ground truth on the fly (nothing is written to
disk) and is seeded by the sequence's name, the kind and the value, so every run, tracker and machine
sees exactly the same perturbed video. Kinds:

* ``camera_shake=PX``: every frame gets its own random global similarity transform about the frame
  centre: a translation of up to ``PX`` pixels in x and in y (uniform), a rotation of up to
  ``SHAKE_ROTATION_DEG`` x ``PX / 30`` degrees and a zoom of up to ``SHAKE_ZOOM`` x ``PX / 30``
  (so ``camera_shake=30`` is a 30 px, 1 degree, 2 % shake). The ground truth moves with it: the box
  centre is mapped by the transform and its width and height are scaled by the zoom. Uncovered borders
  repeat the edge pixels (no mirrored copy of the scene, and of the target, appears).
* ``occlusion=N``: a patch of the same frame, taken from well away from the target, covers the target
  (its box grown by ``OCCLUSION_MARGIN``) for ``N`` consecutive frames from a random start (never the
  first frame); those frames are marked absent (``visible`` False, the box kept as the truth).
* ``out_of_view=N``: the view pans the target out of the frame: over ``PAN_RAMP`` frames it slides
  towards the nearest border, stays out for ``N`` frames, and slides back; the uncovered part of the
  view is black. Frames where the target's box lies entirely outside are marked absent.
* ``frame_drop=K``: keep frames ``0, K, 2K, ...``: the target moves ``K`` times as far per frame.

Perturbations combine (``--perturb camera_shake=30 --perturb occlusion=20``) and are applied in the
fixed order ``frame_drop``, ``out_of_view``, ``camera_shake``, ``occlusion`` whatever the order given.
A perturbed sequence keeps its name; ``perturbation_label`` gives the results-folder suffix
(``comet-lite0@camera_shake=30``) under which ``eval`` stores its results, and ``report`` rebuilds
the same perturbed ground truth for that folder from its ``settings.json``.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any, Iterable, Optional, Sequence as Seq

import cv2
import numpy as np

from ..data.annotations import BrokenSequence
from ..data.sequence import Sequence

__all__ = [
    "KINDS",
    "Perturbation",
    "parse_perturbations",
    "perturbation_label",
    "perturb_sequence",
    "perturb_sequences_or_report",
    "SHAKE_ROTATION_DEG",
    "SHAKE_ZOOM",
    "OCCLUSION_MARGIN",
    "PAN_RAMP",
]

KINDS = ("frame_drop", "out_of_view", "camera_shake", "occlusion")  # the order they are applied in
SHAKE_ROTATION_DEG = 1.0  # per 30 px of shake
SHAKE_ZOOM = 0.02  # per 30 px of shake
OCCLUSION_MARGIN = 1.2  # the patch covers the target's box grown by this factor
PAN_RAMP = 5  # frames the view takes to slide the target out (and back)


@dataclass(frozen=True)
class Perturbation:
    """One ``KIND=VALUE`` perturbation (module docstring)."""

    kind: str
    value: float

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"perturbation: unknown kind {self.kind!r}; known: {', '.join(KINDS)}")
        v = self.value
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"perturbation {self.kind}: expected a finite value >= 0, got {v!r}")
        if self.kind in ("occlusion", "out_of_view", "frame_drop") and (v != int(v) or v < 1):
            raise ValueError(f"perturbation {self.kind}: expected a whole number of frames >= 1, got {v!r}")

    @property
    def text(self) -> str:
        v = int(self.value) if self.value == int(self.value) else self.value
        return f"{self.kind}={v}"

    def rng(self, sequence: str) -> np.random.Generator:
        """The generator of this perturbation on ``sequence`` (stable across runs and machines)."""
        digest = hashlib.sha256(f"{self.text}\0{sequence}".encode()).digest()
        return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def parse_perturbations(items: Optional[Iterable[str]], label: str = "perturbation") -> list[Perturbation]:
    """``["camera_shake=30", ...]`` -> perturbations in application order; errors begin with ``label``
    (the eval runner passes how its caller names the argument, e.g. the CLI's ``--perturb``)."""
    out: dict[str, Perturbation] = {}
    for item in items or []:
        kind, sep, value = str(item).partition("=")
        kind = kind.strip()
        if not sep:
            raise ValueError(f"{label}: expected KIND=VALUE (e.g. camera_shake=30), got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{label} {kind}: expected a number, got {value!r}") from None
        try:
            p = Perturbation(kind, v)
        except ValueError as exc:
            raise ValueError(str(exc).replace("perturbation", label, 1)) from None
        if kind in out:
            raise ValueError(f"{label}: {kind} given twice")
        out[kind] = p
    return [out[k] for k in KINDS if k in out]


def perturbation_label(perturbations: Seq[Perturbation]) -> str:
    """``"camera_shake=30+occlusion=20"`` (application order), ``""`` for none."""
    return "+".join(p.text for p in perturbations)


# --------------------------------------------------------------------------------------------------
# per-frame geometry
# --------------------------------------------------------------------------------------------------
def _similarity(tx: float, ty: float, angle_deg: float, zoom: float, cx: float, cy: float) -> np.ndarray:
    """2x3 matrix: rotate by ``angle_deg`` and scale by ``zoom`` about ``(cx, cy)``, then translate."""
    a = math.radians(angle_deg)
    c, s = zoom * math.cos(a), zoom * math.sin(a)
    return np.array([[c, -s, cx - c * cx + s * cy + tx], [s, c, cy - s * cx - c * cy + ty]], dtype=np.float64)


def _compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """``outer o inner`` for 2x3 affine matrices."""
    o = np.vstack([outer, [0.0, 0.0, 1.0]])
    i = np.vstack([inner, [0.0, 0.0, 1.0]])
    return (o @ i)[:2]


def _map_boxes(boxes: np.ndarray, mats: np.ndarray) -> np.ndarray:
    """Boxes moved by per-frame similarities: centre mapped, width and height scaled by the zoom."""
    out = boxes.copy()
    ok = np.isfinite(boxes).all(axis=1)
    for i in np.flatnonzero(ok):
        m = mats[i]
        x, y, w, h = boxes[i]
        cx, cy = x + w / 2.0, y + h / 2.0
        zoom = math.hypot(m[0, 0], m[1, 0])
        # written out, not camera_motion.apply_motion: a matmul rounds differently, and these exact
        # bytes are part of every perturbed sequence's digest (eval's resume check)
        ncx = m[0, 0] * cx + m[0, 1] * cy + m[0, 2]
        ncy = m[1, 0] * cx + m[1, 1] * cy + m[1, 2]
        out[i] = [ncx - zoom * w / 2.0, ncy - zoom * h / 2.0, zoom * w, zoom * h]
    return out


def _shake_matrices(p: Perturbation, seq: Sequence, size: tuple[int, int]) -> np.ndarray:
    W, H = size
    n = len(seq)
    rng = p.rng(seq.name)
    px = float(p.value)
    t = rng.uniform(-px, px, size=(n, 2))
    rot = rng.uniform(-1.0, 1.0, size=n) * SHAKE_ROTATION_DEG * px / 30.0
    zoom = 1.0 + rng.uniform(-1.0, 1.0, size=n) * SHAKE_ZOOM * px / 30.0
    return np.stack([_similarity(t[i, 0], t[i, 1], rot[i], zoom[i], W / 2.0, H / 2.0) for i in range(n)])


def _out_of_view_shifts(p: Perturbation, boxes: np.ndarray, size: tuple[int, int], name: str) -> tuple[np.ndarray, range]:
    """Per-frame (dx, dy) of the pan and the frames where the target is meant to be out of view."""
    W, H = size
    n = boxes.shape[0]
    N = int(p.value)
    ramp = PAN_RAMP
    if n < N + 2 * ramp + 2:
        raise ValueError(f"perturbation {p.text}: sequence {name!r} has {n} frames, too few for {N} frames out "
                         f"of view plus {ramp}-frame pans out and back")
    rng = p.rng(name)
    start = int(rng.integers(1 + ramp, n - N - ramp + 1))  # first frame out of view
    shifts = np.zeros((n, 2))
    ref = boxes[start - ramp - 1]
    if not np.isfinite(ref).all():
        finite = np.flatnonzero(np.isfinite(boxes).all(axis=1))
        ref = boxes[finite[np.argmin(np.abs(finite - start))]]
    x, y, w, h = ref
    # slide towards the nearest border; each frame's shift is measured on its own box, so exactly the
    # N frames are out (the box beyond the border by a margin) and the ramp frames partly in view
    exits = {"left": lambda b: b[0] + b[2], "right": lambda b: W - b[0], "up": lambda b: b[1] + b[3],
             "down": lambda b: H - b[1]}
    side = min(exits, key=lambda k: exits[k](ref))
    direction = np.array({"left": (-1, 0), "right": (1, 0), "up": (0, -1), "down": (0, 1)}[side], dtype=np.float64)
    margin = 0.25 * min(W, H)

    def exit_distance(i: int) -> float:
        b = boxes[i] if np.isfinite(boxes[i]).all() else ref
        return float(exits[side](b))

    for k in range(ramp):
        a = (k + 1) / (ramp + 1)  # < 1: the box still overlaps the view
        shifts[start - ramp + k] = a * exit_distance(start - ramp + k) * direction
        shifts[start + N + ramp - 1 - k] = a * exit_distance(start + N + ramp - 1 - k) * direction
    for i in range(start, start + N):
        shifts[i] = (exit_distance(i) + margin) * direction
    return shifts, range(start, start + N)


def _occlusion(p: Perturbation, boxes: np.ndarray, visible: np.ndarray, size: tuple[int, int], name: str
               ) -> tuple[range, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Frames covered, and per frame the (destination, source) rectangles ``x0, y0, x1, y1`` of the patch."""
    W, H = size
    n = boxes.shape[0]
    N = int(p.value)
    if n < N + 2:
        raise ValueError(f"perturbation {p.text}: sequence {name!r} has {n} frames, too few to occlude {N}")
    rng = p.rng(name)
    start = int(rng.integers(1, n - N + 1))
    rects: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    angle = float(rng.uniform(0, 2 * math.pi))
    for i in range(start, start + N):
        if not visible[i]:
            continue
        x, y, w, h = boxes[i]
        cx, cy = x + w / 2.0, y + h / 2.0
        pw, ph = max(2.0, w * OCCLUSION_MARGIN), max(2.0, h * OCCLUSION_MARGIN)
        dst = np.array([cx - pw / 2, cy - ph / 2, cx + pw / 2, cy + ph / 2])
        dst = np.round(np.clip(dst, [0, 0, 0, 0], [W, H, W, H])).astype(int)
        dw, dh = dst[2] - dst[0], dst[3] - dst[1]
        if dw < 1 or dh < 1:
            continue
        # the source: the same size, 3 patch sizes away in a fixed random direction, inside the frame
        r = 3.0 * max(pw, ph)
        sx = int(round(min(max(cx + r * math.cos(angle) - dw / 2, 0), W - dw)))
        sy = int(round(min(max(cy + r * math.sin(angle) - dh / 2, 0), H - dh)))
        rects[i] = (dst, np.array([sx, sy, sx + dw, sy + dh]))
    return range(start, start + N), rects


# --------------------------------------------------------------------------------------------------
# sequences
# --------------------------------------------------------------------------------------------------
class _PerturbedFrames:
    """Picklable frame loader of a perturbed sequence (``eval --workers`` sends it to processes)."""

    def __init__(self, base: Sequence, mats: Optional[np.ndarray], borders: Optional[np.ndarray],
                 patches: dict[int, tuple[np.ndarray, np.ndarray]], size: tuple[int, int]) -> None:
        self.base = base
        self.mats = mats
        self.borders = borders  # per frame: True = constant black border (a pan), False = replicate
        self.patches = patches
        self.size = size

    def __call__(self, index: int) -> np.ndarray:
        img = self.base.frame(index)
        if self.mats is not None:
            m = self.mats[index]
            if not np.array_equal(m, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])):
                black = self.borders is not None and bool(self.borders[index])
                img = cv2.warpAffine(img, m, self.size, flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT if black else cv2.BORDER_REPLICATE,
                                     borderValue=(0, 0, 0))
        patch = self.patches.get(index)
        if patch is not None:
            (dx0, dy0, dx1, dy1), (sx0, sy0, sx1, sy1) = patch
            img = img.copy() if not img.flags.writeable else img
            img[dy0:dy1, dx0:dx1] = img[sy0:sy1, sx0:sx1].copy()
        return img


def perturb_sequence(seq: Sequence, perturbations: Seq[Perturbation]) -> Sequence:
    """``seq`` with ``perturbations`` applied (module docstring); ``seq`` itself when there are none."""
    perts = sorted(perturbations, key=lambda p: KINDS.index(p.kind))
    if not perts:
        return seq
    by_kind = {p.kind: p for p in perts}
    base = seq
    if "frame_drop" in by_kind:
        k = int(by_kind["frame_drop"].value)
        base = seq.subset(range(0, len(seq), k))
        if len(base) < 2:
            raise ValueError(f"perturbation frame_drop={k}: sequence {seq.name!r} has {len(seq)} frames; keeping "
                             f"every {k}-th leaves {len(base)}")
    first = base.frame(0)
    H, W = first.shape[:2]
    size = (W, H)
    n = len(base)
    boxes = base.boxes.copy()
    visible = base.visible.copy()
    mats = np.tile(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), (n, 1, 1))
    borders = np.zeros(n, dtype=bool)
    geometric = False
    extra_frames: dict[str, Any] = {}
    if "out_of_view" in by_kind:
        shifts, out = _out_of_view_shifts(by_kind["out_of_view"], boxes, size, seq.name)
        for i in range(n):
            if shifts[i].any():
                mats[i] = _compose(np.array([[1.0, 0.0, shifts[i, 0]], [0.0, 1.0, shifts[i, 1]]]), mats[i])
                borders[i] = True
        geometric = True
        extra_frames["out_of_view"] = (out.start, out.stop)
    if "camera_shake" in by_kind:
        shake = _shake_matrices(by_kind["camera_shake"], base, size)
        mats = np.stack([_compose(shake[i], mats[i]) for i in range(n)])
        geometric = True
    if geometric:
        boxes = _map_boxes(boxes, mats)
        inside = (boxes[:, 0] < W) & (boxes[:, 1] < H) & (boxes[:, 0] + boxes[:, 2] > 0) & (boxes[:, 1] + boxes[:, 3] > 0)
        visible &= np.where(np.isfinite(boxes).all(axis=1), inside, False)
    patches: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if "occlusion" in by_kind:
        covered, patches = _occlusion(by_kind["occlusion"], boxes, visible, size, seq.name)
        visible[covered.start:covered.stop] = False
        extra_frames["occlusion"] = (covered.start, covered.stop)
    if not np.isfinite(boxes[0]).all() or not visible[0]:
        raise ValueError(f"perturbation {perturbation_label(perts)}: sequence {seq.name!r} lost its first-frame box")
    loader = _PerturbedFrames(base, mats if geometric else None, borders if geometric else None, patches, size)
    extra = dict(base.extra)
    extra["perturbations"] = perturbation_label(perts)
    extra["perturbed_frames"] = extra_frames
    extra["source_digest"] = seq.digest()
    return Sequence(name=seq.name, frames=[], boxes=boxes, visible=visible, dataset=seq.dataset,
                    attributes=dict(seq.attributes), frame_attributes={k: np.asarray(v) for k, v in base.frame_attributes.items()},
                    extra=extra, loader=loader, num_frames=n)


def perturb_sequences_or_report(sequences: Iterable[Sequence], perturbations: Seq[Perturbation]
                                ) -> tuple[list[Sequence], list[BrokenSequence]]:
    """:func:`perturb_sequence` of each; a sequence that cannot take them (too short, say) is returned
    as a :class:`BrokenSequence` with the reason instead of stopping the others."""
    out: list[Sequence] = []
    bad: list[BrokenSequence] = []
    for s in sequences:
        try:
            out.append(perturb_sequence(s, perturbations))
        except (ValueError, OSError) as exc:
            bad.append(BrokenSequence(s.name, str(exc)))
    return out, bad
