"""An int8 backbone for the CPU: the exported float graph statically quantised with bundled ranges.

Static quantisation needs the value range of every activation, measured on representative images
(calibration). Users do not have the training videos, so the ranges are measured once, offline
(``scripts/calibrate_int8_backbone.py``, on search-sized crops of training videos at several crop
sizes), and shipped as a small JSON file in ``comet_tracker/weights`` (sha256 in ``SHA256SUMS``).
At start-up the float ONNX export of the backbone is quantised with those ranges by ONNX Runtime's
QDQ quantiser (int8 weights per output channel, uint8 activations); no calibration data is needed.

The ranges are bound to a graph: the exported graph's node list (op types and tensor names, which do
not depend on the crop size) is hashed into a *signature* stored with them, and to the backbone
weights (:func:`~comet_tracker.models.backbone_runtime.weights_digest`). If either differs (another
torch exporter, other weights), :func:`quantize_backbone_onnx` raises :class:`Int8Unavailable` and
the runner keeps the float model. Features differ from float by design; the runner checks each
session by the cosine of its features against torch's on a probe (:data:`MIN_FEATURE_COSINE`).
"""
from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

__all__ = [
    "Int8Ranges",
    "Int8Unavailable",
    "calibration_crop",
    "MIN_FEATURE_COSINE",
    "RANGES_FORMAT",
    "feature_cosine",
    "graph_signature",
    "load_int8_ranges",
    "measure_ranges",
    "preprocess_onnx",
    "quantize_backbone_onnx",
    "ranges_file_name",
]

RANGES_FORMAT = "comet-tracker/int8-ranges"
#: A session whose features have a cosine below this against float torch on the probe is refused
#: (measured on real crops: median 0.96-0.97, minimum 0.92; a broken quantisation scores far lower).
MIN_FEATURE_COSINE = 0.9


class Int8Unavailable(RuntimeError):
    """The int8 backbone cannot be built here (no ranges, another graph or weights, no quantiser)."""


@dataclass(frozen=True)
class Int8Ranges:
    """Calibrated activation ranges of one backbone's exported graph.

    Attributes:
        backbone: backbone name (``efficientnet_lite0``).
        weights_digest: digest of the backbone weights they were measured with.
        signature: :func:`graph_signature` of the pre-processed float graph.
        ranges: ``{tensor name: (min, max)}`` over every calibration crop and size.
        sha256: digest of the file they were read from (part of the disk-cache key).
        calibration: how they were measured (videos, crops, sizes), for the record.
    """

    backbone: str
    weights_digest: str
    signature: str
    ranges: dict[str, tuple[float, float]]
    sha256: str = ""
    calibration: dict | None = None

    def to_json(self) -> str:
        return json.dumps({"format": RANGES_FORMAT, "format_version": 1, "backbone": self.backbone,
                           "weights_digest": self.weights_digest, "signature": self.signature,
                           "calibration": self.calibration or {},
                           "ranges": {k: [float(a), float(b)] for k, (a, b) in sorted(self.ranges.items())}},
                          indent=1) + "\n"


def ranges_file_name(backbone: str) -> str:
    """Bundled file name of a backbone's ranges: ``efficientnet_lite0.int8-ranges.json``."""
    return f"{backbone}.int8-ranges.json"


def load_int8_ranges(backbone: str, path: str | Path | None = None) -> Int8Ranges:
    """The ranges of ``backbone``: the bundled file (its sha256 checked against ``SHA256SUMS``) or
    ``path``. Raises :class:`Int8Unavailable` when none is shipped or the file is damaged."""
    from .zoo import bundled_weight_path, recorded_sha256

    name = ranges_file_name(backbone)
    p = Path(path) if path is not None else bundled_weight_path(name)
    if not p.is_file():
        raise Int8Unavailable(f"no int8 ranges for backbone {backbone!r} ({p} not found)")
    data = p.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    want = recorded_sha256(name) if path is None else None
    if want is not None and want != digest:
        raise Int8Unavailable(f"{p}: sha256 {digest} does not match SHA256SUMS ({want}); reinstall the package")
    try:
        doc = json.loads(data)
        if doc.get("format") != RANGES_FORMAT:
            raise ValueError(f"format {doc.get('format')!r}, expected {RANGES_FORMAT!r}")
        ranges = {str(k): (float(v[0]), float(v[1])) for k, v in doc["ranges"].items()}
        if not all(np.isfinite(v).all() and v[0] <= v[1] for v in ranges.values()):
            raise ValueError("a range is not finite or has min > max")
        return Int8Ranges(str(doc["backbone"]), str(doc["weights_digest"]), str(doc["signature"]), ranges,
                          digest, doc.get("calibration"))
    except (ValueError, KeyError, TypeError, IndexError) as e:
        raise Int8Unavailable(f"{p}: not an int8 ranges file ({e})") from e


def calibration_crop(image: np.ndarray, size: int) -> np.ndarray:
    """The ``(1, 3, size, size)`` float32 input in [0, 1] the ranges are measured on: a square of 0.9x
    the shorter side at the centre of an RGB uint8 ``image`` (a training crop, which is centred on its
    target with about 5x its size around it, like the tracker's search region)."""
    from ..geometry import CropTransform, sample_crop

    h, w = image.shape[:2]
    patch = sample_crop(image, CropTransform((w / 2.0, h / 2.0), 0.9 * min(w, h), int(size)))
    return (patch.astype(np.float32) / 255.0).transpose(2, 0, 1)[None].copy()


