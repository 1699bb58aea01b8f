"""UAVDT single-object tracking part (Du et al., "The Unmanned Aerial Vehicle Benchmark: Object
Detection and Tracking", ECCV 2018): 50 sequences, ``UAV-benchmark-S``.

Layout of the official downloads (frames archive + ``UAV-benchmark-SOT_v1.0`` toolkit annotations)::

    ROOT/UAV-benchmark-S/<seq>/img000001.jpg ...   6-digit, 1-based frames (ROOT/<seq>/ also accepted)
    ROOT/anno/<seq>_gt.txt                          x,y,w,h per frame, comma separated
    ROOT/anno/att/<seq>_att.txt                     9 flags, one line, in the toolkit's order
        BC CM OM SO IV OB SV LT LO (background clutter, camera motion, object motion, small object,
        illumination variation, object blur, scale variation, long-term tracking, large occlusion)

The ground truth is also found as ``<seq>_gt.txt`` beside the frame folders, inside the sequence
folder, or under ``UAV-benchmark-SOT_v1.0/anno/``; the attributes likewise under ``att/`` next to
the ground truth. Rows of NaN or zeros mark the target absent; count mismatches are truncated with
a ``DatasetWarning`` (the toolkit runs on the frames present).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    read_boxes,
    read_optional_attribute_flags,
    reject_unknown_options,
    require_dir,
    select_sequences,
)
from .sequence import Sequence

__all__ = ["load", "ATTRIBUTES"]

ATTRIBUTES = ("BC", "CM", "OM", "SO", "IV", "OB", "SV", "LT", "LO")


def _frames_root(base: Path) -> Path:
    for d in (base / "UAV-benchmark-S", base / "UAV-benchmark-S" / "UAV-benchmark-S", base):
        if d.is_dir() and any(s.is_dir() and _is_seq(s) for s in d.iterdir()):
            return d
    raise FileNotFoundError(
        f"UAVDT: expected sequence folders {base}/UAV-benchmark-S/<seq>/img000001.jpg (or {base}/<seq>/)"
    )


def _is_seq(d: Path) -> bool:
    if d.name.startswith(".") or d.name in ("anno", "att"):
        return False
    with os.scandir(d) as it:
        return any(e.name.startswith("img") and e.name.lower().endswith(".jpg") for e in it)


def _anno_dirs(base: Path, frames_root: Path) -> list[Path]:
    return [base / "anno", base / "UAV-benchmark-SOT_v1.0" / "anno", frames_root / "anno", frames_root, base]


def _read(seq_dir: Path, anno_dirs: list[Path]) -> Sequence:
    name = seq_dir.name
    candidates = [d / f"{name}_gt.txt" for d in anno_dirs] + [seq_dir / f"{name}_gt.txt"]
    gt = next((p for p in candidates if p.is_file()), None)
    if gt is None:
        raise FileNotFoundError(f"uavdt sequence {name!r}: expected ground truth {candidates[0]} "
                                f"(also looked for {', '.join(str(c) for c in candidates[1:])})")
    frames = list_frames(seq_dir, prefix="img", what=f"uavdt sequence {name!r}")
    boxes = read_boxes(gt)
    frames, boxes, _ = align_frames_and_boxes(name, frames, boxes, gt_path=gt)
    attributes = read_optional_attribute_flags(
        [gt.parent / "att" / f"{name}_att.txt", gt.parent / f"{name}_att.txt"], ATTRIBUTES
    )
    return Sequence(name=name, frames=frames, boxes=boxes, dataset="uavdt", attributes=attributes,
                    extra={"groundtruth_file": gt})


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read UAVDT-S from ``root``. ``split`` is unused (the SOT part has one set of 50)."""
    reject_unknown_options(options, "uavdt")
    if split not in (None, "all", "test"):
        raise ValueError(f"uavdt: unknown split {split!r}; the SOT benchmark has one set (use None)")
    base = require_dir(root, "UAVDT root")
    frames_root = _frames_root(base)
    dirs = sorted(d.name for d in frames_root.iterdir() if d.is_dir() and _is_seq(d))
    names = select_sequences(dirs, sequences, dataset="uavdt", root=frames_root)
    anno_dirs = _anno_dirs(base, frames_root)
    return read_each(names, lambda n: _read(frames_root / n, anno_dirs))
