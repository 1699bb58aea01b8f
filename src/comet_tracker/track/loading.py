"""Everything a :class:`~comet_tracker.track.tracker.Tracker` is built from, found and loaded.

* :func:`load_model`: a zoo name or a head checkpoint -> the backbone runner, the head, the
  :class:`TrackerConfig` (zoo entry, then the bundled state model, then the model card's
  ``"tracker"`` table, then the caller's overrides; with ``head=`` another head under a bundled
  entry's preset: the entry, the bundled card's table, the given head's table, the overrides) and
  the label; ``load_tracker`` (in
  :mod:`comet_tracker.track.tracker`) builds the tracker from them.
* :func:`shared_backbone_runner`: one backbone runner per model and runtime settings in a process,
  shared by its trackers (``_SHARED_RUNNERS``); :func:`backbone_runner` wraps one backbone.
* :func:`head_test_stream`: the head's per-frame test stream in ONNX Runtime or torch.
* :func:`check_overrides`: the caller's ``TrackerConfig`` overrides, checked before anything loads.
"""
from __future__ import annotations

import math
import os
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import torch

from ..config import ConfigError
from ..devices import resolve_device
from .config import TrackerConfig, canonical_overrides, round_crop_size, tracker_config_from_dict
from .scheduling import backbone_threads

__all__ = [
    "LoadedModel",
    "load_model",
    "check_overrides",
    "fixed_crop_size",
    "backbone_runner",
    "shared_backbone_runner",
    "head_test_stream",
    "head_label",
    "preset_head",
]

PathLike = Union[str, "os.PathLike[str]"]


def fixed_crop_size(cfg: TrackerConfig, max_stride: int) -> Optional[int]:
    """The search crop's side when it does not depend on the target (min = max sample size), else None."""
    if cfg.min_image_sample_size == cfg.max_image_sample_size:
        return round_crop_size(math.sqrt(cfg.max_image_sample_size), max_stride, cfg.feature_size_odd)
    return None


def backbone_runner(backbone: Any, cfg: TrackerConfig, device: torch.device) -> Any:
    """``backbone`` (a :class:`FrozenBackbone`) on ``device`` wrapped in a runner with ``cfg``'s
    backend, threads, batch chunking and precision (the exported size is the fixed crop size, if any)."""
    from ..models.backbone_runtime import BackboneRunner

    size = fixed_crop_size(cfg, int(max(backbone.spec.strides.values())))
    return BackboneRunner(backbone.to(device), backend=cfg.runtime.backbone_runtime, threads=backbone_threads(cfg),
                          input_size=size, max_batch=cfg.backbone_max_batch,
                          precision=cfg.runtime.backbone_precision)


# Backbone runners shared by the trackers of one process, while any of them is alive (load_tracker).
_SHARED_RUNNERS: "weakref.WeakValueDictionary[tuple, Any]" = weakref.WeakValueDictionary()
_SHARED_LOCK = threading.Lock()
# ... and the most recently requested one, kept alive between trackers: a benchmark builds one tracker
# per sequence, one after the other, and must not rebuild the backbone's sessions for every sequence.
_LAST_RUNNER: Any = None


def shared_backbone_runner(name: str, weights: Any, cfg: TrackerConfig, device: torch.device) -> Any:
    """One backbone runner per (backbone, weights, device and runtime settings) in this process.

    The backbone is frozen, so every tracker can run the same module and the same ONNX Runtime
    sessions (which are thread-safe); a second tracker then costs its own state only, not another
    copy of the backbone, its exported graphs and their memory arenas. Weights given as anything
    but a file path or ``"bundled"`` are not shared. The runner is freed with its last tracker, unless
    it is the most recently requested one, which stays for the next tracker (one per sequence in
    ``eval``: the sessions are built once per process, not once per sequence).
    """
    from ..models.backbones import build_backbone

    if weights is None or isinstance(weights, str) or isinstance(weights, os.PathLike):
        wkey = "bundled" if weights in (None, "bundled") else str(Path(weights).expanduser().resolve())
        key = (name, wkey, str(device), cfg.runtime.backbone_runtime, backbone_threads(cfg), cfg.backbone_max_batch,
               cfg.runtime.backbone_precision,
               cfg.min_image_sample_size, cfg.max_image_sample_size, cfg.feature_size_odd)
    else:
        key = None
    global _LAST_RUNNER
    with _SHARED_LOCK:
        runner = _SHARED_RUNNERS.get(key) if key is not None else None
        if runner is None:
            runner = backbone_runner(build_backbone(name, weights=weights), cfg, device)
            if key is not None:
                _SHARED_RUNNERS[key] = runner
        if key is not None:
            _LAST_RUNNER = runner
    return runner


