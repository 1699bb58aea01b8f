"""The DataLoaders of a training run, and the feature-pool wiring in front of them.

Every loader of a run is built the same way (:class:`LoaderFactory`): ``runtime.num_workers`` forked
worker processes seeded by ``worker_init``, a ``torch.Generator`` seeded from the run's seed and rank,
pinned memory on CUDA. The batch sampler, not the loader, decides which samples a batch holds, so the
sample stream does not depend on any of these settings.

With ``feature_pool.pairs > 0`` (docs/design.md §3.7) the first samples of the stream are passed once
through the frozen backbone into a feature pool on disk (:func:`pool_loader` builds, finishes or
reuses it; :func:`pool_key` says what its rows depend on), and the run's loader then reads pool rows
instead of decoding and cropping frames.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

import torch
from torch import Tensor

from ..config import to_dict
from .config import RuntimeConfig, TrainConfig
from .distributed import DistEnv
from .feature_pool import PoolCollate, PoolDataset, ensure_pool
from .features import worker_init
from .processing import PairDataset
from .sampler import RankBatchSampler

__all__ = ["LoaderFactory", "pool_key", "pool_loader"]

log = logging.getLogger("comet_tracker.train")

# batch -> (reference features, test features), by backbone level
FeaturesFn = Callable[[dict[str, Any]], tuple[dict[str, Tensor], dict[str, Tensor]]]


class LoaderFactory:
    """Builds the DataLoaders of one run: the same workers, fork context, seeding and pinning for each.

    ``collate`` is the default ``collate_fn`` (a :class:`~comet_tracker.train.features.FeatureCollate`);
    ``seed`` seeds each loader's generator afresh.
    """

    def __init__(self, runtime: RuntimeConfig, seed: int, pin_memory: bool, collate: Callable[[list], Any]) -> None:
        self.runtime = runtime
        self.seed = seed
        self.pin_memory = pin_memory
        self.collate = collate
        if runtime.num_workers > 0:
            # OpenCV's thread pool does not survive fork: a worker that inherits a live pool hangs in
            # its first cv2 call. Shrinking it to one thread here tears the pool down before forking.
            import cv2

            cv2.setNumThreads(1)

    def __call__(
        self, dataset: Any, batches: Any, persistent: bool = True, collate: Optional[Callable[[list], Any]] = None
    ) -> torch.utils.data.DataLoader:
        """A loader over ``dataset`` with ``batches`` as its ``batch_sampler`` (and ``collate``, if given)."""
        rt = self.runtime
        kwargs: dict[str, Any] = {}
        if rt.num_workers > 0:
            kwargs.update(
                num_workers=rt.num_workers,
                persistent_workers=persistent,
                prefetch_factor=rt.prefetch_factor,
                worker_init_fn=worker_init,
            )
            if "fork" in torch.multiprocessing.get_all_start_methods():
                kwargs["multiprocessing_context"] = "fork"
        gen = torch.Generator()
        gen.manual_seed(self.seed)
        return torch.utils.data.DataLoader(
            dataset, batch_sampler=batches, collate_fn=self.collate if collate is None else collate,
            pin_memory=self.pin_memory, generator=gen, **kwargs,
        )  # fmt: skip


def pool_key(kind: str, cfg: TrainConfig, resolved: TrainConfig, n_ref: int) -> dict[str, Any]:
    """What the rows of a feature pool depend on: a pool built from anything else is refused.

    ``resolved`` is ``cfg`` with the dataset roots filled in; ``n_ref`` the reference proposals.
    """
    key = {"kind": kind, "seed": cfg.seed, "backbone": cfg.model.backbone, "reference_boxes": 1 + n_ref,
           "processing": to_dict(cfg.processing), "data": to_dict(resolved.data)}  # fmt: skip
    if kind == "validation":
        key["validation"] = to_dict(resolved.validation.datasets)
    return json.loads(json.dumps(key))


def pool_loader(
    kind: str,
    dataset: PairDataset,
    batches: RankBatchSampler,
    *,
    cfg: TrainConfig,
    key: dict[str, Any],
    output: Path,
    env: DistEnv,
    loader: LoaderFactory,
    features: Optional[FeaturesFn],
    n_ref: int,
    channels_last: bool,
) -> torch.utils.data.DataLoader:
    """Build (or reuse) the ``kind`` (``train``/``validation``) feature pool from ``dataset``'s samples,
    and a loader over it with ``batches``.

    ``features`` computes a batch's features in the main process (None: the workers' collate does);
    the pool lives in ``feature_pool.path`` or ``output/feature_pool``.
    """
    fp = cfg.feature_pool
    train = kind == "train"
    rows = fp.pairs if train else batches.iterations * batches.global_batch_size
    folder = (Path(fp.path).expanduser() if fp.path else output / "feature_pool") / kind
    if env.is_main:
        folder.parent.mkdir(parents=True, exist_ok=True)
    batch = cfg.schedule.batch_size if train else cfg.validation.batch_size

    def build_loader(keys: list[list[tuple[int, int]]]) -> Iterable[dict[str, Any]]:
        if features is None:
            return loader(dataset, keys, persistent=False)
        return ({**b, **dict(zip(("ref_feats", "test_feats"), features(b)))} for b in loader(dataset, keys, persistent=False))

    pool = ensure_pool(folder, key, rows, fp.dtype, batch, build_loader, env, label=f"feature pool ({kind})")
    if env.is_main:
        log.info("feature pool (%s): %d rows, %.2f GB, built in %.0f s", kind, pool.rows, pool.nbytes() / 1e9, pool.manifest["build_seconds"])
    spe = cfg.schedule.samples_per_epoch if train else 0
    proc = cfg.processing if train and fp.resample_proposals else None
    # Workers read the rows and redraw the proposals while the head trains.
    return loader(PoolDataset(folder, cfg.seed, spe, proc, n_ref), batches, collate=PoolCollate(channels_last))
