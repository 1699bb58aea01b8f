"""The engine under ``comet-tracker eval`` (:class:`~comet_tracker.eval.runner.Experiment`): track
sequences into result files, in this process or in spawned workers, and say what happened to each.

:func:`evaluate` tracks every (sequence, run) task whose result file is not complete yet, writing
``<seq>.txt``, ``<seq>_time.txt`` and ``<seq>_state.txt`` atomically (layouts in ``eval/results.py``);
:func:`track_sequence` is one-pass evaluation of one sequence; :func:`warm_up` pays a process's
one-time start-up before any frame is timed and :func:`record_startup` keeps it in ``startup.json``.
The module docstring of ``eval/runner.py`` describes the files, seeds, workers and failure isolation.
"""
from __future__ import annotations

import datetime as _dt
import json
import multiprocessing as mp
import os
import pickle
import random
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence as Seq

import numpy as np

from ..data.sequence import Sequence
from .metrics import curves_from_errors, frame_errors
from .results import atomic_write_text, count_rows, run_paths, state_path, write_boxes, write_states, write_times

__all__ = [
    "Task",
    "Outcome",
    "EvalRun",
    "track_sequence",
    "warm_up",
    "record_startup",
    "evaluate",
    "validate_counts",
    "default_threads",
    "STARTUP_FILE",
    "WARM_UP_FRAMES",
]

_THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def validate_counts(runs: Any, workers: Any, threads: Any, labels: Optional[Mapping[str, str]] = None) -> None:
    """``ValueError`` for a ``runs`` or ``workers`` below 1 or a ``threads`` (None: the default) below 1.

    The message names the argument as ``labels`` says (the CLI: ``{"runs": "--runs", ...}``), else by
    its parameter name.
    """
    name = dict(labels or {})
    for key, value, optional in (("runs", runs, False), ("workers", workers, False), ("threads", threads, True)):
        if value is None and optional:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name.get(key, key)}: expected an integer of at least 1, got {value!r}")


# --------------------------------------------------------------------------------------------------
# one sequence
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Task:
    """One (sequence, run) to track and where its files go."""

    sequence: Sequence
    run: int
    runs: int
    boxes_path: Path
    times_path: Path


@dataclass
class Outcome:
    """What happened to one task (sent back from the workers)."""

    sequence: str
    run: int
    ok: bool
    runs: int = 1
    frames: int = 0
    seconds: float = 0.0
    lost: int = 0
    scores: dict[str, float] = field(default_factory=dict)
    error: str = ""
    detail: str = ""
    skipped: bool = False
    startup_s: float = 0.0  # the process's one-time start-up, paid before this task (first task only)


def _failed(task: Task, error: str, detail: str = "") -> Outcome:
    """The outcome of ``task`` when it could not be tracked to the end."""
    return Outcome(task.sequence.name, task.run, False, runs=task.runs, frames=len(task.sequence),
                   error=error, detail=detail)


def _seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)


def _set_threads(threads: Optional[int]) -> None:
    if not threads:
        return
    import cv2

    cv2.setNumThreads(int(threads))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(int(threads))


def track_sequence(tracker: Any, seq: Sequence) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """Run ``tracker`` over ``seq`` from its first GT box: ``(boxes (N,4), seconds (N,), states, scores (N,))``.

    Row 0 is the init box (state ``"init"``, score 1); only the tracker's ``initialize``/``track``
    calls are timed. A tracker output without a finite ``score`` gets NaN.
    """
    init = np.asarray(seq.boxes[0], dtype=np.float64)
    if not (np.all(np.isfinite(init)) and init[2] > 0 and init[3] > 0):
        raise ValueError(f"sequence {seq.name!r}: the first frame has no valid ground-truth box: {init.tolist()}")
    n = len(seq)
    boxes = np.empty((n, 4), dtype=np.float64)
    times = np.empty(n, dtype=np.float64)
    states = ["init"]
    scores = np.full(n, np.nan, dtype=np.float64)
    scores[0] = 1.0
    image = seq.frame(0)
    t0 = time.perf_counter()
    tracker.initialize(image, init.copy())
    times[0] = time.perf_counter() - t0
    boxes[0] = init
    for i in range(1, n):
        image = seq.frame(i)
        t0 = time.perf_counter()
        out = tracker.track(image)
        times[i] = time.perf_counter() - t0
        box = np.asarray(out.box, dtype=np.float64).reshape(-1)
        if box.shape != (4,) or not np.all(np.isfinite(box)):
            raise ValueError(f"sequence {seq.name!r} frame {i}: tracker returned an invalid box {box.tolist()}")
        boxes[i] = box
        states.append(str(out.state))
        try:
            scores[i] = float(out.score)
        except (TypeError, ValueError, AttributeError):
            pass
    return boxes, times, states, scores