def head_test_stream(head: Any, cfg: TrackerConfig, device: torch.device) -> Any:
    """The head's per-frame test stream (``CometNet.test_features``) with ``cfg.head_backend``:
    ONNX Runtime on the CPU where it works, else torch (exported per crop size by ``prepare``)."""
    from ..models.head_runtime import TestFeatureRunner

    backend = cfg.head_backend
    if backend == "auto" and device.type != "cpu":
        backend = "torch"  # ONNX Runtime's CPU build; the head already runs where it is
    return TestFeatureRunner(head, backend=backend, threads=1)


# --------------------------------------------------------------------------------------------------
# configuration layers
# --------------------------------------------------------------------------------------------------
def check_overrides(overrides: Mapping[str, Any], flag: str = "overrides") -> None:
    """Raise ``ValueError`` (naming ``flag``) for overrides no :class:`TrackerConfig` accepts, before
    any model is loaded: unknown names and invalid values alike."""
    try:
        _config_with(TrackerConfig(), [("overrides", overrides)])
    except ValueError as exc:
        raise ValueError(f"{flag}: {exc}") from None


def _config_with(base: TrackerConfig, layers: list[tuple[str, Mapping[str, Any]]]) -> TrackerConfig:
    cfg = base
    for where, data in layers:
        if not data:
            continue
        try:
            cfg = tracker_config_from_dict(data, cfg)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return cfg


def _bundled_layer(entry: Any, file_name: str, what: str, read: Any) -> tuple[str, Mapping[str, Any]]:
    """A settings file shipped for zoo ``entry``'s bundled head (its fitted lost state, its
    re-detection verifier), read by ``read``, as a config layer."""
    from ..models import zoo

    path = zoo.bundled_weight_path(file_name)
    if not path.is_file():
        raise FileNotFoundError(f"model {entry.name!r}: its {what} {path} is missing from the package")
    return (f"{path.name}", read(path))


def head_label(head: PathLike) -> str:
    """A short name for a ``head=`` argument: the folder's name for a checkpoint or run folder and for the
    ``head.safetensors`` inside one (``runs/ft`` -> ``ft``), else the file's stem, as trackers and result
    folders are labelled (``comet-lite0+ft``)."""
    p = Path(os.fspath(head)).expanduser()
    if p.suffix == ".safetensors":
        return (p.parent.name if p.name == "head.safetensors" and p.parent.name else p.stem) or "head"
    return p.name or "head"


def _names_checkpoint(name: str) -> bool:
    """Whether a model ``name`` is a checkpoint path (a file, checkpoint or run folder), not a zoo name."""
    from ..models import zoo

    return zoo.looks_like_path(name) or (Path(name).expanduser().is_dir() and not zoo.is_model_name(name))


def preset_head(model: str, head: PathLike, name: str = "head") -> Path:
    """The head file that ``head`` names (a file, a checkpoint folder or a training run folder) to run under
    zoo model ``model``'s preset; ``ValueError`` when ``model`` is a checkpoint path (it has no preset),
    ``FileNotFoundError`` when ``head`` names nothing; messages open with ``name`` (the CLI: ``--head``)."""
    from ..models.checkpoint import head_file

    if _names_checkpoint(str(model)):
        raise ValueError(f"{name}: runs another head under a zoo model's preset; {str(model)!r} is a checkpoint "
                         f"path, not a zoo name (pass the checkpoint alone)")
    try:
        return head_file(head)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{name}: {exc}") from None


def _preset_card_layer(entry: Any) -> tuple[str, Mapping[str, Any]]:
    """The bundled head card's ``"tracker"`` table of zoo ``entry``, as a config layer for another head
    run under the entry's preset (``head=``): the per-frame size bounds are part of what the zoo name
    means, so a head fine-tuned from the bundled one keeps them. The fitted lost state and
    re-detection verifier are not: they were fitted on the bundled head's evidence."""
    from ..models import zoo
    from ..models.checkpoint import read_card

    path = zoo.bundled_weight_path(entry.head_file)
    table = read_card(path).get("tracker") if path.is_file() else None
    return (f"{entry.name} preset (bundled model card 'tracker')", table if isinstance(table, Mapping) else {})


