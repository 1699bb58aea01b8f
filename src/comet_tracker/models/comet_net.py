"""COMET's multitask two-stream network, its ablation variants, and the ATOM IoU-Net baseline.

Paper Sec. 3.2 / Fig. 3; docs/design.md §3.3 and §4.4 (the concrete COMET design), §5.5 (ATOM) and
docs/decisions.md D2, D3, D7, D8. The network is the *head* only: it consumes backbone features
``{"block3": stride-8 map, "block4": stride-16 map}`` of a reference crop and a test crop (the
frozen backbone is built separately, see :mod:`comet_tracker.models.backbones`, and shared with the
online classifier), and predicts, for every test proposal, its IoU with the target and its normalised
centre location error (CLE) -- once per reference box ("extended modulation vector", docs/decisions.md D8).

Data flow of the ``comet`` variant (both streams have the same structure and unshared weights)::

    block3, block4 --MSAF--> fused stride-8 map --BAM--> F'             (per stream)
    reference:  PrRoIPool 3x3 of F'_ref at each reference box -> 3x3 conv (pad 0) -> m (B, R, C)
    test:       PrRoIPool 5x5 of F'_test at each proposal      -> p (B, N, C, 5, 5)
    predict:    p * m (every group r at once) -> FC block -> IoU head (1), CLE head (2)

Modulating a map by a spatially constant vector commutes with PrRoIPool (linear per channel), so
``predict`` pools the test map once per proposal and multiplies afterwards (docs/design.md §3.3); the
result equals pooling each modulated map, and costs R times less.

Outputs live in the *target* space: IoU predictions estimate ``2*IoU - 1`` and CLE predictions the
clamped ``((cx_G - cx_P)/w_G, (cy_G - cy_P)/h_G)``; neither head squashes its output (docs/decisions.md D7).

The public methods are pure functions of tensors (no hidden state), so ``torch.jit.trace`` and
``torch.export`` work on them; :class:`PredictModule` is the ready-made export wrapper of ``predict``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Mapping

import torch
from torch import Tensor, nn

from ..config import ConfigError, replace
from ..geometry import xywh_to_xyxy
from ..ops import prroi_pool2d_grouped
from .backbones import backbone_spec
from .bam import BAM
from .msaf import MSAF, ConvBNAct, relu_module

if TYPE_CHECKING:  # pragma: no cover
    from .box_gradients import BoxGradientHead

__all__ = [
    "NetworkConfig",
    "VariantSpec",
    "VARIANTS",
    "WIDTH_DEFAULTS",
    "ATOM_WIDTHS",
    "CometNet",
    "LinearBlock",
    "PredictModule",
    "build_network",
    "count_parameters",
]

FEATURE_KEYS = ("block3", "block4")

VariantName = Literal["comet", "A1", "A2", "A3", "A4", "A5", "atom"]


@dataclass(frozen=True)
class VariantSpec:
    """What a named variant is (paper Sec. 4.2 ablations; docs/design.md §5.5 for ATOM)."""

    name: str
    description: str
    architecture: Literal["comet", "atom"]
    has_cle_head: bool
    use_attention: bool
    fusion: Literal["add", "mul", "concat"] | None
    reference_proposals: bool  # trained with the G_t + N/2-1 reference proposals (extended modulation)


VARIANTS: dict[str, VariantSpec] = {
    v.name: v
    for v in (
        VariantSpec("comet", "COMET: MSAF (add) + BAM + IoU and CLE heads + reference proposals", "comet", True, True, "add", True),
        VariantSpec("A1", "COMET without the CLE head", "comet", False, True, "add", True),
        VariantSpec("A2", "A1 without reference proposals (one modulation vector, R=1)", "comet", False, True, "add", False),
        VariantSpec("A3", "A2 without the attention module (BAM)", "comet", False, False, "add", False),
        VariantSpec("A4", "COMET with element-wise multiplication fusion in MSAF", "comet", True, True, "mul", True),
        VariantSpec("A5", "COMET with channel concatenation fusion in MSAF", "comet", True, True, "concat", True),
        VariantSpec("atom", "ATOM's IoU-Net: two-level pooling, ReLU, IoU head only", "atom", False, False, None, False),
    )
}

# Channel widths the paper leaves open (docs/decisions.md D2). ResNet-50: the widths of D2. EfficientNet-Lite:
# the backbone gives only 40 / 112 channels, so the ResNet-50 widths' 512-wide MSAF would be 4-13x wider than its
# input and cost ~1.1 GMAC per frame in the test stream alone. 128 channels keep every MSAF layer at
# least as wide as the spatial input and about as wide as the semantic one, at a fraction of that
# cost; narrower (96) saves little because at this size the head is bound by per-op overhead, not
# FLOPs. ``python benchmarks/head_cost.py`` prints the test stream's and one refinement step's cost
# per width on your machine.
WIDTH_DEFAULTS: dict[str, dict[str, int]] = {
    "resnet50": dict(
        spatial_channels=512, inception_reduce_channels=96, semantic_channels=512, fused_channels=256, fc_channels=256
    ),
    "efficientnet_lite": dict(
        spatial_channels=128, inception_reduce_channels=32, semantic_channels=128, fused_channels=128, fc_channels=256
    ),
}

# ATOM's IoU-Net widths (docs/design.md §5.5): conv3_1r = 128; pred_input_dim = 256 (fused_channels) and
# pred_inter_dim = 256 (fc_channels). Kept exactly for every backbone: it is the baseline.
ATOM_WIDTHS: dict[str, int] = dict(atom_reference_channels=128, fused_channels=256, fc_channels=256)

_COMET_ONLY_FIELDS = ("spatial_channels", "inception_reduce_channels", "semantic_channels", "fusion")
_ATOM_ONLY_FIELDS = ("atom_reference_channels",)
DEFAULT_NUM_REFERENCE_PROPOSALS = 7  # paper Sec. 4.1: N/2 - 1 with N = 16


def _width_defaults(variant: str, backbone: str) -> dict[str, int]:
    if VARIANTS[variant].architecture == "atom":
        return dict(ATOM_WIDTHS)
    if backbone in WIDTH_DEFAULTS:
        return dict(WIDTH_DEFAULTS[backbone])
    if backbone.startswith("efficientnet_lite"):
        return dict(WIDTH_DEFAULTS["efficientnet_lite"])
    raise ConfigError(f"backbone: no default head widths for {backbone!r}; set every width field explicitly")


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of the COMET head (and its variants). Widths the paper leaves open are fields (docs/decisions.md D2).

    ``None`` means "the default for this variant / backbone"; :meth:`resolved` fills every ``None``
    and :class:`CometNet` stores the resolved config, so a checkpoint card always holds concrete
    numbers. Fields a variant defines (``has_cle_head``, ``use_attention``, ``fusion``,
    ``num_reference_proposals``) may be left out; an explicit value that contradicts the variant is
    an error (a checkpoint labelled ``A1`` must not carry a CLE head).

    Attributes:
        variant: ``comet``, ``A1``..``A5`` (paper ablations) or ``atom`` (ATOM's IoU-Net).
        backbone: backbone name; only its declared channels/strides are used here.
        spatial_channels: MSAF Inception block output width (four equal branches).
        inception_reduce_channels: width of the Inception 1x1 bottlenecks.
        semantic_channels: MSAF conv/deconv width (= ``spatial_channels`` for add/mul fusion).
        fused_channels: ``C``, channels after the 1x1 reduction = modulation vector length
            (ATOM: ``pred_input_dim``).
        fc_channels: width of the FC block before the heads (ATOM: ``pred_inter_dim``).
        atom_reference_channels: ATOM only: width of ``conv3_1r``.
        fusion: ``add`` (paper), ``mul`` (A4) or ``concat`` (A5).
        use_attention: BAM after MSAF in both streams.
        has_cle_head: CLE head (Linear -> 2) next to the IoU head.
        num_reference_proposals: reference proposals per training sample besides the GT
            (paper: N/2 - 1 = 7; 0 for A2, A3, atom). Used by the trainer; any R works at run time.
        bam_reduction, bam_dilation, bam_dilated_convs: BAM ``r``, ``d`` and number of dilated convs.
        bam_activation: hidden activation inside BAM (``relu`` as the BAM paper, or ``leaky_relu``).
        reference_pool_size: PrRoIPool bins of the reference branch; the coefficient conv has the same
            kernel with no padding, so it maps the pooled cell to one vector (paper: "3x3 conv").
        test_pool_size: PrRoIPool bins of the test branch (paper: 5x5).
        leaky_relu_slope: LeakyReLU negative slope (paper: unspecified; PyTorch's 0.01). ATOM: ReLU.
        init: ``kaiming_normal`` (He et al., fan_in, zero biases, BatchNorm weight 1 / bias 0 -- the
            paper's citation; BN weight 1 rather than ATOM's legacy U(0,1)) or ``torch_default``.
    """

    variant: VariantName = "comet"
    backbone: str = "efficientnet_lite0"
    spatial_channels: int | None = None
    inception_reduce_channels: int | None = None
    semantic_channels: int | None = None
    fused_channels: int | None = None
    fc_channels: int | None = None
    atom_reference_channels: int | None = None
    fusion: Literal["add", "mul", "concat"] | None = None
    use_attention: bool | None = None
    has_cle_head: bool | None = None
    num_reference_proposals: int | None = None
    bam_reduction: int = 16
    bam_dilation: int = 4
    bam_dilated_convs: int = 2
    bam_activation: Literal["relu", "leaky_relu"] = "relu"
    reference_pool_size: int = 3
    test_pool_size: int = 5
    leaky_relu_slope: float = 0.01
    init: Literal["kaiming_normal", "torch_default"] = "kaiming_normal"

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ConfigError(f"variant: unknown {self.variant!r}; expected one of {', '.join(VARIANTS)}")
        backbone_spec(self.backbone)  # raises naming the backbone
        spec = VARIANTS[self.variant]
        for name in (
            "spatial_channels",
            "inception_reduce_channels",
            "semantic_channels",
            "fused_channels",
            "fc_channels",
            "atom_reference_channels",
        ):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v < 1):
                raise ConfigError(f"{name}: expected a positive integer, got {v!r}")
        for name in ("bam_reduction", "bam_dilation", "bam_dilated_convs", "reference_pool_size", "test_pool_size"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{name}: expected a positive integer, got {v!r}")
        if not (isinstance(self.leaky_relu_slope, (int, float)) and 0.0 <= self.leaky_relu_slope < 1.0):
            raise ConfigError(f"leaky_relu_slope: expected a number in [0, 1), got {self.leaky_relu_slope!r}")
        if self.fusion is not None and self.fusion not in ("add", "mul", "concat"):
            raise ConfigError(f"fusion: expected 'add', 'mul' or 'concat', got {self.fusion!r}")
        n = self.num_reference_proposals
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 0):
            raise ConfigError(f"num_reference_proposals: expected an integer >= 0, got {n!r}")
        # A variant is a claim about the architecture; contradicting it would mislabel checkpoints.
        for name in ("has_cle_head", "use_attention", "fusion"):
            v = getattr(self, name)
            if v is not None and v != getattr(spec, name):
                raise ConfigError(
                    f"{name}: variant {self.variant!r} ({spec.description}) fixes {name}={getattr(spec, name)!r}, "
                    f"got {v!r}; pick the variant that has it"
                )
        if n is not None and (n > 0) != spec.reference_proposals:
            want = "> 0" if spec.reference_proposals else "0"
            raise ConfigError(
                f"num_reference_proposals: variant {self.variant!r} needs {want} reference proposals, got {n}"
            )
        unused = _COMET_ONLY_FIELDS if spec.architecture == "atom" else _ATOM_ONLY_FIELDS
        for name in unused:
            if name != "fusion" and getattr(self, name) is not None:
                raise ConfigError(f"{name}: not used by variant {self.variant!r}; leave it out")

    @property
    def spec(self) -> VariantSpec:
        """The :class:`VariantSpec` of ``variant``."""
        return VARIANTS[self.variant]

    @property
    def num_reference_boxes(self) -> int:
        """R during training: the reference GT plus its reference proposals."""
        n = self.num_reference_proposals
        if n is None:
            n = DEFAULT_NUM_REFERENCE_PROPOSALS if self.spec.reference_proposals else 0
        return 1 + n

    def resolved(self) -> "NetworkConfig":
        """A copy with every ``None`` replaced by the variant's / backbone's default."""
        spec = self.spec
        fill: dict[str, Any] = {}
        for name, value in _width_defaults(self.variant, self.backbone).items():
            if getattr(self, name) is None:
                fill[name] = value
        for name in ("has_cle_head", "use_attention"):
            if getattr(self, name) is None:
                fill[name] = getattr(spec, name)
        if spec.architecture == "comet" and self.fusion is None:
            fill["fusion"] = spec.fusion
        if self.num_reference_proposals is None:
            fill["num_reference_proposals"] = self.num_reference_boxes - 1
        out = replace(self, **fill) if fill else self
        if spec.architecture == "comet" and out.fusion in ("add", "mul") and out.spatial_channels != out.semantic_channels:
            raise ConfigError(
                f"spatial_channels ({out.spatial_channels}) must equal semantic_channels ({out.semantic_channels}) "
                f"for element-wise {out.fusion!r} fusion"
            )
        if spec.architecture == "comet" and out.spatial_channels % 4 != 0:
            raise ConfigError(f"spatial_channels: expected a multiple of 4 (four Inception branches), got {out.spatial_channels}")
        return out


