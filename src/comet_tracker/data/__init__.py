"""Sequence datasets: one home for training and evaluation readers.

``load_dataset(name, root, ...)`` returns a list of :class:`Sequence`. Each reader module exposes
``load(root, split=None, sequences=None, **options) -> list[Sequence]`` for the official on-disk
layout of its dataset and cites that layout in its docstring. Readers are imported lazily.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import Any, Iterable, Mapping, Optional

from .annotations import BrokenSequence, DatasetWarning, collect_broken
from .options import check_options, reader_options
from .sequence import Sequence, read_image, to_rgb

__all__ = ["Sequence", "read_image", "to_rgb", "load_dataset", "DATASETS", "dataset_options", "check_dataset_options", "DatasetWarning", "BrokenSequence", "collect_broken"]

# dataset name -> (module, default split)
DATASETS: dict[str, tuple[str, Optional[str]]] = {
    "folder": ("comet_tracker.data.folder", None),
    "lasot": ("comet_tracker.data.lasot", "test"),
    "got10k": ("comet_tracker.data.got10k", "val"),
    "nfs": ("comet_tracker.data.nfs", None),
    "visdrone": ("comet_tracker.data.visdrone", "test-dev"),
    "uavdt": ("comet_tracker.data.uavdt", None),
    "uav123": ("comet_tracker.data.uav123", "uav123"),
    "uav20l": ("comet_tracker.data.uav123", "uav20l"),
    "uav123_10fps": ("comet_tracker.data.uav123", "uav123_10fps"),
    "small90": ("comet_tracker.data.small90", None),
    "dtb70": ("comet_tracker.data.dtb70", None),
    "otb": ("comet_tracker.data.otb", None),
    "det": ("comet_tracker.data.detection", "boxes_json"),
    "coco": ("comet_tracker.data.detection", "coco"),
    "synthetic": ("comet_tracker.data.synthetic", None),
    "warp": ("comet_tracker.data.warp_pairs", None),
    # The names the benchmarks are spelled with elsewhere ("GOT-10k", "Small-90", "OTB-2015", ...).
    "got_10k": ("comet_tracker.data.got10k", "val"),
    "visdrone_sot": ("comet_tracker.data.visdrone", "test-dev"),
    "visdrone2019": ("comet_tracker.data.visdrone", "test-dev"),
    "uav_123": ("comet_tracker.data.uav123", "uav123"),
    "small_90": ("comet_tracker.data.small90", None),
    "dtb_70": ("comet_tracker.data.dtb70", None),
    "otb100": ("comet_tracker.data.otb", None),
    "otb2015": ("comet_tracker.data.otb", None),
    "otb2013": ("comet_tracker.data.otb", "otb2013"),
    "tb50": ("comet_tracker.data.otb", "tb50"),
    "uavdt_s": ("comet_tracker.data.uavdt", None),
    "boxes_json": ("comet_tracker.data.detection", "boxes_json"),
}


def _reader(name: str) -> tuple[ModuleType, Optional[str]]:
    key = name.lower().replace("-", "_").replace("@", "_")
    if key not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; known: {', '.join(sorted(DATASETS))}")
    module, default_split = DATASETS[key]
    return importlib.import_module(module), default_split


def dataset_options(name: str, split: Optional[str] = None) -> dict[str, Any]:
    """``{option: type}``: the keyword options dataset ``name``'s reader takes for ``split`` (:mod:`.options`)."""
    mod, default_split = _reader(name)
    return reader_options(mod, split or default_split)


def check_dataset_options(name: str, options: Mapping[str, Any], label: str = "", split: Optional[str] = None
                          ) -> dict[str, Any]:
    """``options`` for dataset ``name`` (and ``split``), checked and converted; errors begin with ``label``
    (default: the name)."""
    mod, default_split = _reader(name)
    return check_options(mod, options, label or name, split or default_split)


def load_dataset(
    name: str,
    root: str | Path | None,
    split: Optional[str] = None,
    sequences: Optional[Iterable[str]] = None,
    **options: Any,
) -> list[Sequence]:
    """Read dataset ``name`` from ``root``; ``sequences`` restricts it to those names.

    ``sequences`` may be an iterable of names or one comma-separated string. Raises ``ValueError`` for
    an unknown dataset, split, option or sequence name (listing what exists), ``FileNotFoundError``
    naming the expected file when the root is missing or not in the dataset's layout, and
    ``ValueError`` naming file and line for a malformed annotation. Readers warn with
    :class:`DatasetWarning` where the data is usable but off its convention (frame/GT count mismatch).
    """
    mod, default_split = _reader(name)
    options = check_options(mod, options, name, split or default_split)
    if isinstance(sequences, str):
        # "A,B" as given on the command line, not the characters of one name.
        sequences = [s.strip() for s in sequences.split(",") if s.strip()]
    seqs = mod.load(root, split=split or default_split, sequences=list(sequences) if sequences else None, **options)
    return seqs
