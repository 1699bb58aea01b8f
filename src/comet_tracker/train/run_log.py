"""The training run's logs: an append-only CSV that a resumed run trims, and optional TensorBoard."""
from __future__ import annotations

import csv
import logging
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..files import atomic_open

__all__ = ["CsvLog", "tensorboard_writer"]

log = logging.getLogger("comet_tracker.train")


class CsvLog:
    """Append-only CSV of training and validation rows; on resume, rows after the checkpoint are dropped."""

    FIXED = ("phase", "epoch", "step", "lr", "pairs", "pairs_per_s", "skipped_frames", "loss")

    def __init__(self, path: Path, parts: Iterable[str]) -> None:
        self.path = path
        self.columns = list(self.FIXED) + [f"loss_{p}" for p in parts]

    def truncate_after(self, step: int) -> None:
        if not self.path.is_file():
            return
        with self.path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        keep = [r for r in rows if r.get("step") not in (None, "") and int(r["step"]) <= step]
        # A validation row at the checkpoint's own step was logged after the checkpoint was taken
        # only if the run died in between; keeping it is harmless, so ties stay.
        with atomic_open(self.path, "w") as fh:
            w = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(keep)

    def write(self, row: Mapping[str, Any]) -> None:
        new = not self.path.is_file()
        with self.path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=self.columns, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def tensorboard_writer(run_dir: Path, enabled: bool, start_step: int):
    if not enabled:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed
        log.info("tensorboard is not installed; logging to train_log.csv only (pip install tensorboard)")
        return None
    # purge_step hides the events a killed run wrote after its last checkpoint.
    return SummaryWriter(str(run_dir / "tensorboard"), purge_step=start_step if start_step > 0 else None)
