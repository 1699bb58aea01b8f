"""OTB-2013 / OTB-100 (Wu, Lim, Yang, "Object Tracking Benchmark", TPAMI 2015).

Layout of the per-sequence archives of the tracker benchmark::

    ROOT/<Seq>/img/0001.jpg ...           4-digit frames (Board: 5 digits; KiteSurf: png)
    ROOT/<Seq>/groundtruth_rect.txt       one x,y,w,h row per frame; comma, tab or space separated,
                                          sometimes mixed inside one file (BlurCar1)
    ROOT/<Seq>/groundtruth_rect.<k>.txt   alternate targets (Jogging, Skating2: k = 1, 2; Human4: 2)

The exceptions of the benchmark's ``configSeqs.m`` ship as data in ``splits/otb.json``: annotated
frame ranges (David 300-770, BlurCar1 247-988, BlurCar3 3-359, BlurCar4 18-397, Diving 1-215,
Football1 1-74, Freeman3 1-460, Freeman4 1-283), Tiger1 dropping its first 5 frames and rows, and
the alternate ground truths, each read as its own sequence ``<Seq>-<k>`` (``Jogging-1``, ...; the
names ``Jogging_1`` / ``Jogging.1`` of other toolkits are accepted in ``sequences``). Any other
frame/GT count mismatch is truncated to the shorter with a ``DatasetWarning``.

``split``: None / ``"otb100"`` (every sequence folder found), ``"otb2013"`` (51 targets),
``"tb50"`` (50 targets); a named subset must be complete on disk.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    align_frames_and_boxes,
    frames_in_range,
    list_frames,
    list_sequence_folders,
    read_boxes,
    reject_unknown_options,
    require_dir,
    select_sequences,
)
from .sequence import Sequence

__all__ = ["load", "otb_table"]

_SPLITS = {
    None: None, "all": None, "otb100": None, "tb100": None, "otb2015": None, "otb": None,
    "otb2013": "otb2013", "otb13": "otb2013", "cvpr13": "otb2013", "cvpr2013": "otb2013",
    "tb50": "tb50", "otb50": "tb50",
}


@lru_cache(maxsize=1)
def otb_table() -> dict[str, Any]:
    """The shipped OTB exception table (ranges, init_omit, alternates, subset name lists)."""
    return json.loads((Path(__file__).parent / "splits" / "otb.json").read_text())


def _nonempty(p: Path) -> bool:
    return p.is_file() and p.stat().st_size > 0 and p.read_text(errors="replace").strip() != ""


def _targets(seq_dir: Path) -> list[tuple[str, Path]]:
    """(sequence name, ground-truth file) for every target annotated in one OTB folder."""
    name = seq_dir.name
    alternates = {k.lower(): v for k, v in otb_table()["alternates"].items()}
    if name.lower() in alternates:
        out = []
        for k in alternates[name.lower()]:
            gt = seq_dir / f"groundtruth_rect.{k}.txt"
            if not gt.is_file():
                raise FileNotFoundError(f"otb sequence {name!r}: expected alternate ground truth {gt}")
            out.append((f"{name}-{k}", gt))
        return out
    plain = seq_dir / "groundtruth_rect.txt"
    if _nonempty(plain):
        return [(name, plain)]
    numbered = sorted(seq_dir.glob("groundtruth_rect.*.txt"), key=lambda p: p.name)
    out = [(f"{name}-{p.name.split('.')[1]}", p) for p in numbered if _nonempty(p)]
    if not out:
        raise FileNotFoundError(f"otb sequence {name!r}: expected ground truth {plain}")
    return out


def _read(seq_dir: Path, name: str, gt: Path) -> Sequence:
    table = otb_table()
    base = seq_dir.name
    frames = list_frames(seq_dir / "img", what=f"otb sequence {name!r}")
    ranges = {k.lower(): v for k, v in table["ranges"].items()}
    boxes = read_boxes(gt)
    if base.lower() in ranges:
        first, last = ranges[base.lower()]
        frames, boxes = frames_in_range(name, frames, first, last, boxes, gt_path=gt)
    omit = {k.lower(): v for k, v in table["init_omit"].items()}.get(base.lower(), 0)
    if omit:
        frames, boxes = frames[omit:], boxes[omit:]
    frames, boxes, _ = align_frames_and_boxes(name, frames, boxes, gt_path=gt)
    return Sequence(name=name, frames=frames, boxes=boxes, dataset="otb",
                    extra={"groundtruth_file": gt, "folder": base})


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read OTB from ``root`` (the folder holding ``Basketball/``, ``Biker/``, ...)."""
    reject_unknown_options(options, "otb")
    key = split.lower().replace("-", "").replace("_", "") if split else None
    if key not in _SPLITS:
        raise ValueError(f"otb: unknown split {split!r}; use otb100 (all), otb2013 or tb50")
    base = require_dir(root, "OTB root")
    folders = {
        d.name.lower(): d
        for d in list_sequence_folders(
            base, lambda d: (d / "img").is_dir(), dataset="OTB", gt_name="groundtruth_rect.txt", placeholder="<Seq>"
        )
    }
    subset = _SPLITS[key]
    if subset is None:
        chosen = list(folders.values())
    else:
        table = otb_table()
        wanted = table[subset]
        missing = [w for w in wanted if w.lower() not in folders]
        if missing:
            raise FileNotFoundError(f"otb split {split!r}: sequence folders missing under {base}: {', '.join(missing)}")
        chosen = [folders[w.lower()] for w in wanted]
    targets = [(d, n, gt) for d in chosen for n, gt in _targets(d)]
    by_name = {n: (d, gt) for d, n, gt in targets}
    names = select_sequences([n for _, n, _ in targets], sequences, dataset="otb", root=base)
    return read_each(names, lambda n: _read(by_name[n][0], n, by_name[n][1]))
