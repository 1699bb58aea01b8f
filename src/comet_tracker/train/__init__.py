"""Offline training of the COMET head: pairs, samples, loss and the resumable (DDP) trainer.

* :mod:`.config` -- :class:`TrainConfig` (every paper number a field), strict TOML loading;
* :mod:`.sampler` -- which frames make a pair (ATOM interval mode, max gap 50), deterministic per key;
* :mod:`.processing` -- crops, augmentation, Algorithm 1 proposals and targets of one pair;
* :mod:`.loss` -- ``L_IoU + lambda L_CLE``;
* :mod:`.checkpointing` -- atomic checkpoints (head safetensors + card, training state);
* :mod:`.feature_pool` -- backbone features of a fixed pool of samples, reused for many epochs;
* :mod:`.datasets`, :mod:`.model_setup`, :mod:`.loaders` -- what a run is assembled from (pair sampler,
  backbone / network / initial head / loss, the DataLoaders and the pool's);
* :mod:`.distributed`, :mod:`.features`, :mod:`.run_log`, :mod:`.stopping` -- DDP helpers, backbone
  collation in the workers, CSV / TensorBoard logs, stop signals and the resume tests' fault injection;
* :mod:`.trainer` -- the run itself, ``comet-tracker train`` (:func:`train`, :func:`run_training`).

Heavy modules load on first use, so ``import comet_tracker.train`` stays cheap.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .config import TrainConfig, dump_train_toml, load_train_config

__all__ = [
    "TrainConfig",
    "load_train_config",
    "dump_train_toml",
    "train",
    "TrainResult",
    "PairSampler",
    "PairProcessor",
    "PairDataset",
    "comet_loss",
]

if TYPE_CHECKING:  # pragma: no cover
    from .loss import comet_loss
    from .processing import PairDataset, PairProcessor
    from .sampler import PairSampler
    from .trainer import TrainResult, train

_LAZY = {
    "train": ".trainer",
    "TrainResult": ".trainer",
    "PairSampler": ".sampler",
    "PairProcessor": ".processing",
    "PairDataset": ".processing",
    "comet_loss": ".loss",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module 'comet_tracker.train' has no attribute {name!r}")
