"""Backbone speed: per-frame time of each available backbone to stride 16 (block3 + block4).

One 288 x 288 crop per call (the tracker's search patch), eager PyTorch and ONNX Runtime via
:class:`comet_tracker.models.BackboneRunner`. ResNet-50 has no bundled weights, so it runs with
random weights here (speed does not depend on the values). Prints milliseconds per frame with the
CPU, thread count and library versions.

    python benchmarks/backbones.py [--threads 2] [--size 288] [--frames 30] [--backbones a,b]
"""
from __future__ import annotations

import argparse
import time

import torch
from _common import time_ms

from comet_tracker.models import BackboneRunner, build_backbone, list_backbones
from comet_tracker.models.backbone_runtime import onnxruntime_available
from comet_tracker.hardware import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=288)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--backbones", default=",".join(list_backbones()))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ort_version = "not installed"
    if onnxruntime_available():
        import onnxruntime

        ort_version = onnxruntime.__version__
    print(
        f"backbone benchmark | {cpu_model()} | threads {torch.get_num_threads()} | torch {torch.__version__} | "
        f"onnxruntime {ort_version} | input 1x3x{args.size}x{args.size}"
    )
    x = torch.rand(1, 3, args.size, args.size, generator=torch.Generator().manual_seed(0))
    for name in args.backbones.split(","):
        weights = None if name == "resnet50" else "bundled"
        model = build_backbone(name, weights=weights)
        with torch.inference_mode():
            med, best = time_ms(lambda: model(x), args.frames, warmup=3)
        note = " (random weights)" if weights is None else ""
        print(f"{name:20s} torch eager  | median {med:7.1f} ms | min {best:7.1f} ms{note}")
        if onnxruntime_available():
            t = time.perf_counter()
            runner = BackboneRunner(model, backend="onnx", threads=args.threads, input_size=args.size, cache_dir=None)
            setup = time.perf_counter() - t
            med, best = time_ms(lambda: runner(x), args.frames, warmup=3)
            print(f"{name:20s} onnxruntime  | median {med:7.1f} ms | min {best:7.1f} ms | export+verify {setup:.1f} s")


if __name__ == "__main__":
    main()
