"""Need for Speed, NfS (Kiani Galoogahi et al., "Need for Speed: A Benchmark for Higher Frame Rate
Object Tracking", ICCV 2017): 100 videos at 240 fps with a 30 fps version. COMET trains on all of
NfS-30 (NfS has no train/test split).

Two layouts are read, chosen by what is on disk:

1. The official release::

       ROOT/<name>/30/<name>/00001.jpg ...     5-digit, 1-based frames (``fps=240``: ``240/``)
       ROOT/<name>/30/<name>.txt               VATIC rows, whitespace separated:
                                               track_id xmin ymin xmax ymax frame lost occluded generated "label"

   (a few archives nest one more ``<name>/`` level, which is found too). Boxes become
   ``x=xmin, y=ymin, w=xmax-xmin, h=ymax-ymin``; ``lost == 1`` marks the target absent
   (``visible`` False), ``occluded`` is kept in ``frame_attributes`` and the label in
   ``attributes["class"]``. Several 30 fps files carry the 240 fps annotation (eight rows per
   frame); as in the got10k toolkit they are thinned to every 8th row, and a remaining difference of
   one row is trimmed; larger mismatches are truncated with a ``DatasetWarning``.

2. pytracking's pre-converted layout (docs/design.md §6.5)::

       ROOT/sequences/<name>/00001.jpg ...
       ROOT/anno/nfs_<name>.txt                x,y,w,h per frame, tab separated

Sequence names are the bare video names (``Gymnastics``); pytracking's ``nfs_Gymnastics`` is
accepted in ``sequences``.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    read_boxes,
    reject_unknown_options,
    require_dir,
    require_file,
    select_sequences,
)
from .sequence import Sequence

__all__ = ["load", "read_vatic"]

_QUOTED = re.compile(r'"([^"]*)"')


def read_vatic(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Parse an NfS/VATIC annotation file.

    Returns ``(boxes (N,4) xywh, frame (N,) int, lost (N,) bool, occluded (N,) bool, labels)``.
    Raises ``ValueError`` naming the file and 1-based line for a malformed row.
    """
    p = require_file(path, "NfS annotation file")
    boxes, frames, lost, occ, labels = [], [], [], [], []
    lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    for i, line in enumerate(lines, 1):
        s = line.strip()
        m = _QUOTED.search(s)
        label = m.group(1) if m else ""
        fields = _QUOTED.sub(" ", s).split()
        if len(fields) < 9:
            raise ValueError(
                f"{p}, line {i}: expected 'track_id xmin ymin xmax ymax frame lost occluded generated \"label\"', "
                f"got {s!r}"
            )
        try:
            x1, y1, x2, y2 = (float(v) for v in fields[1:5])
            fr, lo, oc = int(float(fields[5])), int(float(fields[6])), int(float(fields[7]))
        except ValueError:
            raise ValueError(f"{p}, line {i}: non-numeric field in {s!r}") from None
        boxes.append((x1, y1, x2 - x1, y2 - y1))
        frames.append(fr)
        lost.append(lo == 1)
        occ.append(oc == 1)
        labels.append(label)
    if not boxes:
        raise ValueError(f"{p}: annotation file is empty")
    return (np.asarray(boxes, dtype=np.float64), np.asarray(frames, dtype=np.int64),
            np.asarray(lost, dtype=bool), np.asarray(occ, dtype=bool), labels)


def _official_dirs(base: Path, fps: int) -> dict[str, tuple[Path, Path]]:
    """name -> (frame folder, annotation file) for every video of the official layout."""
    out: dict[str, tuple[Path, Path]] = {}
    for d in sorted(base.iterdir()):
        if not d.is_dir() or d.name.startswith("."):
            continue
        for rate_dir in (d / str(fps), d / d.name / str(fps)):
            anno = rate_dir / f"{d.name}.txt"
            if anno.is_file():
                out[d.name] = (rate_dir / d.name, anno)
                break
    return out


def _read_official(name: str, frame_dir: Path, anno: Path, fps: int) -> Sequence:
    frames = list_frames(frame_dir, what=f"nfs sequence {name!r}")
    boxes, _, lost, occ, labels = read_vatic(anno)
    n_f, n_b = len(frames), boxes.shape[0]
    if n_f != n_b and abs(n_b / n_f - 8) < 1:
        # 240 fps annotation shipped with the 30 fps frames: one row per 240 fps frame.
        boxes, lost, occ, labels = boxes[::8], lost[::8], occ[::8], labels[::8]
        n_b = boxes.shape[0]
    if abs(n_f - n_b) == 1:
        n = min(n_f, n_b)
        frames, boxes, lost, occ = frames[:n], boxes[:n], lost[:n], occ[:n]
    frames, boxes, fa = align_frames_and_boxes(name, frames, boxes, gt_path=anno,
                                               extra={"lost": lost, "occluded": occ})
    label = next((lb for lb in labels if lb), "")
    return Sequence(name=name, frames=frames, boxes=boxes, visible=~fa["lost"], dataset="nfs",
                    attributes={"class": label} if label else {}, frame_attributes=fa,
                    extra={"fps": fps, "class": label} if label else {"fps": fps})


def load(
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    *,
    fps: int = 30,
    **options: Any,
) -> list[Sequence]:
    """Read NfS from ``root`` in the official or the pre-converted layout. ``split`` is unused
    (``None`` or ``"all"``); ``fps`` picks the 30 or 240 fps version of the official layout."""
    reject_unknown_options(options, "nfs", ("fps",))
    if split not in (None, "all", "test", "train"):
        raise ValueError(f"nfs: unknown split {split!r}; NfS has one set (use None)")
    if fps not in (30, 240):
        raise ValueError(f"nfs: fps must be 30 or 240, got {fps!r}")
    base = require_dir(root, "NfS root")
    if (base / "anno").is_dir() and (base / "sequences").is_dir():
        if fps != 30:
            raise ValueError("nfs: the pre-converted layout (anno/, sequences/) holds the 30 fps version only")
        annos = {p.stem[4:] if p.stem.startswith("nfs_") else p.stem: p
                 for p in sorted((base / "anno").glob("*.txt"))}
        if not annos:
            raise FileNotFoundError(f"NfS: no annotation files {base / 'anno' / 'nfs_<name>.txt'}")
        names = select_sequences(sorted(annos), sequences, dataset="nfs", root=base, prefixes=("nfs_",))
        out = []
        for n in names:
            frames = list_frames(base / "sequences" / n, what=f"nfs sequence {n!r}")
            boxes = read_boxes(annos[n])
            frames, boxes, _ = align_frames_and_boxes(n, frames, boxes, gt_path=annos[n])
            out.append(Sequence(name=n, frames=frames, boxes=boxes, dataset="nfs", extra={"fps": 30}))
        return out
    found = _official_dirs(base, fps)
    if not found:
        raise FileNotFoundError(
            f"NfS: no sequences under {base}: expected {base}/<name>/{fps}/<name>.txt with frames in "
            f"{base}/<name>/{fps}/<name>/, or the pre-converted {base}/anno/nfs_<name>.txt + {base}/sequences/<name>/"
        )
    names = select_sequences(sorted(found), sequences, dataset="nfs", root=base, prefixes=("nfs_",))
    return read_each(names, lambda n: _read_official(n, found[n][0], found[n][1], fps))