# --------------------------------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LoadedModel:
    """What :func:`load_model` found: the arguments of ``Tracker(backbone, head, config, device=, name=, card=)``."""

    backbone: Any  # a shared BackboneRunner
    head: Any  # the head network, or None for the classifier-only tracker
    config: TrackerConfig
    device: torch.device
    name: str
    card: dict


def _resolve_files(name: str, want_head: bool, head: PathLike | None, backbone_weights: PathLike | None
                   ) -> tuple[Any, Optional[Path], Optional[str], Optional[str], Any]:
    """Zoo entry (None for a checkpoint path), head file, its digest, backbone name and weights."""
    from ..models import zoo

    if head is not None:
        head = preset_head(name, head)
    if _names_checkpoint(name):
        from ..models.checkpoint import head_file

        try:  # a head file, a checkpoint folder or a training run folder
            return None, head_file(name), None, None, None
        except FileNotFoundError as exc:
            raise FileNotFoundError(f"model: {exc}") from None
    entry = zoo.get_entry(name)
    if want_head or head is not None:
        resolved = zoo.resolve(name, head=head, backbone_weights=backbone_weights)
        return entry, resolved.head_path, resolved.head_sha256, entry.backbone, resolved.backbone_weights
    # classifier-only: the head file is not needed, the backbone still is
    return entry, None, None, entry.backbone, zoo.find_backbone_weights(entry.backbone, backbone_weights, entry)


def load_model(
    name_or_path: str | os.PathLike[str] = "comet-lite0",
    device: str | torch.device = "cpu",
    *,
    head: PathLike | None = None,
    backbone_weights: PathLike | None = None,
    overrides: Optional[Mapping[str, Any]] = None,
) -> LoadedModel:
    """The parts of the tracker ``load_tracker`` builds (same arguments, same errors; see there)."""
    from ..models import zoo

    overrides = dict(overrides or {})
    cfg = _config_with(TrackerConfig(), [("overrides", overrides)])  # fail fast on unknown keys
    device = resolve_device(device)
    name = os.fspath(name_or_path)
    entry, head_path, sha, backbone_name, bw = _resolve_files(name, bool(cfg.use_iou_net), head, backbone_weights)

    net, card = None, {}
    if head_path is not None:
        from ..models.checkpoint import load_head

        net, card = load_head(head_path, device, expected_sha256=sha)
        card_backbone = card.get("backbone")
        if entry is not None:
            if card.get("variant") != entry.variant or card_backbone != entry.backbone:
                raise ValueError(
                    f"{head_path}: checkpoint is {card.get('variant')!r} on {card_backbone!r}, but model "
                    f"{entry.name!r} expects {entry.variant!r} on {entry.backbone!r}"
                )
        else:
            backbone_name = card_backbone
            bw = zoo.find_backbone_weights(str(card_backbone), backbone_weights)
    layers: list[tuple[str, Mapping[str, Any]]] = []
    if entry is not None:
        layers.append((f"zoo entry {entry.name!r}", entry.tracker))
        if head is not None and entry.bundled:
            layers.append(_preset_card_layer(entry))
        # the bundled head's fitted state model (not for another head, nor when ATOM's state is asked for)
        if entry.state_file is not None and head is None and net is not None and canonical_overrides(overrides).get("extensions.state_model") != "classifier":
            from .state_model import read_state_file

            layers.append(_bundled_layer(entry, entry.state_file, "state model", read_state_file))
        if entry.verifier_file is not None and head is None and net is not None:
            from .redetect_verifier import read_verifier_file

            layers.append(_bundled_layer(entry, entry.verifier_file, "re-detection verifier", read_verifier_file))
    card_tracker = card.get("tracker") or {}
    if not isinstance(card_tracker, Mapping):
        raise ValueError(f"{head_path}: model card 'tracker' must be a table of TrackerConfig fields")
    layers.append((f"{head_path} model card 'tracker'", card_tracker))
    layers.append(("overrides", overrides))
    cfg = _config_with(TrackerConfig(), layers)
    if cfg.use_iou_net and net is None:
        raise ValueError("use_iou_net=True needs a head checkpoint")
    backbone = shared_backbone_runner(str(backbone_name), bw, cfg, device)
    label = Path(name).stem if entry is None else entry.name if head is None else f"{entry.name}+{head_label(head)}"
    return LoadedModel(backbone, net if cfg.use_iou_net else None, cfg, device, label, card)