class LinearBlock(nn.Module):
    """Flatten -> Linear -> BatchNorm1d -> activation (ATOM's ``LinearBlock``; the paper's FC block)."""

    def __init__(self, in_features: int, out_features: int, slope: float) -> None:
        super().__init__()
        self.linear = nn.Linear(in_features, out_features, bias=True)
        self.bn = nn.BatchNorm1d(out_features)
        self.act = relu_module(slope)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.bn(self.linear(x.flatten(1))))


def _is_tracing() -> bool:
    """True under ``torch.jit.trace`` / ``torch.export`` / ``torch.compile``, where data checks cannot run."""
    return torch.jit.is_tracing() or torch.compiler.is_compiling()


def _shape(x: Any) -> str:
    return str(tuple(x.shape)) if isinstance(x, Tensor) else type(x).__name__


def _support_window(boxes: Tensor, stride: int, height: int, width: int) -> tuple[int, int, int, int] | None:
    """Feature cells ``[y0, y1) x [x0, x1)`` outside which every box's PrRoIPool weights are zero.

    A bin over ``[xs, xe]`` (feature units) integrates the bilinear surface, which depends on sample
    ``w`` only where ``|t - w| < 1`` for some ``t`` in the bin; so cells ``floor(x1)`` to ``ceil(x2)``
    hold all the support (two spare cells each side absorb rounding). ``None`` when the window would
    be most of the map, where cropping gains nothing.
    """
    with torch.no_grad():
        lo = boxes[..., :2].reshape(-1, 2).amin(0) / stride
        hi = boxes[..., 2:].reshape(-1, 2).amax(0) / stride
        x_lo, y_lo, x_hi, y_hi = torch.cat([lo, hi]).tolist()
    x0, y0 = max(0, math.floor(x_lo) - 2), max(0, math.floor(y_lo) - 2)
    x1, y1 = min(width, math.ceil(x_hi) + 3), min(height, math.ceil(y_hi) + 3)
    if x1 <= x0 or y1 <= y0 or (x1 - x0) * (y1 - y0) > 0.6 * height * width:
        return None
    return y0, y1, x0, x1


