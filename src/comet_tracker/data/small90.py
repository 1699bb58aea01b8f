"""Small-90 (Liu et al., "Aggregation Signature for Small Object Tracking", IEEE TIP 2020): 90 videos
of visually small targets collected from UAV123, OTB, TC-128 and others, used by COMET.

The release follows the OTB convention of its sources::

    ROOT/<seq>/img/0001.jpg ...            frames (numbers sorted numerically)
    ROOT/<seq>/groundtruth_rect.txt        one x,y,w,h row per frame, comma/tab/space separated

We could not check the official archive byte for byte, so the reader also accepts the variants its
source datasets use: ``groundtruth.txt``, TC-128's ``<seq>/<seq>_gt.txt`` with the optional
``<seq>/<seq>_frames.txt`` (``start,end`` frame numbers), ``<seq>/<seq>.txt``, a shared
``ROOT/anno/<seq>.txt``, and frames stored directly in ``<seq>/`` instead of ``<seq>/img/``.
NaN or all-zero rows mark the target absent. Optional ``attributes.json|.txt`` per sequence (folder
convention), or ``ROOT/attributes/<seq>.txt`` / ``ROOT/att/<seq>.txt`` holding either one line of
0/1 flags in the UAV123 order (SV ARC LR FM FOC POC OV BC IV VC CM SOB) or folder-style entries.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    align_frames_and_boxes,
    frames_in_range,
    list_frames,
    list_sequence_folders,
    pad_boxes,
    read_attribute_flags,
    read_attributes_file,
    read_boxes,
    read_flags,
    read_optional_attributes,
    reject_unknown_options,
    require_dir,
    select_sequences,
)
from .folder import ATTRIBUTE_FILES
from .sequence import Sequence

__all__ = ["load", "UAV123_ATTRIBUTES"]

UAV123_ATTRIBUTES = ("SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB")


def _gt_candidates(seq_dir: Path, base: Path) -> list[Path]:
    n = seq_dir.name
    return [seq_dir / "groundtruth_rect.txt", seq_dir / "groundtruth.txt", seq_dir / f"{n}_gt.txt",
            seq_dir / f"{n}.txt", base / "anno" / f"{n}.txt"]


def _frame_dir(seq_dir: Path) -> Path:
    return seq_dir / "img" if (seq_dir / "img").is_dir() else seq_dir


def _is_candidate(d: Path, base: Path) -> bool:
    if not d.is_dir() or d.name.startswith(".") or d.name in ("anno", "attributes", "att"):
        return False
    return (d / "img").is_dir() or any(p.is_file() for p in _gt_candidates(d, base))


def _attributes(seq_dir: Path, base: Path) -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    for folder in ("attributes", "att"):
        p = base / folder / f"{seq_dir.name}.txt"
        if p.is_file():
            try:
                attrs.update(read_attribute_flags(p, UAV123_ATTRIBUTES))
            except ValueError:
                attrs.update(read_attributes_file(p))
    attrs.update(read_optional_attributes(seq_dir, ATTRIBUTE_FILES))
    return attrs


def _read(seq_dir: Path, base: Path) -> Sequence:
    name = seq_dir.name
    candidates = _gt_candidates(seq_dir, base)
    gt = next((p for p in candidates if p.is_file()), None)
    if gt is None:
        raise FileNotFoundError(
            f"small90 sequence {name!r}: expected ground truth, one of {', '.join(str(p) for p in candidates)}"
        )
    frames = list_frames(_frame_dir(seq_dir), what=f"small90 sequence {name!r}")
    boxes = read_boxes(gt)
    range_file = seq_dir / f"{name}_frames.txt"
    if range_file.is_file():
        bounds = read_flags(range_file, allowed=None, what="frame-range file")
        if bounds.shape[0] != 2 or bounds[0] > bounds[1]:
            raise ValueError(f"{range_file}: expected 'start,end' frame numbers, got {bounds.tolist()}")
        frames, boxes = frames_in_range(name, frames, int(bounds[0]), int(bounds[1]), boxes, gt_path=gt)
    elif boxes.shape[0] == 1 and len(frames) > 1:
        boxes = pad_boxes(boxes, len(frames))
    frames, boxes, _ = align_frames_and_boxes(name, frames, boxes, gt_path=gt)
    return Sequence(name=name, frames=frames, boxes=boxes, dataset="small90",
                    attributes=_attributes(seq_dir, base), extra={"groundtruth_file": gt})


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read Small-90 (or any OTB/TC-128-style collection) from ``root``. ``split`` is unused."""
    reject_unknown_options(options, "small90")
    base = require_dir(root, "Small-90 root")
    folders = list_sequence_folders(
        base, lambda d: _is_candidate(d, base), dataset="Small-90", gt_name="groundtruth_rect.txt"
    )
    names = select_sequences([d.name for d in folders], sequences, dataset="small90", root=base)
    return read_each(names, lambda n: _read(base / n, base))

