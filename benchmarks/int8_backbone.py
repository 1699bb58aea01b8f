"""int8 backbone, measured: CPU time and feature fidelity of a statically quantised Lite0 backbone.

The frozen EfficientNet-Lite0 feature path is exported to ONNX (as the tracker does), quantised with
ONNX Runtime's static QDQ quantiser (int8 weights per channel, uint8 activations) calibrated on
search-sized crops of training videos (``../shared/data/train_crops``, videos that no validation set
uses), and timed against the float model on the same crops, with 1 and 2 intra-op threads. Fidelity
is the cosine of each feature map (block3, block4) against the float model's. This measures the lever;
the tracker does not ship an int8 backbone (README "Speed" has its tracking accuracy, measured with
a swapped model).

    python benchmarks/int8_backbone.py [--size 192] [--data ../shared/data/train_crops]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from comet_tracker.data import load_dataset
from comet_tracker.geometry import CropTransform, sample_crop
from comet_tracker.hardware import cpu_model
from comet_tracker.models import build_backbone
from comet_tracker.models.backbone_runtime import export_backbone_onnx, make_session

CALIBRATION_VIDEOS = "uav123_bike1,uav123_boat5,uavdt_S0310,uav123_group1_1,dtb70_Animal3"


def calibration_crops(root: Path, size: int, per_video: int) -> list[np.ndarray]:
    """``(1, 3, size, size)`` float crops in [0, 1] from the middle of evenly spaced frames."""
    crops = []
    for seq in load_dataset("folder", root, sequences=CALIBRATION_VIDEOS):
        for i in np.linspace(0, len(seq) - 1, per_video).astype(int):
            img = seq.frame(int(i))
            h, w = img.shape[:2]
            patch = sample_crop(img, CropTransform((w / 2.0, h / 2.0), 0.9 * min(w, h), size))
            crops.append((patch.astype(np.float32) / 255.0).transpose(2, 0, 1)[None].copy())
    return crops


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
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=192, help="crop side (the default preset's 192)")
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/train_crops")
    ap.add_argument("--per-video", type=int, default=13)
    args = ap.parse_args()

    crops = calibration_crops(args.data, args.size, args.per_video)
    test = crops[::3]

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter(crops)

        def get_next(self):
            x = next(self._it, None)
            return None if x is None else {"images": x}

    with tempfile.TemporaryDirectory() as tmp:
        fp32, pre, q = (Path(tmp) / n for n in ("fp32.onnx", "pre.onnx", "int8.onnx"))
        fp32.write_bytes(export_backbone_onnx(build_backbone("efficientnet_lite0").eval(), args.size, args.size))
        quant_pre_process(str(fp32), str(pre))
        quantize_static(str(pre), str(q), Reader(), quant_format=QuantFormat.QDQ,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True)
        models = {"float32": fp32.read_bytes(), "int8": q.read_bytes()}
    print(f"{cpu_model()}; crop {args.size} px; {len(crops)} calibration crops, {len(test)} timed")
    for threads in (1, 2):
        sessions = {k: make_session(m, threads) for k, m in models.items()}
        ms = {k: cpu_ms(s, test) for k, s in sessions.items()}
        print(f"  {threads} thread(s): CPU ms per crop float32 {ms['float32']:.2f}, int8 {ms['int8']:.2f} "
              f"({ms['int8'] / ms['float32']:.2f}x)")
    cos = []
    for x in test:
        a, b = (sessions[k].run(None, {"images": x}) for k in ("float32", "int8"))
        cos.append([float(np.dot(p.ravel(), r.ravel()) / (np.linalg.norm(p) * np.linalg.norm(r))) for p, r in zip(a, b)])
    arr = np.array(cos)
    for j, name in enumerate(("block3", "block4")):
        print(f"  {name}: feature cosine int8 vs float32 median {statistics.median(arr[:, j]):.4f}, min {arr[:, j].min():.4f}")


if __name__ == "__main__":
    main()
