"""The project's own ``folder`` dataset layout, also the building block of the OTB-style readers.

Layout (docs/design.md §6.5)::

    ROOT/<seq>/img/000001.jpg ...        frames, sorted by name (numbers numerically), jpg or png
    ROOT/<seq>/groundtruth.txt           or groundtruth_rect.txt: one x,y,w,h row per frame,
                                         comma, tab or space separated; a row of NaN or of zeros
                                         marks the target absent
    ROOT/<seq>/attributes.json|.txt      optional sequence attributes (see annotations.read_attributes_file)

    ROOT/<seq>/crops.txt                 optional: the sequence is stored as crops around the target
                                         (a ``#`` header, then per image
                                         ``source_frame_index,x0,y0,scale,frame_width,frame_height``)

``ROOT`` may also be one sequence folder itself. Sequence folders' ``README.md``, ``manifest.json``
and ``source.txt`` are ignored.

A sequence with ``crops.txt`` is a training sequence cut around its target: ground truth is in crop
pixels, and ``Sequence.extra["frame_numbers"]`` holds each image's frame number in the source video,
so that the pair sampler measures frame gaps in source frames (image ``i`` and ``i + 1`` may be many
source frames apart); ``extra["crops"]`` keeps the ``(N, 5)`` rows ``x0, y0, scale, frame_w, frame_h``
that map a crop box back to the frame (:func:`crop_box_to_frame`). Its row count must equal the
ground truth's and the number of images, or the sequence is refused with an error naming the file.

Frame canvases (option ``canvas``, default ``False``; ``load_dataset("folder", root, canvas=True)``
or ``options = { canvas = true }`` in a config's dataset entry). As read, a crop sequence is for pair
sampling only: the crop window follows the target, so the target sits at (or near) the centre of
every image at a nearly constant size, and tracking metrics on the raw crops are meaningless (a
tracker that outputs the centre box scores well). With ``canvas=True`` each crop sequence becomes a
full-frame sequence instead: frame ``i`` is a ``frame_width x frame_height`` canvas (from
``crops.txt``) filled with the crop's mean colour (per channel, rounded), with the crop resized by
``1 / scale`` (``cv2.INTER_LINEAR``; a scale-1 crop is pasted pixel-exact) and pasted with its
top-left corner at ``(x0, y0)``; the ground truth is mapped to frame pixels with
:func:`crop_box_to_frame` (absent NaN rows stay NaN). The mean colour, rather than a fixed grey,
keeps the edge of the window (which moves with the target) faint, so it is less of a cue for a
tracker whose search region reaches it. On canvases the target moves through frame coordinates with
the real camera and object motion and changes size as in the video, so position and especially size
estimation can be measured by tracking whole videos held out of training. Caveat: pixels farther
than about 6 target sizes from the target are flat colour, with no distant distractors or clutter,
so re-detection after a loss is easier than on full frames, and the figures are not comparable with
full-frame benchmarks (``../real``, ``../real_b``) on position. Canvas sequences have no frame paths
(``frames`` is empty; ``Sequence.frame(i)`` renders the canvas through a picklable ``loader``, so they
travel to spawned evaluation workers); the crop files are in ``extra["crop_frames"]`` and
``extra["canvas"]`` is ``True``. ``canvas=True`` on a sequence without ``crops.txt`` is an error.

A ground truth of a single row on a longer sequence is a first-frame-only annotation (a
user's own clip with just an init box) and is padded with absent rows; any other count mismatch is
truncated to the shorter with a ``DatasetWarning``, as OTB does.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional, Sequence as Seq

import cv2
import numpy as np

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    list_sequence_folders,
    pad_boxes,
    read_boxes,
    read_optional_attributes,
    reject_unknown_options,
    require_dir,
    select_sequences,
)
from .sequence import Sequence, read_image
from .options import as_flag

__all__ = [
    "load",
    "read_sequence_folder",
    "is_sequence_folder",
    "read_crops_file",
    "crop_box_to_frame",
    "CanvasLoader",
    "GT_NAMES",
    "ATTRIBUTE_FILES",
    "CROPS_FILE",
]

GT_NAMES = ("groundtruth.txt", "groundtruth_rect.txt")
ATTRIBUTE_FILES = ("attributes.json", "attributes.txt")
CROPS_FILE = "crops.txt"


def read_crops_file(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``crops.txt``: ``(frame_numbers (N,) int64, crops (N, 5) float64 x0, y0, scale, W, H)``.

    Lines starting with ``#`` and blank lines are skipped. A malformed line, a non-positive or
    non-finite scale or frame size, or frame numbers that do not increase raise ``ValueError``
    naming the file and line.
    """
    p = Path(path)
    numbers: list[int] = []
    rows: list[list[float]] = []
    for lineno, line in enumerate(p.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = [t for t in text.replace("\t", ",").replace(" ", ",").split(",") if t]
        try:
            if len(parts) != 6:
                raise ValueError(f"expected 6 values, got {len(parts)}")
            frame_no = int(parts[0])
            vals = [float(v) for v in parts[1:]]
        except ValueError as exc:
            raise ValueError(f"{p}:{lineno}: expected 'source_frame_index,x0,y0,scale,frame_width,frame_height' ({exc})") from None
        if not all(np.isfinite(vals)) or vals[2] <= 0 or vals[3] <= 0 or vals[4] <= 0:
            raise ValueError(f"{p}:{lineno}: scale and frame size must be finite and positive, got {text!r}")
        if numbers and frame_no <= numbers[-1]:
            raise ValueError(f"{p}:{lineno}: source frame numbers must increase ({numbers[-1]} then {frame_no})")
        numbers.append(frame_no)
        rows.append(vals)
    if not rows:
        raise ValueError(f"{p}: no crop rows")
    return np.asarray(numbers, dtype=np.int64), np.asarray(rows, dtype=np.float64)


def crop_box_to_frame(boxes: np.ndarray, crops: np.ndarray) -> np.ndarray:
    """Map ``(N, 4)`` crop-pixel xywh boxes to frame pixels with ``(N, 5)`` ``crops.txt`` rows."""
    b = np.asarray(boxes, dtype=np.float64)
    c = np.asarray(crops, dtype=np.float64)
    s = c[:, 2:3]
    return np.concatenate([c[:, 0:2] + b[:, 0:2] / s, b[:, 2:4] / s], axis=1)


class CanvasLoader:
    """``loader(i)`` of a canvas sequence: crop ``i`` pasted into its frame (see the module docstring).

    A plain class (not a closure) so that canvas sequences pickle into spawned worker processes.
    """

    def __init__(self, crop_frames: Seq[Path], crops: np.ndarray) -> None:
        self.crop_frames = [Path(f) for f in crop_frames]
        self.crops = np.asarray(crops, dtype=np.float64)
        if self.crops.shape != (len(self.crop_frames), 5):
            raise ValueError(f"CanvasLoader: {len(self.crop_frames)} crop images but crops of shape {self.crops.shape}")

    def __call__(self, index: int) -> np.ndarray:
        crop = read_image(self.crop_frames[index])
        x0, y0, scale, fw, fh = (float(v) for v in self.crops[index])
        width, height = int(round(fw)), int(round(fh))
        fill = np.round(crop.reshape(-1, 3).mean(axis=0)).astype(np.uint8)
        canvas = np.empty((height, width, 3), np.uint8)
        canvas[:] = fill
        if scale != 1.0:
            ch, cw = crop.shape[:2]
            size = (max(1, int(round(cw / scale))), max(1, int(round(ch / scale))))
            crop = cv2.resize(crop, size, interpolation=cv2.INTER_LINEAR)
        # x0, y0 are whole pixels in crops.txt; clip the paste to the canvas all the same.
        left, top = int(round(x0)), int(round(y0))
        ch, cw = crop.shape[:2]
        sx, sy = max(0, -left), max(0, -top)
        ex, ey = min(cw, width - left), min(ch, height - top)
        if ex > sx and ey > sy:
            canvas[top + sy : top + ey, left + sx : left + ex] = crop[sy:ey, sx:ex]
        return canvas


def find_groundtruth(seq_dir: Path, gt_names: Seq[str] = GT_NAMES) -> Optional[Path]:
    """The first of ``gt_names`` that exists in ``seq_dir``, or None."""
    for g in gt_names:
        p = seq_dir / g
        if p.is_file():
            return p
    return None


def is_sequence_folder(path: str | Path, gt_names: Seq[str] = GT_NAMES, img_dir: str = "img") -> bool:
    """True when ``path`` has an ``img/`` folder and a ground-truth file."""
    p = Path(path)
    return (p / img_dir).is_dir() and find_groundtruth(p, gt_names) is not None


def read_sequence_folder(
    path: str | Path,
    *,
    name: Optional[str] = None,
    dataset: str = "folder",
    gt_names: Seq[str] = GT_NAMES,
    img_dir: str = "img",
    attribute_files: Seq[str] = ATTRIBUTE_FILES,
    canvas: bool = False,
) -> Sequence:
    """Read one OTB-style sequence folder (``img/`` + ground truth) into a :class:`Sequence`.

    ``canvas=True`` turns a crop sequence (``crops.txt``) into frame canvases with frame-pixel ground
    truth (module docstring). Raises ``FileNotFoundError`` naming the expected ``img/`` folder or
    ground-truth file, and ``ValueError`` for malformed annotations (file and line named) or for
    ``canvas=True`` on a sequence without ``crops.txt``.
    """
    seq_dir = require_dir(path, f"{dataset} sequence")
    seq_name = name or seq_dir.name
    gt = find_groundtruth(seq_dir, gt_names)
    if gt is None:
        raise FileNotFoundError(
            f"{dataset} sequence {seq_name!r}: expected ground truth {' or '.join(str(seq_dir / g) for g in gt_names)}"
        )
    frames = list_frames(seq_dir / img_dir, what=f"{dataset} sequence {seq_name!r}")
    boxes = read_boxes(gt)
    extra: dict[str, Any] = {"groundtruth_file": gt}
    crops_path = seq_dir / CROPS_FILE
    if crops_path.is_file():
        numbers, crops = read_crops_file(crops_path)
        if len(numbers) != boxes.shape[0] or len(numbers) != len(frames):
            raise ValueError(
                f"{crops_path}: {len(numbers)} crop rows, but {gt} has {boxes.shape[0]} rows and "
                f"{seq_dir / img_dir} has {len(frames)} images; a crop sequence needs one of each per image"
            )
        extra["frame_numbers"] = numbers
        extra["crops"] = crops
        extra["crops_file"] = crops_path
    elif canvas:
        raise ValueError(
            f"{dataset} option canvas=True: sequence {seq_name!r} has no {crops_path} "
            "(frame canvases are built from a crop sequence's crops.txt)"
        )
    if boxes.shape[0] == 1 and len(frames) > 1:
        boxes = pad_boxes(boxes, len(frames))
    frames, boxes, _ = align_frames_and_boxes(seq_name, frames, boxes, gt_path=gt)
    attributes = read_optional_attributes(seq_dir, attribute_files)
    if canvas:
        crops = extra["crops"]
        extra["canvas"] = True
        extra["crop_frames"] = list(frames)
        return Sequence(name=seq_name, frames=[], boxes=crop_box_to_frame(boxes, crops), dataset=dataset,
                        attributes=attributes, extra=extra, loader=CanvasLoader(frames, crops),
                        num_frames=len(frames))
    return Sequence(name=seq_name, frames=frames, boxes=boxes, dataset=dataset, attributes=attributes,
                    extra=extra)


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    *,
    canvas: bool = False,
    **options: Any,
) -> list[Sequence]:
    """Read every sequence folder under ``root`` (or ``root`` itself if it is one).

    ``split``, when given, names a sub-folder of ``root`` to read instead (``load(data, "train")``).
    Sub-folders with neither ``img/`` nor a ground-truth file are not sequences and are skipped;
    one with only one of the two is an error naming the missing part. Option ``canvas`` (default
    ``False``): read crop sequences as frame canvases (module docstring); every selected sequence must
    then have a ``crops.txt``.
    """
    canvas = as_flag(canvas, "canvas", "folder")
    reject_unknown_options(options, "folder", accepted=("canvas",))
    base = require_dir(root, "folder dataset root")
    if split is not None:
        base = require_dir(base / split, f"folder dataset split {split!r}")
    if is_sequence_folder(base):
        return [read_sequence_folder(base, canvas=canvas)]
    candidates = list_sequence_folders(
        base,
        lambda d: not d.name.startswith(".") and ((d / "img").is_dir() or find_groundtruth(d, GT_NAMES) is not None),
        dataset="folder dataset",
        gt_name="groundtruth.txt",
    )
    names = select_sequences([d.name for d in candidates], sequences, dataset="folder", root=base)
    return read_each(names, lambda n: read_sequence_folder(base / n, canvas=canvas))
