"""Multi-scale aggregation and fusion (MSAF), paper Sec. 3.2 and Fig. 3; docs/design.md §4.4.

One MSAF module per stream (reference and test, unshared weights) turns the backbone's stride-8
``block3`` and stride-16 ``block4`` maps into one fused stride-8 map:

* **spatial path** (block3): an Inception-V3-style block with factorised asymmetric convolutions,
  four parallel branches concatenated -- 1x1; 1x1 -> 1x3 -> 3x1 (a factorised 3x3); 1x1 -> (1x3, 3x1)
  twice (a factorised 5x5); 3x3 average pool -> 1x1. The asymmetric kernels are the "low-cost
  multi-scale processing" the paper borrows from small-object detection;
* **semantic path** (block4): a 3x3 convolution, then the paper's deconvolution
  (``ConvTranspose2d`` 3x3, stride 2, padding 1, dilation 1, output padding 1) that exactly doubles
  the resolution so the map lines up with block3;
* **fusion**: element-wise addition (the paper's choice), multiplication (ablation A4) or channel
  concatenation (ablation A5), then a 1x1 convolution that reduces the channels to ``C``.

Every convolution is followed by BatchNorm and LeakyReLU (Fig. 3 caption: "after each
convolution/fully-connected block, batch normalization and leaky ReLU are applied").
"""
from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["ConvBNAct", "BoxAverage3x3", "InceptionBlock", "SemanticPath", "MSAF", "FUSIONS", "relu_module"]

Fusion = Literal["add", "mul", "concat"]
FUSIONS: tuple[str, ...] = ("add", "mul", "concat")


def relu_module(slope: float) -> nn.Module:
    """LeakyReLU with negative ``slope``; a slope of 0 is a plain ReLU (the ATOM variant)."""
    if slope == 0.0:
        return nn.ReLU(inplace=True)
    return nn.LeakyReLU(slope, inplace=True)


class ConvBNAct(nn.Sequential):
    """Conv2d (with bias, as ATOM) -> BatchNorm2d -> LeakyReLU(``slope``).

    ``kernel`` may be asymmetric, e.g. ``(1, 3)``; ``padding`` defaults to "same" for odd kernels.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel: int | tuple[int, int] = 3,
        padding: int | tuple[int, int] | None = None,
        dilation: int = 1,
        slope: float = 0.01,
    ) -> None:
        kh, kw = (kernel, kernel) if isinstance(kernel, int) else kernel
        if padding is None:
            padding = (dilation * (kh - 1) // 2, dilation * (kw - 1) // 2)
        super().__init__(
            nn.Conv2d(in_channels, out_channels, (kh, kw), padding=padding, dilation=dilation, bias=True),
            nn.BatchNorm2d(out_channels),
            relu_module(slope),
        )


class BoxAverage3x3(nn.Module):
    """3x3 stride-1 average pool with "same" padding, padding excluded from the average.

    Equal to ``nn.AvgPool2d(3, 1, 1, count_include_pad=False)``: border cells are not darkened
    (targets near the crop edge are common after large motions). Written as a depthwise convolution
    with a ones kernel because PyTorch's CPU ``avg_pool2d`` for NCHW stride-1 input is several times
    slower than the convolution on the tracker's maps (it runs every frame).
    """

    def forward(self, x: Tensor) -> Tensor:
        c, (h, w) = x.shape[1], x.shape[-2:]
        total = F.conv2d(x, x.new_ones(c, 1, 3, 3), padding=1, groups=c)
        count = F.conv2d(x.new_ones(1, 1, h, w), x.new_ones(1, 1, 3, 3), padding=1)
        return total / count


class InceptionBlock(nn.Module):
    """Inception-V3-style block with factorised asymmetric convolutions (the MSAF spatial path).

    ``out_channels`` is split evenly over the four branches (so it must be divisible by 4);
    ``reduce_channels`` is the width of the 1x1 bottlenecks in front of the factorised branches.
    Output resolution equals input resolution ("same" padding everywhere).
    """

    def __init__(self, in_channels: int, out_channels: int, reduce_channels: int, slope: float = 0.01) -> None:
        super().__init__()
        if out_channels % 4 != 0 or out_channels < 4:
            raise ValueError(f"spatial_channels: expected a positive multiple of 4 (four branches), got {out_channels}")
        if reduce_channels < 1:
            raise ValueError(f"inception_reduce_channels: expected >= 1, got {reduce_channels}")
        w, r = out_channels // 4, reduce_channels
        self.branch1x1 = ConvBNAct(in_channels, w, 1, slope=slope)
        self.branch3x3 = nn.Sequential(
            ConvBNAct(in_channels, r, 1, slope=slope),
            ConvBNAct(r, w, (1, 3), slope=slope),
            ConvBNAct(w, w, (3, 1), slope=slope),
        )
        self.branch5x5 = nn.Sequential(
            ConvBNAct(in_channels, r, 1, slope=slope),
            ConvBNAct(r, w, (1, 3), slope=slope),
            ConvBNAct(w, w, (3, 1), slope=slope),
            ConvBNAct(w, w, (1, 3), slope=slope),
            ConvBNAct(w, w, (3, 1), slope=slope),
        )
        self.pool = BoxAverage3x3()
        self.branch_pool = ConvBNAct(in_channels, w, 1, slope=slope)
        self.out_channels = out_channels

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat(
            [self.branch1x1(x), self.branch3x3(x), self.branch5x5(x), self.branch_pool(self.pool(x))], dim=1
        )


class SemanticPath(nn.Module):
    """3x3 conv then the paper's 2x deconvolution on the stride-16 map (MSAF semantic path)."""

    def __init__(self, in_channels: int, channels: int, slope: float = 0.01) -> None:
        super().__init__()
        if channels < 1:
            raise ValueError(f"semantic_channels: expected >= 1, got {channels}")
        self.conv = ConvBNAct(in_channels, channels, 3, slope=slope)
        # Fig. 3 caption: kernel 3, stride 2, input padding 1, dilation 1, output padding 1 -> (H-1)*2-2+3+1 = 2H.
        self.deconv = nn.ConvTranspose2d(
            channels, channels, 3, stride=2, padding=1, output_padding=1, dilation=1, bias=True
        )
        self.bn = nn.BatchNorm2d(channels)
        self.act = relu_module(slope)
        self.out_channels = channels

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.bn(self.deconv(self.conv(x))))


