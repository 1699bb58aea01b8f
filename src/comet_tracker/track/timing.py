"""Per-stage wall and CPU time of the tracker (``Tracker.timings``), for benchmarks.

Timing never changes what the tracker computes: the counters are read and written around the
stages of :meth:`~comet_tracker.track.tracker.Tracker.track` and ``initialize`` only.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Iterator, Optional

import torch

__all__ = ["StageTimings"]


class StageTimings:
    """Cumulative wall time per tracking stage, for benchmarks (``Tracker.timings``).

    Wall time (``seconds``) and process CPU time (``cpu_seconds``, all threads) are both kept: on a
    shared machine the CPU time per frame is the steadier measure of the work done.

    Stages of :meth:`Tracker.track`: ``crop`` (search-region extraction and upload), ``backbone``,
    ``classifier`` (scoring, localisation, memory update and filter CG), ``refinement`` (the head's
    test features and Algorithm 2) and ``other`` (the rest of the frame). :meth:`Tracker.initialize`
    is timed separately (``init_seconds`` and ``init_stages``). On CUDA the device is synchronised at
    stage boundaries so the split is real.

    With ``overlap_stages`` some work runs on a worker thread: wall times are then those of the
    calling thread (waiting for the worker counts in the stage that waits), and process CPU time is
    charged to whichever stage the calling thread is in meanwhile. The per-frame totals stay exact;
    for a clean per-stage CPU split, time with ``overlap_stages=False``.
    """

    STAGES = ("crop", "backbone", "classifier", "refinement", "other")

    def __init__(self, device: torch.device | None = None) -> None:
        self._sync = device is not None and device.type == "cuda"
        self.reset()

    def reset(self) -> None:
        """Zero every counter."""
        self.seconds: dict[str, float] = {s: 0.0 for s in self.STAGES}
        self.cpu_seconds: dict[str, float] = {s: 0.0 for s in self.STAGES}
        self.frames = 0
        self.total_seconds = 0.0
        self.total_cpu_seconds = 0.0
        self.worker_cpu_seconds = 0.0  # CPU of the tasks run on the worker thread (overlap_stages)
        self.init_seconds = 0.0
        self.init_stages: dict[str, float] = {}
        self.initializations = 0

    def _now(self) -> float:
        if self._sync:
            torch.cuda.synchronize()
        return time.perf_counter()

    @contextmanager
    def stage(self, name: str, table: Optional[dict[str, float]] = None) -> Iterator[None]:
        """Time a block as stage ``name`` (in ``table`` instead of the frame's stages, e.g. ``init_stages``)."""
        t0 = self._now()
        c0 = time.process_time()
        try:
            yield
        finally:
            target = self.seconds if table is None else table
            target[name] = target.get(name, 0.0) + self._now() - t0
            if table is None:
                self.cpu_seconds[name] += time.process_time() - c0

    @contextmanager
    def frame(self) -> Iterator[None]:
        """Time one ``track`` call: a frame, its total wall and CPU time, and what its stages left
        out as ``other``. A call that raises is not counted."""
        t_start = time.perf_counter()
        c_start = time.process_time()
        staged_before = self.staged_seconds()
        staged_cpu_before = self.staged_seconds(cpu=True)
        yield
        elapsed = time.perf_counter() - t_start
        self.frames += 1
        self.total_seconds += elapsed
        self.seconds["other"] += max(0.0, elapsed - (self.staged_seconds() - staged_before))
        cpu = time.process_time() - c_start
        self.total_cpu_seconds += cpu
        self.cpu_seconds["other"] += max(0.0, cpu - (self.staged_seconds(cpu=True) - staged_cpu_before))

    @contextmanager
    def initialization(self) -> Iterator[None]:
        """Time one ``initialize`` call (``init_seconds``, ``initializations``). A call that raises is not counted."""
        t_start = time.perf_counter()
        yield
        self.init_seconds += time.perf_counter() - t_start
        self.initializations += 1

    def staged_seconds(self, cpu: bool = False) -> float:
        """Seconds (wall, or CPU with ``cpu``) spent in the explicitly timed stages (all but ``other``)."""
        table = self.cpu_seconds if cpu else self.seconds
        return sum(v for k, v in table.items() if k != "other")

    def summary(self) -> dict[str, Any]:
        """Per-frame milliseconds, shares of the frame time, and frames per second of ``track``."""
        n = max(self.frames, 1)
        total = self.total_seconds
        return {
            "frames": self.frames,
            "fps": self.frames / total if total > 0 else float("nan"),
            "ms_per_frame": 1000.0 * total / n,
            "cpu_ms_per_frame": 1000.0 * self.total_cpu_seconds / n,
            "worker_cpu_ms_per_frame": 1000.0 * self.worker_cpu_seconds / n,
            "ms": {k: 1000.0 * v / n for k, v in self.seconds.items()},
            "cpu_ms": {k: 1000.0 * v / n for k, v in self.cpu_seconds.items()},
            "share": {k: (v / total if total > 0 else float("nan")) for k, v in self.seconds.items()},
            "init_ms": 1000.0 * self.init_seconds / max(self.initializations, 1),
            "init_stages_ms": {k: 1000.0 * v / max(self.initializations, 1) for k, v in self.init_stages.items()},
        }
