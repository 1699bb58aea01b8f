"""Measure the int8 backbone's activation ranges and bundle them (maintainers' tool, not part of the package).

    python scripts/calibrate_int8_backbone.py [--data ../shared/data/train_crops] [--sizes 128,192,288]

Runs the float ONNX export of the bundled EfficientNet-Lite0 feature path over search-sized crops of
five training videos (none is in a validation set or in the held-out canvases) at every crop size
the presets use, takes each activation's min and max over all of them, and writes
``src/comet_tracker/weights/efficientnet_lite0.int8-ranges.json`` with its sha256 in ``SHA256SUMS``.
``TrackerConfig.backbone_precision = "int8"`` quantises the backbone with these ranges at start-up
(:mod:`comet_tracker.models.backbone_int8`). Re-run it when the backbone weights or torch's ONNX
exporter change (the tracker then reports that the ranges no longer match and runs in float).
"""
from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np

from comet_tracker.data import load_dataset
from comet_tracker.files import atomic_write_text
from comet_tracker.models import build_backbone
from comet_tracker.models.backbone_int8 import (Int8Ranges, calibration_crop, graph_signature, measure_ranges,
                                                preprocess_onnx, ranges_file_name)
from comet_tracker.models.backbone_runtime import export_backbone_onnx, weights_digest
from comet_tracker.models.zoo import SHA256SUMS, read_sha256sums

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "src" / "comet_tracker" / "weights"
#: Training videos that no validation set, held-out canvas set or int8 measurement uses.
CALIBRATION_VIDEOS = "uav123_bike1,uav123_boat5,uavdt_S0310,uav123_group1_1,dtb70_Animal3"


def calibration_crops(root: Path, size: int, per_video: int) -> list[np.ndarray]:
    """``(1, 3, size, size)`` float32 crops in [0, 1], centred in evenly spaced frames of each video."""
    crops = []
    for seq in load_dataset("folder", root, sequences=CALIBRATION_VIDEOS):
        for i in np.linspace(0, len(seq) - 1, per_video).astype(int):
            crops.append(calibration_crop(seq.frame(int(i)), size))
    return crops


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "train_crops")
    ap.add_argument("--sizes", default="128,192,288", help="crop sides to calibrate at (comma-separated)")
    ap.add_argument("--per-video", type=int, default=13, help="frames per video and size")
    ap.add_argument("--backbone", default="efficientnet_lite0")
    args = ap.parse_args()

    backbone = build_backbone(args.backbone).eval()
    sizes = [int(s) for s in args.sizes.split(",")]
    ranges: dict[str, tuple[float, float]] = {}
    signature = None
    for size in sizes:
        pre = preprocess_onnx(export_backbone_onnx(backbone, size, size))
        sig = graph_signature(pre)
        if signature not in (None, sig):
            raise SystemExit(f"the graph at {size} px differs from the first size's: ranges cannot be shared")
        signature = sig
        crops = calibration_crops(args.data, size, args.per_video)
        ranges = measure_ranges(pre, crops, ranges)
        print(f"{size} px: {len(crops)} crops, {len(ranges)} tensors")
    out = Int8Ranges(args.backbone, weights_digest(backbone), str(signature), ranges,
                     calibration={"videos": CALIBRATION_VIDEOS.split(","), "frames_per_video": args.per_video,
                                  "sizes": sizes, "crop": "centre 0.9 x the shorter side of each training crop",
                                  "statistic": "min / max over all crops (MinMax)"})
    name = ranges_file_name(args.backbone)
    text = out.to_json()
    atomic_write_text(WEIGHTS / name, text)
    sums = read_sha256sums(WEIGHTS / SHA256SUMS)
    sums[name] = hashlib.sha256(text.encode()).hexdigest()
    atomic_write_text(WEIGHTS / SHA256SUMS, "".join(f"{d}  {n}\n" for n, d in sorted(sums.items())))
    print(f"wrote {WEIGHTS / name} ({len(text)} bytes), sha256 {sums[name]}")


if __name__ == "__main__":
    main()
