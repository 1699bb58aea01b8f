"""``Sequence``: the one record type of every dataset reader (training and evaluation share it).

A sequence is a list of frames plus per-frame float ``xywh`` ground truth. Absent or unknown targets
are rows of NaN in ``boxes`` and ``False`` in ``visible``. Frames are file paths read on demand, or,
for generated data, a ``loader`` callable that returns the frame.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence as Seq

import cv2
import numpy as np

__all__ = ["Sequence", "read_image", "to_rgb"]


def to_rgb(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Return an RGB ``uint8`` HxWx3 array from a grayscale, RGB or RGBA ``uint8`` image.

    Raises ``ValueError`` naming ``name`` for wrong rank, channel count, dtype or an empty image.
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {image.dtype}")
    if image.ndim == 2:
        image = image[:, :, None]
    if image.ndim != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name}: expected an HxW or HxWxC image, got shape {image.shape}")
    c = image.shape[2]
    if c == 1:
        return np.ascontiguousarray(np.repeat(image, 3, axis=2))
    if c == 3:
        return image
    if c == 4:
        return np.ascontiguousarray(image[:, :, :3])
    raise ValueError(f"{name}: expected 1, 3 or 4 channels, got {c}")


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as RGB ``uint8`` HxWx3; a missing or undecodable file raises with its path."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"frame not found: {p}")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise ValueError(f"could not decode image: {p}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass
class Sequence:
    """One video (or one still image, for detection datasets) with single-object ground truth.

    Attributes:
        name: sequence name, unique within its dataset.
        frames: frame file paths in temporal order (may be empty when ``loader`` is set).
        boxes: ``(N, 4)`` float64 xywh ground truth; NaN rows where the target is absent/unannotated.
        visible: ``(N,)`` bool; False for absent, fully occluded or out-of-view frames.
        dataset: dataset name (``"lasot"``, ``"folder"``, ...).
        attributes: sequence-level attribute flags (``{"BC": True, ...}``) and other metadata.
        frame_attributes: per-frame arrays (``{"occlusion": (N,) ...}``) where a dataset has them.
        extra: anything else a reader wants to keep, e.g. ``"distractors"``: a list of ``(M_i, 4)``
            arrays of other objects' boxes per frame (detection images), ``"class"``, ``"fps"``.
        loader: for generated data, ``loader(i) -> RGB uint8`` replaces reading ``frames[i]``.
        num_frames: length when ``frames`` is empty (generated data).
    """

    name: str
    frames: list[Path]
    boxes: np.ndarray
    visible: Optional[np.ndarray] = None
    dataset: str = ""
    attributes: dict[str, Any] = field(default_factory=dict)
    frame_attributes: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    loader: Optional[Callable[[int], np.ndarray]] = None
    num_frames: Optional[int] = None

    def __post_init__(self) -> None:
        # Re-wrapping existing Paths re-parses them, which costs more than listing the folder did.
        self.frames = [f if isinstance(f, Path) else Path(f) for f in self.frames]
        boxes = np.asarray(self.boxes, dtype=np.float64)
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise ValueError(f"sequence {self.name!r}: boxes must have shape (N, 4), got {boxes.shape}")
        self.boxes = boxes
        n = len(self)
        if n == 0:
            raise ValueError(f"sequence {self.name!r} has no frames")
        if boxes.shape[0] != n:
            raise ValueError(
                f"sequence {self.name!r}: {boxes.shape[0]} ground-truth rows for {n} frames"
            )
        valid = np.isfinite(boxes).all(axis=1) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
        if self.visible is None:
            self.visible = valid
        else:
            vis = np.asarray(self.visible, dtype=bool).reshape(-1)
            if vis.shape[0] != n:
                raise ValueError(f"sequence {self.name!r}: visible has {vis.shape[0]} entries for {n} frames")
            self.visible = vis & valid

    def __len__(self) -> int:
        if self.frames:
            return len(self.frames)
        return int(self.num_frames or 0)

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as RGB uint8 HxWx3."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"sequence {self.name!r}: frame {index} out of range ({len(self)} frames)")
        if self.loader is not None:
            return to_rgb(self.loader(index % len(self)), f"{self.name} frame {index}")
        return read_image(self.frames[index])

    @property
    def init_box(self) -> np.ndarray:
        """The first ground-truth row (the evaluation init box)."""
        return self.boxes[0]

    def visible_indices(self) -> np.ndarray:
        return np.flatnonzero(self.visible)

    def subset(self, indices: Seq[int], name: Optional[str] = None) -> "Sequence":
        """A new sequence made of the given frame indices (frame ranges, start frames, ...)."""
        idx = np.asarray(list(indices), dtype=int)
        fa = {k: np.asarray(v)[idx] for k, v in self.frame_attributes.items()}
        base_loader = self.loader
        loader = (lambda i: base_loader(int(idx[i]))) if base_loader is not None else None
        return Sequence(
            name=name or self.name,
            frames=[self.frames[i] for i in idx] if self.frames else [],
            boxes=self.boxes[idx],
            visible=self.visible[idx],
            dataset=self.dataset,
            attributes=dict(self.attributes),
            frame_attributes=fa,
            extra=dict(self.extra),
            loader=loader,
            num_frames=None if self.frames else len(idx),
        )

    def digest(self) -> str:
        """A short hash of what a result of this sequence is scored against and was tracked on.

        It covers the name, the length, the ground truth and visibility (exact float bytes) and the
        frames: each file's name and size (a ``stat``, not a read, so it costs milliseconds for
        thousands of frames), or for generated / canvas frames the source crop images and crop table.
        ``eval`` records it in ``settings.json`` so that resuming or scoring a results folder against
        another dataset root (same sequence names and lengths, different data) is refused instead of
        silently reusing results made on other frames.
        """
        h = hashlib.sha256()
        h.update(f"{self.name}\0{len(self)}\0".encode())
        h.update(np.ascontiguousarray(self.boxes, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(self.visible, dtype=bool).tobytes())
        frames = self.frames or list(self.extra.get("crop_frames", []))
        for f in frames:
            try:
                size = os.stat(f).st_size
            except OSError:
                size = -1
            h.update(f"{Path(f).name}\0{size}\0".encode())
        crops = self.extra.get("crops")
        if crops is not None:
            h.update(np.ascontiguousarray(crops, dtype=np.float64).tobytes())
        for key in ("source_digest", "perturbations"):  # a perturbed copy of another sequence
            if self.extra.get(key):
                h.update(f"{key}\0{self.extra[key]}\0".encode())
        return h.hexdigest()[:24]
