"""Still-image detection sets as one-frame sequences, the way ATOM trains on COCO: every box of every
image becomes its own :class:`Sequence` of one frame (the sampler then uses that frame as both the
reference and the test image, with independent jitter), and the image's other boxes are kept as
same-image distractors.

Two formats:

``split="boxes_json"`` (the project's ``../shared/data/train_det/`` layout, see its README)::

    ROOT/<source>/boxes.json      [{"image": "images/x.jpg", "width": W, "height": H,
                                    "boxes": [[x, y, w, h], ...], "labels": ["car", ...]}, ...]
    ROOT/<source>/images/x.jpg

  ``ROOT`` may hold several ``<source>/boxes.json`` (all are read) or be one source folder with its
  ``boxes.json``. Image paths are relative to the ``boxes.json`` folder.

``split="coco"`` (MS-COCO and anything converted to it, e.g. VisDrone-DET)::

    ROOT/annotations/instances_<subset>.json       COCO "images", "annotations", "categories"
    ROOT/<subset>/<file_name>                      or ROOT/images/<subset>/<file_name>

  Crowd annotations (``iscrowd == 1``) are never targets nor distractors. ``subset`` picks the
  annotation file when there are several (default: the only one, else ``train2017``, else
  ``train2014``); ``annotation_file=`` and ``image_dir=`` override the layout.

Each sequence has ``frames == [image]``, ``boxes`` of shape (1, 4), and
``extra = {"distractors": [(M, 4) array of the image's other boxes], "distractor_labels": [...],
"label": str, "class": str, "image_size": (W, H), "source": str, "box_index": k}``.
Options: ``min_size`` (default 1.0 px; a target's shorter side must reach it), ``max_size``
(default None; a target's longer side may not exceed it), ``labels`` (keep targets of these labels
only). Filtered-out boxes still count as distractors: they are real objects in the image.
``sequences`` selects sources (``boxes_json``) or image file stems (``coco``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Optional, Sequence as Seq

import numpy as np

from .annotations import reject_unknown_options, require_dir, require_file, select_sequences
from .sequence import Sequence

__all__ = ["load", "load_boxes_json", "load_coco"]


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None


def _keep(box: np.ndarray, min_size: float, max_size: Optional[float]) -> bool:
    w, h = float(box[2]), float(box[3])
    if not (np.isfinite(box).all() and w > 0 and h > 0):
        return False
    if min(w, h) < min_size:
        return False
    return max_size is None or max(w, h) <= max_size


def _image_sequences(
    dataset: str,
    source: str,
    image: Path,
    size: tuple[float, float],
    boxes: np.ndarray,
    labels: list[str],
    *,
    min_size: float,
    max_size: Optional[float],
    wanted_labels: Optional[set[str]],
) -> list[Sequence]:
    out = []
    stem = image.stem
    for k in range(boxes.shape[0]):
        if not _keep(boxes[k], min_size, max_size):
            continue
        if wanted_labels is not None and labels[k] not in wanted_labels:
            continue
        others = np.delete(boxes, k, axis=0).reshape(-1, 4)
        other_labels = labels[:k] + labels[k + 1:]
        out.append(Sequence(
            name=f"{source}:{stem}:{k}",
            frames=[image],
            boxes=boxes[k:k + 1],
            dataset=dataset,
            extra={"distractors": [others], "distractor_labels": [other_labels], "label": labels[k],
                   "class": labels[k], "image_size": size, "source": source, "box_index": k},
        ))
    return out


def _entry_boxes(path: Path, i: int, entry: Any) -> tuple[str, tuple[float, float], np.ndarray, list[str]]:
    where = f"{path}, entry {i}"
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected an object with image/width/height/boxes")
    for key in ("image", "boxes"):
        if key not in entry:
            raise ValueError(f"{where}: missing key {key!r}")
    try:
        boxes = np.asarray(entry["boxes"], dtype=np.float64)
    except (ValueError, TypeError):
        raise ValueError(f"{where}: 'boxes' must be a list of [x, y, w, h]") from None
    if boxes.size == 0:
        boxes = np.zeros((0, 4))
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"{where}: 'boxes' must be a list of [x, y, w, h], got shape {boxes.shape}")
    if not np.isfinite(boxes).all():
        raise ValueError(f"{where}: non-finite box value")
    labels = entry.get("labels")
    if labels is None:
        labels = ["object"] * boxes.shape[0]
    if len(labels) != boxes.shape[0]:
        raise ValueError(f"{where}: {len(labels)} labels for {boxes.shape[0]} boxes")
    try:
        size = (float(entry.get("width", 0)), float(entry.get("height", 0)))
    except (TypeError, ValueError):
        raise ValueError(f"{where}: width/height must be numbers") from None
    return str(entry["image"]), size, boxes, [str(x) for x in labels]


def load_boxes_json(
    root: str | Path | None,
    sources: Optional[Iterable[str]] = None,
    *,
    min_size: float = 1.0,
    max_size: Optional[float] = None,
    labels: Optional[Seq[str]] = None,
) -> list[Sequence]:
    """Read ``boxes.json`` detection sets (see the module docstring)."""
    base = require_dir(root, "detection dataset root")
    if (base / "boxes.json").is_file():
        files = {base.name: base / "boxes.json"}
    else:
        files = {d.name: d / "boxes.json" for d in sorted(base.iterdir()) if (d / "boxes.json").is_file()}
    if not files:
        raise FileNotFoundError(f"detection dataset: expected {base}/<source>/boxes.json or {base}/boxes.json")
    names = select_sequences(sorted(files), sources, dataset="det", root=base)
    wanted = set(labels) if labels is not None else None
    out: list[Sequence] = []
    for src in names:
        path = files[src]
        entries = _load_json(path)
        if not isinstance(entries, list):
            raise ValueError(f"{path}: expected a JSON list of images")
        for i, entry in enumerate(entries):
            image, size, boxes, labs = _entry_boxes(path, i, entry)
            img_path = require_file(path.parent / image, f"{path}, entry {i}: image")
            out.extend(_image_sequences("det", src, img_path, size, boxes, labs, min_size=min_size,
                                        max_size=max_size, wanted_labels=wanted))
    return out


def _coco_files(
    base: Optional[Path], subset: Optional[str], annotation_file: str | Path | None, image_dir: str | Path | None
) -> tuple[Path, Path, str]:
    if (annotation_file is None or image_dir is None) and base is None:
        raise FileNotFoundError("COCO: no root folder given (pass root, or annotation_file= and image_dir=)")
    if annotation_file is not None:
        ann = require_file(annotation_file, "COCO annotation file")
        subset = subset or ann.stem.replace("instances_", "")
    else:
        adir = require_dir(base / "annotations", "COCO annotations folder")
        found = sorted(adir.glob("instances_*.json"))
        if subset is not None:
            ann = require_file(adir / f"instances_{subset}.json", f"COCO subset {subset!r}")
        elif len(found) == 1:
            ann = found[0]
        else:
            pref = [adir / f"instances_{s}.json" for s in ("train2017", "train2014")]
            ann = next((p for p in pref if p.is_file()), None)
            if ann is None:
                raise FileNotFoundError(
                    f"COCO: expected {adir}/instances_<subset>.json; found "
                    f"{', '.join(p.name for p in found) or 'none'} (choose one with subset=)"
                )
        subset = ann.stem.replace("instances_", "")
    if image_dir is not None:
        img = require_dir(image_dir, "COCO image folder")
    else:
        cands = [base / subset, base / "images" / subset, base / "images"]
        img = next((c for c in cands if c.is_dir()), None)
        if img is None:
            raise FileNotFoundError(f"COCO: expected images in {cands[0]} or {cands[1]}")
    return ann, img, subset


def load_coco(
    root: str | Path | None,
    images: Optional[Iterable[str]] = None,
    *,
    subset: Optional[str] = None,
    annotation_file: str | Path | None = None,
    image_dir: str | Path | None = None,
    min_size: float = 1.0,
    max_size: Optional[float] = None,
    labels: Optional[Seq[str]] = None,
) -> list[Sequence]:
    """Read a COCO-format detection set (see the module docstring)."""
    base = require_dir(root, "COCO root") if root is not None else None
    ann_path, img_dir, subset = _coco_files(base, subset, annotation_file, image_dir)
    data = _load_json(ann_path)
    for key in ("images", "annotations"):
        if key not in data:
            raise ValueError(f"{ann_path}: not a COCO instances file (no {key!r} list)")
    cats = {c["id"]: str(c.get("name", c["id"])) for c in data.get("categories", [])}
    img_info = {im["id"]: im for im in data["images"]}
    per_image: dict[Any, list[tuple[list[float], str]]] = {}
    for j, a in enumerate(data["annotations"]):
        if a.get("iscrowd", 0):
            continue
        if a.get("image_id") not in img_info:
            raise ValueError(f"{ann_path}: annotation {j} refers to unknown image_id {a.get('image_id')!r}")
        bbox = a.get("bbox")
        if not isinstance(bbox, (list, tuple)) or len(bbox) != 4:
            raise ValueError(f"{ann_path}: annotation {j} has no 4-value 'bbox'")
        per_image.setdefault(a["image_id"], []).append((bbox, cats.get(a.get("category_id"), str(a.get("category_id")))))
    stems = {Path(img_info[i]["file_name"]).stem: i for i in per_image}
    chosen_ids = [stems[s] for s in select_sequences(sorted(stems), images, dataset="coco", root=img_dir)] \
        if images is not None else sorted(per_image, key=lambda i: img_info[i]["file_name"])
    wanted = set(labels) if labels is not None else None
    out: list[Sequence] = []
    for iid in chosen_ids:
        info = img_info[iid]
        anns = per_image[iid]
        boxes = np.asarray([b for b, _ in anns], dtype=np.float64).reshape(-1, 4)
        labs = [lab for _, lab in anns]
        path = img_dir / info["file_name"]
        if not path.is_file():
            raise FileNotFoundError(f"COCO image {info['file_name']!r} of {ann_path}: expected file {path}")
        size = (float(info.get("width", 0)), float(info.get("height", 0)))
        out.extend(_image_sequences("coco", subset, path, size, boxes, labs, min_size=min_size,
                                    max_size=max_size, wanted_labels=wanted))
    return out


_COMMON_OPTIONS: dict[str, Any] = {"min_size": float, "max_size": Optional[float], "labels": Optional[list[str]]}
_COCO_OPTIONS: dict[str, Any] = {"subset": Optional[str], "annotation_file": Optional[str], "image_dir": Optional[str]}


def OPTIONS(split: Optional[str]) -> dict[str, Any]:  # noqa: N802 -- the reader-options hook (data/options.py)
    """The options of :func:`load` for format ``split``: the filters, and for ``coco`` its file layout."""
    fmt = (split or "boxes_json").lower().replace("-", "_")
    return {**_COMMON_OPTIONS, **(_COCO_OPTIONS if fmt == "coco" else {})}


def load(
    root: str | Path | None,
    split: Optional[str] = "boxes_json",
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Registry entry: ``split`` is the format, ``"boxes_json"`` or ``"coco"``."""
    fmt = (split or "boxes_json").lower().replace("-", "_")
    common = set(_COMMON_OPTIONS)
    if fmt in ("boxes_json", "boxes", "det"):
        reject_unknown_options({k: v for k, v in options.items() if k not in common}, "det", sorted(common))
        return load_boxes_json(root, sequences, **options)
    if fmt == "coco":
        extra = common | set(_COCO_OPTIONS)
        reject_unknown_options({k: v for k, v in options.items() if k not in extra}, "coco", sorted(extra))
        return load_coco(root, sequences, **options)
    raise ValueError(f"detection: unknown format (split) {split!r}; use 'boxes_json' or 'coco'")
