"""CPU cost per frame of the online size filter (``TrackerConfig.scale_filter``), as the tracker runs it.

One frame of the filter is ``SizeFilter.detect`` (at the previous size) and, on a confidently found
frame, ``SizeFilter.update`` (at the new size): the scale axis alone (the zoo presets) and with the
aspect axis (``scale_filter_aspect_weight > 0``, with 17 or 9 samples), on frames of a generated 1280x720 clip, at target
sizes from 8 to 64 px, interleaved over rounds so that a machine's drift hits every variant alike.

    python benchmarks/scale_filter_cost.py [--rounds 5] [--calls 200]
"""
from __future__ import annotations

import argparse
import statistics

import numpy as np
import torch

from _common import thread_cpu_ms
from comet_tracker.data.synthetic import SynthConfig, make_sequence
from comet_tracker.hardware import cpu_model
from comet_tracker.track.config import TrackerConfig
from comet_tracker.track.scale_filter import SizeFilter


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=200, help="frames timed per variant and round")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)  # the tracker runs the filter on its small-op thread
    seq = make_sequence(SynthConfig(width=1280, height=720), seed=0, frames=2)
    img = seq.loader(1)
    pos = seq.boxes[0, :2] + seq.boxes[0, 2:] / 2.0
    variants = {"scale": TrackerConfig(scale_filter="dsst"),
                "scale + aspect": TrackerConfig(scale_filter="dsst", scale_filter_aspect_weight=0.5),
                "scale + aspect (9 samples)": TrackerConfig(scale_filter="dsst", scale_filter_aspect_weight=0.5,
                                                            scale_filter_aspect_scales=9)}
    print(f"{cpu_model()}; thread CPU ms per frame (detect + update), median of {args.rounds} rounds")
    for side in (8.0, 24.0, 64.0):
        size = np.array([side * 1.5, side])
        filters = {}
        for name, cfg in variants.items():
            f = SizeFilter(cfg)
            f.initialize(img, pos, size)
            filters[name] = f
        ms: dict[str, list[float]] = {name: [] for name in variants}
        for _ in range(args.rounds):
            for name, f in filters.items():
                def frame(f: SizeFilter = f) -> None:
                    f.detect(img, pos, size)
                    f.update(img, pos, size)

                ms[name].append(thread_cpu_ms(frame, args.calls))
        row = ", ".join(f"{name} {statistics.median(v):.2f}" for name, v in ms.items())
        print(f"  target {size[0]:.0f}x{size[1]:.0f} px: {row}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
