"""VisDrone-SOT (Zhu et al., "Vision Meets Drones: Past, Present and Future", 2020; the 2018/2019
single-object-tracking challenge): train 86, val 11, test-dev 35, test-challenge 35 clips.

Layout of the official release (as read by the VisDrone2018-SOT-toolkit)::

    ROOT/VisDrone2019-SOT-<split>/sequences/<seq>/img0000001.jpg ...   7-digit, 1-based frames
    ROOT/VisDrone2019-SOT-<split>/annotations/<seq>.txt                x,y,w,h per frame, comma separated
    ROOT/VisDrone2019-SOT-<split>/initialization/<seq>.txt             test-challenge: first frame only
    ROOT/VisDrone2019-SOT-<split>/attributes/<seq>_attr.txt            12 flags, one line, in the order
        ARC BC CM FM FOC IV LR OV POC SOB SV VC (aspect ratio change, background clutter, camera
        motion, fast motion, full occlusion, illumination variation, low resolution, out-of-view,
        partial occlusion, similar object, scale variation, viewpoint change)

``split`` is ``"train"``, ``"val"``, ``"test-dev"`` or ``"test-challenge"``; every folder
``VisDrone*-SOT-<split>*`` under ``ROOT`` is read (the train set comes as two archives), or ``ROOT``
itself when it holds ``sequences/``. Rows of NaN or zeros mark the target absent.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    pad_boxes,
    read_boxes,
    read_optional_attribute_flags,
    reject_unknown_options,
    require_dir,
    select_sequences,
)
from .sequence import Sequence

__all__ = ["load", "ATTRIBUTES"]

ATTRIBUTES = ("ARC", "BC", "CM", "FM", "FOC", "IV", "LR", "OV", "POC", "SOB", "SV", "VC")

_SPLITS = {"train": "train", "val": "val", "test-dev": "test-dev", "testdev": "test-dev", "test_dev": "test-dev",
           "test-challenge": "test-challenge", "testchallenge": "test-challenge", "test_challenge": "test-challenge"}


def _split_dirs(base: Path, split: str) -> list[Path]:
    if (base / "sequences").is_dir():
        return [base]
    pattern = re.compile(rf"^visdrone\d*-sot-{re.escape(split)}(?:[-_]?part\d+)?$")
    dirs = sorted(d for d in base.iterdir()
                  if d.is_dir() and pattern.match(d.name.lower()) and (d / "sequences").is_dir())
    if not dirs:
        raise FileNotFoundError(
            f"VisDrone-SOT {split}: expected {base}/VisDrone2019-SOT-{split}/sequences/<seq>/ "
            f"(or {base}/sequences/ when the root is the split folder)"
        )
    return dirs


def _read(split_dir: Path, name: str) -> Sequence:
    seq_dir = split_dir / "sequences" / name
    anno = split_dir / "annotations" / f"{name}.txt"
    init = split_dir / "initialization" / f"{name}.txt"
    frames = list_frames(seq_dir, prefix="img", what=f"visdrone sequence {name!r}")
    if anno.is_file():
        gt = anno
        boxes = read_boxes(gt)
        if boxes.shape[0] == 1 and len(frames) > 1:
            boxes = pad_boxes(boxes, len(frames))
        frames, boxes, _ = align_frames_and_boxes(name, frames, boxes, gt_path=gt)
    elif init.is_file():
        gt = init
        boxes = pad_boxes(read_boxes(gt)[:1], len(frames))
    else:
        raise FileNotFoundError(f"visdrone sequence {name!r}: expected annotation {anno} (or {init})")
    attributes = read_optional_attribute_flags([split_dir / "attributes" / f"{name}_attr.txt"], ATTRIBUTES)
    return Sequence(name=name, frames=frames, boxes=boxes, dataset="visdrone", attributes=attributes,
                    extra={"groundtruth_file": gt})


def load(
    root: str | Path | None,
    split: Optional[str] = "test-dev",
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read VisDrone-SOT ``split`` from ``root``."""
    reject_unknown_options(options, "visdrone")
    key = (split or "test-dev").lower()
    if key not in _SPLITS:
        raise ValueError(f"visdrone: unknown split {split!r}; use train, val, test-dev or test-challenge")
    split = _SPLITS[key]
    base = require_dir(root, "VisDrone-SOT root")
    where: dict[str, Path] = {}
    for d in _split_dirs(base, split):
        for s in sorted((d / "sequences").iterdir()):
            if s.is_dir() and not s.name.startswith("."):
                where.setdefault(s.name, d)
    if not where:
        raise FileNotFoundError(f"VisDrone-SOT {split}: no sequence folders in {', '.join(str(d / 'sequences') for d in _split_dirs(base, split))}")
    names = select_sequences(sorted(where), sequences, dataset="visdrone", root=base)
    return read_each(names, lambda n: _read(where[n], n))
