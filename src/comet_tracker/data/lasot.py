"""LaSOT (Fan et al., "LaSOT: A High-quality Benchmark for Large-scale Single Object Tracking", CVPR
2019), protocol II: 1120 training and 280 test sequences of 70 classes.

Layout of the official release (``LaSOTBenchmark``)::

    ROOT/<class>/<class>-<id>/img/00000001.jpg ...   8-digit, 1-based frames
    ROOT/<class>/<class>-<id>/groundtruth.txt        one x,y,w,h row per frame, comma separated
    ROOT/<class>/<class>-<id>/full_occlusion.txt     one line of comma-separated 0/1 per frame
    ROOT/<class>/<class>-<id>/out_of_view.txt        same
    ROOT/<class>/<class>-<id>/nlp.txt                optional language description

The flat layout of the separate test download (``ROOT/<class>-<id>/...``) is read as well.
``visible = not full_occlusion and not out_of_view and w > 0 and h > 0`` (pytracking/LTR rule); the
two flag arrays are kept in ``frame_attributes``.

Splits: ``"test"`` (the 280 names of the official ``testing_set.txt``, shipped in
``splits/lasot_test.txt``), ``"train"`` (the other 1120: ids 1-20 of every class minus the test
ids, ``splits/lasot_train.txt``, equal to LTR's ``lasot_train_split.txt``), ``"all"`` (whatever is
on disk), or ``split_file=PATH`` (one name per line) for a custom subset. Names of the split that
are not on disk are skipped with a ``DatasetWarning`` (partial downloads by class are common); a
split with none on disk is an error.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Optional

from .annotations import (
    read_each,
    align_frames_and_boxes,
    list_frames,
    read_boxes,
    read_flags,
    read_name_list,
    reject_unknown_options,
    require_dir,
    require_file,
    select_sequences,
    warn_missing_sequences,
)
from .sequence import Sequence

__all__ = ["load", "split_names"]

_SPLIT_FILES = {"train": "lasot_train.txt", "test": "lasot_test.txt"}


def split_names(split: str) -> list[str]:
    """The shipped protocol-II sequence names of ``split`` (``"train"`` or ``"test"``)."""
    if split not in _SPLIT_FILES:
        raise ValueError(f"lasot: unknown split {split!r}; use 'train', 'test' or 'all'")
    return read_name_list(Path(__file__).parent / "splits" / _SPLIT_FILES[split], "LaSOT split list")


def _class_of(name: str) -> str:
    return name.rsplit("-", 1)[0]


def _seq_dir(base: Path, name: str) -> Optional[Path]:
    for d in (base / _class_of(name) / name, base / name):
        if (d / "groundtruth.txt").is_file() or (d / "img").is_dir():
            return d
    return None


def _on_disk(base: Path) -> list[str]:
    names = []
    for d in sorted(base.iterdir()):
        if not d.is_dir() or d.name.startswith("."):
            continue
        if (d / "img").is_dir():
            names.append(d.name)
            continue
        for s in sorted(d.iterdir()):
            if s.is_dir() and (s / "img").is_dir() and s.name.startswith(d.name + "-"):
                names.append(s.name)
    return names


def _read(seq_dir: Path, name: str) -> Sequence:
    gt = require_file(seq_dir / "groundtruth.txt", f"lasot sequence {name!r} ground truth")
    boxes = read_boxes(gt)
    occ = read_flags(seq_dir / "full_occlusion.txt", what=f"lasot sequence {name!r} full-occlusion labels")
    oov = read_flags(seq_dir / "out_of_view.txt", what=f"lasot sequence {name!r} out-of-view labels")
    frames = list_frames(seq_dir / "img", what=f"lasot sequence {name!r}")
    frames, boxes, fa = align_frames_and_boxes(
        name, frames, boxes, gt_path=gt, extra={"full_occlusion": occ.astype(bool), "out_of_view": oov.astype(bool)}
    )
    visible = ~fa["full_occlusion"] & ~fa["out_of_view"]
    extra: dict[str, Any] = {"class": _class_of(name)}
    nlp = seq_dir / "nlp.txt"
    if nlp.is_file():
        extra["nlp"] = nlp.read_text(encoding="utf-8", errors="replace").strip()
    return Sequence(name=name, frames=frames, boxes=boxes, visible=visible, dataset="lasot",
                    attributes={"class": _class_of(name)}, frame_attributes=fa, extra=extra)


def load(
    root: str | Path | None,
    split: Optional[str] = "test",
    sequences: Optional[Iterable[str]] = None,
    *,
    split_file: str | Path | None = None,
    **options: Any,
) -> list[Sequence]:
    """Read LaSOT sequences of ``split`` from ``root`` (the folder holding the class folders)."""
    reject_unknown_options(options, "lasot", ("split_file",))
    base = require_dir(root, "LaSOT root")
    split = split or "test"
    if split_file is not None:
        wanted = read_name_list(split_file, "LaSOT split file")
        label = str(split_file)
    elif split == "all":
        wanted = _on_disk(base)
        label = "all"
    else:
        wanted = split_names(split)
        label = split
    dirs = {n: _seq_dir(base, n) for n in wanted}
    present = [n for n in wanted if dirs[n] is not None]
    if not present:
        raise FileNotFoundError(
            f"lasot split {label!r}: none of its {len(wanted)} sequences under {base} "
            f"(expected {base}/<class>/<class>-<id>/groundtruth.txt, e.g. {base}/{_class_of(wanted[0])}/{wanted[0]})"
            if wanted else f"lasot: no sequences under {base}"
        )
    warn_missing_sequences(
        wanted, present, sequences, dataset=f"lasot split {label!r}", missing_from=f"sequences not under {base}"
    )
    names = select_sequences(present, sequences, dataset="lasot", root=base)
    return read_each(names, lambda n: _read(dirs[n], n))

