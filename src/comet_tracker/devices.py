"""Torch devices, checked once for every entry point (tracking, training, evaluation)."""
from __future__ import annotations

import torch

__all__ = ["resolve_device", "default_device"]


def default_device() -> str:
    """``"cuda"`` when a CUDA device is usable, else ``"cpu"``."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def resolve_device(device: str | torch.device, flag: str = "device") -> torch.device:
    """``device`` as a ``torch.device``; ``ValueError`` (naming ``flag``) for a malformed name or an
    unavailable accelerator, before anything is built on it."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"{flag}: expected a torch device such as 'cpu', 'cuda' or 'cuda:1', got {device!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"{flag}: {device!r} requested but CUDA is not available in this torch build / machine")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"{flag}: {device!r} requested but only {torch.cuda.device_count()} CUDA device(s) exist")
    elif dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ValueError(f"{flag}: {device!r} requested but MPS is not available")
    return dev
