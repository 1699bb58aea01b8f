"""Self-describing head checkpoints: safetensors weights + a JSON model card.

A head checkpoint is one ``.safetensors`` file holding ``net.state_dict()``; its metadata entry
``comet_card`` holds the card as JSON:

* ``format`` (``"comet-tracker/head"``) and ``format_version``;
* ``variant``, ``backbone`` and ``network`` (the resolved :class:`NetworkConfig`, via
  ``config.to_dict``), which is all :func:`load_head` needs to rebuild the network;
* ``weights_sha256``: a digest of every tensor's name, dtype, shape and bytes, checked on load.
  safetensors validates the header but not the tensor bytes, so this is what turns a flipped byte
  into an error instead of silently wrong weights;
* ``code_version`` and ``created_utc``, plus whatever the caller's ``card`` holds (training data,
  config, metrics, licence, ...).

The same card (plus ``file_sha256`` of the finished file, which the file cannot hold about itself)
is written beside it as ``<stem>.json`` for humans and for the model zoo. Both files are written
atomically (temporary file, fsync, rename), so a crash never leaves a half-written checkpoint under
the final name.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import os
import re
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import torch
from torch import Tensor

from .._version import __version__
from ..config import ConfigError, from_dict, to_dict
from ..files import atomic_write_bytes, sha256_file
from .comet_net import CometNet, NetworkConfig

__all__ = ["save_head", "load_head", "read_card", "file_sha256", "weights_sha256", "FORMAT", "FORMAT_VERSION",
           "CHECKPOINT_DIR", "HEAD_FILE", "STATE_FILE", "checkpoint_name", "list_checkpoints", "latest_checkpoint",
           "head_file"]

log = logging.getLogger("comet_tracker")

PathLike = Union[str, "os.PathLike[str]"]

FORMAT = "comet-tracker/head"
FORMAT_VERSION = 1
SUPPORTED_FORMAT_VERSIONS = (1,)
_CARD_KEY = "comet_card"
_RESERVED = ("format", "format_version", "variant", "backbone", "network", "weights_sha256")


def file_sha256(path: PathLike) -> str:
    """Hex SHA-256 of a file's bytes (streamed); ``FileNotFoundError`` names a missing checkpoint."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {p}")
    return sha256_file(p)


