"""DTB70 (Li & Yeung, "Visual Object Tracking for Unmanned Aerial Vehicles: A Benchmark and New Motion
Models", AAAI 2017): 70 drone sequences.

Layout of the official release::

    ROOT/<seq>/img/00001.jpg ...          5-digit, 1-based frames
    ROOT/<seq>/groundtruth_rect.txt       one x,y,w,h row per frame, comma separated

DTB70 ships no per-sequence attribute files; a ``attributes.json|.txt`` beside the ground truth
(folder convention) is read if present. Frame/GT count mismatches are truncated to the shorter with
a ``DatasetWarning`` (OTB convention, which DTB70's MATLAB toolkit follows).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import read_each, list_sequence_folders, reject_unknown_options, require_dir, select_sequences
from .folder import read_sequence_folder
from .sequence import Sequence

__all__ = ["load"]

_GT = ("groundtruth_rect.txt", "groundtruth.txt")


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read DTB70 from ``root`` (the folder holding the 70 sequence folders). ``split`` is unused."""
    reject_unknown_options(options, "dtb70")
    base = require_dir(root, "DTB70 root")
    folders = list_sequence_folders(
        base, lambda d: (d / "img").is_dir(), dataset="DTB70", gt_name="groundtruth_rect.txt"
    )
    names = select_sequences([d.name for d in folders], sequences, dataset="dtb70", root=base)
    return read_each(names, lambda n: read_sequence_folder(base / n, dataset="dtb70", gt_names=_GT))
