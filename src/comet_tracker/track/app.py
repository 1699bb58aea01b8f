"""``comet-tracker track SOURCE``: track one object through a video, folder or webcam.

Writes ``OUTPUT/boxes.txt`` with one ``x,y,w,h,score,state`` row per frame (``%.2f``; row 0 is the
init box, clamped to the frame like every other row, with score 1.00), ``OUTPUT/run.json`` (model,
card, resolved tracker settings, version, source, init box, start/end time, frames and how the run
ended: ``running``, ``complete``, ``interrupted`` or ``failed``) and, with ``--video``,
``OUTPUT/<name>.mp4`` with the box, score and state drawn on every frame. A folder that already holds
results is refused unless ``--force``. Rows reach the disk as they are made and the mp4 is finished
by a child process, so a killed run keeps every row and a playable video up to its last frame.

The init box comes from ``--init``, else from a sequence folder's first ground-truth row, else from
an interactive OpenCV ROI picker when a display and a GUI-enabled OpenCV are available.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import cv2
import numpy as np

__all__ = ["run_track", "parse_box", "select_roi", "gui_available", "draw_annotation", "format_row"]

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


def select_roi(frame: np.ndarray, name: str = "--init") -> np.ndarray:
    """Ask the user to draw the target box on ``frame`` (RGB) with ``cv2.selectROI`` (``name``: what the
    message calls the init box argument when no picker can open)."""
    ok, why = gui_available()
    if not ok:
        raise RuntimeError(
            f"no init box: pass {name} X,Y,W,H (or use a sequence folder with groundtruth.txt); "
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


RUN_FILE = "run.json"


def _existing_results(out_dir: Path, video_name: Optional[str]) -> list[Path]:
    names = ["boxes.txt", RUN_FILE] + ([video_name] if video_name else [])
    return [out_dir / n for n in names if (out_dir / n).exists()]


def _describe_run(out_dir: Path) -> str:
    try:
        old = json.loads((out_dir / RUN_FILE).read_text(encoding="utf-8"))
        return f" (written by model {old.get('model')!r}, {old.get('status')}, {old.get('started')})"
    except (OSError, ValueError, AttributeError):
        return ""


def _init_from_source(source: Any, name: str) -> Optional[np.ndarray]:
    """The source's default init box; a clear error (naming the init argument ``name``) when a sequence
    folder's first row is unusable."""
    if source.init_box is not None:
        return source.init_box
    error = getattr(source, "groundtruth_error", None)
    if error:
        raise ValueError(f"source {source.name!r}: its ground truth gives no init box ({error}); "
                         f"pass the first-frame box with {name} X,Y,W,H")
    gt = getattr(source, "groundtruth", None)
    if gt is not None and len(gt):
        row = ",".join(f"{v:g}" for v in np.asarray(gt[0], dtype=np.float64))
        raise ValueError(
            f"source {source.name!r}: row 1 of its ground truth ({getattr(source, 'groundtruth_file', 'groundtruth.txt')}) "
            f"is {row}, not a box with finite x,y and positive w,h, so it cannot start the tracker; "
            f"pass the first-frame box with {name} X,Y,W,H"
        )
    return None


def _check_init(init: np.ndarray, frame: np.ndarray, flag: str) -> np.ndarray:
    """``init`` checked against the first frame before any model is loaded (the tracker checks again)."""
    from .tracker import init_box_in_image

    H, W = frame.shape[:2]
    try:
        return init_box_in_image(init, W, H)
    except ValueError as exc:
        raise ValueError(f"{flag}: {exc}") from None


