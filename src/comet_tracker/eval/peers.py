"""OpenCV trackers behind the project's tracker protocol, as comparison peers.

``csrt`` and ``kcf`` are the correlation-filter trackers of opencv-contrib (``cv2.TrackerCSRT_create``,
``cv2.TrackerKCF_create``). ``nano`` (NanoTrack v2, a small Siamese tracker) and ``vit`` (VitTrack, a
small transformer tracker) are OpenCV's DNN trackers; their ONNX weights are data files the user
supplies in one folder (``--peer-models DIR``):

* ``nano``: ``nanotrack_backbone_sim.onnx`` and ``nanotrack_head_sim.onnx``;
* ``vit``: ``object_tracking_vittrack_2023sep.onnx``.

Protocol: ``initialize(image, box)`` with an RGB ``uint8`` image and a float ``xywh`` box;
``track(image) -> TrackOutput(box, score, state)``. Images are converted to BGR for OpenCV and boxes
to the whole-pixel rectangles OpenCV needs: the init rectangle's corners are rounded to the nearest
pixel edge and clipped into the image, which leaves integer ground truth unchanged. An OpenCV failure
(``update`` returns false, a degenerate box, or a ``cv2.error``) is reported as ``state="lost"`` with
the last good box and score 0. Scores are OpenCV's tracking score for ``nano``/``vit`` and 1.0 on a
successful update for ``csrt``/``kcf``, which expose none.

All four are deterministic: repeated runs give identical results, so the evaluation runs them once.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional

import cv2
import numpy as np

from ..data.sequence import to_rgb
from ..files import sha256_file
from ..geometry import as_box
from .results import TrackOutput

__all__ = ["PEER_TRACKERS", "PEER_MODEL_FILES", "OpenCVTracker", "create_peer", "is_peer", "peer_model_paths"]

PEER_TRACKERS: tuple[str, ...] = ("csrt", "kcf", "nano", "vit")

PEER_MODEL_FILES: dict[str, dict[str, str]] = {
    "nano": {"backbone": "nanotrack_backbone_sim.onnx", "neckhead": "nanotrack_head_sim.onnx"},
    "vit": {"net": "object_tracking_vittrack_2023sep.onnx"},
}


def is_peer(name: str) -> bool:
    """Whether ``name`` is one of the OpenCV peer trackers."""
    return name.lower() in PEER_TRACKERS


def peer_model_paths(name: str, peer_models: Optional[str | Path], label: str = "peer_models") -> dict[str, Path]:
    """The ONNX files peer ``name`` needs from the folder ``peer_models`` (``{}`` for csrt/kcf), checked;
    errors name the folder argument as ``label`` (the eval CLI passes ``--peer-models``)."""
    files = PEER_MODEL_FILES.get(name, {})
    if not files:
        return {}
    if peer_models is None:
        listed = " and ".join(files.values())
        raise ValueError(f"tracker {name!r} needs {label}, a folder holding {listed}")
    root = Path(peer_models)
    if not root.is_dir():
        raise FileNotFoundError(f"{label}: folder not found: {root}")
    paths = {}
    for key, fname in files.items():
        p = root / fname
        if not p.is_file():
            raise FileNotFoundError(f"tracker {name!r}: expected its ONNX model at {p}")
        paths[key] = p
    return paths


def _factory(name: str, models: dict[str, Path]) -> Callable[[], Any]:
    if name == "csrt":
        return cv2.TrackerCSRT_create
    if name == "kcf":
        return cv2.TrackerKCF_create
    if name == "nano":

        def make_nano() -> Any:
            params = cv2.TrackerNano_Params()
            params.backbone = str(models["backbone"])
            params.neckhead = str(models["neckhead"])
            return cv2.TrackerNano_create(params)

        return make_nano
    if name == "vit":

        def make_vit() -> Any:
            params = cv2.TrackerVit_Params()
            params.net = str(models["net"])
            return cv2.TrackerVit_create(params)

        return make_vit
    raise ValueError(f"unknown OpenCV peer tracker {name!r}; known: {', '.join(PEER_TRACKERS)}")


def _init_rect(box: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """Whole-pixel rectangle for OpenCV: corners rounded to pixel edges, at least 1 px, inside the image."""
    x1 = int(np.clip(np.floor(box[0] + 0.5), 0, width - 1))
    y1 = int(np.clip(np.floor(box[1] + 0.5), 0, height - 1))
    x2 = int(np.clip(np.floor(box[0] + box[2] + 0.5), x1 + 1, width))
    y2 = int(np.clip(np.floor(box[1] + box[3] + 0.5), y1 + 1, height))
    return x1, y1, x2 - x1, y2 - y1


class OpenCVTracker:
    """One OpenCV tracker (``csrt``, ``kcf``, ``nano``, ``vit``) with ``initialize`` / ``track``."""

    deterministic = True

    def __init__(self, name: str, peer_models: Optional[str | Path] = None) -> None:
        key = name.lower()
        if key not in PEER_TRACKERS:
            raise ValueError(f"unknown OpenCV peer tracker {name!r}; known: {', '.join(PEER_TRACKERS)}")
        self.name = key
        self.model_paths = peer_model_paths(key, peer_models)
        self._create = _factory(key, self.model_paths)
        self._tracker: Any = None
        self._box: Optional[np.ndarray] = None

    @property
    def config(self) -> dict[str, Any]:
        """What identifies this peer: OpenCV version and the ONNX files (with sha256)."""
        return {
            "tracker": self.name,
            "opencv": cv2.__version__,
            "models": {k: {"path": str(p), "sha256": sha256_file(p)} for k, p in self.model_paths.items()},
        }

    @staticmethod
    def _bgr(image: np.ndarray) -> np.ndarray:
        return cv2.cvtColor(to_rgb(image), cv2.COLOR_RGB2BGR)

    def initialize(self, image: np.ndarray, box: Any) -> None:
        """Start tracking the object in ``box`` (float xywh) of the RGB ``image``."""
        b = as_box(box, "box")
        bgr = self._bgr(image)
        h, w = bgr.shape[:2]
        rect = _init_rect(b, w, h)
        self._tracker = self._create()
        self._tracker.init(bgr, rect)
        self._box = b.copy()

    def _score(self) -> float:
        get = getattr(self._tracker, "getTrackingScore", None)
        return float(get()) if get is not None else 1.0

    def track(self, image: np.ndarray) -> TrackOutput:
        """Locate the target in the next frame; a failed update returns the last box as ``"lost"``."""
        if self._tracker is None or self._box is None:
            raise RuntimeError(f"{self.name}: track() called before initialize()")
        bgr = self._bgr(image)
        try:
            ok, rect = self._tracker.update(bgr)
        except cv2.error:
            ok, rect = False, None
        if ok and rect is not None:
            r = np.asarray(rect, dtype=np.float64).reshape(-1)
            if r.shape == (4,) and np.all(np.isfinite(r)) and r[2] > 0 and r[3] > 0:
                self._box = r
                return TrackOutput(r.copy(), self._score(), "tracked")
        return TrackOutput(self._box.copy(), 0.0, "lost")


def create_peer(name: str, peer_models: Optional[str | Path] = None) -> OpenCVTracker:
    """An OpenCV peer by name; ``nano``/``vit`` need ``peer_models`` (the folder of ONNX files)."""
    return OpenCVTracker(name, peer_models)
