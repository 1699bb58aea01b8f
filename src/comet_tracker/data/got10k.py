"""GOT-10k (Huang, Zhao, Huang, "GOT-10k: A Large High-Diversity Benchmark for Generic Object Tracking
in the Wild", TPAMI 2019): train 9335, val 180, test 180 sequences.

Layout of the official release::

    ROOT/<split>/list.txt                          sequence folder names, one per line
    ROOT/<split>/<seq>/00000001.jpg ...            8-digit, 1-based frames (sorted numerically)
    ROOT/<split>/<seq>/groundtruth.txt             x,y,w,h per frame, comma separated
                                                   (test: the first frame only)
    ROOT/<split>/<seq>/absence.label               train/val: 0/1 per line, 1 = target absent
    ROOT/<split>/<seq>/cover.label                 train/val: 0-8 per line, visible fraction in eighths
    ROOT/<split>/<seq>/cut_by_image.label          train/val: 0/1 per line (optional here)
    ROOT/<split>/<seq>/meta_info.ini               train/val: object_class, motion_class, ... (optional)

``ROOT`` may also be the split folder itself (the one holding ``list.txt``), as LTR configures it.
``visible = not absent and cover > 0 and w > 0 and h > 0`` (LTR rule); ``absence``, ``cover`` and
``cut_by_image`` are kept in ``frame_attributes`` and the ``meta_info.ini`` fields in
``attributes``. On the test split every frame after the first has an unknown (NaN) box.

Splits: ``"train"``, ``"val"``, ``"test"`` (the official folders, every name of their ``list.txt``).
Listed folders that are not on disk (the train split comes as 19 archives) are skipped with a
``DatasetWarning``. LTR's own subsets of the official train folder (``got10k_train_split.txt``, ``_val_``,
``_vot_train_`` ...) are not shipped; pass one as ``split_file=PATH`` (row indices into ``list.txt``
or folder names, one per line) with ``split="train"``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional

import numpy as np

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    pad_boxes,
    read_boxes,
    read_flags,
    read_key_values,
    read_name_list,
    reject_unknown_options,
    require_dir,
    require_file,
    select_sequences,
    warn_missing_sequences,
)
from .sequence import Sequence

__all__ = ["load"]

_SPLITS = ("train", "val", "test")


def _split_dir(base: Path, split: str) -> Path:
    for d in (base / split, base / split.upper(), base / split.capitalize()):
        if (d / "list.txt").is_file():
            return d
    if (base / "list.txt").is_file():
        if base.name.lower() in _SPLITS and base.name.lower() != split:
            raise ValueError(f"got10k: root {base} is the {base.name!r} split folder but split {split!r} was asked")
        return base
    raise FileNotFoundError(
        f"GOT-10k split {split!r}: expected {base / split / 'list.txt'} (or {base / 'list.txt'} when the "
        f"root is the split folder itself)"
    )


def _names_from_split_file(path: str | Path, listed: list[str]) -> list[str]:
    entries = read_name_list(path, "GOT-10k split file")
    out = []
    for i, e in enumerate(entries, 1):
        if e.isdigit():
            k = int(e)
            if k >= len(listed):
                raise ValueError(f"{path}, entry {i}: row index {k} beyond list.txt's {len(listed)} names")
            out.append(listed[k])
        else:
            out.append(e)
    return out


def _read(seq_dir: Path, name: str, test: bool) -> Sequence:
    gt = require_file(seq_dir / "groundtruth.txt", f"got10k sequence {name!r} ground truth")
    boxes = read_boxes(gt)
    frames = list_frames(seq_dir, what=f"got10k sequence {name!r}")
    fa: dict[str, np.ndarray] = {}
    visible = None
    absence_file = seq_dir / "absence.label"
    if test or (boxes.shape[0] == 1 and len(frames) > 1 and not absence_file.is_file()):
        boxes = pad_boxes(boxes, len(frames))
    else:
        absence = read_flags(absence_file, what=f"got10k sequence {name!r} absence labels").astype(bool)
        cover = read_flags(seq_dir / "cover.label", allowed=range(9), what=f"got10k sequence {name!r} cover labels")
        extra_arrays = {"absence": absence, "cover": cover}
        cut = seq_dir / "cut_by_image.label"
        if cut.is_file():
            extra_arrays["cut_by_image"] = read_flags(cut, what=f"got10k sequence {name!r} cut-by-image labels").astype(bool)
        frames, boxes, fa = align_frames_and_boxes(name, frames, boxes, gt_path=gt, extra=extra_arrays)
        visible = ~fa["absence"] & (fa["cover"] > 0)
    attributes: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    meta = seq_dir / "meta_info.ini"
    if meta.is_file():
        info = read_key_values(meta)
        attributes.update({k: v for k, v in info.items() if k not in ("url", "begin", "end")})
        extra["meta_info"] = info
        if "object_class" in info:
            extra["class"] = info["object_class"]
        fps = info.get("anno_fps", "").lower().replace("hz", "").strip()
        if fps.replace(".", "", 1).isdigit():
            extra["fps"] = float(fps)
    return Sequence(name=name, frames=frames, boxes=boxes, visible=visible, dataset="got10k",
                    attributes=attributes, frame_attributes=fa, extra=extra)


def load(
    root: str | Path | None,
    split: Optional[str] = "val",
    sequences: Optional[Iterable[str]] = None,
    *,
    split_file: str | Path | None = None,
    **options: Any,
) -> list[Sequence]:
    """Read GOT-10k ``split`` (``train``/``val``/``test``) from ``root``."""
    reject_unknown_options(options, "got10k", ("split_file",))
    split = (split or "val").lower()
    if split not in _SPLITS:
        raise ValueError(f"got10k: unknown split {split!r}; use one of {', '.join(_SPLITS)} (and split_file=)")
    base = require_dir(root, "GOT-10k root")
    sdir = _split_dir(base, split)
    listed = read_name_list(sdir / "list.txt", "GOT-10k list.txt")
    wanted = _names_from_split_file(split_file, listed) if split_file is not None else listed
    present = [n for n in wanted if (sdir / n).is_dir()]
    if not present:
        raise FileNotFoundError(
            f"GOT-10k {split}: none of the {len(wanted)} sequence folders named in {sdir / 'list.txt'} exist"
            + (f", e.g. {sdir / wanted[0]}" if wanted else "")
        )
    # The train split is distributed as 19 archives; reading the extracted ones is the common case.
    warn_missing_sequences(
        wanted, present, sequences, dataset=f"GOT-10k {split}",
        missing_from=f"listed sequence folders missing under {sdir}", examples=3,
    )
    names = select_sequences(present, sequences, dataset="got10k", root=sdir)
    return read_each(names, lambda n: _read(sdir / n, n, split == "test"))
