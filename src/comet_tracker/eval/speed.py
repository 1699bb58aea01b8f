"""``comet-tracker bench``: end-to-end and per-stage tracking speed, with the hardware stated.

What is measured, on the same frames for every tracker:

* **frames**: generated 1280 x 720 aerial clips with small targets (:mod:`comet_tracker.data.synthetic`),
  written as JPEG files first so that decoding is real; with ``--real DIR``, also every sequence of a
  ``folder`` dataset (e.g. ``/work/shared/data/real``).
* **pipeline pass** (the tracker as configured, ``overlap_stages`` on by default): a reader thread
  decodes the next frames while the tracker works, as a video application would; ``end-to-end fps``
  is frames over the wall time from the first tracked frame's decode to the last result, and
  ``tracking fps`` counts the time inside ``track()`` only.
* **sequential pass** (same tracker with ``overlap_stages=False``, frames decoded in line): the
  per-stage process-CPU milliseconds -- decode, crop, backbone, classifier, refinement, rest -- with
  no two stages running at once, so the split is clean.
* **CSRT** (OpenCV's ``TrackerCSRT``, :mod:`comet_tracker.eval.peers`) on the same decoded frames:
  its tracking and end-to-end fps, and the speed ratio.

On a shared machine wall times depend on what else runs; CPU times much less. So the report also
gives the frame rate the measured CPU work allows on an otherwise idle machine: the larger of the
calling thread's CPU per frame (the critical path) and the total CPU per frame spread over the
usable cores (plus decoding, which a reader thread overlaps). The load average is printed next to it.

Until the trained ``comet-lite0`` head is installed, the default model is benchmarked with a
random-weight head saved through :func:`~comet_tracker.models.checkpoint.save_head` and loaded with
``load_tracker(path)``. Its IoU and CLE output layers are zeroed, so refinement leaves the classifier's
box in place (a random head would steer the box away, the target would be lost and refinement would
stop running, flattering the speed): every operation a trained head runs is still run, on the same
shapes. The report says so. ``--model PATH`` benchmarks any head checkpoint.
"""
from __future__ import annotations

import math
import queue
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence as Seq

import cv2
import numpy as np
import torch

from ..config import parse_overrides
from ..data.sequence import read_image
from ..hardware import cpu_isa, cpu_model, system_info
from ..track.config import canonical_overrides
from ..track.tracker import StageTimings, Tracker, load_tracker

__all__ = ["PassResult", "SequenceBench", "BenchReport", "run_bench", "format_report", "system_info", "cpu_model",
           "cpu_isa"]

STAGES = ("decode",) + StageTimings.STAGES
STAGE_LABELS = {"decode": "decode", "crop": "crop", "backbone": "backbone", "classifier": "classifier",
                "refinement": "refinement", "other": "rest"}


