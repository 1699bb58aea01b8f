"""``comet-tracker demo``: the main job on the bundled default model, offline, in a couple of minutes.

It generates a small-object aerial clip with exact ground truth (real aerial photo backgrounds from
Debian's ``opencv-doc`` when installed, procedural scenes otherwise; camera motion, look-alike
distractors), tracks it with ``comet-lite0`` and with OpenCV's CSRT, and writes into ``--output``:

* ``comet.mp4``: the clip annotated with COMET's box (colour = state), CSRT's box and the ground truth;
* ``boxes.txt``: COMET's ``x,y,w,h,score,state`` per frame (the ``track`` command's format), and
  ``csrt_boxes.txt`` / ``groundtruth.txt`` beside it;
* ``metrics.json``: for each tracker the contract's metrics block (P@20, NP@0.2, S@0.5, AUC, fps);
* ``success.png`` and ``precision.png``: both trackers' curves, AUC / P@20 in the legend;
* ``preview.jpg``: one annotated frame with a zoomed inset of the target.

and prints a short table. Nothing is downloaded; the clip is a pure function of ``--seed``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Optional

import cv2
import numpy as np

__all__ = ["DEMO_FRAMES", "demo_sequence", "run_demo"]

DEMO_FRAMES = 150
DEMO_SEED = 2  # a car among look-alikes on a road in a real aerial photo
DEMO_SIZE = (1280, 720)
_COMET_COLOURS = {"tracked": (40, 220, 40), "uncertain": (255, 190, 0), "lost": (255, 60, 60)}
_CSRT_COLOUR = (60, 160, 255)
_GT_COLOUR = (255, 255, 255)


def demo_sequence(seed: int = DEMO_SEED, frames: int = DEMO_FRAMES):
    """The demo clip: a 1280x720 aerial scene with one small moving target and look-alikes.

    Out-of-view stretches are switched off so that every frame is scored; everything else (camera
    motion, distractors, partial occlusion, blur, noise) keeps the generator's defaults.
    """
    from .data.synthetic import SynthConfig, make_sequence

    cfg = SynthConfig(
        width=DEMO_SIZE[0],
        height=DEMO_SIZE[1],
        frames=frames,
        out_of_view_probability=0.0,
        full_occlusion_probability=0.0,
        distractor_probability=1.0,
        min_target_size=12.0,
        max_target_area=0.0015,
        class_weights={"car": 3.0, "truck": 1.0, "bus": 0.5, "person": 0.5, "boat": 1.0, "wakeboarder": 0.5},
        scene_weights={"photo": 0.6, "rural": 0.1, "urban": 0.2, "park": 0.1, "water": 0.0, "flat": 0.0},
    )
    return make_sequence(cfg, seed=seed, frames=frames, name=f"demo_{seed}")


def _rect(img: np.ndarray, box: np.ndarray, colour: tuple[int, int, int], thick: int) -> None:
    x, y, w, h = (float(v) for v in box)
    cv2.rectangle(img, (int(round(x)), int(round(y))), (int(round(x + w)), int(round(y + h))), colour, thick, cv2.LINE_AA)


def _annotate(frame: np.ndarray, index: int, comet: np.ndarray, score: float, state: str,
              csrt: np.ndarray, gt: np.ndarray) -> np.ndarray:
    out = frame.copy()
    if np.all(np.isfinite(gt)):
        _rect(out, gt, _GT_COLOUR, 1)
    _rect(out, csrt, _CSRT_COLOUR, 2)
    _rect(out, comet, _COMET_COLOURS.get(state, (255, 255, 255)), 2)
    lines = [(f"#{index}  COMET (comet-lite0): {state} {score:.2f}", _COMET_COLOURS.get(state, (255, 255, 255))),
             ("CSRT (OpenCV)", _CSRT_COLOUR), ("ground truth", _GT_COLOUR)]
    y = 8
    for text, colour in lines:
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1)
        cv2.rectangle(out, (0, y - 4), (tw + 12, y + th + base + 2), (0, 0, 0), -1)
        cv2.putText(out, text, (6, y + th), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 1, cv2.LINE_AA)
        y += th + base + 8
    return out


def _with_inset(annotated: np.ndarray, raw: np.ndarray, boxes: list[tuple[np.ndarray, tuple[int, int, int]]],
                focus: np.ndarray, zoom: int = 4) -> np.ndarray:
    """``annotated`` with a ``zoom``x view of the raw pixels around ``focus`` in its top-right corner.

    The boxes are redrawn one pixel thin at the zoomed scale, so the target itself stays visible.
    """
    H, W = raw.shape[:2]
    x, y, w, h = (float(v) for v in focus)
    side = int(min(H, W, max(48, 3 * max(w, h))))
    x0 = int(np.clip(x + w / 2 - side / 2, 0, W - side))
    y0 = int(np.clip(y + h / 2 - side / 2, 0, H - side))
    size = min(side * zoom, H // 2)
    f = size / side
    patch = cv2.resize(raw[y0:y0 + side, x0:x0 + side], (size, size), interpolation=cv2.INTER_NEAREST)
    for box, colour in boxes:
        if np.all(np.isfinite(box)):
            bx, by, bw, bh = (float(v) for v in box)
            _rect(patch, np.array([(bx - x0) * f, (by - y0) * f, bw * f, bh * f]), colour, 1)
    out = annotated.copy()
    out[4:4 + size, W - size - 4:W - 4] = patch
    cv2.rectangle(out, (W - size - 5, 3), (W - 4, 4 + size), (255, 255, 255), 1)
    cv2.rectangle(out, (x0, y0), (x0 + side, y0 + side), (255, 255, 255), 1)
    return out


def _scores(name: str, pred: np.ndarray, seq: Any, times: np.ndarray) -> tuple[dict[str, Any], Any]:
    from .eval.metrics import frames_per_second, sequence_curves

    curves = sequence_curves(pred, seq.boxes, seq.visible, name=seq.name)
    block = dict(curves.scores())
    block["fps"] = frames_per_second(times[1:]) or 0.0
    block["frames"] = int(len(seq))
    return {"tracker": name, "dataset": "demo", "overall": block, "sequences": {seq.name: dict(block)}}, curves


def _track_clip(tracker: Any, images: list[np.ndarray], init: np.ndarray) -> dict[str, Any]:
    """Run ``tracker`` over the clip from ``init``: per frame its box, score, state and seconds (row 0:
    the initialisation, timed on its own as the ``track`` command does)."""
    n = len(images)
    boxes = np.empty((n, 4))
    scores = np.zeros(n)
    states = ["init"] * n
    times = np.zeros(n)
    t0 = time.perf_counter()
    tracker.initialize(images[0], init.copy())
    times[0] = time.perf_counter() - t0
    boxes[0], scores[0] = init, 1.0
    for i in range(1, n):
        t0 = time.perf_counter()
        res = tracker.track(images[i])
        times[i] = time.perf_counter() - t0
        boxes[i] = np.asarray(res.box, dtype=np.float64)
        scores[i] = float(res.score) if np.isfinite(res.score) else 0.0
        states[i] = str(res.state)
    return {"boxes": boxes, "scores": scores, "states": states, "times": times}


def _write_boxes(out: Path, comet: dict[str, Any], csrt: dict[str, Any], seq: Any) -> None:
    """``boxes.txt`` (COMET, the ``track`` command's format), ``csrt_boxes.txt`` and ``groundtruth.txt``."""
    from .eval.results import atomic_write_text, format_boxes
    from .track.app import format_row

    rows = [format_row(b, s, st) for b, s, st in zip(comet["boxes"], comet["scores"], comet["states"])]
    atomic_write_text(out / "boxes.txt", "\n".join(rows) + "\n")
    atomic_write_text(out / "csrt_boxes.txt", format_boxes(csrt["boxes"]))
    atomic_write_text(out / "groundtruth.txt", format_boxes(seq.boxes))


def _write_metrics(out: Path, results: dict[str, dict[str, Any]], seq: Any, seed: int) -> dict[str, Any]:
    """``metrics.json`` and both trackers' ``success.png`` / ``precision.png``; returns the metrics."""
    from .eval.plots import plot_precision, plot_success
    from .eval.results import atomic_write_text

    n = len(seq)
    metrics: dict[str, Any] = {"dataset": "demo", "sequence": seq.name, "seed": seed, "frames": n, "trackers": {}}
    curves = {}
    for name, r in results.items():
        block, c = _scores(name, r["boxes"], seq, r["times"])
        metrics["trackers"][name] = block
        curves[name] = c
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    plot_success(curves, out / "success.png", "demo clip")
    plot_precision(curves, out / "precision.png", "demo clip")
    return metrics


def _write_video(out: Path, images: list[np.ndarray], comet: dict[str, Any], csrt: dict[str, Any], seq: Any) -> None:
    """``comet.mp4`` (every frame annotated) and ``preview.jpg`` (the middle frame, with a zoomed inset)."""
    from .data.video import VideoWriter

    def annotated(i: int) -> np.ndarray:
        return _annotate(images[i], i, comet["boxes"][i], comet["scores"][i], comet["states"][i],
                         csrt["boxes"][i], seq.boxes[i])

    with VideoWriter(out / "comet.mp4", 30.0, DEMO_SIZE) as writer:
        for i in range(len(images)):
            writer.write(annotated(i))
    k = len(images) // 2
    shown = [(seq.boxes[k], _GT_COLOUR), (csrt["boxes"][k], _CSRT_COLOUR),
             (comet["boxes"][k], _COMET_COLOURS.get(comet["states"][k], (255, 255, 255)))]
    preview = _with_inset(annotated(k), images[k], shown, seq.boxes[k])
    cv2.imwrite(str(out / "preview.jpg"), cv2.cvtColor(preview, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])


def run_demo(output: str | Path = "demo", frames: Optional[int] = None, seed: Optional[int] = None, device: str = "cpu",
             model: str = "comet-lite0", quiet: bool = False, labels: Optional[dict[str, str]] = None) -> dict[str, Any]:
    """Generate the clip, track it with ``model`` and CSRT, write the outputs; returns metrics.json's content.

    ``labels`` names ``frames`` in messages (the CLI: ``--frames``).
    """
    from . import load_tracker
    from .eval.peers import create_peer

    seed = DEMO_SEED if seed is None else int(seed)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    n = int(frames or DEMO_FRAMES)
    if n < 2:
        raise ValueError(f"{(labels or {}).get('frames', 'frames')}: expected at least 2, got {n}")
    say = (lambda *a: None) if quiet else print
    say(f"demo: generating a {DEMO_SIZE[0]}x{DEMO_SIZE[1]} small-object aerial clip ({n} frames, seed {seed}) ...")
    seq = demo_sequence(seed, n)
    images = [seq.frame(i) for i in range(n)]
    init = seq.boxes[0].copy()
    say(f"demo: target {init[2]:.0f}x{init[3]:.0f} px ({100 * init[2] * init[3] / (DEMO_SIZE[0] * DEMO_SIZE[1]):.3f}% "
        f"of the frame), class {seq.attributes.get('class', '?')}")

    trackers = {model: load_tracker(model, device=device), "csrt": create_peer("csrt")}
    results: dict[str, dict[str, Any]] = {}
    for name, tracker in trackers.items():
        results[name] = _track_clip(tracker, images, init)
        say(f"demo: {name}: {n - 1} frames in {results[name]['times'][1:].sum():.1f} s")

    _write_boxes(out, results[model], results["csrt"], seq)
    metrics = _write_metrics(out, results, seq, seed)
    _write_video(out, images, results[model], results["csrt"], seq)

    say("")
    say(f"{'tracker':<14} {'AUC':>6} {'P@20':>6} {'S@0.5':>6} {'FPS':>6}")
    for name, block in metrics["trackers"].items():
        o = block["overall"]
        say(f"{name:<14} {o['auc']:6.3f} {o['precision']:6.3f} {o['success_rate']:6.3f} {o['fps']:6.1f}")
    say(f"\nwrote {out}/comet.mp4, boxes.txt, metrics.json, success.png, precision.png, preview.jpg")
    return metrics
