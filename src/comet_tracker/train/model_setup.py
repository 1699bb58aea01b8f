"""The models of a training run: the frozen backbone, the COMET network to train, its initial weights, the loss.

Built before the (slow) dataset scan, so a config mistake here fails at once. The network's initial
weights come from ``torch.manual_seed(cfg.seed)`` (the same on every rank and in every rerun) or from
``model.init_head``, whose network must match the config's exactly. The trainer imports these under
its former private names (``_build_backbone``, ``_build_network``, ``_effective_reference_proposals``,
``_load_initial_head``), which tests and benchmarks use.
"""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable, Optional

import torch
from torch import Tensor, nn

from ..config import ConfigError, differences, to_dict
from .checkpointing import HEAD_FILE
from .config import TrainConfig

__all__ = [
    "R50_WEIGHTS_ENV",
    "reference_proposals",
    "build_training_backbone",
    "build_training_network",
    "load_initial_head",
    "loss_function",
]

log = logging.getLogger("comet_tracker.train")

R50_WEIGHTS_ENV = "COMET_R50_BACKBONE"  # the same variable load_tracker reads

# fn(iou, cle, iou_target, cle_target) -> (total, parts)
LossFunction = Callable[[Tensor, Optional[Tensor], Tensor, Tensor], tuple[Tensor, dict[str, Tensor]]]


def reference_proposals(cfg: TrainConfig) -> int:
    """How many proposals besides the ground truth modulate the reference (0 for variants without them)."""
    from ..models.comet_net import VARIANTS

    if cfg.model.variant not in VARIANTS:
        raise ConfigError(f"model.variant: unknown {cfg.model.variant!r}; expected one of {', '.join(VARIANTS)}")
    n = cfg.processing.num_reference_proposals if VARIANTS[cfg.model.variant].reference_proposals else 0
    explicit = cfg.model.network.get("num_reference_proposals")
    if explicit is not None and explicit != n:
        raise ConfigError(
            f"model.network.num_reference_proposals = {explicit} contradicts processing.num_reference_proposals "
            f"= {cfg.processing.num_reference_proposals} for variant {cfg.model.variant!r}; set only the latter"
        )
    return n


def build_training_backbone(cfg: TrainConfig, device: torch.device) -> nn.Module:
    """The frozen backbone; ResNet-50's ImageNet weights may also come from ``COMET_R50_BACKBONE``."""
    from ..models.backbones import build_backbone

    w = cfg.model.backbone_weights
    weights: Optional[str] = None if w.lower() == "none" else w
    if cfg.model.backbone == "resnet50" and w == "bundled":
        if not os.environ.get(R50_WEIGHTS_ENV):
            raise FileNotFoundError(
                "model.backbone_weights: resnet50 has no bundled weights; pass an ImageNet ResNet-50 state dict "
                "in torchvision's layout with --set model.backbone_weights=PATH (e.g. resnet50-0676ba61.pth) "
                f"or set {R50_WEIGHTS_ENV}=PATH"
            )
        weights = os.environ[R50_WEIGHTS_ENV]
    return build_backbone(cfg.model.backbone, weights=weights).to(device)


def build_training_network(cfg: TrainConfig, n_ref: int) -> nn.Module:
    """The untrained :class:`~comet_tracker.models.CometNet` of ``cfg`` with ``n_ref`` reference proposals."""
    from ..models.comet_net import build_network

    overrides = {k: v for k, v in cfg.model.network.items() if k != "num_reference_proposals"}
    torch.manual_seed(cfg.seed)  # identical initial weights on every rank and in every rerun
    try:
        return build_network(cfg.model.variant, cfg.model.backbone, num_reference_proposals=n_ref, **overrides)
    except ConfigError as exc:
        raise ConfigError(f"model.network: {exc}") from None


def load_initial_head(net: nn.Module, source: str) -> None:
    """Copy the weights of ``source`` (``model.init_head``: zoo name, ``.safetensors`` or checkpoint folder) into ``net``."""
    from ..models import zoo
    from ..models.checkpoint import load_head

    path, sha = Path(source).expanduser(), None
    if path.is_dir():
        path = path / HEAD_FILE
    elif not path.exists() and source in zoo.list_models():
        resolved = zoo.resolve(source)
        path, sha = resolved.head_path, resolved.head_sha256
    src, _ = load_head(path, expected_sha256=sha)
    diff = differences(to_dict(net.config), to_dict(src.config))
    if diff:
        raise ValueError(f"model.init_head {source}: its network differs from this config's in {', '.join(diff)}")
    net.load_state_dict(src.state_dict())
    log.info("head initialised from %s", path)


def loss_function(cfg: TrainConfig) -> LossFunction:
    """``L_IoU + lambda_cle L_CLE`` with this config's ``lambda_cle``, as ``fn(iou, cle, iou_target, cle_target)``."""
    from .loss import comet_loss

    lam = cfg.loss.lambda_cle

    def fn(iou: Tensor, cle: Optional[Tensor], iou_t: Tensor, cle_t: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        return comet_loss(iou, cle, iou_t, cle_t, lambda_cle=lam)

    return fn
