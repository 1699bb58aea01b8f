"""Algorithm 2's size response on held-out frames: where a tracked size settles, and how fast it gets there.

A tracker re-runs Algorithm 2 every frame from its previous box, so what decides scale drift is not
the IoU of one refinement but the map *size in -> size out*. This module measures that map directly.
For every test frame (the calibration protocol's frames, :func:`~comet_tracker.eval.calibration.select_frames`)
and every start factor ``s`` in :data:`START_LOG_AREAS` (log of the start box's area over the GT's):

1. the start box is the GT box scaled in area by ``exp(s)`` about its centre (aspect kept);
2. the search crop is cut the way the tracker cuts it *for that box* (its scale follows the estimate,
   so a too-small box also means a zoomed-in crop), centred near the GT centre;
3. Algorithm 2 runs from the start box exactly as the tracker runs it (the tracker's jitter, steps,
   top-K...), ``repeats`` times with different jitter draws, and the signed ``log(area out / GT area)``
   of each returned box is recorded.

Summaries (over all frames and repeats, medians):

* ``response[s]``: the median output log-area for start ``s``;
* ``bias``: ``response[0]``, what one frame does to a perfectly sized box (a negative value is a
  per-frame shrink that compounds along a sequence);
* ``gain``: the share of a start error Algorithm 2 removes in one frame, ``1 - slope`` of a least-squares
  line through the responses of the starts within ``+-0.5`` (1: corrected in one frame; 0: the size never
  moves; a value near 0 means the tracked size follows the crop, not the target).

A size that drifts while ``bias`` is near 0 points at a small ``gain`` (a lagging size on a growing
target); a non-zero ``bias`` is the head's own preference. Deterministic for a given seed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Iterable, Optional

import numpy as np
import torch

from ..geometry import sample_crop
from .calibration import _frame_rng, select_frames, tracker_crop

if TYPE_CHECKING:  # pragma: no cover
    from ..data.sequence import Sequence
    from ..track.tracker import Tracker

__all__ = ["START_LOG_AREAS", "SizeTransferResult", "size_transfer", "summarize_transfer", "format_transfer"]

#: Start errors (log of start area over GT area): x0.4, x0.63, x1, x1.6, x2.5.
START_LOG_AREAS: tuple[float, ...] = (-0.92, -0.46, 0.0, 0.46, 0.92)
_GAIN_RANGE = 0.5  # starts within this |log area| enter the gain's line fit


@dataclass
class SizeTransferResult:
    """Output log-areas per start factor (``outputs[i]`` for ``START_LOG_AREAS[i]``), per sequence and pooled."""

    label: str
    starts: tuple[float, ...]
    outputs: list[list[float]]
    by_sequence: dict[str, list[list[float]]] = field(default_factory=dict)
    seconds: float = 0.0


def _frame_outputs(tracker: "Tracker", image: np.ndarray, gt: np.ndarray, rng: np.random.Generator,
                   starts: Iterable[float], repeats: int, center_shift: float) -> list[list[float]]:
    from ..track.refine import jitter_boxes, refine_boxes
    from ..track.tracker import refine_kwargs

    cfg = tracker.config
    kw = refine_kwargs(cfg)
    gt_center = gt[:2] + gt[2:] / 2.0
    crop_center = gt_center + rng.uniform(-1.0, 1.0, size=2) * center_shift * math.sqrt(float(gt[2] * gt[3]))
    seeds = rng.integers(0, 2**62, size=repeats)
    out: list[list[float]] = []
    for s in starts:
        wh = gt[2:] * math.exp(s / 2.0)
        start = np.concatenate([gt_center - wh / 2.0, wh])
        T = tracker_crop(tracker, start, crop_center)
        g = np.asarray(T.box_to_crop(gt), dtype=np.float64)
        crop = tracker._to_tensor(sample_crop(image, T)[None])
        with torch.no_grad():
            test = tracker._test_features(tracker.backbone.features(crop))
        predict = tracker.refinement_predictor(test)
        b0 = torch.tensor(T.box_to_crop(start), dtype=torch.float32, device=tracker.device)
        vals = []
        for seed in seeds:
            gen = torch.Generator()
            gen.manual_seed(int(seed))
            res = refine_boxes(predict, jitter_boxes(b0, cfg.num_init_random_boxes, cfg.box_jitter_pos,
                                                     cfg.box_jitter_sz, gen), **kw)
            b = b0.cpu().double().numpy() if res.box is None else res.box.detach().cpu().double().numpy()
            vals.append(math.log(max(float(b[2] * b[3]), 1e-12) / float(g[2] * g[3])))
        out.append(vals)
    return out


def size_transfer(
    tracker: "Tracker",
    sequences: Iterable["Sequence"],
    *,
    frames_per_sequence: int = 8,
    repeats: int = 4,
    seed: int = 0,
    center_shift: float = 0.25,
    starts: tuple[float, ...] = START_LOG_AREAS,
    label: str = "",
    progress: Optional[Callable[[str], None]] = None,
) -> SizeTransferResult:
    """Run the protocol of the module docstring with ``tracker``'s model and settings."""
    if frames_per_sequence < 1 or repeats < 1:
        raise ValueError(f"frames_per_sequence and repeats must be >= 1, got {frames_per_sequence} and {repeats}")
    t0 = time.perf_counter()
    pooled: list[list[float]] = [[] for _ in starts]
    by_seq: dict[str, list[list[float]]] = {}
    for seq in sequences:
        ref, tests = select_frames(seq, frames_per_sequence)
        if ref is None or tests.size == 0:
            continue
        tracker.initialize(seq.frame(ref), seq.boxes[ref])
        mine: list[list[float]] = [[] for _ in starts]
        for fi in tests:
            gt = np.asarray(seq.boxes[int(fi)], dtype=np.float64)
            rng = _frame_rng(seed, seq.name, int(fi))
            for i, vals in enumerate(_frame_outputs(tracker, seq.frame(int(fi)), gt, rng, starts, repeats, center_shift)):
                mine[i].extend(vals)
                pooled[i].extend(vals)
        by_seq[seq.name] = mine
        if progress is not None:
            progress(f"{label or tracker.name}: {seq.name}: {len(tests)} frames")
    return SizeTransferResult(label or tracker.name, tuple(starts), pooled, by_seq, time.perf_counter() - t0)