# The factories whose first tracker this process has already built and run (see warm_up).
_WARMED: set = set()
STARTUP_FILE = "startup.json"
WARM_UP_FRAMES = 2


def _warm_key(factory: Any) -> Any:
    try:
        hash(factory)
    except TypeError:
        return id(factory)
    return factory


def warm_up(factory: Callable[[], Any], seq: Sequence, tracker: Any = None) -> float:
    """Seconds to build a first tracker from ``factory`` and run it on ``seq``'s first frames.

    Once per factory and process (0.0 afterwards): model loading, ONNX export and session creation
    and first-call costs are paid here, not by the first timed sequence. ``tracker``: one already
    built (its construction is then not counted; the caller times it). Frames are decoded before
    the clock starts. The tracker is closed and dropped; process-wide caches (shared backbone
    runners) stay warm for the trackers that follow. Boxes are unaffected: every timed tracker is
    built and seeded afresh.
    """
    key = _warm_key(factory)
    if key in _WARMED:
        return 0.0
    _WARMED.add(key)
    if len(seq) < 1:
        return 0.0  # track_sequence reports this sequence's problem
    init = np.asarray(seq.boxes[0], dtype=np.float64)
    if not (np.all(np.isfinite(init)) and init[2] > 0 and init[3] > 0):
        return 0.0
    frames = [seq.frame(i) for i in range(min(len(seq), WARM_UP_FRAMES + 1))]
    t0 = time.perf_counter()
    t = factory() if tracker is None else tracker
    try:
        t.initialize(frames[0], init.copy())
        for img in frames[1:]:
            t.track(img)
    finally:
        close = getattr(t, "close", None)
        if callable(close):
            close()
    return time.perf_counter() - t0


def record_startup(folder: str | Path, seconds: float, where: str) -> None:
    """Append one process's start-up ``seconds`` to ``folder/startup.json`` (kept across resumed runs)."""
    path = Path(folder) / STARTUP_FILE
    entries: list = []
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(old, dict) and isinstance(old.get("processes"), list):
            entries = old["processes"]
    except (OSError, ValueError):
        pass
    entries.append({"seconds": round(float(seconds), 4), "where": where,
                    "at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")})
    doc = {
        "what": "per process: building the first tracker and running it on the first "
                f"{WARM_UP_FRAMES + 1} frames of its first sequence (model load, ONNX export and sessions, "
                "first-call costs); not included in the per-frame times",
        "processes": entries,
    }
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")


def _execute(task: Task, factory: Callable[[], Any], seeded: bool) -> Outcome:
    seq = task.sequence
    try:
        seed = getattr(factory, "base_seed", 0) + task.run - 1
        startup = warm_up(factory, seq)
        if seeded:
            _seed(seed)
            for_run = getattr(factory, "for_run", None)
            if for_run is not None:
                factory = for_run(seed)
        tracker = factory()
        if seeded:
            _seed(seed)  # again: building the tracker may have drawn from the global generators
        boxes, times, states, frame_scores = track_sequence(tracker, seq)
        # Time and state files first: the boxes file is the "finished" marker.
        write_times(task.times_path, times)
        write_states(state_path(task.boxes_path), states, frame_scores)
        write_boxes(task.boxes_path, boxes)
        err = frame_errors(boxes, seq.boxes, seq.visible, name=seq.name)
        try:
            scores = curves_from_errors(err, name=seq.name).scores()
        except ValueError:
            scores = {}
        return Outcome(
            seq.name, task.run, True, runs=task.runs, frames=len(seq), seconds=float(times[1:].sum()),
            lost=sum(s == "lost" for s in states), scores=scores, startup_s=startup,
        )
    except Exception as exc:  # one sequence's failure must not stop the others
        tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
        return _failed(task, f"{type(exc).__name__}: {exc}", "".join(tb))


def _worker_main(factory: Callable[[], Any], seeded: bool, threads: Optional[int], conn: Any) -> None:
    """Worker loop: receive ``(index, Task)`` on ``conn``, send back ``(index, Outcome)``; ``None`` stops."""
    _set_threads(threads)
    while True:
        try:
            item = conn.recv()
        except EOFError:
            break
        if item is None:
            break
        idx, task = item
        _set_threads(threads)  # a tracker may import torch lazily; keep its thread count in line
        conn.send((idx, _execute(task, factory, seeded)))
    conn.close()


