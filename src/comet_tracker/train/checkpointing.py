"""Crash-safe training checkpoints: head weights + card, and a separate training state.

Layout of a run folder::

    OUT/checkpoints/step_00000200/head.safetensors   head weights + embedded card (models.checkpoint.save_head)
    OUT/checkpoints/step_00000200/head.json          the same card, readable
    OUT/checkpoints/step_00000200/state.pt           optimizer, scheduler, step, RNG and sampler state
    OUT/checkpoints/latest                           name of the newest complete checkpoint

A checkpoint is written into a hidden temporary folder which is then renamed to its final name
(``rename`` of a folder is atomic on POSIX), and only then is ``latest`` replaced (again write, then
rename). A process killed at any instant therefore leaves either the previous or the new checkpoint
as ``latest``, never a half-written one; leftover temporary folders are ignored and cleaned up.

``state.pt`` holds only tensors, numbers, strings, lists and dicts, so it loads with
``torch.load(weights_only=True)``.
"""
from __future__ import annotations

import functools
import logging
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import torch

from ..files import atomic_write_text, fsync_dir

from .._version import __version__
from ..models.checkpoint import (  # the run-folder layout lives with the head format
    CHECKPOINT_DIR,
    HEAD_FILE,
    LATEST_FILE,
    STATE_FILE,
    checkpoint_name,
    latest_checkpoint,
    list_checkpoints,
)

__all__ = [
    "CHECKPOINT_DIR",
    "HEAD_FILE",
    "STATE_FILE",
    "checkpoint_name",
    "save_checkpoint",
    "latest_checkpoint",
    "load_training_state",
    "list_checkpoints",
    "code_version",
]

log = logging.getLogger("comet_tracker.train")

@functools.lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """Package version and, when the package runs from a git checkout, its commit and dirty flag."""
    info: dict[str, Any] = {"package": __version__, "git_commit": None, "git_dirty": None}
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here, capture_output=True, text=True, timeout=5, check=True,
        ).stdout  # fmt: skip
        info["git_commit"] = commit or None
        info["git_dirty"] = bool(status.strip())
    except (OSError, subprocess.SubprocessError):
        pass  # not a git checkout (an installed wheel), or git missing
    return info


def save_checkpoint(
    run_dir: Path,
    step: int,
    net: torch.nn.Module,
    card: Mapping[str, Any],
    state: Mapping[str, Any],
    keep_last: int = 3,
    keep: Optional[Callable[[int], bool]] = None,
    before_rename: Optional[Callable[[Path], None]] = None,
) -> Path:
    """Write checkpoint ``step`` atomically and prune old ones.

    ``net`` must be the bare :class:`~comet_tracker.models.CometNet` (not a DDP wrapper). Steps for
    which ``keep(step)`` is true are never pruned (e.g. epoch ends with ``checkpoint.keep_epochs``);
    besides those, the newest ``keep_last`` checkpoints survive. ``before_rename`` is a hook called with the temporary folder
    (fault-injection tests kill the process there to prove a half-written checkpoint is harmless).
    """
    from ..models.checkpoint import save_head

    root = Path(run_dir) / CHECKPOINT_DIR
    root.mkdir(parents=True, exist_ok=True)
    name = checkpoint_name(step)
    final = root / name
    tmp = root / f".{name}.{os.getpid()}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    save_head(net, tmp / HEAD_FILE, dict(card))
    with (tmp / STATE_FILE).open("wb") as fh:
        torch.save(dict(state), fh)
        fh.flush()
        os.fsync(fh.fileno())
    fsync_dir(tmp)
    if before_rename is not None:
        before_rename(tmp)
    if final.exists():
        # A complete folder of this step from an earlier, interrupted run that died before updating
        # ``latest``: the new one replaces it (the old one is never what ``latest`` names).
        stale = root / f".{name}.{os.getpid()}.old"
        os.replace(final, stale)
        shutil.rmtree(stale, ignore_errors=True)
    os.replace(tmp, final)
    fsync_dir(root)
    atomic_write_text(root / LATEST_FILE, name + "\n")
    _prune(root, keep_last, keep)
    return final


def _prune(root: Path, keep_last: int, keep: Optional[Callable[[int], bool]]) -> None:
    complete = list_checkpoints(root.parent)
    recent = {s for s, _ in complete[-keep_last:]}
    for s, folder in complete:
        if s not in recent and not (keep is not None and keep(s)):
            shutil.rmtree(folder, ignore_errors=True)
    for p in root.iterdir():  # temporary folders of killed writers
        if p.name.startswith(".step_") and (p.name.endswith(".tmp") or p.name.endswith(".old")):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def load_training_state(folder: Path) -> dict[str, Any]:
    """``state.pt`` of a checkpoint folder, with ``torch.load(weights_only=True)`` on the CPU."""
    path = Path(folder) / STATE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"training state not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file
        raise ValueError(f"{path}: cannot read the training state ({type(exc).__name__}: {exc})") from None
