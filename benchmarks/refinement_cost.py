"""CPU cost of the tracker's box refinement for head variants (pooled size, FC width), as the tracker runs it.

Each variant is a COMET head with random weights (cost does not depend on the weights) saved as a
checkpoint and loaded by ``load_tracker`` with the default preset's tracker settings, so the timed
call is the tracker's own: ``refine_boxes`` with its closed-form box gradients (N = 10 boxes,
``box_refinement_iter`` steps) and the head's per-frame test stream, on one thread, after a few
frames of a generated clip. Use it to price a head shape before training one.

    python benchmarks/refinement_cost.py [--variant fc_channels=128] [--variant test_pool_size=3,fc_channels=128]
    python benchmarks/refinement_cost.py --variant num_init_random_boxes=9 --variant ""  # N = 10 against the preset's N

A variant's ``TrackerConfig`` fields (``num_init_random_boxes``, ``box_refinement_iter``, ...) override
the preset's tracker settings; its other keys are ``NetworkConfig`` fields.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch

from _common import thread_cpu_ms
from comet_tracker.config import parse_overrides
from comet_tracker.data.synthetic import SynthConfig, make_sequence
from comet_tracker.geometry import sample_crop
from comet_tracker.hardware import cpu_model
from comet_tracker.models import build_network
from comet_tracker.models.checkpoint import save_head
from comet_tracker.models.zoo import get_entry
from comet_tracker.track.box_update import refine_kwargs
from comet_tracker.track.config import TRACKER_CONFIG_ALIASES
from comet_tracker.track.refine import jitter_boxes, refine_boxes
from comet_tracker.track.tracker import load_tracker

DEFAULT_VARIANTS = ["", "fc_channels=128", "test_pool_size=3", "fc_channels=128,test_pool_size=3"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", action="append", default=None,
                    help="comma-separated NetworkConfig or TrackerConfig overrides ('' = the shipped widths and the preset's settings); repeatable")
    ap.add_argument("--preset", default="comet-lite0", help="zoo entry whose tracker settings are used")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (best of them is reported)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    settings = dict(get_entry(args.preset).tracker, overlap_stages=False)
    seq = make_sequence(SynthConfig.clean(width=640, height=480, min_target_size=14.0), seed=3, frames=6)
    print(f"{cpu_model()}; one thread; tracker settings of {args.preset}")
    variants = args.variant if args.variant is not None else DEFAULT_VARIANTS
    calls: dict[str, tuple] = {}
    trackers = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, text in enumerate(variants):
            kw = dict(parse_overrides([t for t in text.split(",") if t]))
            tracker_kw = {key: kw.pop(key) for key in list(kw) if key in TRACKER_CONFIG_ALIASES}
            torch.manual_seed(0)
            net = build_network("comet", "efficientnet_lite0", **kw)
            path = Path(tmp) / f"head{k}.safetensors"
            save_head(net, path)
            tracker = load_tracker(str(path), **{**settings, **tracker_kw})
            trackers.append(tracker)
            tracker.initialize(seq.frame(0), seq.boxes[0])
            for i in range(1, 4):
                tracker.track(seq.frame(i))
            st = tracker.state
            T = st.search_transform()
            feats = tracker.backbone.features(tracker._to_tensor(sample_crop(seq.frame(4), T)[None]))
            predictor = tracker.refinement_predictor(tracker._test_features(feats))
            box = torch.tensor(T.box_to_crop(np.concatenate([st.pos - st.target_sz / 2, st.target_sz])),
                               dtype=torch.float32)
            boxes = jitter_boxes(box, tracker.config.num_init_random_boxes, 0.1, 0.5, torch.Generator().manual_seed(0))
            kwr = refine_kwargs(tracker.config)
            params = sum(p.numel() for p in net.parameters()) / 1e6
            calls[text] = (lambda p=predictor, b=boxes, kw=kwr: refine_boxes(p, b, **kw),
                           lambda t=tracker, f=feats: t._test_features(f), params, len(boxes),
                           tracker.config.box_refinement_iter)
    # interleaved rounds, so that a slow spell of a shared machine hits every variant alike
    times: dict[str, list] = {t: [] for t in variants}
    for r in range(args.rounds + 1):
        for text in variants if r % 2 else variants[::-1]:
            ref, stream = calls[text][0], calls[text][1]
            sample = (thread_cpu_ms(ref, 50), thread_cpu_ms(stream, 50))
            if r:  # round 0 warms every variant up
                times[text].append(sample)
    base = min(t[0] for t in times[variants[0]])
    for text in variants:
        ref = min(t[0] for t in times[text])
        stream = min(t[1] for t in times[text])
        _, _, params, n, steps = calls[text]
        print(f"  {text or 'shipped widths, preset settings':34s} refinement (N={n}, {steps} steps) {ref:5.2f} ms "
              f"({ref / base:.2f}x the first), test stream {stream:5.2f} ms, head {params:.2f} M params")
    for tracker in trackers:
        tracker.close()

if __name__ == "__main__":
    main()
