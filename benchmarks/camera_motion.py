"""Cost and accuracy of the camera-motion estimator (``TrackerConfig.camera_motion_compensation``).

    python benchmarks/camera_motion.py [--real DIR] [--shake 30] [--frames 60]

For each sequence of ``--real`` (default ``../shared/data/real``; the built-in demo clip when absent),
its first frame is shaken with ``eval --perturb camera_shake=PX`` geometry, so the true motion between
consecutive frames is known exactly, and the estimator is timed on real frames of the sequence as
they come (median and 90th-percentile ms per frame at the frame's own resolution, one OpenCV thread).
Printed with the CPU model: ms per frame, how many frames it refused, and the error of the motion at
the target's centre (px). The tracker's own per-frame cost is in ``comet-tracker bench``; compare the
estimator's ms with that, measured on the same machine.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    default_real = here.parent.parent / "shared" / "data" / "real"
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real", type=Path, default=default_real if default_real.is_dir() else None)
    ap.add_argument("--shake", type=float, default=30.0)
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)

    from comet_tracker.data import load_dataset
    from comet_tracker.data.sequence import Sequence
    from comet_tracker.demo import demo_sequence
    from comet_tracker.eval.perturb import Perturbation, perturb_sequence
    from comet_tracker.hardware import cpu_model
    from comet_tracker.track.camera_motion import CameraMotionEstimator, apply_motion

    seqs = load_dataset("folder", args.real) if args.real is not None else [demo_sequence()]
    print(f"CPU: {cpu_model()}; OpenCV {cv2.__version__}, 1 thread; camera_shake={args.shake:g}")
    print("sequence | frame size | ms median | ms p90 | refused | centre error median / p90 (px, shaken still frame)")
    all_ms = []
    for seq in seqs:
        n = min(args.frames, len(seq))
        # cost on the sequence's own frames, as they come
        est = CameraMotionEstimator()
        est.reset(seq.frame(0))
        ms = []
        for i in range(1, n):
            img = seq.frame(i)
            t = time.perf_counter()
            est.estimate(img, seq.boxes[i - 1])
            ms.append(1000 * (time.perf_counter() - t))
        # accuracy: a still frame shaken with known geometry
        f0 = seq.frame(0)
        still = Sequence(name=seq.name, frames=[], boxes=np.repeat(seq.boxes[:1], n, axis=0),
                         loader=lambda i, f=f0: f, num_frames=n)
        shaken = perturb_sequence(still, [Perturbation("camera_shake", args.shake)])
        mats = shaken.loader.mats
        est = CameraMotionEstimator()
        est.reset(shaken.frame(0))
        errs, refused = [], 0
        for i in range(1, n):
            m = est.estimate(shaken.frame(i), shaken.boxes[i - 1])
            if m is None:
                refused += 1
                continue
            true = (np.vstack([mats[i], [0, 0, 1]]) @ np.linalg.inv(np.vstack([mats[i - 1], [0, 0, 1]])))[:2]
            c = shaken.boxes[i - 1, :2] + shaken.boxes[i - 1, 2:] / 2
            errs.append(float(np.linalg.norm(apply_motion(m.matrix, c) - apply_motion(true, c))))
        all_ms += ms
        e = np.asarray(errs) if errs else np.array([np.nan])
        print(f"{seq.name} | {f0.shape[1]}x{f0.shape[0]} | {np.median(ms):.2f} | {np.percentile(ms, 90):.2f} | "
              f"{refused}/{n - 1} | {np.median(e):.2f} / {np.percentile(e, 90):.2f}")
    print(f"all frames: median {np.median(all_ms):.2f} ms, p90 {np.percentile(all_ms, 90):.2f} ms per frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
