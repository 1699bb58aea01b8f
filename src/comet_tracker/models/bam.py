"""Bottleneck attention module (BAM, Park et al. 2018) as COMET uses it (paper Sec. 3.2; docs/design.md §4.4).

BAM refines a feature map ``F`` with three branches:

* **channel attention** ("what"): the paper uses SENet here -- global average pooling, then a
  two-layer bottleneck MLP ``C -> C/r -> C`` giving per-channel logits ``Mc`` of shape (B, C, 1, 1);
* **spatial attention** ("where"): a 1x1 reduction ``C -> C/r``, dilated 3x3 convolutions that widen
  the receptive field (context around a small target), and a 1x1 projection to one channel, giving
  logits ``Ms`` of shape (B, 1, H, W);
* **identity shortcut** (gradient flow): ``F' = F + F * sigmoid(Mc + Ms)``, the two logits broadcast
  to (B, C, H, W).

As in the BAM paper, each logit branch ends with BatchNorm (so the two logits have comparable
scale before they are summed) and has no activation of its own; the hidden layers use BN + an
activation. BAM's defaults are reduction ``r = 16`` and dilation ``d = 4`` with two dilated convs.
The MLP is written as 1x1 convolutions on the pooled (B, C, 1, 1) tensor, which is the same as
Linear + BatchNorm1d but keeps every tensor 4-D for export.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .msaf import relu_module

__all__ = ["BAM", "ChannelGate", "SpatialGate"]


def _hidden(channels: int, reduction: int) -> int:
    if reduction < 1:
        raise ValueError(f"bam_reduction: expected >= 1, got {reduction}")
    return max(1, channels // reduction)


class ChannelGate(nn.Module):
    """SE-style channel logits ``Mc = BN(W2 act(BN(W1 GAP(F))))``, shape (B, C, 1, 1)."""

    def __init__(self, channels: int, reduction: int = 16, slope: float = 0.0) -> None:
        super().__init__()
        hidden = _hidden(channels, reduction)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.mlp = nn.Sequential(
            nn.Conv2d(channels, hidden, 1),
            nn.BatchNorm2d(hidden),
            relu_module(slope),
            nn.Conv2d(hidden, channels, 1),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(self.pool(x))


class SpatialGate(nn.Module):
    """Spatial logits from dilated convolutions, shape (B, 1, H, W) ("same" padding throughout)."""

    def __init__(
        self, channels: int, reduction: int = 16, dilation: int = 4, num_dilated: int = 2, slope: float = 0.0
    ) -> None:
        super().__init__()
        if dilation < 1:
            raise ValueError(f"bam_dilation: expected >= 1, got {dilation}")
        if num_dilated < 1:
            raise ValueError(f"bam_dilated_convs: expected >= 1, got {num_dilated}")
        hidden = _hidden(channels, reduction)
        layers: list[nn.Module] = [nn.Conv2d(channels, hidden, 1), nn.BatchNorm2d(hidden), relu_module(slope)]
        for _ in range(num_dilated):
            layers += [
                nn.Conv2d(hidden, hidden, 3, padding=dilation, dilation=dilation),
                nn.BatchNorm2d(hidden),
                relu_module(slope),
            ]
        layers += [nn.Conv2d(hidden, 1, 1), nn.BatchNorm2d(1)]
        self.body = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        return self.body(x)


class BAM(nn.Module):
    """``F' = F + F * sigmoid(Mc(F) + Ms(F))`` (channel gate + spatial gate + identity shortcut).

    Args:
        channels: ``C`` of the input map (output has the same shape).
        reduction: bottleneck ratio ``r`` of both gates (BAM default 16).
        dilation: dilation ``d`` of the spatial gate's 3x3 convs (BAM default 4).
        num_dilated: number of dilated 3x3 convs (BAM default 2).
        slope: negative slope of the hidden activations; 0 = ReLU as in the BAM paper.
    """

    def __init__(
        self, channels: int, reduction: int = 16, dilation: int = 4, num_dilated: int = 2, slope: float = 0.0
    ) -> None:
        super().__init__()
        self.channel = ChannelGate(channels, reduction, slope)
        self.spatial = SpatialGate(channels, reduction, dilation, num_dilated, slope)

    def attention(self, x: Tensor) -> Tensor:
        """The attention map ``sigmoid(Mc + Ms)`` in (0, 1), shape (B, C, H, W)."""
        return torch.sigmoid(self.channel(x) + self.spatial(x))

    def forward(self, x: Tensor) -> Tensor:
        return x + x * self.attention(x)
