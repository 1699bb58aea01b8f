"""int8 backbone, measured: CPU time and feature fidelity of the shipped int8 Lite0 backbone.

The frozen EfficientNet-Lite0 feature path is exported to ONNX and quantised exactly as
``TrackerConfig.backbone_precision = "int8"`` does (bundled activation ranges, int8 weights per
channel, uint8 activations; :mod:`comet_tracker.models.backbone_int8`), then timed against the float
model on the same crops with 1 and 2 intra-op threads. Fidelity is the cosine of each feature map
(block3, block4) against the float model's. The crops come from held-out training videos (the
canvas videos; not the ones the ranges were calibrated on), or from generated aerial frames when
``--data`` does not exist.

    python benchmarks/int8_backbone.py [--size 192] [--data ../shared/data/train_crops]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from comet_tracker.eval.calibration import HELD_OUT_SEQUENCES
from comet_tracker.hardware import cpu_model
from comet_tracker.models import build_backbone
from comet_tracker.models.backbone_int8 import (calibration_crop, feature_cosine, load_int8_ranges,
                                                quantize_backbone_onnx)
from comet_tracker.models.backbone_runtime import export_backbone_onnx, make_session, weights_digest


def held_out_crops(root: Path, size: int, per_video: int) -> tuple[list[np.ndarray], str]:
    """``(1, 3, size, size)`` float crops in [0, 1], and where they come from."""
    frames = []
    if root.is_dir():
        from comet_tracker.data import load_dataset

        for seq in load_dataset("folder", root, sequences=list(HELD_OUT_SEQUENCES)):
            frames += [seq.frame(int(i)) for i in np.linspace(0, len(seq) - 1, per_video).astype(int)]
        where = f"{root} ({','.join(HELD_OUT_SEQUENCES)})"
    else:
        from comet_tracker.data.synthetic import SynthConfig, make_sequence

        seq = make_sequence(SynthConfig.clean(width=640, height=480), seed=7, frames=5 * per_video)
        frames = [seq.frame(i) for i in range(len(seq))]
        where = "generated aerial frames"
    return [calibration_crop(img, size) for img in frames], where


def cpu_ms(session, crops: list[np.ndarray], rounds: int = 3) -> float:
    """Best-of-``rounds`` process CPU milliseconds per crop (all threads)."""
    for x in crops[:3]:
        session.run(None, {"images": x})
    best = []
    for _ in range(rounds):
        c = time.process_time()
        for x in crops:
            session.run(None, {"images": x})
        best.append(1e3 * (time.process_time() - c) / len(crops))
    return min(best)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=192, help="crop side (the default preset's 192)")
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/train_crops")
    ap.add_argument("--per-video", type=int, default=8)
    args = ap.parse_args()

    backbone = build_backbone("efficientnet_lite0").eval()
    fp32 = export_backbone_onnx(backbone, args.size, args.size)
    t = time.perf_counter()
    int8 = quantize_backbone_onnx(fp32, load_int8_ranges("efficientnet_lite0"), weights_digest(backbone))
    quantise_s = time.perf_counter() - t
    crops, where = held_out_crops(args.data, args.size, args.per_video)
    models = {"float32": fp32, "int8": int8}
    print(f"{cpu_model()}; crop {args.size} px; {len(crops)} crops from {where}; "
          f"quantisation at start-up {quantise_s:.1f} s (cached on disk after)")
    for threads in (1, 2):
        sessions = {k: make_session(m, threads) for k, m in models.items()}
        ms = {k: cpu_ms(s, crops) for k, s in sessions.items()}
        print(f"  {threads} thread(s): CPU ms per crop float32 {ms['float32']:.2f}, int8 {ms['int8']:.2f} "
              f"({ms['int8'] / ms['float32']:.2f}x)")
    arr = np.array([feature_cosine(*(sessions[k].run(None, {"images": x}) for k in ("float32", "int8")))
                    for x in crops])
    for j, name in enumerate(("block3", "block4")):
        print(f"  {name}: feature cosine int8 vs float32 median {statistics.median(arr[:, j]):.4f}, "
              f"min {arr[:, j].min():.4f}")


if __name__ == "__main__":
    main()
