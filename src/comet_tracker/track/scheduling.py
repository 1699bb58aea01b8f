"""Where and when the tracker's stages run: thread counts and the second-thread overlap.

None of this changes what is computed (docs/design.md §2.4): the worker threads run the same
functions with the same torch settings as the calling thread would, and a result is used at the
frame the algorithm says, however early it is ready.

* :func:`torch_threads` holds a torch intra-op thread count for a block (``small_op_threads``
  for the tracker's many small ops); :func:`frame_threads` is the count held for a whole
  ``initialize`` / ``track`` call; :func:`opencv_threads` holds OpenCV's (``opencv_threads``), and
  :func:`call_threads` holds both for such a call.
* :func:`default_backbone_threads` / :func:`backbone_threads`: ONNX Runtime threads for the backbone.
* :class:`StageScheduler`: the two single-thread workers of ``overlap_stages`` (the head's test
  stream; the classifier's memory updates and filter CG, in order) and the queue of classifier
  updates whose filters become due at a later frame (``filter_update_delay``).
"""
from __future__ import annotations

import os
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import AbstractContextManager, contextmanager
from typing import Any, Callable, Iterator, Optional

import torch

from .config import TrackerConfig
from .timing import StageTimings

__all__ = ["torch_threads", "opencv_threads", "call_threads", "frame_threads", "default_backbone_threads", "backbone_threads", "StageScheduler"]


@contextmanager
def _holding(get: Callable[[], int], set_: Callable[[int], None], n: Optional[int]) -> Iterator[None]:
    """Run a block with a library's thread count at ``n`` (``None``: unchanged), restoring it afterwards."""
    before = get() if n is not None else None
    if before is None or n == before:
        yield
        return
    set_(n)
    try:
        yield
    finally:
        set_(before)


def torch_threads(n: Optional[int]) -> AbstractContextManager[None]:
    """Run a block with ``n`` torch intra-op threads (``None``: unchanged), restoring the setting."""
    return _holding(torch.get_num_threads, torch.set_num_threads, n)


def opencv_threads(n: Optional[int]) -> AbstractContextManager[None]:
    """Run a block with ``n`` OpenCV threads (``None``: unchanged), restoring the setting (``opencv_threads``).

    The tracker's OpenCV work on a frame (the camera-motion estimate on a 256 px grey frame, the
    search crop, the scale filter's patches, re-detection's template search) is on small images, and
    the other core is busy with the tracker's own worker: a second OpenCV thread cost the camera-motion
    estimate ~0.8 ms more CPU per frame for ~0.2 ms less wall time, and the whole frame ~14 % more CPU
    (``benchmarks/tracker_ab.py ... base opencv_threads=2``; docs/measurements.md, *Record: Speed*).
    Results do not depend on the thread count."""
    import cv2

    return _holding(cv2.getNumThreads, cv2.setNumThreads, n)


@contextmanager
def call_threads(cfg: TrackerConfig, backbone: Any) -> Iterator[None]:
    """The thread counts held for a whole ``initialize`` / ``track`` call: torch's (:func:`frame_threads`)
    and OpenCV's (``opencv_threads``)."""
    with torch_threads(frame_threads(cfg, backbone)), opencv_threads(cfg.opencv_threads):
        yield


def frame_threads(cfg: TrackerConfig, backbone: Any) -> Optional[int]:
    """Torch threads to hold for a whole ``initialize`` / ``track`` call, or None (per stage).

    With the backbone in ONNX Runtime every torch op of a frame is a small one, run with
    ``small_op_threads``; holding that setting for the whole call instead of switching it
    around each stage matters: after torch's thread count went back up between stages, its
    idle OpenMP workers were measured spinning through the backbone pass, on the very cores
    ONNX Runtime was using (several ms of CPU per frame). A torch backbone keeps torch's
    thread count for its own stage.
    """
    return cfg.small_op_threads if getattr(backbone, "backend", "torch") == "onnx" else None


def default_backbone_threads() -> int:
    """ONNX Runtime threads for the backbone when ``backbone_threads`` is unset.

    The usable cores, at most 4 (a single 288 x 288 crop gives each extra thread less work to
    split) and no more than torch's thread count (so a caller that limits torch -- ``eval
    --threads``, parallel workers -- limits the backbone too). On a 2-core machine 2 threads
    shorten the calling thread's critical path (the backbone is its longest stage) at no extra
    total CPU, which is the frame time on an idle machine (``comet-tracker bench --threads`` compares).
    """
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(4, cores, torch.get_num_threads()))


def backbone_threads(cfg: TrackerConfig) -> int:
    """``cfg.backbone_threads``, or :func:`default_backbone_threads` when it is unset."""
    return cfg.backbone_threads if cfg.backbone_threads is not None else default_backbone_threads()


