"""UAV123, UAV20L and UAV123@10fps (Mueller, Smith, Ghanem, "A Benchmark and Simulator for UAV
Tracking", ECCV 2016).

Layout of the official releases (``Dataset_UAV123.zip`` -> ``UAV123/``, ``Dataset_UAV123_10fps.zip``
-> ``UAV123_10fps/``; ``ROOT`` may be either folder or their parent)::

    ROOT/data_seq/UAV123/<folder>/000001.jpg ...   6-digit, 1-based frames (UAV123 and UAV20L)
    ROOT/anno/UAV123/<name>.txt                    x,y,w,h per frame, comma separated, NaN rows when
                                                   the target is fully occluded or out of view
    ROOT/anno/UAV123/att/<name>.txt                12 flags, one line: SV ARC LR FM FOC POC OV BC IV VC CM SOB
    ROOT/anno/UAV20L/<name>.txt (+ att/)           the 20 long sequences, whole folders
    ROOT/data_seq/UAV123_10fps/<folder>/...        the 10 fps version, with anno/UAV123_10fps/

Several UAV123 sequences are frame ranges of one folder (``bird1_1`` = bird1 frames 1-253,
``bird1_2`` = 775-1477, ...). The official ``configSeqs.m`` tables of all three versions ship as
``splits/uav123_frames.json``; ``split`` picks one: ``"uav123"``, ``"uav20l"``, ``"uav123_10fps"``.
Sequences of the table whose annotation file is not on disk are skipped with a ``DatasetWarning``;
none at all is an error.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    frames_in_range,
    list_frames,
    read_boxes,
    read_optional_attribute_flags,
    reject_unknown_options,
    require_dir,
    select_sequences,
    warn_missing_sequences,
)
from .sequence import Sequence

__all__ = ["load", "frame_table", "ATTRIBUTES"]

ATTRIBUTES = ("SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB")

# split -> (frames folder under data_seq/, annotation folder under anno/, frame rate)
_VERSIONS = {
    "uav123": ("UAV123", "UAV123", 30.0),
    "uav20l": ("UAV123", "UAV20L", 30.0),
    "uav123_10fps": ("UAV123_10fps", "UAV123_10fps", 10.0),
}
_ALIASES = {"uav123@10fps": "uav123_10fps", "uav123-10fps": "uav123_10fps", "uav12310fps": "uav123_10fps",
            "uav20": "uav20l", "uav-20l": "uav20l", "uav": "uav123"}


@lru_cache(maxsize=1)
def _tables() -> dict[str, Any]:
    return json.loads((Path(__file__).parent / "splits" / "uav123_frames.json").read_text())


def frame_table(split: str = "uav123") -> dict[str, tuple[str, int, int]]:
    """``name -> (image folder, first frame, last frame)`` of one version (1-based, inclusive)."""
    key = _ALIASES.get(split.lower(), split.lower())
    if key not in _VERSIONS:
        raise ValueError(f"uav123: unknown split {split!r}; use uav123, uav20l or uav123_10fps")
    return {n: (v[0], int(v[1]), int(v[2])) for n, v in _tables()[key].items()}


def _dataset_root(base: Path, frames_sub: str, anno_sub: str) -> Path:
    for d in (base, base / "UAV123", base / "UAV123_10fps", base / "Dataset_UAV123" / "UAV123",
              base / "Dataset_UAV123_10fps" / "UAV123_10fps"):
        if (d / "data_seq" / frames_sub).is_dir() and (d / "anno" / anno_sub).is_dir():
            return d
    raise FileNotFoundError(
        f"UAV123 ({anno_sub}): expected {base}/data_seq/{frames_sub}/<folder>/000001.jpg and "
        f"{base}/anno/{anno_sub}/<name>.txt"
    )


def load(
    root: str | Path | None,
    split: Optional[str] = "uav123",
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read one UAV123 version from ``root``."""
    reject_unknown_options(options, "uav123")
    key = _ALIASES.get((split or "uav123").lower(), (split or "uav123").lower())
    table = frame_table(key)
    frames_sub, anno_sub, fps = _VERSIONS[key]
    base = require_dir(root, "UAV123 root")
    droot = _dataset_root(base, frames_sub, anno_sub)
    anno_dir = droot / "anno" / anno_sub
    present = [n for n in table if (anno_dir / f"{n}.txt").is_file()]
    if not present:
        raise FileNotFoundError(f"{key}: no annotation files {anno_dir}/<name>.txt for the {len(table)} "
                                f"sequences of the official list (e.g. {anno_dir / (next(iter(table)) + '.txt')})")
    warn_missing_sequences(
        table, present, sequences, dataset=key, missing_from=f"sequences have no annotation in {anno_dir}"
    )
    names = select_sequences(present, sequences, dataset=key, root=droot, prefixes=("uav_",))
    listings: dict[str, list[Path]] = {}

    def read(n: str) -> Sequence:
        folder, first, last = table[n]
        if folder not in listings:
            listings[folder] = list_frames(droot / "data_seq" / frames_sub / folder, what=f"{key} folder {folder!r}")
        gt = anno_dir / f"{n}.txt"
        frames, boxes = frames_in_range(n, listings[folder], first, last, read_boxes(gt), gt_path=gt)
        attributes = read_optional_attribute_flags([anno_dir / "att" / f"{n}.txt"], ATTRIBUTES)
        return Sequence(name=n, frames=frames, boxes=boxes, dataset=key, attributes=attributes,
                        extra={"fps": fps, "folder": folder, "frame_range": (first, last), "groundtruth_file": gt})

    out = read_each(names, read)
    return out