class MSAF(nn.Module):
    """Multi-scale aggregation and fusion of ``block3`` (stride 8) and ``block4`` (stride 16).

    Args:
        block3_channels / block4_channels: backbone channels (``backbone_spec(name).channels``).
        spatial_channels: Inception block output width (4 equal branches).
        inception_reduce_channels: width of the Inception 1x1 bottlenecks.
        semantic_channels: width of the conv/deconv path; must equal ``spatial_channels`` for
            ``add`` and ``mul`` fusion.
        out_channels: ``C`` after the 1x1 channel reduction.
        fusion: ``"add"`` (paper), ``"mul"`` (A4) or ``"concat"`` (A5).
        slope: LeakyReLU negative slope.

    ``forward(block3, block4) -> (B, out_channels, H3, W3)``. The deconvolution output is ``2*H4``;
    when a crop size that is not a multiple of 16 makes block3 one cell smaller than that (odd
    ``H3``), the extra bottom/right cell is dropped so both maps cover the same image area.
    """

    def __init__(
        self,
        block3_channels: int,
        block4_channels: int,
        spatial_channels: int,
        inception_reduce_channels: int,
        semantic_channels: int,
        out_channels: int,
        fusion: Fusion = "add",
        slope: float = 0.01,
    ) -> None:
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"fusion: expected one of {list(FUSIONS)}, got {fusion!r}")
        if fusion in ("add", "mul") and spatial_channels != semantic_channels:
            raise ValueError(
                f"spatial_channels ({spatial_channels}) and semantic_channels ({semantic_channels}) must be equal "
                f"for element-wise {fusion!r} fusion"
            )
        if out_channels < 1:
            raise ValueError(f"fused_channels: expected >= 1, got {out_channels}")
        self.fusion = fusion
        self.spatial = InceptionBlock(block3_channels, spatial_channels, inception_reduce_channels, slope)
        self.semantic = SemanticPath(block4_channels, semantic_channels, slope)
        fused = spatial_channels + semantic_channels if fusion == "concat" else spatial_channels
        self.reduce = ConvBNAct(fused, out_channels, 1, slope=slope)
        self.out_channels = out_channels

    def forward(self, block3: Tensor, block4: Tensor) -> Tensor:
        s = self.spatial(block3)
        t = self.semantic(block4)
        h, w = s.shape[-2:]
        if t.shape[-2] != h or t.shape[-1] != w:
            t = t[..., :h, :w]
        if self.fusion == "add":
            f = s + t
        elif self.fusion == "mul":
            f = s * t
        else:
            f = torch.cat([s, t], dim=1)
        return self.reduce(f)