def summarize_transfer(starts: tuple[float, ...], outputs: list[list[float]]) -> dict[str, Any]:
    """``response`` (median output per start), ``bias`` (the response at start 0) and ``gain`` (module docstring)."""
    med = [float(np.median(v)) if len(v) else float("nan") for v in outputs]
    out: dict[str, Any] = {"starts": list(starts), "response": med, "samples": [len(v) for v in outputs]}
    out["bias"] = med[starts.index(0.0)] if 0.0 in starts else None
    near = [(s, m) for s, m in zip(starts, med) if abs(s) <= _GAIN_RANGE + 1e-9 and math.isfinite(m)]
    if len(near) >= 2 and len({s for s, _ in near}) >= 2:
        x = np.array([s for s, _ in near])
        y = np.array([m for _, m in near])
        slope = float(np.polyfit(x, y, 1)[0])
        out["gain"] = 1.0 - slope
    else:
        out["gain"] = None
    return out


def format_transfer(results: Iterable[SizeTransferResult]) -> str:
    """One line per sequence and an ALL line per model: the response per start, bias and gain."""
    lines = []
    for r in results:
        head = "  ".join(f"{s:+.2f}" for s in r.starts)
        lines.append(f"model {r.label}: Algorithm 2's output log(area / GT area) by start log-area {head}  ({r.seconds:.1f} s)")
        rows = [*r.by_sequence.items(), ("ALL", r.outputs)]
        for name, outs in rows:
            m = summarize_transfer(r.starts, outs)
            resp = "  ".join(f"{v:+.2f}" for v in m["response"])
            gain = "n/a" if m["gain"] is None else f"{m['gain']:.2f}"
            lines.append(f"  {name:20s} {resp}   bias {m['bias']:+.3f}  gain {gain}")
    lines.append("bias: one frame's size change of a perfectly sized box (log area; < 0 shrinks); gain: share "
                 "of a +-0.46 start error removed in one frame (1 - slope)")
    return "\n".join(lines)
