"""Training pairs: which reference and test frame of which sequence (docs/design.md §3.1, paper Sec. 4.1).

ATOM's ``interval`` sampler with one reference and one test frame: a dataset is drawn with the
configured weights, a usable sequence uniformly, the reference frame uniformly among the visible
frames, and the test frame uniformly among the visible frames with index in ``[ref - max_gap,
ref + max_gap)`` (paper: maximum gap zeta = 50). The test frame may precede the reference and may be
the reference itself, as in ATOM. Because the reference itself is always a candidate, ATOM's
widening of the window after a failed draw never triggers with one test frame, so it is not needed.
One-frame datasets (detection images) give the same image for both frames. Sequences stored as crops
around the target keep only every k-th source frame; for them (``Sequence.extra["frame_numbers"]``)
the gap is measured in source frame numbers, so zeta means the same time span in every dataset.
Absent frames (NaN ground truth) are never drawn as reference or test.

ATOM redraws a sequence until it has more than 4 visible frames and at least 20 frames; drawing
uniformly among the sequences that pass is the same distribution, so they are filtered once here.

Every draw is a pure function of ``(seed, stream, epoch, index, attempt)`` through
``numpy.random.SeedSequence``: sample ``index`` of ``epoch`` is the same in every run, process and
worker, which is what makes a resumed run reproduce the interrupted one and lets ranks split an
epoch without talking to each other (:class:`RankBatchSampler`).
"""
from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from typing import Iterator, Sequence as Seq

import numpy as np

from ..data.sequence import Sequence
from .config import IMAGE_DATASETS, DataConfig

__all__ = [
    "TRAIN_STREAM",
    "VALIDATION_STREAM",
    "sample_rng",
    "Pair",
    "PairSampler",
    "RankBatchSampler",
    "split_holdout",
]

log = logging.getLogger("comet_tracker.train")

# Independent random streams of one seed (training pairs, validation pairs).
TRAIN_STREAM = 0
VALIDATION_STREAM = 1


