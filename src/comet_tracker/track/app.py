"""``comet-tracker track SOURCE``: track one object through a video, folder or webcam.

Writes ``OUTPUT/boxes.txt`` with one ``x,y,w,h,score,state`` row per frame (``%.2f``; row 0 is the
init box with score 1.00) and, with ``--video``, ``OUTPUT/<name>.mp4`` with the box, score and state
drawn on every frame. The init box comes from ``--init``, else from a sequence folder's first
ground-truth row, else from an interactive OpenCV ROI picker when a display and a GUI-enabled
OpenCV are available.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Optional

import cv2
import numpy as np

__all__ = ["cli_main", "parse_box", "select_roi", "gui_available", "draw_annotation", "format_row"]

_STATE_COLOURS = {"tracked": (0, 220, 0), "uncertain": (255, 190, 0), "lost": (255, 40, 40)}


def parse_box(text: str, name: str = "--init") -> np.ndarray:
    """``"X,Y,W,H"`` -> float64 ``(4,)``; ``ValueError`` naming ``name`` for anything else."""
    parts = [p.strip() for p in str(text).replace(";", ",").split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{name}: expected four numbers X,Y,W,H, got {text!r}") from None
    if len(vals) != 4:
        raise ValueError(f"{name}: expected four numbers X,Y,W,H, got {len(vals)} in {text!r}")
    if not all(math.isfinite(v) for v in vals) or vals[2] <= 0 or vals[3] <= 0:
        raise ValueError(f"{name}: expected finite X,Y and positive W,H, got {text!r}")
    return np.asarray(vals, dtype=np.float64)


def gui_available() -> tuple[bool, str]:
    """Whether an OpenCV window can be opened here, and why not."""
    info = cv2.getBuildInformation()
    gui = ""
    for line in info.splitlines():
        if line.strip().startswith("GUI:"):
            gui = line.split(":", 1)[1].strip()
            break
    if gui.upper() in ("", "NONE", "NO"):
        return False, (
            "this OpenCV build has no GUI support (opencv-python-headless); install opencv-python "
            "for the interactive picker"
        )
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False, "no display (DISPLAY / WAYLAND_DISPLAY is not set)"
    return True, ""


def select_roi(frame: np.ndarray) -> np.ndarray:
    """Ask the user to draw the target box on ``frame`` (RGB) with ``cv2.selectROI``."""
    ok, why = gui_available()
    if not ok:
        raise RuntimeError(
            f"no init box: pass --init X,Y,W,H (or use a sequence folder with groundtruth.txt); "
            f"the interactive picker is unavailable: {why}"
        )
    title = "comet-tracker: drag a box around the target, then press ENTER or SPACE (c cancels)"
    x, y, w, h = cv2.selectROI(title, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), showCrosshair=True, fromCenter=False)
    cv2.destroyWindow(title)
    if w <= 0 or h <= 0:
        raise ValueError("no init box selected in the ROI picker")
    return np.asarray([x, y, w, h], dtype=np.float64)


def format_row(box: np.ndarray, score: float, state: str) -> str:
    """One ``boxes.txt`` row: ``x,y,w,h,score,state`` with two decimals."""
    x, y, w, h = (float(v) for v in box)
    return f"{x:.2f},{y:.2f},{w:.2f},{h:.2f},{float(score):.2f},{state}"


def draw_annotation(frame: np.ndarray, box: np.ndarray, score: float, state: str, index: int) -> np.ndarray:
    """A copy of ``frame`` (RGB) with the box, score, state and frame number drawn."""
    out = frame.copy()
    colour = _STATE_COLOURS.get(state, (255, 255, 255))
    x, y, w, h = (float(v) for v in box)
    thick = max(1, int(round(min(out.shape[:2]) / 400)))
    cv2.rectangle(out, (int(round(x)), int(round(y))), (int(round(x + w)), int(round(y + h))), colour, thick, cv2.LINE_AA)
    label = f"#{index} {state} {score:.2f}"
    scale = max(0.4, min(out.shape[:2]) / 900)
    (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(out, (0, 0), (tw + 8, th + base + 8), (0, 0, 0), -1)
    cv2.putText(out, label, (4, th + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)
    return out


def cli_main(args: argparse.Namespace) -> int:
    """Run ``comet-tracker track`` with parsed ``args`` (flags declared in ``comet_tracker.cli``)."""
    import torch

    from ..config import parse_overrides
    from ..data.video import VideoWriter, open_source
    from .tracker import load_tracker

    max_frames: Optional[int] = args.max_frames
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"--max-frames: expected a positive integer, got {max_frames}")
    init = parse_box(args.init) if args.init is not None else None
    overrides = dict(parse_overrides(getattr(args, "set", None) or []))
    out_dir = Path(args.output)
    source = open_source(args.source)
    with source:
        frames = iter(source)
        first = next(frames, None)
        if first is None:
            raise ValueError(f"source {args.source}: no frames could be read")
        if init is None:
            init = source.init_box
        if init is None:
            init = select_roi(first)
        tracker = load_tracker(args.model, device=args.device, **overrides)
        out_dir.mkdir(parents=True, exist_ok=True)
        total = source.num_frames
        if max_frames is not None:
            total = max_frames if total is None else min(total, max_frames)
        writer = None
        if args.video:
            writer = VideoWriter(out_dir / f"{source.name or 'track'}.mp4", source.fps, (first.shape[1], first.shape[0]))
        from tqdm import tqdm

        bar = tqdm(total=total, unit="frame", disable=bool(args.no_progress), dynamic_ncols=True, file=sys.stderr)
        boxes_path = out_dir / "boxes.txt"
        n = 0
        t0 = time.perf_counter()
        try:
            with boxes_path.open("w") as fh:
                frame: Optional[np.ndarray] = first
                while frame is not None:
                    if n == 0:
                        tracker.initialize(frame, init)
                        t_track = time.perf_counter()
                        box, score, state = np.asarray(init, dtype=np.float64), 1.0, "tracked"
                    else:
                        box, score, state = tracker.track(frame)
                    fh.write(format_row(box, score, state) + "\n")
                    if writer is not None:
                        writer.write(draw_annotation(frame, box, score, state, n))
                    n += 1
                    bar.update(1)
                    if n > 1:
                        bar.set_postfix(fps=f"{(n - 1) / max(time.perf_counter() - t_track, 1e-9):.1f}", state=state)
                    if max_frames is not None and n >= max_frames:
                        break
                    frame = next(frames, None)
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        elapsed = time.perf_counter() - t0
    summary = tracker.timings.summary()
    print(
        f"tracked {n} frames of {args.source} with {tracker.name} in {elapsed:.1f} s "
        f"({summary['fps']:.1f} frames/s after init, init {summary['init_ms']:.0f} ms); "
        f"wrote {boxes_path}" + (f" and {writer.path}" if writer is not None else "")
    )
    print("per frame, wall ms: " + ", ".join(f"{k} {v:.1f}" for k, v in summary["ms"].items()))
    print("per frame, CPU ms:  " + ", ".join(f"{k} {v:.1f}" for k, v in summary["cpu_ms"].items())
          + f" (total {summary['cpu_ms_per_frame']:.1f}; torch threads {torch.get_num_threads()})")
    return 0
