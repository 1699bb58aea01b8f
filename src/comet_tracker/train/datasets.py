"""The data of a training run: every ``[[data.datasets]]`` and ``[[validation.datasets]]`` entry read
and turned into the training and validation :class:`~comet_tracker.train.sampler.PairSampler`.

Each training dataset gives up its ``validation.holdout_fraction`` of sequences (chosen by name, so
the split is the same on every run and machine) to validation; the validation datasets are read
whole. The description (per dataset: root, weight, sequence counts, sampling probability) goes into
the run's head card, and the resolved roots into its ``config.toml``, so a run says what it read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

from ..config import ConfigError
from ..data.sequence import Sequence
from .config import DatasetConfig, TrainConfig, resolve_root
from .sampler import PairSampler, split_holdout

__all__ = ["DataSetup", "build_pair_sampler"]


def _load_sequences(ds: DatasetConfig, roots: Mapping[str, Path]) -> tuple[Optional[Path], list[Sequence]]:
    """Read one dataset entry (its root from ``roots`` or the config); an entry without sequences is an error."""
    from ..data import load_dataset  # the readers load on first use

    root = resolve_root(ds, roots)
    # ds.options were checked against the reader's declared options when the config was made
    seqs = load_dataset(ds.name, root, split=ds.split, sequences=list(ds.sequences) or None, **ds.options)
    if not seqs:
        raise ValueError(f"dataset {ds.data_key!r} (root {root}, split {ds.split!r}): no sequences")
    for s in seqs:
        if not s.dataset:
            s.dataset = ds.name
    return root, seqs


def _label(ds: DatasetConfig) -> str:
    """How messages name a dataset entry: ``got10k/val`` tells the two GOT-10k entries apart."""
    return f"{ds.data_key}/{ds.split}" if ds.split else ds.data_key


@dataclass
class DataSetup:
    """The resolved training and validation data of a run."""

    train: PairSampler
    validation: Optional[PairSampler]
    description: dict[str, Any]
    roots: dict[str, Optional[str]] = field(default_factory=dict)


def build_pair_sampler(cfg: TrainConfig, roots: Mapping[str, Path]) -> DataSetup:
    """Read every dataset of ``cfg`` and build the training (and validation) pair samplers.

    ``roots`` maps a dataset key (``--data NAME=DIR``) to its folder; entries not in it use their
    configured ``root``. The validation sampler is None when there is neither a holdout nor a
    validation dataset.
    """
    if not cfg.data.datasets:
        raise ConfigError("data.datasets: at least one training dataset is required ([[data.datasets]] name = ...)")
    train_sets, train_names, train_w = [], [], []
    val_sets, val_names, val_w = [], [], []
    resolved: dict[str, Optional[str]] = {}
    desc_train, desc_val = [], []
    for ds in cfg.data.datasets:
        root, seqs = _load_sequences(ds, roots)
        resolved[ds.data_key] = str(root) if root is not None else None
        keep, held = split_holdout(seqs, cfg.validation.holdout_fraction, salt=ds.data_key)
        train_sets.append(keep)
        train_names.append(_label(ds))
        train_w.append(ds.weight)
        desc_train.append({"name": ds.name, "key": ds.data_key, "split": ds.split, "root": resolved[ds.data_key], "weight": ds.weight})
        if held:
            val_sets.append(held)
            val_names.append(f"{_label(ds)}:holdout")
            val_w.append(ds.weight)
            desc_val.append({"name": ds.name, "key": ds.data_key, "holdout": [s.name for s in held]})
    for ds in cfg.validation.datasets:
        root, seqs = _load_sequences(ds, roots)
        resolved[ds.data_key] = str(root) if root is not None else None
        val_sets.append(seqs)
        val_names.append(_label(ds))
        val_w.append(ds.weight)
        desc_val.append({"name": ds.name, "key": ds.data_key, "split": ds.split, "root": resolved[ds.data_key], "weight": ds.weight})
    train = PairSampler(train_sets, train_names, train_w, cfg.data)
    val = PairSampler(val_sets, val_names, val_w, cfg.data) if val_sets else None
    for d, stats in zip(desc_train, train.describe()):
        d.update(stats)
    if val is not None:
        for d, stats in zip(desc_val, val.describe()):
            d.update(stats)
    return DataSetup(train, val, {"train": desc_train, "validation": desc_val}, resolved)