# --------------------------------------------------------------------------------------------------
# the evaluation
# --------------------------------------------------------------------------------------------------
@dataclass
class EvalRun:
    """The outcome of ``evaluate``: one :class:`Outcome` per task, and the folder of results."""

    folder: Path
    outcomes: list[Outcome]

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes if not o.ok]

    @property
    def finished_sequences(self) -> list[str]:
        bad = {o.sequence for o in self.failed}
        return sorted({o.sequence for o in self.outcomes} - bad)


def default_threads(workers: int) -> int:
    """Torch/OpenCV threads per worker when none are asked for: ``cpu_count // workers`` (at least 1)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _progress_line(k: int, n: int, o: Outcome) -> str:
    head = f"[{k:>{len(str(n))}}/{n}] {o.sequence}" + (f" run {o.run}/{o.runs}" if o.runs > 1 else "")
    if o.skipped:
        return f"{head}: finished earlier, skipped"
    if not o.ok:
        return f"{head}: FAILED: {o.error}"
    fps = (o.frames - 1) / o.seconds if o.seconds > 0 else float("nan")
    s = o.scores
    metr = (f", P@20 {s['precision']:.3f} S@0.5 {s['success_rate']:.3f} AUC {s['auc']:.3f}"
            if "precision" in s else "")
    start = f" (start-up {o.startup_s:.1f} s)" if o.startup_s > 0 else ""
    return f"{head}: {o.frames} frames, {o.seconds:.1f} s ({fps:.1f} fps){start}{metr}, lost {o.lost}"


def _send_quietly(conn: Any, message: Any) -> None:
    """Send ``message`` to a worker that may already be gone (its sentinel, not the pipe, reports that)."""
    try:
        conn.send(message)
    except (BrokenPipeError, OSError):
        pass


class _WorkerPool:
    """The worker processes of :func:`_run_parallel` and the bookkeeping of which task each one holds.

    ``live`` maps the parent end of each worker's pipe to ``[process, index of the task it holds or
    None]``; ``todo`` holds the indices not handed out yet, last first (``pop()`` keeps the order);
    ``done`` the outcome of every finished task, reported once through ``report``.
    """

    def __init__(self, pending: list[Task], factory: Callable[[], Any], seeded: bool, threads: Optional[int],
                 report: Callable[[Outcome], None]) -> None:
        self.ctx = mp.get_context("spawn")
        self.pending, self.factory, self.seeded, self.threads, self.report = pending, factory, seeded, threads, report
        self.todo = list(range(len(pending)))
        self.todo.reverse()  # pop() from the end keeps the original order
        self.done: dict[int, Outcome] = {}
        self.live: dict[Any, list] = {}  # parent end of the pipe -> [process, task index or None]

    def spawn(self) -> None:
        """Start one worker (BLAS/OpenMP pools sized to ``threads``) and hand it its first task."""
        parent, child = self.ctx.Pipe(duplex=True)
        p = self.ctx.Process(target=_worker_main, args=(self.factory, self.seeded, self.threads, child), daemon=True)
        saved = {k: os.environ.get(k) for k in _THREAD_ENV}
        try:
            # BLAS/OpenMP pools are sized when the child imports NumPy/torch: set them before it starts.
            for k in _THREAD_ENV:
                os.environ[k] = str(self.threads or 1)
            p.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        self.live[parent] = [p, None]
        self.feed(parent)

    def feed(self, conn: Any) -> None:
        """Hand the worker on ``conn`` the next task, or ``None`` (stop) when there is none left."""
        entry = self.live[conn]
        if self.todo:
            idx = self.todo.pop()
            entry[1] = idx
            _send_quietly(conn, (idx, self.pending[idx]))
        else:
            entry[1] = None
            _send_quietly(conn, None)

    def finish(self, idx: int, outcome: Outcome) -> None:
        """Record task ``idx``'s outcome and report it, the first time only."""
        if idx not in self.done:
            self.done[idx] = outcome
            self.report(outcome)

    def receive(self, conn: Any) -> bool:
        """Take one outcome from ``conn``; False when the pipe is closed (the worker is gone)."""
        try:
            idx, outcome = conn.recv()
        except (EOFError, OSError):
            return False
        self.live[conn][1] = None
        self.finish(idx, outcome)
        return True

    def bury(self, conn: Any) -> None:
        """A worker exited: keep the outcomes it sent first, fail the task it still held, replace it."""
        proc, idx = self.live[conn]
        while conn.poll() and self.receive(conn):  # results it sent before exiting
            idx = None
        proc.join()
        if idx is not None and idx not in self.done:
            self.finish(idx, _failed(self.pending[idx], f"worker process died (exit code {proc.exitcode})"))
        conn.close()
        del self.live[conn]
        if self.todo:
            self.spawn()

    def step(self) -> None:
        """Wait (at most 5 s) for outcomes and exits; feed the workers that reported, bury those that exited."""
        from multiprocessing.connection import wait

        sentinels = {entry[0].sentinel: conn for conn, entry in self.live.items()}
        ready = wait(list(self.live) + list(sentinels), timeout=5.0)
        for r in ready:
            if r in self.live and self.receive(r):
                self.feed(r)
        for r in ready:
            conn = sentinels.get(r)
            if conn is not None and conn in self.live:
                self.bury(conn)

    def close(self) -> None:
        """Stop every live worker (terminated after 5 s) and close its pipe."""
        for conn, (proc, _) in list(self.live.items()):
            _send_quietly(conn, None)
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join()
            conn.close()


