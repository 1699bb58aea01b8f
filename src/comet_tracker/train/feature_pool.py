"""A fixed pool of training pairs whose frozen-backbone features are computed once (``[feature_pool]``).

The backbone never trains, so the features of a crop never change, and on a CPU they are most of the
cost of a training step. A pool stores, for rows ``0..P-1`` of one sample stream, everything the head
needs: the reference and test features of every backbone level, the reference boxes, the proposals
and their targets, and the test box. The head then trains on the rows many times over.

Which samples. The training pool holds samples ``0..P-1`` of epoch 0 of the training stream, made by
the same :class:`~comet_tracker.train.processing.PairProcessor` (crop jitter, flip, grayscale and
brightness included); the validation pool holds the validation samples, which are fixed anyway. A
training key ``(epoch, index)`` maps to a row through a permutation per pass over the pool
(:meth:`PoolDataset.row`), and with ``resample_proposals`` the visit draws new reference and test
proposals around the stored boxes (:func:`~comet_tracker.train.processing.draw_proposals`) from its
own generator, so the stream stays a pure function of the key and a resumed run sees the same samples.

Files of a pool folder: ``manifest.json`` (what the pool was built from, its arrays' shapes, whether
it is complete), one ``.npy`` per array (memory-mapped: rows are read when a batch needs them), and
``done.npy``, one byte per row set only after the row's data is flushed. Building is resumable row by
row: an interrupted build keeps every finished row. A pool whose ``key`` differs from the run's
(data, processing, backbone, seed, size) is refused with the fields that differ. Under DDP every rank
builds its share of the batches into the same files, which must be on storage every rank sees.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from ..config import differences
from ..files import atomic_open
from .config import ProcessingConfig
from .distributed import DistEnv, barrier
from .processing import draw_proposals
from .sampler import sample_rng

__all__ = ["POOL_STREAM", "BOX_KEYS", "FeaturePool", "ensure_pool", "PoolDataset", "PoolCollate"]

log = logging.getLogger("comet_tracker.train")

# The random stream of pass orders and redrawn proposals (the sample streams are 0 and 1).
POOL_STREAM = 2
# Per-row arrays besides the features, as the processor makes them.
BOX_KEYS = ("ref_boxes", "proposals", "iou_target", "cle_target", "test_box")
_FORMAT = 1
_SIDES = ("ref", "test")


class FeaturePool:
    """The files of one pool folder (see the module docstring); arrays open lazily, read-only by default."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.manifest: dict[str, Any] = json.loads((self.folder / "manifest.json").read_text())
        if self.manifest.get("format") != _FORMAT:
            raise ValueError(f"{self.folder}: a feature pool of format {self.manifest.get('format')!r}; this version reads {_FORMAT}")
        self._arrays: dict[str, np.ndarray] = {}

    @property
    def rows(self) -> int:
        return int(self.manifest["rows"])

    @property
    def levels(self) -> list[str]:
        return list(self.manifest["levels"])

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    def array(self, name: str, writable: bool = False) -> np.ndarray:
        """The memory-mapped array ``name`` (``ref_<level>``, ``test_<level>``, a box key or ``done``)."""
        if name not in self._arrays or (writable and not self._arrays[name].flags.writeable):
            self._arrays[name] = np.load(self.folder / f"{name}.npy", mmap_mode="r+" if writable else "r")
        return self._arrays[name]

    def done(self) -> np.ndarray:
        return np.asarray(self.array("done"), dtype=bool)

    def nbytes(self) -> int:
        return sum((self.folder / f"{n}.npy").stat().st_size for n in self._names())

    def _names(self) -> list[str]:
        return [f"{s}_{lvl}" for s in _SIDES for lvl in self.levels] + list(BOX_KEYS) + ["done"]

    @classmethod
    def create(cls, folder: Path, key: Mapping[str, Any], rows: int, dtype: str, batch: Mapping[str, Any]) -> "FeaturePool":
        """New files for ``rows`` rows, shaped after one collated batch (features + box keys)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        levels = sorted(batch["ref_feats"])
        shapes: dict[str, tuple[tuple[int, ...], str]] = {}
        for side in _SIDES:
            for lvl in levels:
                shapes[f"{side}_{lvl}"] = (tuple(batch[f"{side}_feats"][lvl].shape[1:]), dtype)
        for k in BOX_KEYS:
            shapes[k] = (tuple(batch[k].shape[1:]), "float32")
        shapes["done"] = ((), "uint8")
        for name, (shape, dt) in shapes.items():
            np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=dt, shape=(rows, *shape)).flush()
        manifest = {"format": _FORMAT, "key": dict(key), "rows": rows, "dtype": dtype, "levels": levels,
                    "shapes": {n: list(s) for n, (s, _) in shapes.items()}, "complete": False, "build_seconds": 0.0}  # fmt: skip
        _write_manifest(folder, manifest)
        return cls(folder)

    def write(self, rows: Sequence[int], batch: Mapping[str, Any]) -> None:
        """Store one collated batch at ``rows``, flush it, then mark the rows done."""
        idx = np.asarray(rows, dtype=np.int64)
        for side in _SIDES:
            for lvl in self.levels:
                arr = self.array(f"{side}_{lvl}", writable=True)
                arr[idx] = batch[f"{side}_feats"][lvl].detach().float().contiguous().cpu().numpy().astype(arr.dtype)
                arr.flush()
        for k in BOX_KEYS:
            arr = self.array(k, writable=True)
            arr[idx] = batch[k].detach().float().cpu().numpy()
            arr.flush()
        done = self.array("done", writable=True)
        done[idx] = 1
        done.flush()

    def finish(self, seconds: float) -> None:
        self.manifest["complete"] = True
        self.manifest["build_seconds"] = float(self.manifest.get("build_seconds", 0.0)) + float(seconds)
        _write_manifest(self.folder, self.manifest)


def _write_manifest(folder: Path, manifest: Mapping[str, Any]) -> None:
    with atomic_open(folder / "manifest.json", "w") as fh:
        json.dump(manifest, fh, indent=1, sort_keys=True)


def _check_key(folder: Path, pool: FeaturePool, key: Mapping[str, Any]) -> None:
    diff = differences(pool.manifest.get("key"), json.loads(json.dumps(dict(key))))
    if diff:
        raise ValueError(
            f"feature pool {folder} was built from other inputs (they differ in {', '.join(diff[:8])}); "
            f"delete the folder or set feature_pool.path to another one"
        )


def ensure_pool(
    folder: Path,
    key: Mapping[str, Any],
    rows: int,
    dtype: str,
    batch_size: int,
    make_loader: Callable[[list[list[tuple[int, int]]]], Iterable[Mapping[str, Any]]],
    env: DistEnv = DistEnv(),
    label: str = "pool",
) -> FeaturePool:
    """The complete pool in ``folder``: opened, finished (rows not yet done), or built from scratch.

    ``make_loader(batches)`` returns an iterable of collated batches (with ``ref_feats`` /
    ``test_feats``) for the given lists of sample keys ``(0, row)``, in that order. Rank 0 makes the
    files from the first batch; then every rank builds the batches ``b`` with ``b % world == rank``.
    """
    folder = Path(folder)
    t0 = time.perf_counter()
    if env.is_main and not (folder / "manifest.json").is_file():
        first = [(0, r) for r in range(min(batch_size, rows))]
        batch = next(iter(make_loader([first])))
        pool = FeaturePool.create(folder, key, rows, dtype, batch)
        pool.write([r for _, r in first], batch)
    barrier(env)
    pool = FeaturePool(folder)
    _check_key(folder, pool, key)
    if pool.rows != rows or pool.manifest.get("dtype") != dtype:
        raise ValueError(f"feature pool {folder}: holds {pool.rows} {pool.manifest.get('dtype')} rows, the config asks for {rows} {dtype}")
    if pool.complete:
        return pool
    todo = np.flatnonzero(~pool.done()).tolist()
    batches = [[(0, r) for r in todo[i : i + batch_size]] for i in range(0, len(todo), batch_size)]
    mine = batches[env.rank :: env.world_size]
    if env.is_main:
        log.info("%s: building %d of %d rows in %s", label, len(todo), rows, folder)
    written, report_every = 0, max(1, len(mine) // 10)
    for i, (keys, batch) in enumerate(zip(mine, make_loader(mine))):
        pool.write([r for _, r in keys], batch)
        written += len(keys)
        if env.is_main and (i + 1) % report_every == 0:
            rate = written / max(time.perf_counter() - t0, 1e-9)
            log.info("%s: %d / %d rows written by rank 0 (%.1f pairs/s)", label, written, sum(map(len, mine)), rate)
    barrier(env)
    if env.is_main:
        if not pool.done().all():
            raise RuntimeError(f"feature pool {folder}: {int((~pool.done()).sum())} rows were not written")
        pool.finish(time.perf_counter() - t0)
    barrier(env)
    return FeaturePool(folder)


class PoolDataset(torch.utils.data.Dataset):
    """Samples from a pool, keyed by ``(epoch, index)`` like :class:`~comet_tracker.train.processing.PairDataset`.

    ``samples_per_epoch`` > 0 (training): the key's global sample number ``epoch * S + index``
    walks the pool pass by pass, each pass in its own seeded order; with ``processing`` given, each
    visit draws new proposals (reference ones around the stored reference GT, test ones around the
    stored test box). ``samples_per_epoch`` 0 (validation): row = index, stored boxes as they are.
    """

    def __init__(
        self,
        folder: Path,
        seed: int,
        samples_per_epoch: int = 0,
        processing: Optional[ProcessingConfig] = None,
        num_reference_proposals: int = 0,
    ) -> None:
        self.folder = Path(folder)
        self.seed = int(seed)
        self.samples_per_epoch = int(samples_per_epoch)
        self.processing = processing
        self.num_reference_proposals = int(num_reference_proposals)
        self._pool: Optional[FeaturePool] = None
        self._orders: dict[int, np.ndarray] = {}
        self.rows = FeaturePool(self.folder).rows

    def __getstate__(self) -> dict[str, Any]:  # memory maps are reopened in each worker
        state = dict(self.__dict__)
        state["_pool"], state["_orders"] = None, {}
        return state

    @property
    def pool(self) -> FeaturePool:
        if self._pool is None:
            self._pool = FeaturePool(self.folder)
        return self._pool

    def order(self, pass_index: int) -> np.ndarray:
        """The row order of one pass over the pool (a permutation, the same in every process)."""
        if pass_index not in self._orders:
            if len(self._orders) > 4:
                self._orders.clear()
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, POOL_STREAM, 1, int(pass_index)]))
            self._orders[pass_index] = rng.permutation(self.rows)
        return self._orders[pass_index]

    def row(self, epoch: int, index: int) -> int:
        if self.samples_per_epoch <= 0:
            if not 0 <= index < self.rows:
                raise IndexError(f"validation sample {index} outside the pool's {self.rows} rows")
            return int(index)
        p, r = divmod(int(epoch) * self.samples_per_epoch + int(index), self.rows)
        return int(self.order(p)[r])

    def __len__(self) -> int:
        return self.rows

    def __getitem__(self, key: tuple[int, int]) -> dict[str, Any]:
        epoch, index = key
        row = self.row(epoch, index)
        pool = self.pool
        out: dict[str, Any] = {
            f"{side}_feats": {lvl: torch.from_numpy(np.array(pool.array(f"{side}_{lvl}")[row], dtype=np.float32)) for lvl in pool.levels}
            for side in _SIDES
        }
        boxes = {k: np.array(pool.array(k)[row]) for k in BOX_KEYS}
        if self.processing is not None and self.samples_per_epoch > 0:
            rng = sample_rng(self.seed, POOL_STREAM, epoch, index)
            ref_gt = boxes["ref_boxes"][0].astype(np.float64)
            test_gt = boxes["test_box"].astype(np.float64)
            ref_boxes, proposals, iou_t, cle_t = draw_proposals(self.processing, ref_gt, test_gt, self.num_reference_proposals, rng)
            boxes.update(ref_boxes=ref_boxes, proposals=proposals, iou_target=iou_t, cle_target=cle_t)
        for k, v in boxes.items():
            out[k] = torch.from_numpy(np.asarray(v, dtype=np.float32))
        out["skipped_frames"] = torch.tensor(0, dtype=torch.int64)
        return out


class PoolCollate:
    """DataLoader ``collate_fn`` for pool samples: stacks them, features per level (NHWC when asked)."""

    def __init__(self, channels_last: bool = False) -> None:
        self.channels_last = channels_last

    def _layout(self, t: Tensor) -> Tensor:
        return t.contiguous(memory_format=torch.channels_last) if self.channels_last else t

    def __call__(self, samples: list[dict[str, Any]]) -> dict[str, Any]:
        batch: dict[str, Any] = {}
        for k in samples[0]:
            if k.endswith("_feats"):
                batch[k] = {lvl: self._layout(torch.stack([s[k][lvl] for s in samples])) for lvl in samples[0][k]}
            else:
                batch[k] = torch.stack([s[k] for s in samples])
        return batch