def run_track(
    source: str,
    *,
    init: Optional[str | Sequence[float] | np.ndarray] = None,
    model: str = "comet-lite0",
    head: Optional[str | Path] = None,
    output: str | Path = "track_out",
    video: bool = False,
    device: str = "cpu",
    max_frames: Optional[int] = None,
    progress: bool = True,
    force: bool = False,
    overrides: Optional[Mapping[str, Any]] = None,
    command: Optional[Sequence[str]] = None,
    labels: Optional[Mapping[str, str]] = None,
) -> dict[str, Any]:
    """``comet-tracker track``: track one object through ``source`` into ``output``; returns ``run.json``'s content.

    ``source``: a video file, image folder, sequence folder or ``webcam:N``; ``head``: another head under
    ``model``'s zoo preset (``load_tracker``); ``init``: the first-frame box ``(x, y, w, h)`` (or
    ``"X,Y,W,H"``), else the source's first ground-truth row, else the interactive picker; ``overrides``:
    ``TrackerConfig`` fields; ``video``: also an annotated mp4; ``force``: replace an earlier run's results
    in ``output``; ``command``: what ``run.json`` records (default: this process's ``sys.argv``);
    ``labels``: how messages name the arguments (the CLI: its flags, ``{"init": "--init", ...}``).

    Everything is checked before any output is touched: the arguments, the output folder (refused when
    it holds results of an earlier run, unless ``force``), the source, the init box against the
    first frame, the model and the tracker's initialisation. Then ``boxes.txt`` gets one row per
    frame as it is made (line-buffered: a killed run keeps every row it wrote), the video is encoded
    by a child process that finishes the mp4 even if this one is killed, and ``run.json`` records
    the model, its card, the resolved tracker settings, the version and how the run ended.
    """
    from ..data.video import open_source
    from ..files import atomic_write_text, check_output_dir
    from .tracker import check_overrides, load_tracker

    name_of = dict(labels or {})
    init_name, output_name = name_of.get("init", "init"), name_of.get("output", "output")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"{name_of.get('max_frames', 'max_frames')}: expected a positive integer, got {max_frames}")
    init, overrides = _init_argument(init, init_name), dict(overrides or {})
    check_overrides(overrides, name_of.get("overrides", "overrides"))
    out_dir = check_output_dir(output, output_name)
    src = open_source(source)
    with src:
        video_name = f"{src.name or 'track'}.mp4" if video else None
        existing = _existing_results(out_dir, video_name)
        if existing and not force:
            raise ValueError(
                f"{output_name}: {out_dir} already holds results of an earlier run{_describe_run(out_dir)}: "
                f"{', '.join(p.name for p in existing)}; pass {name_of.get('force', 'force')} to replace them, "
                f"or choose another {output_name}"
            )
        frames = iter(src)
        first = next(frames, None)
        if first is None:
            raise ValueError(f"source {source}: no frames could be read")
        flag = init_name
        if init is None:
            init = _init_from_source(src, init_name)
            flag = "ground truth row 1"
        if init is None:
            init = select_roi(first, init_name)
            flag = "ROI"
        init = _check_init(init, first, flag)
        tracker = load_tracker(model, device=device, head=head, **overrides)
        t0 = time.perf_counter()
        tracker.initialize(first, init)  # the last check: a box the tracker refuses touches no output
        t_track = time.perf_counter()
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValueError(f"{output_name}: cannot create {out_dir}: {exc.strerror or exc}") from None
        run_info = _run_info(tracker, model, head, overrides, source, init, device, command)
        atomic_write_text(out_dir / RUN_FILE, json.dumps(run_info, indent=2, default=str) + "\n")
        written, short = _track_frames(tracker, src, first, frames, init, t_track, out_dir, video_name, max_frames,
                                       progress, run_info)
        elapsed = time.perf_counter() - t0
    _print_summary(tracker, model, source, elapsed, out_dir, written, run_info["frames"], short)
    return run_info


def _init_argument(init: Any, name: str) -> Optional[np.ndarray]:
    """``init`` as a float64 ``(4,)`` box (``"X,Y,W,H"`` text is parsed), or None; errors name ``name``."""
    if init is None:
        return None
    if isinstance(init, str):
        return parse_box(init, name)
    box = np.asarray(init, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)) or box[2] <= 0 or box[3] <= 0:
        raise ValueError(f"{name}: expected four numbers x, y, w, h (finite, w and h positive), got {box.tolist()}")
    return box


def _run_info(tracker: Any, model: str, head: Optional[str | Path], overrides: dict[str, Any], source: str,
              init: np.ndarray, device: str, command: Optional[Sequence[str]]) -> dict[str, Any]:
    """``run.json``'s content when tracking starts (``status`` running)."""
    from .._version import __version__
    from ..config import to_dict

    return {
        "model": str(model),
        "head": None if head is None else str(head),
        "tracker": tracker.name,
        "card": {k: v for k, v in getattr(tracker, "card", {}).items() if k != "tracker"},
        "tracker_config": to_dict(tracker.config) if getattr(tracker, "config", None) is not None else None,
        "overrides": overrides,
        "comet_tracker": __version__,
        "source": str(source),
        "init": [float(v) for v in init],
        "device": str(device),
        "command": list(command) if command is not None else list(sys.argv),
        "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "status": "running",
        "frames": None,
    }