def _lower_thread_priority() -> None:
    """Give the calling thread the lowest CPU priority (Linux: per-thread nice 19; elsewhere a no-op).

    The classifier's training thread runs the filter CG, which is only needed ``filter_update_delay``
    frames later: at low priority it takes the cycles the frame's single-threaded stages leave idle
    instead of slowing the two-threaded backbone pass. Results do not depend on it (only timing).
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError):  # pragma: no cover - restricted sandboxes
        pass


#: A classifier update (sample, its displacement, hard negative, CG iterations), as ``track`` queues it.
UpdateArgs = tuple[Optional[torch.Tensor], tuple[float, float], bool, int]


class StageScheduler:
    """The tracker's worker threads and its queue of classifier updates (``overlap_stages``).

    ``pending`` holds the classifier updates in flight or done, oldest first, each as ``(frame whose
    scoring first uses the resulting filter, future of that filter)``; ``deferred`` holds the
    arguments of the update the last frame asked for, which with ``overlap_stages`` is started at
    the beginning of the next frame, next to its crop and backbone pass. Worker tasks run with
    ``small_op_threads`` torch threads and ``no_grad``, like the sequential path, so their results
    are bit-identical; their CPU time goes to ``timings.worker_cpu_seconds``.
    """

    def __init__(self, config: TrackerConfig, timings: StageTimings) -> None:
        self.config = config
        self.timings = timings
        self._pool: Optional[ThreadPoolExecutor] = None  # the head's test stream
        self._train_pool: Optional[ThreadPoolExecutor] = None  # memory updates and filter CG, in order
        self._cpu_lock = threading.Lock()
        self.deferred: Optional[UpdateArgs] = None
        self.pending: deque[tuple[int, Future]] = deque()

    def submit(self, fn: Callable[..., Any], *args: Any, training: bool = False) -> Future:
        """Run ``fn(*args)`` on a worker thread, with the calling stages' torch settings.

        Two single-thread workers: one for the head's test stream, one (``training``) for the
        classifier's memory updates and filter CG, which therefore run in submission order and never
        make the test stream queue behind a long CG. Torch's thread count and grad mode are per
        thread, so a worker sets them itself: the same ``small_op_threads`` and ``no_grad`` as the
        sequential path, hence the same kernels and bit-identical results.
        """
        if training:
            if self._train_pool is None:
                # low priority only when the result is not needed by the very next frame
                low = _lower_thread_priority if self.config.filter_update_delay > 0 else None
                self._train_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="comet-tracker-train", initializer=low)
            pool = self._train_pool
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="comet-tracker")
            pool = self._pool
        n = self.config.small_op_threads
        timings, lock = self.timings, self._cpu_lock

        def task() -> Any:
            c0 = time.thread_time()
            try:
                with torch_threads(n), torch.no_grad():
                    return fn(*args)
            finally:
                with lock:
                    timings.worker_cpu_seconds += time.thread_time() - c0

        return pool.submit(task)

    def update_in_background(self, due: int, fn: Callable[..., Any], *args: Any) -> None:
        """Queue the classifier update ``fn(*args)`` on the training worker; its filter is due at frame ``due``."""
        self.pending.append((due, self.submit(fn, *args, training=True)))

    def update_now(self, due: int, fn: Callable[..., Any], *args: Any) -> None:
        """Run the classifier update ``fn(*args)`` in the calling thread, after the queued ones; its
        filter is due at frame ``due``, as in the overlapped order."""
        self.wait_pending()
        done: Future = Future()
        with torch.no_grad(), torch_threads(self.config.small_op_threads):
            done.set_result(fn(*args))
        self.pending.append((due, done))

    def take_deferred(self) -> Optional[UpdateArgs]:
        """The update the last frame deferred (or None), which is no longer deferred."""
        args, self.deferred = self.deferred, None
        return args

    def due_filter(self, frame: int, current: Any) -> Any:
        """The filter frame ``frame`` is scored with: the result of the last update due by then,
        waiting for it if needed (``current`` when none is due)."""
        while self.pending and self.pending[0][0] <= frame:
            current = self.pending.popleft()[1].result()
        return current

    def wait_pending(self) -> None:
        """Block until every classifier update in flight has finished (their results stay queued)."""
        for _, fut in self.pending:
            fut.exception()

    def reset(self) -> None:
        """Forget the queued updates, after letting those in flight finish (a new sequence starts)."""
        self.wait_pending()  # the previous sequence's updates must not run into this one
        self.pending.clear()
        self.deferred = None

    def close(self) -> None:
        """Stop the worker threads (a later ``submit`` starts new ones)."""
        for name in ("_pool", "_train_pool"):
            pool = getattr(self, name)
            setattr(self, name, None)
            if pool is not None:
                pool.shutdown(wait=True)
