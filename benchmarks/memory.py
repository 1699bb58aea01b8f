"""Resident memory of live trackers: one process, one tracker, then more trackers beside it.

    python benchmarks/memory.py [--model NAME|PATH] [--frames 10000] [--extra 2] [--real DIR] [--every 500]

Prints, in MB of resident set size (``VmRSS`` of ``/proc/self/status``; ``ru_maxrss`` elsewhere):

* after importing torch and comet_tracker, after ``load_tracker``, after ``initialize``;
* every ``--every`` frames of tracking, and the drift: the RSS slope over the second half of the run
  in MB per 1,000 frames (flat is what a long-running tracker needs: no per-frame growth);
* for each of ``--extra`` further trackers loaded, initialised and run for 100 frames in the same
  process (they share the backbone and its ONNX Runtime sessions), the RSS each one adds.

Frames are a real sequence (the first of ``--real``, default ``../shared/data/real`` when present,
else the built-in demo clip), played forwards then backwards over and over, so the tracker follows a
real target for as long as asked. Frames are read from disk as they are tracked, never held.
The figures are compared with the targets the project set: at most 600 MB for one tracker, at most
150 MB for each additional one, and under 5 MB per 1,000 frames of drift.
"""
from __future__ import annotations

import argparse
import gc
import os
import resource
import sys
import time
from pathlib import Path

TARGET_ONE_MB = 600.0
TARGET_EXTRA_MB = 150.0
TARGET_DRIFT_MB_PER_1000 = 5.0


def rss_mb() -> float:
    """Current resident set size in MB (peak RSS where /proc is unavailable)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0


def _sequence(real: Path | None):
    from comet_tracker.data import load_dataset
    from comet_tracker.demo import demo_sequence

    if real is not None and real.is_dir():
        seq = load_dataset("folder", real)[0]
        return seq, f"{real}/{seq.name}"
    return demo_sequence(), "the built-in demo clip"


def _ping_pong(n: int, length: int) -> int:
    """Frame index of step ``n`` of forwards-then-backwards playback of a ``length``-frame sequence."""
    period = 2 * (length - 1)
    k = n % period
    return k if k < length else period - k


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    default_real = here.parent.parent / "shared" / "data" / "real"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="comet-lite0")
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--extra", type=int, default=2, help="additional trackers in the same process")
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--real", type=Path, default=default_real if default_real.is_dir() else None)
    args = ap.parse_args(argv)
    if args.frames < 2 or args.every < 1 or args.extra < 0:
        ap.error("--frames must be >= 2, --every >= 1, --extra >= 0")

    base = rss_mb()
    import numpy as np
    import torch

    import comet_tracker
    from comet_tracker import load_tracker
    from comet_tracker.hardware import cpu_model

    imported = rss_mb()
    seq, where = _sequence(args.real)
    print(f"CPU: {cpu_model()}; torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"comet_tracker {comet_tracker.__version__}; model {args.model}; frames from {where} ({len(seq)} frames, ping-pong)")
    print(f"RSS at start {base:.0f} MB, after imports {imported:.0f} MB")
    tracker = load_tracker(args.model)
    loaded = rss_mb()
    tracker.initialize(seq.frame(0), seq.boxes[0])
    initialised = rss_mb()
    print(f"after load_tracker {loaded:.0f} MB (+{loaded - imported:.0f}), after initialize {initialised:.0f} MB "
          f"(+{initialised - loaded:.0f})")
    marks: list[tuple[int, float]] = [(1, initialised)]
    t0 = time.perf_counter()
    states: dict[str, int] = {}
    for n in range(1, args.frames):
        out = tracker.track(seq.frame(_ping_pong(n, len(seq))))
        states[out.state] = states.get(out.state, 0) + 1
        if (n + 1) % args.every == 0 or n + 1 == args.frames:
            marks.append((n + 1, rss_mb()))
            fps = n / (time.perf_counter() - t0)
            print(f"  frame {n + 1:>6}: {marks[-1][1]:.0f} MB  ({fps:.1f} frames/s)", flush=True)
    one = max(r for _, r in marks)
    half = [(f, r) for f, r in marks if f >= args.frames // 2]
    if len(half) >= 2:
        f, r = np.array(half, dtype=np.float64).T
        drift = float(np.polyfit(f, r, 1)[0] * 1000.0)
    else:
        drift = float("nan")
    print(f"one tracker: peak {one:.0f} MB over {args.frames} frames; drift over the second half "
          f"{drift:+.2f} MB per 1000 frames; states {states}")

    extras: list[float] = []
    keep = [tracker]
    for k in range(args.extra):
        gc.collect()
        before = rss_mb()
        t = load_tracker(args.model)
        t.initialize(seq.frame(0), seq.boxes[0])
        for n in range(1, 101):
            t.track(seq.frame(_ping_pong(n, len(seq))))
        keep.append(t)
        extras.append(rss_mb() - before)
        print(f"tracker {k + 2} in the same process: +{extras[-1]:.0f} MB (100 frames tracked)", flush=True)
    shared = len({id(t.backbone) for t in keep}) == 1
    print(f"the trackers share one backbone runner: {shared}")

    ok_one = one <= TARGET_ONE_MB
    ok_extra = all(e <= TARGET_EXTRA_MB for e in extras)
    ok_drift = not (drift > TARGET_DRIFT_MB_PER_1000)
    print(f"targets: one tracker <= {TARGET_ONE_MB:.0f} MB: {'met' if ok_one else 'MISSED'} ({one:.0f}); "
          f"each extra <= {TARGET_EXTRA_MB:.0f} MB: {'met' if ok_extra else 'MISSED'} "
          f"({', '.join(f'{e:.0f}' for e in extras) or '-'}); drift < {TARGET_DRIFT_MB_PER_1000:g} MB/1000 frames: "
          f"{'met' if ok_drift else 'MISSED'} ({drift:+.2f})")
    return 0 if (ok_one and ok_extra and ok_drift) else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
