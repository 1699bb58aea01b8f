"""What the benchmark scripts share: timing (the machine description printed with every number is
``comet_tracker.hardware.cpu_model``, the same one ``comet-tracker bench`` and the model cards use).

Imported as ``_common`` by the scripts beside it (run as ``python benchmarks/<name>.py``).
"""
from __future__ import annotations

import statistics
import time
from typing import Callable, Optional

import torch


def time_ms(
    fn: Callable[[], object], repeats: int, *, warmup: int, device: Optional[torch.device] = None
) -> tuple[float, float]:
    """Median and minimum milliseconds of ``repeats`` calls of ``fn`` after ``warmup`` untimed ones.

    On a CUDA ``device`` each call is bracketed by synchronisations, so the time covers the kernels
    it launched and not just their launch.
    """
    sync = device is not None and device.type == "cuda"
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        if sync:
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        fn()
        if sync:
            torch.cuda.synchronize(device)
        ts.append(time.perf_counter() - t)
    return 1000 * statistics.median(ts), 1000 * min(ts)


def thread_cpu_ms(fn: Callable[[], object], calls: int) -> float:
    """Thread CPU milliseconds per call of ``fn`` over ``calls`` calls (another thread's work, and the
    machine's other load, are not counted)."""
    c = time.thread_time()
    for _ in range(calls):
        fn()
    return 1e3 * (time.thread_time() - c) / calls