def _modulate_pooled(pooled: Tensor, m: Tensor) -> Tensor:
    """``(B, N, C, h, w)`` pooled proposals times ``(B, R, C)`` modulation -> ``(B, R, N, C, h, w)``."""
    return pooled[:, None] * m[:, :, None, :, None, None]


class CometNet(nn.Module):
    """The COMET head (or one of its variants, or ATOM's IoU-Net), built from a :class:`NetworkConfig`.

    Methods (all pure functions of their tensor arguments):

    * :meth:`reference` -- ``ref_feats`` + ``ref_boxes (B, R, 4)`` -> modulation (opaque);
    * :meth:`test_features` -- ``test_feats`` -> features (opaque);
    * :meth:`predict` -- modulation, features, ``proposals (B, N, 4)`` -> ``iou (B, R, N)``,
      ``cle (B, R, N, 2)`` or ``None`` for variants without a CLE head;
    * :meth:`forward` -- the three composed (training).

    Boxes are xywh in crop pixels (the 288 crop the features came from). Modulation and features
    are a tensor for COMET variants and a ``(stride-8, stride-16)`` tuple for ``atom``; callers only
    hand them back to :meth:`predict`. BatchNorm needs more than one pooled box per batch in train
    mode; tracking runs the network in eval mode.
    """

    def __init__(self, config: NetworkConfig | None = None) -> None:
        super().__init__()
        cfg = (config if config is not None else NetworkConfig()).resolved()
        self.config = cfg
        bb = backbone_spec(cfg.backbone)
        self.in_channels = (bb.channels["block3"], bb.channels["block4"])
        self.strides = (bb.strides["block3"], bb.strides["block4"])
        self.is_atom = cfg.spec.architecture == "atom"
        slope = 0.0 if self.is_atom else float(cfg.leaky_relu_slope)
        self._slope = slope
        c3, c4 = self.in_channels
        C, P, T = cfg.fused_channels, cfg.reference_pool_size, cfg.test_pool_size
        assert C is not None and cfg.fc_channels is not None
        if self.is_atom:
            r3 = cfg.atom_reference_channels
            assert r3 is not None
            # Names follow ATOM's bb_regressor so its layout stays recognisable (docs/design.md §5.5).
            self.conv3_1r = ConvBNAct(c3, r3, 3, slope=0.0)
            self.fc3_1r = ConvBNAct(r3, C, P, padding=0, slope=0.0)
            self.conv4_1r = ConvBNAct(c4, C, 3, slope=0.0)
            self.fc34_3r = ConvBNAct(2 * C, C, 1, slope=0.0)
            self.fc34_4r = ConvBNAct(2 * C, C, 1, slope=0.0)
            self.conv3_1t = ConvBNAct(c3, C, 3, slope=0.0)
            self.conv3_2t = ConvBNAct(C, C, 3, slope=0.0)
            self.conv4_1t = ConvBNAct(c4, C, 3, slope=0.0)
            self.conv4_2t = ConvBNAct(C, C, 3, slope=0.0)
            self.fc3_rt = LinearBlock(C * T * T, cfg.fc_channels, 0.0)
            self.fc4_rt = LinearBlock(C * self.ATOM_TEST_POOL4 ** 2, cfg.fc_channels, 0.0)
            self.iou_predictor = nn.Linear(2 * cfg.fc_channels, 1, bias=True)
        else:
            bam_slope = 0.0 if cfg.bam_activation == "relu" else slope

            def stream() -> tuple[nn.Module, nn.Module]:
                msaf = MSAF(
                    c3, c4, cfg.spatial_channels, cfg.inception_reduce_channels, cfg.semantic_channels,
                    C, cfg.fusion, slope,
                )  # fmt: skip
                attn = (
                    BAM(C, cfg.bam_reduction, cfg.bam_dilation, cfg.bam_dilated_convs, bam_slope)
                    if cfg.use_attention
                    else nn.Identity()
                )
                return msaf, attn

            self.reference_msaf, self.reference_bam = stream()
            self.test_msaf, self.test_bam = stream()
            # "A convolutional layer with a 3x3 kernel converts the PrRoI output to target coefficients."
            self.reference_coeff = ConvBNAct(C, C, P, padding=0, slope=slope)
            self.fc = LinearBlock(C * T * T, cfg.fc_channels, slope)
            self.iou_head = nn.Linear(cfg.fc_channels, 1, bias=True)
            self.cle_head = nn.Linear(cfg.fc_channels, 2, bias=True) if cfg.has_cle_head else None
        if cfg.init == "kaiming_normal":
            self.reset_parameters()

    # Eval-mode speed-up of predict (see _pool); results are identical either way.
    crop_pooling: bool = True
    # ATOM's fixed second pooling level (docs/design.md §5.5): reference 1x1 and test 3x3 at stride 16.
    ATOM_REF_POOL4 = 1
    ATOM_TEST_POOL4 = 3

    # ------------------------------------------------------------------ init
    def reset_parameters(self) -> None:
        """He (Kaiming) normal init, fan_in, for every conv/deconv/linear weight; zero biases; BN 1 / 0.

        The gain uses the network's activation slope (ReLU gain sqrt(2) for ATOM). For transposed
        convolutions fan_in is computed the way PyTorch does for their weight layout, as ATOM does.
        """
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
                nn.init.kaiming_normal_(m.weight, a=self._slope, mode="fan_in", nonlinearity="leaky_relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    @property
    def has_cle_head(self) -> bool:
        return bool(self.config.has_cle_head)

    @property
    def variant(self) -> str:
        return self.config.variant

    # ------------------------------------------------------------------ input checks
    def _check_feats(self, feats: Any, name: str) -> tuple[Tensor, Tensor]:
        if not isinstance(feats, Mapping):
            raise ValueError(f"{name}: expected a dict with keys {list(FEATURE_KEYS)}, got {type(feats).__name__}")
        for key in FEATURE_KEYS:
            if key not in feats:
                raise ValueError(f"{name}: missing feature key {key!r}; expected keys {list(FEATURE_KEYS)}")
        b3, b4 = feats["block3"], feats["block4"]
        for key, x, ch in (("block3", b3, self.in_channels[0]), ("block4", b4, self.in_channels[1])):
            if not isinstance(x, Tensor) or x.dim() != 4 or not x.is_floating_point():
                raise ValueError(f"{name}[{key!r}]: expected a float tensor (B, C, H, W), got {_shape(x)}")
            if x.shape[1] != ch:
                raise ValueError(
                    f"{name}[{key!r}]: expected {ch} channels for backbone {self.config.backbone!r}, got {x.shape[1]}"
                )
        if b3.shape[0] != b4.shape[0]:
            raise ValueError(f"{name}: batch sizes differ: block3 {b3.shape[0]}, block4 {b4.shape[0]}")
        if b3.shape[0] < 1:
            raise ValueError(f"{name}: empty batch")
        if not self.is_atom:
            for axis in (2, 3):
                gap = 2 * b4.shape[axis] - b3.shape[axis]
                if gap not in (0, 1):
                    raise ValueError(
                        f"{name}: block4 {tuple(b4.shape[2:])} must be half the resolution of block3 "
                        f"{tuple(b3.shape[2:])} (strides 16 and 8 of the same crop)"
                    )
        return b3, b4

    def _check_boxes(self, boxes: Any, name: str, batch: int, like: Tensor) -> Tensor:
        if not isinstance(boxes, Tensor) or boxes.dim() != 3 or boxes.shape[-1] != 4:
            raise ValueError(f"{name}: expected a tensor (B, n, 4) of xywh boxes in crop pixels, got {_shape(boxes)}")
        if boxes.shape[0] != batch:
            raise ValueError(f"{name}: batch size {boxes.shape[0]} does not match the features' batch size {batch}")
        if boxes.shape[1] < 1:
            raise ValueError(f"{name}: empty box set (n = 0); expected at least one box per image")
        if boxes.device != like.device:
            raise ValueError(f"{name}: on device {boxes.device}, features on {like.device}")
        if not boxes.is_floating_point():
            raise ValueError(f"{name}: expected a floating-point tensor, got {boxes.dtype}")
        if not _is_tracing() and not bool(torch.isfinite(boxes.detach()).all()):
            raise ValueError(f"{name}: box coordinates must be finite (got NaN or inf)")
        return boxes.to(like.dtype)

    def _check_modulation(self, modulation: Any, batch: int) -> tuple[Tensor, ...]:
        C = self.config.fused_channels
        parts = tuple(modulation) if self.is_atom and isinstance(modulation, (tuple, list)) else (modulation,)
        if len(parts) != (2 if self.is_atom else 1):
            raise ValueError(f"modulation: expected the object returned by reference(), got {type(modulation).__name__}")
        for m in parts:
            if not isinstance(m, Tensor) or m.dim() != 3 or m.shape[-1] != C:
                raise ValueError(f"modulation: expected (B, R, {C}) as returned by reference(), got {_shape(m)}")
            if m.shape[0] != batch:
                raise ValueError(f"modulation: batch size {m.shape[0]} does not match the features' batch size {batch}")
        if self.is_atom and parts[0].shape != parts[1].shape:
            raise ValueError(f"modulation: level shapes differ: {_shape(parts[0])} vs {_shape(parts[1])}")
        return parts

    def _check_features(self, features: Any) -> tuple[Tensor, ...]:
        C = self.config.fused_channels
        parts = tuple(features) if self.is_atom and isinstance(features, (tuple, list)) else (features,)
        if len(parts) != (2 if self.is_atom else 1):
            raise ValueError(f"features: expected the object returned by test_features(), got {type(features).__name__}")
        for f in parts:
            if not isinstance(f, Tensor) or f.dim() != 4 or f.shape[1] != C:
                raise ValueError(f"features: expected (B, {C}, H, W) as returned by test_features(), got {_shape(f)}")
        if self.is_atom and parts[0].shape[0] != parts[1].shape[0]:
            raise ValueError("features: level batch sizes differ")
        return parts

    def _pool(self, fmap: Tensor, boxes: Tensor, size: int, stride: int) -> Tensor:
        """PrRoIPool ``boxes (B, n, 4)`` xyxy crop px on ``fmap``; ``(B, n, C, size, size)``.

        In eval mode (tracking) the map is first cropped to the window that holds every box's
        support, with the boxes shifted to match. The result and its gradients are exactly those of
        pooling the whole map (the excluded cells have zero weight), but refinement, which pools ten
        boxes around one small target five times per frame, gets several times cheaper on a CPU. The
        window depends on the box values, so it is skipped while tracing/exporting (the graph must
        stay valid for any boxes) and in training (boxes cover the whole map; a device sync per step).
        """
        if self.crop_pooling and not self.training and not _is_tracing():
            window = _support_window(boxes, stride, fmap.shape[-2], fmap.shape[-1])
            if window is not None:
                y0, y1, x0, x1 = window
                fmap = fmap[..., y0:y1, x0:x1]
                boxes = boxes - boxes.new_tensor([x0, y0, x0, y0]) * stride
        return prroi_pool2d_grouped(fmap, boxes, size, 1.0 / stride)

    # ------------------------------------------------------------------ the three stages
    def reference(self, ref_feats: Mapping[str, Tensor], ref_boxes: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        """Modulation from the reference crop: one coefficient vector per reference box.

        Args:
            ref_feats: backbone features of the reference crop, ``block3`` (B, C3, H, W) and ``block4``.
            ref_boxes: ``(B, R, 4)`` xywh in crop pixels; ``[G_t, P_t(1..R-1)]`` in training (extended
                modulation), ``G_0`` alone (R = 1) when tracking.

        Returns:
            ``(B, R, C)`` for COMET variants; ``(m3, m4)`` of that shape each for ``atom``.
        """
        b3, b4 = self._check_feats(ref_feats, "ref_feats")
        B = b3.shape[0]
        boxes = xywh_to_xyxy(self._check_boxes(ref_boxes, "ref_boxes", B, b3))
        R = boxes.shape[1]
        P = self.config.reference_pool_size
        s3, s4 = 1.0 / self.strides[0], 1.0 / self.strides[1]
        if self.is_atom:
            p3 = prroi_pool2d_grouped(self.conv3_1r(b3), boxes, P, s3).flatten(0, 1)
            p4 = prroi_pool2d_grouped(self.conv4_1r(b4), boxes, self.ATOM_REF_POOL4, s4).flatten(0, 1)
            joint = torch.cat([self.fc3_1r(p3), p4], dim=1)  # (B*R, 2C, 1, 1)
            return self.fc34_3r(joint).reshape(B, R, -1), self.fc34_4r(joint).reshape(B, R, -1)
        fmap = self.reference_bam(self.reference_msaf(b3, b4))
        pooled = prroi_pool2d_grouped(fmap, boxes, P, s3)  # (B, R, C, P, P)
        return self.reference_coeff(pooled.flatten(0, 1)).reshape(B, R, -1)

    def test_features(self, test_feats: Mapping[str, Tensor]) -> Tensor | tuple[Tensor, Tensor]:
        """Test-stream features, computed once per test crop (frame) and reused for every proposal.

        Returns the fused + attended stride-8 map ``(B, C, H3, W3)`` for COMET variants, or ATOM's
        ``(t3, t4)`` maps for ``atom``.
        """
        b3, b4 = self._check_feats(test_feats, "test_feats")
        if self.is_atom:
            return self.conv3_2t(self.conv3_1t(b3)), self.conv4_2t(self.conv4_1t(b4))
        return self.test_bam(self.test_msaf(b3, b4))

    def predict(
        self, modulation: Tensor | tuple[Tensor, Tensor], features: Tensor | tuple[Tensor, Tensor], proposals: Tensor
    ) -> tuple[Tensor, Tensor | None]:
        """IoU and CLE of every proposal under every reference group.

        Args:
            modulation: from :meth:`reference`, ``R`` groups per image.
            features: from :meth:`test_features`.
            proposals: ``(B, N, 4)`` xywh in test-crop pixels; gradients flow to them (refinement).

        Returns:
            ``iou (B, R, N)`` estimating ``2*IoU - 1`` and ``cle (B, R, N, 2)`` estimating the clamped
            normalised centre error, or ``None`` when the variant has no CLE head.
        """
        fparts = self._check_features(features)
        B = fparts[0].shape[0]
        mparts = self._check_modulation(modulation, B)
        boxes = xywh_to_xyxy(self._check_boxes(proposals, "proposals", B, fparts[0]))
        if proposals.requires_grad and torch.is_grad_enabled():
            for name, parts in (("features", fparts), ("modulation", mparts)):
                if any(t.is_inference() for t in parts):
                    raise ValueError(
                        f"{name}: computed under torch.inference_mode(), so no gradient can flow through it to "
                        f"the proposals; compute it under torch.no_grad() instead"
                    )
        R, N = mparts[0].shape[1], boxes.shape[1]
        T = self.config.test_pool_size
        if self.is_atom:
            p3 = self._pool(fparts[0], boxes, T, self.strides[0])
            p4 = self._pool(fparts[1], boxes, self.ATOM_TEST_POOL4, self.strides[1])
            h3 = self.fc3_rt(_modulate_pooled(p3, mparts[0]).reshape(B * R * N, -1))
            h4 = self.fc4_rt(_modulate_pooled(p4, mparts[1]).reshape(B * R * N, -1))
            iou = self.iou_predictor(torch.cat([h3, h4], dim=1))
            return iou.reshape(B, R, N), None
        pooled = self._pool(fparts[0], boxes, T, self.strides[0])  # (B, N, C, T, T)
        h = self.fc(_modulate_pooled(pooled, mparts[0]).reshape(B * R * N, -1))
        iou = self.iou_head(h).reshape(B, R, N)
        cle = self.cle_head(h).reshape(B, R, N, 2) if self.cle_head is not None else None
        return iou, cle

    def box_gradient_head(self, modulation: Tensor | tuple[Tensor, Tensor]) -> "BoxGradientHead":
        """The closed-form refinement predictor for one modulation (B = 1, R = 1, eval mode).

        Folds the modulation and BatchNorm into the FC weights once; see
        :mod:`comet_tracker.models.box_gradients`. Rebuild it after the weights change.
        """
        from .box_gradients import BoxGradientHead

        return BoxGradientHead(self, modulation)

    def predict_box_gradients(
        self,
        modulation: Tensor | tuple[Tensor, Tensor],
        features: Tensor | tuple[Tensor, Tensor],
        boxes: Tensor,
        cle_kind: str = "half_squared_norm",
    ) -> tuple[Tensor, Tensor | None, Tensor, Tensor | None]:
        """``predict`` plus both refinement gradients in closed form, for one image and R = 1 (eval mode).

        Args:
            modulation, features: from :meth:`reference` (one box) and :meth:`test_features` (one image).
            boxes: ``(N, 4)`` xywh in test-crop pixels.
            cle_kind: the CLE objective (``half_squared_norm``, ``l1`` or ``sum``, see
                :func:`comet_tracker.track.refine.cle_objective`).

        Returns:
            ``iou (N,)``, ``cle (N, 2)`` or ``None``, ``g_iou (N, 4) = d sum(iou) / d boxes`` and
            ``g_cle (N, 4) = d E_CLE / d boxes`` (``None`` without a CLE head) -- what autograd gives
            on :meth:`predict`, up to float rounding.
        """
        r = self.box_gradient_head(modulation)(features, boxes, cle_kind=cle_kind)  # type: ignore[arg-type]
        assert r.g_iou is not None
        return r.iou, r.cle, r.g_iou, r.g_cle

    def forward(
        self,
        ref_feats: Mapping[str, Tensor],
        test_feats: Mapping[str, Tensor],
        ref_boxes: Tensor,
        proposals: Tensor,
    ) -> tuple[Tensor, Tensor | None]:
        """``predict(reference(ref_feats, ref_boxes), test_features(test_feats), proposals)``."""
        return self.predict(self.reference(ref_feats, ref_boxes), self.test_features(test_feats), proposals)

    def extra_repr(self) -> str:
        c = self.config
        return f"variant={c.variant!r}, backbone={c.backbone!r}, C={c.fused_channels}, cle_head={c.has_cle_head}"


class PredictModule(nn.Module):
    """``net.predict`` as a module with tensor-only outputs, for ``torch.jit.trace`` / ``torch.export`` / ONNX.

    ``forward(modulation, features, proposals)`` returns ``(iou, cle)``, or ``(iou,)`` for variants
    without a CLE head (exporters cannot return ``None``).
    """

    def __init__(self, net: CometNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, modulation: Any, features: Any, proposals: Tensor) -> tuple[Tensor, ...]:
        iou, cle = self.net.predict(modulation, features, proposals)
        return (iou,) if cle is None else (iou, cle)


def build_network(variant: str = "comet", backbone: str = "efficientnet_lite0", **overrides: Any) -> CometNet:
    """The head of ``variant`` for ``backbone``'s feature channels (public contract).

    ``overrides`` are :class:`NetworkConfig` fields (e.g. ``fused_channels=192``); an unknown key or
    a value of the wrong type raises :class:`~comet_tracker.config.ConfigError` (a ``ValueError``)
    naming it. The backbone itself is not built here.
    """
    if variant not in VARIANTS:
        raise ConfigError(f"variant: unknown {variant!r}; expected one of {', '.join(VARIANTS)}")
    cfg = NetworkConfig(variant=variant, backbone=backbone)  # type: ignore[arg-type]
    if overrides:
        cfg = replace(cfg, **overrides)
    return CometNet(cfg)


def count_parameters(module: nn.Module, trainable: bool | None = None) -> int:
    """Number of parameters of ``module``; ``trainable`` True/False counts only those with/without grad."""
    return sum(
        p.numel() for p in module.parameters() if trainable is None or bool(p.requires_grad) == trainable
    )