def _track_frames(tracker: Any, src: Any, first: np.ndarray, frames: Any, init: np.ndarray, t_track: float,
                  out_dir: Path, video_name: Optional[str], max_frames: Optional[int], progress: bool,
                  run_info: dict[str, Any]) -> tuple[list[Path], Optional[int]]:
    """Track every frame after ``first`` (``tracker`` was initialised on it at ``t_track``), one
    ``boxes.txt`` row each as it is made (and a video frame), then record how the run ended in
    ``run.json`` (``run_info``, updated). Returns the files written besides ``run.json``, and the
    frame count the source announced when it ended before that (else None)."""
    from tqdm import tqdm

    from ..data.video import BackgroundVideoWriter
    from ..files import atomic_write_text
    from .tracker import clamp_to_image

    H, W = first.shape[:2]
    row0 = clamp_to_image(init, W, H)
    total = src.num_frames
    if max_frames is not None:
        total = max_frames if total is None else min(total, max_frames)
    writer = None
    if video_name is not None:
        writer = BackgroundVideoWriter(out_dir / video_name, src.fps, (W, H))
    bar = tqdm(total=total, unit="frame", disable=not progress, dynamic_ncols=True, file=sys.stderr)
    boxes_path = out_dir / "boxes.txt"
    n = 0
    status = "failed"
    try:
        # line-buffered: each row reaches the OS as it is written, so a SIGKILL loses none
        with open(boxes_path, "w", encoding="utf-8", buffering=1) as fh:
            frame: Optional[np.ndarray] = first
            while frame is not None:
                if n == 0:
                    box, score, state = row0, 1.0, "tracked"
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
        status = "complete"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        bar.close()
        if writer is not None:
            writer.close()
        announced = src.num_frames
        short = (status == "complete" and announced is not None and n < announced
                 and (max_frames is None or n < max_frames))
        run_info.update(status=status, frames=n,
                        finished=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
        if short:
            run_info["ended_early"] = f"read {n} of the {announced} frames the source announced"
        atomic_write_text(out_dir / RUN_FILE, json.dumps(run_info, indent=2, default=str) + "\n")
    return [boxes_path] + ([writer.path] if writer is not None else []), (announced if short else None)


def _print_summary(tracker: Any, model: str, source: str, elapsed: float, out_dir: Path, written: list[Path],
                   n: int, announced: Optional[int]) -> None:
    """The lines ``track`` prints at the end: a warning when the source ended before the ``announced``
    frame count (None: it did not), then frames, frame rate, files, and the per-stage times; for a bare
    checkpoint ``model``, a note that it ran with the paper's tracker settings, and how to run it as a preset."""
    import torch

    from ..models.zoo import looks_like_path

    if announced is not None:
        print(f"warning: {source}: read {n} of the {announced} frames its container announces; the file "
              f"ended early (truncated or damaged?), so boxes.txt has {n} rows", file=sys.stderr)
    summary = tracker.timings.summary()
    boxes_path, video = written[0], written[1:]
    print(
        f"tracked {n} frames of {source} with {tracker.name} in {elapsed:.1f} s "
        f"({summary['fps']:.1f} frames/s after init, init {summary['init_ms']:.0f} ms); "
        f"wrote {boxes_path}, {out_dir / RUN_FILE}" + (f" and {video[0]}" if video else "")
    )
    print("per frame, wall ms: " + ", ".join(f"{k} {v:.1f}" for k, v in summary["ms"].items()))
    print("per frame, CPU ms:  " + ", ".join(f"{k} {v:.1f}" for k, v in summary["cpu_ms"].items())
          + f" (total {summary['cpu_ms_per_frame']:.1f}; torch threads {torch.get_num_threads()})")
    if looks_like_path(model) and not (getattr(tracker, "card", None) or {}).get("tracker"):
        print(f"note: {model} is a checkpoint without tracker settings, so it ran with the paper's (288 px crop, "
              f"5 refinement steps, no drone-video settings); --model comet-lite0 --head {model} runs it as the "
              f"default tracker", file=sys.stderr)