def _quantization():
    try:
        from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
        from onnxruntime.quantization.shape_inference import quant_pre_process
    except Exception as e:  # ImportError, or onnx missing
        raise Int8Unavailable(f"ONNX Runtime's quantiser does not import ({type(e).__name__}: {e})") from e
    return CalibrationDataReader, QuantFormat, QuantType, quantize_static, quant_pre_process


def preprocess_onnx(model: bytes) -> bytes:
    """ONNX Runtime's quantisation pre-processing (shape inference, graph clean-up) of ``model``."""
    quant_pre_process = _quantization()[4]
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "float.onnx", Path(tmp) / "pre.onnx"
        a.write_bytes(model)
        quant_pre_process(str(a), str(b))
        return b.read_bytes()


def graph_signature(model: bytes) -> str:
    """Hash of a graph's node list (op type, input and output names): equal for every crop size."""
    import onnx

    return _signature(onnx.load_from_string(model).graph)


def _signature(graph) -> str:
    h = hashlib.sha256()
    for node in graph.node:
        h.update(f"{node.op_type}|{','.join(node.input)}|{','.join(node.output)};".encode())
    return h.hexdigest()[:32]


def measure_ranges(preprocessed: bytes, crops: Iterable[np.ndarray],
                   into: dict[str, tuple[float, float]] | None = None) -> dict[str, tuple[float, float]]:
    """Min and max of the graph input and of every node output over ``crops`` (``(1, 3, S, S)``
    float32 in [0, 1]), merged into ``into``: what ONNX Runtime's MinMax calibrator measures."""
    import onnx
    import onnxruntime as ort

    m = onnx.load_from_string(preprocessed)
    known = {o.name for o in m.graph.output}
    names = [m.graph.input[0].name] + [t for n in m.graph.node for t in n.output if t]
    for t in names[1:]:
        if t not in known:
            m.graph.output.append(onnx.ValueInfoProto(name=t))
    sess = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    outs = [o.name for o in sess.get_outputs()]
    acc = dict(into or {})
    for x in crops:
        got = dict(zip(outs, sess.run(outs, {names[0]: x})))
        got[names[0]] = x
        for t in names:
            v = got.get(t)
            if v is None or not np.issubdtype(v.dtype, np.floating):
                continue
            lo, hi = float(v.min()), float(v.max())
            if t in acc:
                lo, hi = min(lo, acc[t][0]), max(hi, acc[t][1])
            acc[t] = (lo, hi)
    return acc


def quantize_backbone_onnx(model: bytes, ranges: Int8Ranges, weights_digest: str, reduce_range: bool = True) -> bytes:
    """``model`` (a float backbone export) quantised to int8 QDQ with ``ranges``.

    ``reduce_range`` quantises weights to 7 bits, which keeps the u8 x s8 products of CPUs without
    VNNI (most AVX2 ones) from saturating: on an AMD Zen 3 it raised the feature cosine against float
    from 0.968 / 0.964 to 0.975 / 0.972 (block3 / block4, held-out crops) at the same speed.

    Raises :class:`Int8Unavailable` when the ranges belong to other weights or another graph."""
    reader_cls, quant_format, quant_type, quantize_static, _ = _quantization()
    if weights_digest != ranges.weights_digest:
        raise Int8Unavailable(f"the int8 ranges were measured with backbone weights {ranges.weights_digest}, "
                              f"these are {weights_digest}")
    import onnx

    pre = preprocess_onnx(model)
    graph = onnx.load_from_string(pre).graph
    sig = _signature(graph)
    if sig != ranges.signature:
        raise Int8Unavailable(f"the exported graph (signature {sig}) is not the one the int8 ranges were "
                              f"measured on ({ranges.signature}); another torch exporter?")
    first = graph.input[0]
    shape = [d.dim_value or 1 for d in first.type.tensor_type.shape.dim]

    class _OneProbe(reader_cls):  # the quantiser insists on data; every range is overridden below
        def __init__(self) -> None:
            self._left = [np.full(shape, 0.5, np.float32)]

        def get_next(self):
            return {first.name: self._left.pop()} if self._left else None

    tensors = {first.name} | {t for n in graph.node for t in n.output}
    overrides = {k: [{"rmin": np.float32(a), "rmax": np.float32(b)}] for k, (a, b) in ranges.ranges.items()
                 if k in tensors}
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "pre.onnx", Path(tmp) / "int8.onnx"
        a.write_bytes(pre)
        quantize_static(str(a), str(b), _OneProbe(), quant_format=quant_format.QDQ,
                        activation_type=quant_type.QUInt8, weight_type=quant_type.QInt8, per_channel=True,
                        reduce_range=reduce_range,
                        extra_options={"TensorQuantOverrides": overrides})
        return b.read_bytes()


def feature_cosine(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> list[float]:
    """Cosine similarity of each pair of feature maps (flattened)."""
    out = []
    for x, y in zip(a, b):
        x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
        den = float(np.linalg.norm(x) * np.linalg.norm(y))
        out.append(float(x @ y) / den if den > 0 else 0.0)
    return out