def sample_rng(seed: int, stream: int, epoch: int, index: int, attempt: int = 0) -> np.random.Generator:
    """The generator of one sample: the same numbers for the same key in any process."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream), int(epoch), int(index), int(attempt)]))


@dataclass(frozen=True)
class Pair:
    """One training pair: frames ``reference`` and ``test`` of ``sequence``."""

    dataset: int
    sequence: Sequence
    reference: int
    test: int


def _stable_fraction(text: str) -> float:
    """A number in [0, 1) fixed by ``text`` (same on every machine, unlike ``hash``)."""
    digest = hashlib.sha1(text.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def _holdout_group(seq: Sequence) -> str:
    # The boxes of one detection image are separate one-frame "sequences"; they must land on the
    # same side of the split, or the validation set would share images with the training set.
    if len(seq) == 1 and seq.frames:
        return f"image:{seq.frames[0]}"
    return f"sequence:{seq.dataset}/{seq.name}"


def split_holdout(sequences: Seq[Sequence], fraction: float, salt: str = "") -> tuple[list[Sequence], list[Sequence]]:
    """Split ``sequences`` into (train, held-out), holding out about ``fraction`` of them.

    The choice depends only on the sequence names (stable hash), so it is the same in every run and
    on every rank; at least one sequence is held out when ``fraction > 0`` and two or more exist.
    One-frame sequences from the same image file stay together. (Near-duplicate images or clips, as
    in consecutive aerial frames, are not detected: give such data a separate validation dataset.)
    """
    seqs = list(sequences)
    if fraction <= 0 or len(seqs) < 2:
        return seqs, []
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(seqs):
        groups.setdefault(_holdout_group(s), []).append(i)
    if len(groups) < 2:
        return seqs, []
    ranked = sorted(groups, key=lambda g: _stable_fraction(f"{salt}/{g}"))
    want = max(1, int(round(fraction * len(seqs))))
    held: set[int] = set()
    for g in ranked[:-1]:  # never everything
        if len(held) >= want:
            break
        held.update(groups[g])
    return [s for i, s in enumerate(seqs) if i not in held], [s for i, s in enumerate(seqs) if i in held]


class PairSampler:
    """Draws :class:`Pair` s from weighted datasets (ATOM interval mode, max gap ``max_gap``).

    ``datasets`` is a list of sequence lists, ``names`` their names (for messages), ``weights`` their
    relative sampling weights. Sequences that cannot give a pair (too few visible frames, too short)
    are dropped with one warning per dataset; a dataset left with none is an error naming it.
    """

    def __init__(
        self,
        datasets: Seq[Seq[Sequence]],
        names: Seq[str],
        weights: Seq[float],
        config: DataConfig,
    ) -> None:
        if not (len(datasets) == len(names) == len(weights)) or not datasets:
            raise ValueError("PairSampler: expected one name and one weight for each of >= 1 datasets")
        w = np.asarray(weights, dtype=np.float64)
        if not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"dataset weights: expected positive numbers, got {list(weights)}")
        self.config = config
        self.names = list(names)
        self.probabilities = w / w.sum()
        self.sequences: list[list[Sequence]] = []
        self.visible: list[list[np.ndarray]] = []
        self.frame_numbers: list[list[np.ndarray]] = []  # per visible frame: its source frame number
        self.is_image: list[bool] = []
        self.dropped: list[int] = []
        for name, seqs in zip(names, datasets):
            seqs = list(seqs)
            if not seqs:
                raise ValueError(f"dataset {name!r}: no sequences (check its root, split and sequence list)")
            image = self._is_image_dataset(name, seqs)
            kept, vis, nums = [], [], []
            for s in seqs:
                v = np.flatnonzero(s.visible)
                if image:
                    ok = len(v) >= 1
                else:
                    ok = len(v) >= config.min_visible_frames and len(s) >= config.min_sequence_length
                if ok:
                    kept.append(s)
                    vis.append(v)
                    fn = s.extra.get("frame_numbers")
                    nums.append(np.asarray(fn, dtype=np.int64)[v] if fn is not None else v.astype(np.int64))
            dropped = len(seqs) - len(kept)
            if not kept:
                need = (
                    "a visible target"
                    if image
                    else f">= {config.min_visible_frames} visible frames and >= {config.min_sequence_length} frames"
                )
                raise ValueError(f"dataset {name!r}: none of its {len(seqs)} sequences has {need}")
            if dropped:
                log.warning("dataset %r: skipped %d of %d sequences with too few visible frames", name, dropped, len(seqs))
            self.sequences.append(kept)
            self.visible.append(vis)
            self.frame_numbers.append(nums)
            self.is_image.append(image)
            self.dropped.append(dropped)

    @staticmethod
    def _is_image_dataset(name: str, seqs: Seq[Sequence]) -> bool:
        return name in IMAGE_DATASETS or all(len(s) == 1 for s in seqs)

    @property
    def num_sequences(self) -> list[int]:
        return [len(s) for s in self.sequences]

    def draw(self, rng: np.random.Generator) -> Pair:
        """One pair, drawn with ``rng`` (a fixed number of draws per call for a given dataset kind)."""
        d = int(rng.choice(len(self.sequences), p=self.probabilities)) if len(self.sequences) > 1 else 0
        k = int(rng.integers(len(self.sequences[d])))
        seq, vis = self.sequences[d][k], self.visible[d][k]
        if self.is_image[d]:
            frame = int(vis[rng.integers(len(vis))])
            return Pair(d, seq, frame, frame)
        nums = self.frame_numbers[d][k]
        r = int(rng.integers(len(vis)))
        ref_no = int(nums[r])
        gap = self.config.max_gap
        lo = int(np.searchsorted(nums, ref_no - gap, side="left"))
        hi = int(np.searchsorted(nums, ref_no + gap, side="left"))  # ATOM: range(ref - gap, ref + gap)
        test = int(vis[lo + rng.integers(hi - lo)])
        return Pair(d, seq, int(vis[r]), test)

    def describe(self) -> list[dict]:
        """Per-dataset counts for logs and checkpoint cards."""
        out = []
        for name, seqs, p, dropped, image in zip(self.names, self.sequences, self.probabilities, self.dropped, self.is_image):
            out.append(
                {
                    "label": name,
                    "sequences": len(seqs),
                    "frames": int(sum(len(s) for s in seqs)),
                    "skipped_sequences": dropped,
                    "probability": float(p),
                    "images": image,
                }
            )
        return out


class RankBatchSampler:
    """Batches of sample keys ``(epoch, index)`` for one rank, for use as a DataLoader ``batch_sampler``.

    Iteration ``i`` of an epoch covers global sample indices ``[i*B, (i+1)*B)`` with ``B`` the global
    batch; rank ``r`` of ``world`` takes the ``r``-th contiguous slice of ``B / world`` of them. So the
    union over ranks is the single-process batch, and ``set_epoch(epoch, start_iteration)`` resumes
    the stream at any iteration. The object may be changed between epochs while DataLoader workers
    persist (batch sampling runs in the main process).
    """

    def __init__(self, global_batch_size: int, iterations: int, rank: int = 0, world_size: int = 1) -> None:
        if world_size < 1 or not (0 <= rank < world_size):
            raise ValueError(f"rank {rank} / world size {world_size}: expected 0 <= rank < world_size")
        if global_batch_size % world_size:
            raise ValueError(
                f"schedule.batch_size: the global batch {global_batch_size} must be divisible by the "
                f"number of processes {world_size}"
            )
        if iterations < 0:
            raise ValueError("iterations must be >= 0")
        self.global_batch_size = global_batch_size
        self.local_batch_size = global_batch_size // world_size
        self.iterations = iterations
        self.rank = rank
        self.world_size = world_size
        self.epoch = 0
        self.start_iteration = 0

    def set_epoch(self, epoch: int, start_iteration: int = 0) -> None:
        if not (0 <= start_iteration <= self.iterations):
            raise ValueError(f"start_iteration {start_iteration} outside [0, {self.iterations}]")
        self.epoch = int(epoch)
        self.start_iteration = int(start_iteration)

    def __len__(self) -> int:
        return self.iterations - self.start_iteration

    def __iter__(self) -> Iterator[list[tuple[int, int]]]:
        b, lb = self.global_batch_size, self.local_batch_size
        for it in range(self.start_iteration, self.iterations):
            first = it * b + self.rank * lb
            yield [(self.epoch, first + j) for j in range(lb)]