def _run_parallel(pending: list[Task], factory: Callable[[], Any], seeded: bool, workers: int,
                  threads: Optional[int], report: Callable[[Outcome], None]) -> list[Outcome]:
    """Run ``pending`` in spawned worker processes, one task at a time per worker.

    Each worker has its own pipe and is handed its next task only when it reports the last one, so
    the parent always knows which task a worker holds: if the process dies (native crash, OOM kill),
    exactly that task is recorded as failed and a replacement worker takes the remaining ones.
    """
    pool = _WorkerPool(pending, factory, seeded, threads, report)
    try:
        for _ in range(min(workers, len(pending))):
            pool.spawn()
        while len(pool.done) < len(pending) and pool.live:
            pool.step()
        for idx, t in enumerate(pending):  # unreachable unless workers cannot start at all
            if idx not in pool.done:
                pool.finish(idx, _failed(t, "not run: no worker process could run it"))
    finally:
        pool.close()
    return [pool.done[i] for i in range(len(pending))]


def evaluate(
    sequences: Seq[Sequence],
    factory: Callable[[], Any],
    output: str | Path,
    *,
    tracker_name: str,
    runs: int = 1,
    deterministic: Optional[bool] = None,
    workers: int = 1,
    threads: Optional[int] = None,
    progress: Optional[Callable[[str], None]] = print,
    labels: Optional[Mapping[str, str]] = None,
) -> EvalRun:
    """Track every sequence (``runs`` times unless ``deterministic``) into ``output/tracker_name/``.

    ``factory()`` returns a fresh tracker; with ``workers > 1`` it and the sequences must be picklable
    (they are sent to spawned processes). Finished results are skipped. Returns one outcome per task.
    ``labels``: how messages name the arguments (:func:`validate_counts`).
    """
    validate_counts(runs, workers, threads, labels)
    if deterministic is None:
        deterministic = bool(getattr(factory, "deterministic", False))
    if deterministic and runs > 1:
        if progress:
            progress(f"{tracker_name} is deterministic: running once instead of {runs} times")
        runs = 1
    folder = Path(output) / tracker_name
    folder.mkdir(parents=True, exist_ok=True)
    tasks: list[Task] = []
    for seq in sequences:
        for r in range(1, runs + 1):
            bp, tp = run_paths(folder, seq.name, r, runs)
            tasks.append(Task(seq, r, runs, bp, tp))

    outcomes: dict[int, Outcome] = {}
    pending_idx: list[int] = []
    for i, t in enumerate(tasks):
        if t.boxes_path.is_file() and count_rows(t.boxes_path) == len(t.sequence):
            outcomes[i] = Outcome(t.sequence.name, t.run, True, runs=t.runs, frames=len(t.sequence), skipped=True)
        else:
            pending_idx.append(i)
    counter = [0]
    total = len(tasks)

    def report(o: Outcome) -> None:
        counter[0] += 1
        if progress:
            progress(_progress_line(counter[0], total, o))

    for i in sorted(outcomes):
        report(outcomes[i])
    pending = [tasks[i] for i in pending_idx]
    seeded = not deterministic
    if pending and workers > 1 and len(pending) > 1:
        for t in pending[:1]:
            try:
                pickle.dumps((factory, t))
            except Exception as exc:
                raise ValueError(
                    f"sequence {t.sequence.name!r} or the tracker cannot be sent to worker processes ({exc}); "
                    f"use {dict(labels or {}).get('workers', 'workers')} 1"
                ) from None
        results = _run_parallel(pending, factory, seeded, workers, threads or default_threads(workers), report)
    else:
        _set_threads(threads)
        results = []
        for t in pending:
            o = _execute(t, factory, seeded)
            report(o)
            results.append(o)
    for i, o in zip(pending_idx, results):
        outcomes[i] = o
        if o.startup_s > 0:
            record_startup(folder, o.startup_s, "worker" if workers > 1 and len(pending) > 1 else "in-process")
    return EvalRun(folder, [outcomes[i] for i in range(total)])
