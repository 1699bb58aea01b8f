"""COMET vs CSRT over the demo clip generator's seeds: is the demo a fair showing?

    python benchmarks/demo_seeds.py [--model comet-lite0] [--seeds 0-7] [--frames 150] [--set KEY=VALUE ...]

``make demo`` tracks one generated clip (``comet_tracker.demo.demo_sequence``, seed 2). One clip says
little, so this runs the model and OpenCV's CSRT on the generator's clips for every seed given and
prints per-seed and mean P@20 / AUC (OTB convention, ``comet_tracker.eval.metrics``) and both
trackers' frames per second, measured in the same run. ``--set`` applies TrackerConfig overrides to
the COMET-family model (e.g. ``--set max_scale_change=1.1``).
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from comet_tracker import load_tracker
from comet_tracker.config import parse_overrides
from comet_tracker.demo import DEMO_FRAMES, demo_sequence
from comet_tracker.eval.metrics import sequence_curves
from comet_tracker.eval.peers import create_peer
from comet_tracker.hardware import cpu_model


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    if not out:
        raise SystemExit(f"--seeds: no seeds in {text!r}")
    return out


def _run(tracker, images, init) -> tuple[np.ndarray, float]:
    boxes = np.empty((len(images), 4))
    boxes[0] = init
    tracker.initialize(images[0], init.copy())
    t = time.perf_counter()
    for i in range(1, len(images)):
        boxes[i] = np.asarray(tracker.track(images[i]).box, dtype=np.float64)
    return boxes, (len(images) - 1) / max(time.perf_counter() - t, 1e-9)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="comet-lite0")
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--frames", type=int, default=DEMO_FRAMES)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    overrides = dict(parse_overrides(args.set)) if args.set else {}
    print(f"CPU: {cpu_model()}; model {args.model}; overrides {overrides or 'none'}; {args.frames} frames per clip")
    comet = load_tracker(args.model, device="cpu", **overrides)
    rows = []
    print(f"{'seed':>4} {'COMET P@20':>10} {'AUC':>6} {'fps':>5}   {'CSRT P@20':>9} {'AUC':>6} {'fps':>5}")
    for seed in _seeds(args.seeds):
        seq = demo_sequence(seed, args.frames)
        images = [seq.frame(i) for i in range(len(seq))]
        init = seq.boxes[0].copy()
        row = []
        for tr in (comet, create_peer("csrt")):
            boxes, fps = _run(tr, images, init)
            s = sequence_curves(boxes, seq.boxes, seq.visible, name=seq.name).scores()
            row.append((s["precision"], s["auc"], fps))
        rows.append(row)
        (cp, ca, cf), (sp, sa, sf) = row
        print(f"{seed:>4} {cp:>10.3f} {ca:>6.3f} {cf:>5.1f}   {sp:>9.3f} {sa:>6.3f} {sf:>5.1f}", flush=True)
    mean = [[statistics.fmean(r[k][j] for r in rows) for j in range(3)] for k in range(2)]
    print(f"{'mean':>4} {mean[0][0]:>10.3f} {mean[0][1]:>6.3f} {mean[0][2]:>5.1f}   {mean[1][0]:>9.3f} {mean[1][1]:>6.3f} {mean[1][2]:>5.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