# --------------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------------
@dataclass
class PassResult:
    """One tracker over one frame list.

    Attributes:
        frames: tracked frames (the initialisation frame excluded).
        wall_s: wall time from the first tracked frame's decode to the last result.
        track_wall_s: wall time inside ``track()`` / ``update()`` only.
        cpu_s: process CPU over the pass (all threads, decoding included).
        decode_cpu_s: CPU spent decoding (the reader thread's, or in line).
        stage_cpu_ms / stage_wall_ms: per-frame stage milliseconds (COMET only).
        critical_cpu_ms: CPU per frame of the thread that calls ``track()`` (COMET only).
        states: tracker state counts.
    """

    frames: int
    wall_s: float
    track_wall_s: float
    cpu_s: float
    decode_cpu_s: float
    stage_cpu_ms: dict[str, float] = field(default_factory=dict)
    stage_wall_ms: dict[str, float] = field(default_factory=dict)
    critical_cpu_ms: float = float("nan")
    states: Counter = field(default_factory=Counter)

    def merged(self, other: "PassResult") -> "PassResult":
        """This pass and ``other`` as one (frame-weighted per-frame figures)."""
        n = self.frames + other.frames

        def mix(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
            return {k: (a.get(k, 0.0) * self.frames + b.get(k, 0.0) * other.frames) / max(n, 1) for k in {**a, **b}}

        crit = (self.critical_cpu_ms * self.frames + other.critical_cpu_ms * other.frames) / max(n, 1)
        return PassResult(
            n, self.wall_s + other.wall_s, self.track_wall_s + other.track_wall_s, self.cpu_s + other.cpu_s,
            self.decode_cpu_s + other.decode_cpu_s, mix(self.stage_cpu_ms, other.stage_cpu_ms),
            mix(self.stage_wall_ms, other.stage_wall_ms), crit, self.states + other.states,
        )  # fmt: skip

    @property
    def cpu_ms(self) -> float:
        """Process CPU per frame, decoding included."""
        return 1000.0 * self.cpu_s / max(self.frames, 1)

    @property
    def track_cpu_ms(self) -> float:
        """Process CPU per frame, decoding excluded."""
        return 1000.0 * (self.cpu_s - self.decode_cpu_s) / max(self.frames, 1)

    @property
    def fps(self) -> float:
        """End-to-end frames per second (decoding included)."""
        return self.frames / self.wall_s if self.wall_s > 0 else float("nan")

    @property
    def tracking_fps(self) -> float:
        """Frames per second of the tracker calls alone."""
        return self.frames / self.track_wall_s if self.track_wall_s > 0 else float("nan")


@dataclass
class SequenceBench:
    """Everything measured on one group of sequences (the synthetic clip, or a real dataset)."""

    name: str
    sequences: list[str]
    size: tuple[int, int]
    pipeline: PassResult
    sequential: PassResult
    csrt: Optional[PassResult]

    def idle_fps(self, cores: int) -> float:
        """Frame rate the measured CPU work allows on ``cores`` otherwise idle cores (see the module docstring)."""
        total_ms = self.sequential.cpu_ms  # decode included
        crit = self.pipeline.critical_cpu_ms
        bound = max(crit if math.isfinite(crit) else 0.0, total_ms / max(cores, 1))
        return 1000.0 / bound if bound > 0 else float("nan")


@dataclass
class BenchReport:
    system: dict[str, Any]
    model: str
    model_note: str
    tracker_info: dict[str, Any]
    results: list[SequenceBench]


# --------------------------------------------------------------------------------------------------
# frames
# --------------------------------------------------------------------------------------------------
@dataclass
class FrameSource:
    """A sequence as frame files, with the first frame's box to initialise on."""

    name: str
    paths: list[Path]
    init_box: np.ndarray


def synthetic_sources(folder: Path, frames: int, seed: int = 1, width: int = 1280, height: int = 720) -> list[FrameSource]:
    """Render one ``width x height`` clip of ``frames + 1`` frames with a small target as JPEG files."""
    from ..data.synthetic import SynthConfig, make_sequence

    cfg = SynthConfig(
        width=width, height=height, min_target_size=12.0, max_target_area=0.0015,
        out_of_view_probability=0.0, full_occlusion_probability=0.0,
    )  # fmt: skip
    seq = make_sequence(cfg, seed, frames + 1, name=f"synthetic_{width}x{height}_seed{seed}")
    img_dir = folder / seq.name / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(frames + 1):
        p = img_dir / f"{k + 1:06d}.jpg"
        if not cv2.imwrite(str(p), cv2.cvtColor(seq.frame(k), cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]):
            raise RuntimeError(f"could not write benchmark frame {p}")
        paths.append(p)
    return [FrameSource(seq.name, paths, np.asarray(seq.boxes[0], dtype=np.float64))]


def folder_sources(root: Path, frames: int, name: str = "root") -> list[FrameSource]:
    """Every sequence of a ``folder`` dataset, each cut to its first ``frames + 1`` frames (``name``: what
    messages call ``root``)."""
    from ..data import folder

    out = []
    for seq in folder.load(root):
        box = np.asarray(seq.boxes[0], dtype=np.float64)
        if not (np.all(np.isfinite(box)) and box[2] > 0 and box[3] > 0):
            continue  # no first-frame box to start from
        paths = [Path(p) for p in seq.frames[: frames + 1]]
        if len(paths) >= 2:
            out.append(FrameSource(seq.name, paths, box))
    if not out:
        raise ValueError(f"{name}: no sequence under {root} has two frames and a first-frame box")
    return out


class _Prefetcher:
    """Decode frame files on a reader thread, a few frames ahead (OpenCV releases the GIL)."""

    def __init__(self, paths: Seq[Path], depth: int = 3) -> None:
        self._paths = list(paths)
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self.cpu_s = 0.0
        self._thread = threading.Thread(target=self._run, name="bench-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        c0 = time.thread_time()
        try:
            for p in self._paths:
                self._q.put(read_image(p))
        except BaseException as e:  # surfaced in the consumer
            self._q.put(e)
        finally:
            self.cpu_s = time.thread_time() - c0

    def __iter__(self) -> Iterable[np.ndarray]:
        for _ in self._paths:
            item = self._q.get()
            if isinstance(item, BaseException):
                raise item
            yield item
        self._thread.join()


# --------------------------------------------------------------------------------------------------
# passes
# --------------------------------------------------------------------------------------------------
def _comet_pass(tracker: Tracker, sources: list[FrameSource], prefetch: bool) -> PassResult:
    tm = tracker.timings
    frames = 0
    wall = track_wall = cpu = decode_cpu = 0.0
    stage_cpu = dict.fromkeys(StageTimings.STAGES, 0.0)
    stage_wall = dict.fromkeys(StageTimings.STAGES, 0.0)
    critical = 0.0
    states: Counter = Counter()
    for src in sources:
        tracker.initialize(read_image(src.paths[0]), src.init_box)
        tm.reset()
        rest = src.paths[1:]
        c0 = time.process_time()
        t0 = time.perf_counter()
        if prefetch:
            reader = _Prefetcher(rest)
            images: Iterable[np.ndarray] = iter(reader)
        else:
            images = (read_image(p) for p in rest)
        main_decode = 0.0
        t_track = 0.0
        main_thread_cpu = 0.0
        it = iter(images)
        for _ in rest:
            d0 = time.thread_time()
            img = next(it)
            main_decode += time.thread_time() - d0
            s0 = time.perf_counter()
            m0 = time.thread_time()
            out = tracker.track(img)
            main_thread_cpu += time.thread_time() - m0
            t_track += time.perf_counter() - s0
            states[out.state] += 1
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        decode_cpu += reader.cpu_s if prefetch else main_decode
        track_wall += t_track
        n = len(rest)
        frames += n
        for k in StageTimings.STAGES:
            stage_cpu[k] += 1000.0 * tm.cpu_seconds[k]
            stage_wall[k] += 1000.0 * tm.seconds[k]
        critical += 1000.0 * main_thread_cpu
    n = max(frames, 1)
    stage_cpu_ms = {"decode": 1000.0 * decode_cpu / n, **{k: v / n for k, v in stage_cpu.items()}}
    stage_wall_ms = {k: v / n for k, v in stage_wall.items()}
    return PassResult(frames, wall, track_wall, cpu, decode_cpu, stage_cpu_ms, stage_wall_ms, critical / n, states)


def _csrt_pass(sources: list[FrameSource]) -> Optional[PassResult]:
    from .peers import OpenCVTracker

    try:
        peer = OpenCVTracker("csrt")
    except (ValueError, AttributeError, cv2.error):  # an OpenCV build without the contrib trackers
        return None
    frames = 0
    wall = track_wall = cpu = decode_cpu = 0.0
    states: Counter = Counter()
    for src in sources:
        peer.initialize(read_image(src.paths[0]), src.init_box)
        c0 = time.process_time()
        t0 = time.perf_counter()
        for p in src.paths[1:]:
            d0 = time.thread_time()
            img = read_image(p)
            decode_cpu += time.thread_time() - d0
            s0 = time.perf_counter()
            out = peer.track(img)
            track_wall += time.perf_counter() - s0
            states[out.state] += 1
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        frames += len(src.paths) - 1
    return PassResult(frames, wall, track_wall, cpu, decode_cpu, states=states)


# --------------------------------------------------------------------------------------------------
# model
# --------------------------------------------------------------------------------------------------
def _inert_random_head(variant: str, backbone: str, folder: Path) -> Path:
    """A random-weight head (seed 0) with zeroed IoU/CLE output layers, saved with ``save_head``."""
    from ..models.checkpoint import save_head
    from ..models.comet_net import build_network

    gen_state = torch.random.get_rng_state()
    try:
        torch.manual_seed(0)
        net = build_network(variant, backbone).eval()
    finally:
        torch.random.set_rng_state(gen_state)
    with torch.no_grad():
        heads = [net.iou_predictor] if net.is_atom else [net.iou_head] + ([net.cle_head] if net.cle_head is not None else [])
        for h in heads:
            h.weight.zero_()
            if h.bias is not None:
                h.bias.zero_()
    path = folder / f"random-{variant}-{backbone}.safetensors"
    save_head(net, path, {"description": "benchmark only: random weights, zeroed IoU/CLE output layers"})
    return path


def load_bench_tracker(model: str, device: str, folder: Path, **overrides: Any) -> tuple[Tracker, str, Callable[..., Tracker]]:
    """``(tracker, note, make)``: the model's tracker, a line saying which head it is, and a
    factory that rebuilds it with other config overrides (the sequential pass)."""
    from ..models import zoo

    target: str = model
    note = f"head: {model}"
    try:
        tracker = load_tracker(target, device, **overrides)
    except FileNotFoundError as e:
        try:
            entry = zoo.get_entry(model)
        except (ValueError, KeyError):
            raise e from None
        if not entry.bundled:
            raise
        target = str(_inert_random_head(entry.variant, entry.backbone, folder))
        note = (
            f"head: RANDOM WEIGHTS ({entry.variant} on {entry.backbone}, IoU/CLE output layers zeroed) -- the trained "
            f"{model} head is not installed; speed is that of the real network, accuracy is meaningless"
        )
        tracker = load_tracker(target, device, **overrides)

    def make(**more: Any) -> Tracker:
        return load_tracker(target, device, **{**canonical_overrides(overrides), **canonical_overrides(more)})

    return tracker, note, make


# --------------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------------
def _backbone_description(backbone: Any) -> str:
    """``efficientnet_lite0 via onnx float32 (2 intra-op threads)``: what runs the backbone."""
    return (f"{backbone.spec.name} via {getattr(backbone, 'backend', 'torch')} {getattr(backbone, 'precision', 'float32')}"
            f" ({getattr(backbone, 'threads', '?')} intra-op threads)")


def run_bench(
    model: str = "comet-lite0",
    frames: int = 100,
    threads: Optional[int] = None,
    device: str = "cpu",
    real: Optional[Path] = None,
    seed: int = 1,
    csrt: bool = True,
    log: Callable[[str], None] = lambda s: None,
    tracker_overrides: Optional[dict[str, Any]] = None,
    labels: Optional[dict[str, str]] = None,
) -> BenchReport:
    """Measure everything the module docstring lists; ``log`` receives progress lines.

    ``tracker_overrides``: ``TrackerConfig`` fields for the COMET tracker (``--set``), e.g. to time
    ``box_refinement_iter=0`` or ``CG_iter=0`` against the defaults; the report names them.
    ``labels`` names ``frames``, ``threads`` and ``real`` in messages (the CLI: its flags).
    """
    name_of = dict(labels or {})
    if not isinstance(frames, int) or frames < 2:
        raise ValueError(f"{name_of.get('frames', 'frames')}: expected an integer >= 2, got {frames!r}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"{name_of.get('threads', 'threads')}: expected a positive integer, got {threads!r}")
    if real is not None and not Path(real).is_dir():
        raise FileNotFoundError(f"{name_of.get('real', 'real')}: folder not found: {real}")
    if threads is not None:
        torch.set_num_threads(threads)
    overrides: dict[str, Any] = {}
    if threads is not None:
        overrides["runtime.backbone_threads"] = threads
    overrides.update(canonical_overrides(tracker_overrides or {}))
    with tempfile.TemporaryDirectory(prefix="comet-bench-") as tmp:
        folder = Path(tmp)
        log(f"loading {model} on {device} ...")
        tracker, note, make = load_bench_tracker(model, device, folder, **overrides)
        if tracker_overrides:
            note += "; overrides: " + ", ".join(f"{k}={v!r}" for k, v in tracker_overrides.items())
        sequential = make(overlap_stages=False)
        groups: list[tuple[str, list[FrameSource]]] = []
        log(f"rendering {frames + 1} synthetic 1280x720 frames (JPEG) ...")
        groups.append(("synthetic 1280x720", synthetic_sources(folder, frames, seed)))
        if real is not None:
            groups.append((f"real: {real}", folder_sources(Path(real), frames, name_of.get('real', 'real'))))
        # warm-up: ONNX exports / sessions and the first-call costs of every path
        warm = groups[0][1][0]
        for t in (tracker, sequential):
            t.initialize(read_image(warm.paths[0]), warm.init_box)
            for p in warm.paths[1 : min(6, len(warm.paths))]:
                t.track(read_image(p))
        results = []
        for name, sources in groups:
            size = read_image(sources[0].paths[0]).shape[1::-1]
            pipe = seq = peer = None
            # sequence by sequence, the three passes back to back: on a shared machine the load
            # drifts, and what is compared should see the same load
            for src in sources:
                log(f"{name}: {src.name}: COMET pipeline, COMET sequential{', CSRT' if csrt else ''} ...")
                p1 = _comet_pass(tracker, [src], prefetch=True)
                p2 = _comet_pass(sequential, [src], prefetch=False)
                p3 = _csrt_pass([src]) if csrt else None
                pipe = p1 if pipe is None else pipe.merged(p1)
                seq = p2 if seq is None else seq.merged(p2)
                if p3 is not None:
                    peer = p3 if peer is None else peer.merged(p3)
            assert pipe is not None and seq is not None
            results.append(SequenceBench(name, [s.name for s in sources], (int(size[0]), int(size[1])), pipe, seq, peer))
        cfg = tracker.config
        info = {
            "device": str(tracker.device),
            "backbone": _backbone_description(tracker.backbone),
            "head_test_stream": getattr(tracker._test_stream, "backend", "none"),
            "closed_form_box_gradients": bool(cfg.closed_form_box_gradients and getattr(tracker.state, "box_head", None) is not None),
            "overlap_stages": bool(cfg.overlap_stages),
            "small_op_threads": cfg.small_op_threads,
            "opencv_threads": cfg.opencv_threads,
            "refinement": f"N={cfg.num_refinement_boxes} boxes, n={cfg.box_refinement_iter} iterations, top-K={cfg.iounet_k}",
        }
        tracker.close()
        sequential.close()
    return BenchReport(system_info(), model, note, info, results)


def _fmt(v: float, digits: int = 1) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _isa_label(isa: dict[str, str]) -> str:
    """``avx512``, or ``avx512, torch avx2`` when torch is held below the hardware (an emulation)."""
    hw, aten = isa.get("hardware", "?"), isa.get("torch", "?")
    return hw if aten in (hw, "default", "unknown") else f"{hw}, torch {aten}"


def format_report(report: BenchReport) -> str:
    """The human-readable table ``comet-tracker bench`` prints."""
    s = report.system
    lines = [
        "comet-tracker bench",
        f"  CPU: {s['cpu']}  ({s['usable_cores']} usable of {s['logical_cores']} logical cores; "
        f"load average {s['load_average']})",
        "  instruction set: " + ", ".join(f"{k} {v}" for k, v in s["isa"].items()),
        f"  torch {s['torch']} ({s['torch_threads']} threads), onnxruntime {s['onnxruntime']}, "
        f"opencv {s['opencv']}, python {s['python']}",
        f"  model: {report.model}",
        f"  {report.model_note}",
    ]
    for k, v in report.tracker_info.items():
        lines.append(f"  {k.replace('_', ' ')}: {v}")
    cores = int(s["usable_cores"])
    for r in report.results:
        p, q = r.pipeline, r.sequential
        lines += [
            "",
            f"{r.name}: {len(r.sequences)} sequence(s), {p.frames} tracked frames, {r.size[0]}x{r.size[1]}",
            f"  states: {dict(p.states)}",
            f"  {'stage':<12}{'CPU ms/frame':>14}{'wall ms/frame':>15}",
            f"  {'':<12}{'(sequential)':>14}{'(pipeline)':>15}",
        ]
        for k in STAGES:
            wall = p.stage_wall_ms.get(k, float("nan")) if k != "decode" else float("nan")
            lines.append(f"  {STAGE_LABELS[k]:<12}{_fmt(q.stage_cpu_ms.get(k, float('nan'))):>14}{_fmt(wall):>15}")
        total_cpu = 1000.0 * q.cpu_s / max(q.frames, 1)
        lines += [
            f"  {'total':<12}{_fmt(total_cpu):>14}{_fmt(1000.0 * p.wall_s / max(p.frames, 1)):>15}",
            f"  COMET  end-to-end {_fmt(p.fps)} fps, tracking only {_fmt(p.tracking_fps)} fps (pipeline, wall); "
            f"sequential {_fmt(q.fps)} fps",
            f"         CPU per frame: calling thread {_fmt(p.critical_cpu_ms)} ms, all threads "
            f"{_fmt(1000.0 * p.cpu_s / max(p.frames, 1))} ms (pipeline) -> about {_fmt(r.idle_fps(cores))} fps "
            f"on {cores} otherwise idle core(s)",
        ]
        if r.csrt is not None:
            c = r.csrt
            comet_cpu = q.track_cpu_ms  # the sequential pass: no stage overlaps
            csrt_cpu = c.track_cpu_ms
            lines += [
                f"  CSRT   end-to-end {_fmt(c.fps)} fps, tracking only {_fmt(c.tracking_fps)} fps, "
                f"CPU {_fmt(csrt_cpu)} ms/frame (decode excluded); states {dict(c.states)}",
                f"  speed ratio COMET/CSRT: end-to-end {_fmt(p.fps / c.fps, 2)}x, tracking only "
                f"{_fmt(p.tracking_fps / c.tracking_fps, 2)}x (wall, same run, same frames)",
                f"  CPU ms per frame, decode excluded, same run [{_isa_label(s['isa'])}]: COMET {_fmt(comet_cpu)}, "
                f"CSRT {_fmt(csrt_cpu)} (COMET/CSRT {_fmt(comet_cpu / csrt_cpu, 2)}x)",
            ]
        else:
            lines.append("  CSRT: not available in this OpenCV build")
    lines += [
        "",
        "Wall times depend on the machine's other load (see the load average); CPU times much less.",
    ]
    return "\n".join(lines)