def weights_sha256(state: Mapping[str, Tensor]) -> str:
    """Digest of a state dict: names, dtypes, shapes and raw bytes, in sorted name order."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().to("cpu").contiguous()
        h.update(name.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()




def sidecar_path(path: PathLike) -> Path:
    """``<stem>.json`` beside the checkpoint."""
    return Path(path).with_suffix(".json")


def save_head(net: CometNet, path: PathLike, card: Mapping[str, Any] | None = None) -> str:
    """Write ``net``'s weights and card to ``path`` (safetensors) and ``<stem>.json``; returns the file's sha256.

    ``card`` holds free-form JSON-serialisable facts (training data, resolved training config,
    metrics, licence, ...). Its keys may not replace the structural ones the loader relies on
    (``format``, ``format_version``, ``variant``, ``backbone``, ``network``, ``weights_sha256``).
    """
    from safetensors.torch import save as st_save

    if not isinstance(net, CometNet):
        raise ValueError(f"net: expected a CometNet, got {type(net).__name__}")
    p = Path(path)
    if p.suffix != ".safetensors":
        raise ValueError(f"path: expected a '.safetensors' file name, got {p}")
    extra = dict(card or {})
    clash = sorted(set(extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"card: keys {clash} are reserved (they are written from the network itself)")
    state = {k: v.detach().to("cpu").contiguous() for k, v in net.state_dict().items()}
    full: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "variant": net.config.variant,
        "backbone": net.config.backbone,
        "network": to_dict(net.config),
        "weights_sha256": weights_sha256(state),
        "code_version": __version__,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    full.update(extra)
    try:
        card_json = json.dumps(to_dict(full), sort_keys=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"card: not JSON-serialisable ({exc})") from None
    atomic_write_bytes(p, st_save(state, metadata={_CARD_KEY: card_json}))
    digest = file_sha256(p)
    human = dict(json.loads(card_json), file=p.name, file_sha256=digest)
    atomic_write_bytes(sidecar_path(p), (json.dumps(human, indent=2) + "\n").encode())
    return digest


def read_card(path: PathLike) -> dict[str, Any]:
    """The card embedded in a head checkpoint (header only; the tensors are not read)."""
    from safetensors import safe_open

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {p}")
    try:
        with safe_open(str(p), framework="pt") as fh:
            meta = fh.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types for bad headers
        raise ValueError(f"{p}: not a readable safetensors file (truncated or corrupted?): {exc}") from None
    if _CARD_KEY not in meta:
        raise ValueError(f"{p}: no '{_CARD_KEY}' metadata; not a comet-tracker head checkpoint")
    try:
        card = json.loads(meta[_CARD_KEY])
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: corrupted model card ({exc})") from None
    if not isinstance(card, dict) or card.get("format") != FORMAT:
        got = card.get("format") if isinstance(card, dict) else type(card).__name__
        raise ValueError(f"{p}: unknown checkpoint format {got!r}; expected {FORMAT!r}")
    if card.get("format_version") not in SUPPORTED_FORMAT_VERSIONS:
        raise ValueError(
            f"{p}: unsupported {FORMAT} format_version {card.get('format_version')!r}; "
            f"this comet-tracker {__version__} reads {list(SUPPORTED_FORMAT_VERSIONS)} (upgrade comet-tracker?)"
        )
    return card


def load_head(
    path: PathLike, device: str | torch.device = "cpu", expected_sha256: str | None = None
) -> tuple[CometNet, dict[str, Any]]:
    """Rebuild the network described by a checkpoint's card and load its weights strictly.

    Args:
        path: ``.safetensors`` head checkpoint written by :func:`save_head`.
        device: where to put the network.
        expected_sha256: if given, the file's SHA-256 must match (zoo downloads, shipped weights).

    Returns:
        ``(net, card)`` with ``net`` in eval mode.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the file, for a sha mismatch, a truncated or corrupted file, an unknown
            format, a card that does not describe a valid network, or weights that do not fit it.
    """
    from safetensors.torch import load as st_load

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {p}")
    if expected_sha256 is not None:
        got = file_sha256(p)
        if got.lower() != expected_sha256.strip().lower():
            raise ValueError(f"{p}: sha256 mismatch: expected {expected_sha256}, file has {got} (corrupted or wrong file)")
    card = read_card(p)
    try:
        config = from_dict(NetworkConfig, card["network"])
    except KeyError:
        raise ValueError(f"{p}: model card has no 'network' section") from None
    except (ConfigError, TypeError) as exc:
        raise ValueError(f"{p}: model card describes no valid network: {exc}") from None
    try:
        state = st_load(p.read_bytes())
    except Exception as exc:
        raise ValueError(f"{p}: cannot read the weights (truncated or corrupted?): {exc}") from None
    digest = weights_sha256(state)
    if digest != card.get("weights_sha256"):
        raise ValueError(f"{p}: weights do not match the digest in the model card (corrupted file)")
    net = CometNet(config)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{p}: weights do not fit the network its card describes: {exc}") from None
    return net.to(device).eval(), card


# --------------------------------------------------------------------------------------------------
# a training run's folder, as the trainer writes it: RUN/checkpoints/step_NNNNNNNN/{head.safetensors,
# state.pt} plus a "latest" pointer; a checkpoint is complete once both files are there
# --------------------------------------------------------------------------------------------------
CHECKPOINT_DIR = "checkpoints"
HEAD_FILE = "head.safetensors"
STATE_FILE = "state.pt"
LATEST_FILE = "latest"
_NAME_RE = re.compile(r"^step_(\d{8,})$")


def checkpoint_name(step: int) -> str:
    return f"step_{int(step):08d}"


def _is_complete(folder: Path) -> bool:
    return (folder / HEAD_FILE).is_file() and (folder / STATE_FILE).is_file()


def list_checkpoints(run_dir: PathLike) -> list[tuple[int, Path]]:
    """Complete checkpoints of a run as ``(step, folder)``, oldest first."""
    root = Path(run_dir) / CHECKPOINT_DIR
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        m = _NAME_RE.match(p.name)
        if m and p.is_dir() and _is_complete(p):
            out.append((int(m.group(1)), p))
    return sorted(out)


def latest_checkpoint(run_dir: PathLike) -> Optional[Path]:
    """The newest complete checkpoint folder: the ``latest`` pointer, else the highest step on disk."""
    root = Path(run_dir) / CHECKPOINT_DIR
    pointer = root / LATEST_FILE
    if pointer.is_file():
        name = pointer.read_text().strip()
        folder = root / name
        if _NAME_RE.match(name) and folder.is_dir() and _is_complete(folder):
            return folder
        log.warning("%s points to %r, which is not a complete checkpoint; scanning %s", pointer, name, root)
    found = list_checkpoints(run_dir)
    return found[-1][1] if found else None


def head_file(path: PathLike) -> Path:
    """The head ``.safetensors`` that ``path`` names: the file itself, a checkpoint folder's
    ``head.safetensors``, or a training run folder's final head (else its newest complete checkpoint's).

    Raises ``FileNotFoundError`` saying which of these was looked for.
    """
    p = Path(path).expanduser()
    if p.is_file():
        return p
    if p.is_dir():
        if (p / HEAD_FILE).is_file():
            return p / HEAD_FILE
        ck = latest_checkpoint(p)
        if ck is not None:
            return ck / HEAD_FILE
        raise FileNotFoundError(
            f"{p}: a folder with no {HEAD_FILE} and no complete checkpoint under {p / CHECKPOINT_DIR} "
            f"(expected a head .safetensors, a checkpoint folder or a training run folder)"
        )
    raise FileNotFoundError(f"head checkpoint not found: {p}")
