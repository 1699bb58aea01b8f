"""The COMET two-stream network, its variants and the ATOM baseline (models/comet_net.py, msaf.py, bam.py)."""
from __future__ import annotations

import copy
import io
import math
import warnings

import pytest
import torch
from torch import nn

from comet_tracker.config import ConfigError, from_dict, to_dict
from comet_tracker.models import VARIANTS, CometNet, NetworkConfig, PredictModule, build_network
from comet_tracker.models.bam import BAM
from comet_tracker.models.msaf import MSAF, BoxAverage3x3
from comet_tracker.ops import prroi_pool2d_grouped

CHANNELS = {"resnet50": (512, 1024), "efficientnet_lite0": (40, 112)}
CROP = 288


def feats(backbone: str, batch: int, size: int = CROP, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    c3, c4 = CHANNELS[backbone]
    return {
        "block3": torch.randn(batch, c3, size // 8, size // 8, generator=g),
        "block4": torch.randn(batch, c4, size // 16, size // 16, generator=g),
    }


def boxes_around(batch: int, n: int, centre=(140.0, 150.0), size=(58.0, 50.0), jitter=8.0, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base = torch.tensor([centre[0] - size[0] / 2, centre[1] - size[1] / 2, size[0], size[1]])
    noise = torch.randn(batch, n, 4, generator=g) * jitter
    noise[..., 2:] = noise[..., 2:].clamp(-20, 20)
    return base + noise


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def seeded_net(variant: str) -> CometNet:
    """``variant`` on EfficientNet-Lite0 channels, initialised from seed 0, in eval mode."""
    torch.manual_seed(0)
    return build_network(variant, "efficientnet_lite0").eval()


def reference_and_test(net: CometNet, ref_seed: int, test_seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The modulation vector of one reference box and the test features of one frame, for ``predict``."""
    with torch.no_grad():
        m = net.reference(feats("efficientnet_lite0", 1, seed=ref_seed), boxes_around(1, 1))
        f = net.test_features(feats("efficientnet_lite0", 1, seed=test_seed))
    return m, f


@pytest.fixture(scope="module")
def lite_comet() -> CometNet:
    return seeded_net("comet")


# --------------------------------------------------------------------------------------------------
# shapes
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("backbone", list(CHANNELS))
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_shapes_every_variant_and_backbone(variant: str, backbone: str) -> None:
    torch.manual_seed(0)
    net = build_network(variant, backbone)
    B, R, N = 2, 8, 16
    ref, test = feats(backbone, B, seed=1), feats(backbone, B, seed=2)
    with torch.no_grad():
        iou, cle = net(ref, test, boxes_around(B, R, jitter=3), boxes_around(B, N))  # train-mode BatchNorm
    assert iou.shape == (B, R, N)
    assert torch.isfinite(iou).all()
    if VARIANTS[variant].has_cle_head:
        assert cle is not None and cle.shape == (B, R, N, 2) and torch.isfinite(cle).all()
    else:
        assert cle is None
    net.eval()
    with torch.no_grad():
        f = net.test_features(test)
    C = net.config.fused_channels
    if variant == "atom":
        assert f[0].shape == (B, C, 36, 36) and f[1].shape == (B, C, 18, 18)
    else:
        assert f.shape == (B, C, 36, 36)


def test_variant_definitions() -> None:
    cfg = {v: build_network(v, "efficientnet_lite0").config for v in VARIANTS}
    assert cfg["comet"].has_cle_head and cfg["comet"].use_attention and cfg["comet"].fusion == "add"
    assert cfg["comet"].num_reference_proposals == 7 and cfg["comet"].num_reference_boxes == 8
    assert not cfg["A1"].has_cle_head and cfg["A1"].num_reference_proposals == 7
    assert not cfg["A2"].has_cle_head and cfg["A2"].num_reference_proposals == 0 and cfg["A2"].num_reference_boxes == 1
    assert not cfg["A3"].use_attention and cfg["A3"].num_reference_proposals == 0
    assert cfg["A4"].fusion == "mul" and cfg["A5"].fusion == "concat"
    assert cfg["atom"].fusion is None and not cfg["atom"].has_cle_head
    # A3 has no BAM modules at all, comet has one per stream.
    n_bam = lambda net: sum(isinstance(m, BAM) for m in net.modules())  # noqa: E731
    assert n_bam(build_network("A3", "efficientnet_lite0")) == 0
    assert n_bam(build_network("comet", "efficientnet_lite0")) == 2
    # The paper widths on ResNet-50, the documented lighter ones on Lite0.
    r50 = cfg_r50 = build_network("comet", "resnet50").config
    assert (r50.spatial_channels, r50.semantic_channels, r50.fused_channels, r50.fc_channels) == (512, 512, 256, 256)
    assert cfg_r50.inception_reduce_channels == 96
    lite = cfg["comet"]
    assert lite.fused_channels == 128 and lite.spatial_channels == 128


def test_streams_do_not_share_weights(lite_comet: CometNet) -> None:
    ref = dict(lite_comet.reference_msaf.named_parameters())
    test = dict(lite_comet.test_msaf.named_parameters())
    assert ref.keys() == test.keys()
    assert all(ref[k].data_ptr() != test[k].data_ptr() for k in ref)


# --------------------------------------------------------------------------------------------------
# the extended modulation and the pooling order
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["comet", "atom"])
def test_group_r_equals_single_reference_prediction(variant: str) -> None:
    net = seeded_net(variant)
    B, R, N = 2, 8, 16
    ref, test = feats("efficientnet_lite0", B, seed=3), feats("efficientnet_lite0", B, seed=4)
    ref_boxes, props = boxes_around(B, R, jitter=6, seed=5), boxes_around(B, N, seed=6)
    with torch.no_grad():
        iou, cle = net(ref, test, ref_boxes, props)
        for r in range(R):
            iou_r, cle_r = net(ref, test, ref_boxes[:, r : r + 1], props)
            torch.testing.assert_close(iou[:, r : r + 1], iou_r, atol=1e-5, rtol=1e-5)
            if cle is not None:
                torch.testing.assert_close(cle[:, r : r + 1], cle_r, atol=1e-5, rtol=1e-5)
    # Different reference boxes really give different groups (the modulation is used).
    assert (iou[:, 0] - iou[:, 1]).abs().max() > 1e-4


def test_pool_then_modulate_equals_modulate_then_pool(lite_comet: CometNet) -> None:
    # float64, so the identity is checked rather than float32 summation-order noise in the FC.
    net = copy.deepcopy(lite_comet).double()
    B, R, N = 2, 8, 16
    ref = {k: v.double() for k, v in feats("efficientnet_lite0", B, seed=7).items()}
    test = {k: v.double() for k, v in feats("efficientnet_lite0", B, seed=8).items()}
    props = boxes_around(B, N, seed=9).double()
    with torch.no_grad():
        m = net.reference(ref, boxes_around(B, R, jitter=6, seed=10).double())
        f = net.test_features(test)
        iou, cle = net.predict(m, f, props)
        xyxy = torch.cat([props[..., :2], props[..., :2] + props[..., 2:]], dim=-1)
        T = net.config.test_pool_size
        for r in range(R):
            modulated = f * m[:, r, :, None, None]  # modulate the whole map, then pool
            pooled = prroi_pool2d_grouped(modulated, xyxy, T, 1 / 8)  # (B, N, C, T, T)
            h = net.fc(pooled.reshape(B * N, -1))
            torch.testing.assert_close(net.iou_head(h).reshape(B, N), iou[:, r], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(net.cle_head(h).reshape(B, N, 2), cle[:, r], atol=1e-5, rtol=1e-5)


def test_cropped_pooling_is_exact(lite_comet: CometNet) -> None:
    """Eval-mode pooling on the boxes' support window equals whole-map pooling, values and gradients."""
    net = lite_comet
    m, f = reference_and_test(net, ref_seed=12, test_seed=11)
    # One box hanging over the crop's top-left corner, the rest around a small target.
    props = torch.cat([boxes_around(1, 9, centre=(70.0, 90.0), size=(30.0, 24.0), seed=13),
                       torch.tensor([[[-12.0, -9.0, 30.0, 26.0]]])], dim=1)  # fmt: skip
    outs = []
    for crop in (True, False):
        net.crop_pooling = crop
        p = props.clone().requires_grad_(True)
        iou, cle = net.predict(m, f, p)
        (g_iou,) = torch.autograd.grad(iou.sum(), p, retain_graph=True)
        (g_cle,) = torch.autograd.grad((cle**2).sum(), p)
        outs.append((iou.detach(), cle.detach(), g_iou, g_cle))
    net.crop_pooling = True
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


# --------------------------------------------------------------------------------------------------
# gradients and trainable parameters
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["comet", "A3", "atom"])
def test_gradients_wrt_proposals_finite_and_nonzero(variant: str) -> None:
    net = seeded_net(variant)
    m, f = reference_and_test(net, ref_seed=14, test_seed=15)
    p = boxes_around(1, 10, seed=16).requires_grad_(True)
    iou, cle = net.predict(m, f, p)
    (g,) = torch.autograd.grad(iou.sum(), p, retain_graph=cle is not None)
    assert torch.isfinite(g).all()
    assert (g.abs().sum(-1) > 0).all(), "every box must get a non-zero IoU gradient"
    if cle is not None:
        (gc,) = torch.autograd.grad(0.5 * (cle**2).sum(), p)
        assert torch.isfinite(gc).all() and (gc.abs().sum(-1) > 0).all()
    # Refinement asks for box gradients only: no parameter gradient is accumulated.
    assert all(q.grad is None for q in net.parameters())


def test_only_the_head_is_trainable_with_a_real_backbone() -> None:
    from comet_tracker.models import build_backbone

    try:
        backbone = build_backbone("efficientnet_lite0")
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    torch.manual_seed(0)
    net = build_network("comet", "efficientnet_lite0")
    images = torch.rand(4, 3, CROP, CROP, generator=torch.Generator().manual_seed(0))
    backbone.train()  # a parent's train() must not unfreeze it
    out = backbone(images)
    ref = {k: v[:2] for k, v in out.items()}
    test = {k: v[2:] for k, v in out.items()}
    iou, cle = net(ref, test, boxes_around(2, 8, jitter=3), boxes_around(2, 16))
    (iou.square().mean() + cle.square().mean()).backward()
    assert all(not q.requires_grad and q.grad is None for q in backbone.parameters())
    assert all(q.requires_grad for q in net.parameters())
    assert all(q.grad is not None and torch.isfinite(q.grad).all() for q in net.parameters())
    trainable = {id(q) for q in list(backbone.parameters()) + list(net.parameters()) if q.requires_grad}
    assert trainable == {id(q) for q in net.parameters()}


# --------------------------------------------------------------------------------------------------
# training signal: the network can fit a fixed pair
# --------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_overfits_one_fixed_pair() -> None:
    torch.manual_seed(0)
    # Narrow widths and a small crop keep the 200 steps at a few seconds; the code path is the full
    # COMET network (MSAF, BAM, extended modulation, both heads, train-mode BatchNorm).
    narrow = dict(spatial_channels=32, inception_reduce_channels=8, semantic_channels=32, fused_channels=32, fc_channels=64)
    net = build_network("comet", "efficientnet_lite0", **narrow)
    B, R, N, size = 2, 2, 8, 64
    ref, test = feats("efficientnet_lite0", B, size=size, seed=20), feats("efficientnet_lite0", B, size=size, seed=21)
    ref_boxes = boxes_around(B, R, centre=(32.0, 32.0), size=(24.0, 22.0), jitter=2, seed=22)
    props = boxes_around(B, N, centre=(32.0, 32.0), size=(24.0, 22.0), jitter=5, seed=23)
    g = torch.Generator().manual_seed(24)
    iou_t = torch.rand(B, N, generator=g) * 2 - 1
    cle_t = torch.rand(B, N, 2, generator=g) * 2 - 1
    from comet_tracker.train.loss import comet_loss

    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(200):
        iou, cle = net(ref, test, ref_boxes, props)
        loss, _ = comet_loss(iou, cle, iou_t, cle_t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert math.isfinite(losses[-1])
    assert losses[-1] < 0.1 * losses[0], f"loss {losses[0]:.4f} -> {losses[-1]:.4f}"


# --------------------------------------------------------------------------------------------------
# export
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ["comet", "A1", "atom"])
def test_trace_predict_matches_eager(variant: str) -> None:
    net = seeded_net(variant)
    m, f = reference_and_test(net, ref_seed=30, test_seed=31)
    module = PredictModule(net).eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit deprecation notices
        traced = torch.jit.trace(module, (m, f, boxes_around(1, 10, seed=32)))
    # Boxes far from the traced ones: the graph must not have baked in a pooling window.
    other = boxes_around(1, 10, centre=(60.0, 230.0), size=(40.0, 36.0), seed=33)
    with torch.no_grad():
        want = module(m, f, other)
        got = traced(m, f, other)
    assert len(want) == len(got) == (2 if VARIANTS[variant].has_cle_head else 1)
    for a, b in zip(want, got):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


def test_torch_export_predict(lite_comet: CometNet) -> None:
    net = lite_comet
    m, f = reference_and_test(net, ref_seed=34, test_seed=35)
    module = PredictModule(net).eval()
    props = boxes_around(1, 10, seed=36)
    exported = torch.export.export(module, (m, f, props))
    other = boxes_around(1, 10, centre=(220.0, 60.0), seed=37)
    with torch.no_grad():
        for a, b in zip(module(m, f, other), exported.module()(m, f, other)):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


# --------------------------------------------------------------------------------------------------
# initialisation and building blocks
# --------------------------------------------------------------------------------------------------
def test_kaiming_init_zero_bias_and_unit_batchnorm() -> None:
    torch.manual_seed(0)
    net = build_network("comet", "resnet50")
    conv = net.test_msaf.semantic.conv[0]  # 1024 -> 512, 3x3: fan_in 9216
    assert conv.bias.abs().max() == 0
    expected = math.sqrt(2.0 / (1 + 0.01**2) / (1024 * 9))
    assert conv.weight.std().item() == pytest.approx(expected, rel=0.02)
    for mod in net.modules():
        if isinstance(mod, (nn.BatchNorm1d, nn.BatchNorm2d)):
            assert torch.all(mod.weight == 1) and torch.all(mod.bias == 0)
        if isinstance(mod, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)) and mod.bias is not None:
            assert torch.all(mod.bias == 0)


def test_msaf_deconvolution_doubles_resolution_and_fusions() -> None:
    for fusion in ("add", "mul", "concat"):
        msaf = MSAF(40, 112, 64, 16, 64, 32, fusion=fusion).eval()
        out = msaf(torch.randn(1, 40, 36, 36), torch.randn(1, 112, 18, 18))
        assert out.shape == (1, 32, 36, 36)
    deconv = msaf.semantic.deconv
    assert (deconv.kernel_size, deconv.stride, deconv.padding, deconv.output_padding, deconv.dilation) == (
        (3, 3), (2, 2), (1, 1), (1, 1), (1, 1))  # fmt: skip
    # Odd block3 size (crop not a multiple of 16): the extra deconvolved row/column is dropped.
    out = msaf(torch.randn(1, 40, 35, 35), torch.randn(1, 112, 18, 18))
    assert out.shape == (1, 32, 35, 35)
    with pytest.raises(ValueError, match="semantic_channels"):
        MSAF(40, 112, 64, 16, 32, 32, fusion="add")


def test_box_average_equals_avg_pool_without_padding() -> None:
    x = torch.randn(2, 5, 9, 7)
    want = nn.functional.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
    torch.testing.assert_close(BoxAverage3x3()(x), want, atol=1e-6, rtol=1e-6)


def test_bam_identity_shortcut_and_gates() -> None:
    torch.manual_seed(0)
    bam = BAM(32, reduction=16, dilation=4).eval()
    x = torch.randn(2, 32, 12, 12)
    a = bam.attention(x)
    assert a.shape == x.shape and (a > 0).all() and (a < 1).all()
    torch.testing.assert_close(bam(x), x + x * a)
    # The channel gate is constant over space, the spatial gate over channels.
    assert bam.channel(x).shape == (2, 32, 1, 1) and bam.spatial(x).shape == (2, 1, 12, 12)
    dil = [m for m in bam.spatial.modules() if isinstance(m, nn.Conv2d) and m.dilation == (4, 4)]
    assert len(dil) == 2


# --------------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------------
def test_config_round_trip_and_overrides() -> None:
    net = build_network("A5", "efficientnet_lite0", fused_channels=96, fc_channels=128, leaky_relu_slope=0.1)
    c = net.config
    assert (c.fused_channels, c.fc_channels, c.leaky_relu_slope, c.fusion) == (96, 128, 0.1, "concat")
    again = from_dict(NetworkConfig, to_dict(c))
    assert again == c and again.resolved() == c
    # A TOML-style partial config resolves to the same network as build_network.
    assert CometNet(from_dict(NetworkConfig, {"variant": "A2"})).config == build_network("A2").config


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="fused_chanels"):
        build_network("comet", "efficientnet_lite0", fused_chanels=64)
    with pytest.raises(ValueError, match="variant"):
        build_network("A9")
    with pytest.raises(ValueError, match="backbone"):
        build_network("comet", "resnet18")
    with pytest.raises(ConfigError, match="has_cle_head"):
        build_network("A1", has_cle_head=True)
    with pytest.raises(ConfigError, match="num_reference_proposals"):
        build_network("A2", num_reference_proposals=7)
    with pytest.raises(ConfigError, match="num_reference_proposals"):
        build_network("comet", num_reference_proposals=0)
    with pytest.raises(ConfigError, match="fusion"):
        build_network("comet", fusion="mul")
    with pytest.raises(ConfigError, match="spatial_channels"):
        build_network("atom", spatial_channels=64)
    with pytest.raises(ConfigError, match="spatial_channels"):
        build_network("comet", spatial_channels=64, semantic_channels=128)
    with pytest.raises(ConfigError, match="leaky_relu_slope"):
        build_network("comet", leaky_relu_slope=-0.1)
    assert build_network("comet", num_reference_proposals=3).config.num_reference_proposals == 3


# --------------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------------
def test_bad_inputs_name_the_argument(lite_comet: CometNet) -> None:
    net = lite_comet
    good = feats("efficientnet_lite0", 2, seed=40)
    with torch.no_grad():
        m = net.reference(good, boxes_around(2, 1))
        f = net.test_features(good)
    props = boxes_around(2, 4)
    with pytest.raises(ValueError, match="ref_feats.*block4"):
        net.reference({"block3": good["block3"]}, boxes_around(2, 1))
    with pytest.raises(ValueError, match="test_feats.*block3.*40 channels"):
        net.test_features({"block3": torch.randn(2, 41, 36, 36), "block4": good["block4"]})
    with pytest.raises(ValueError, match="test_feats.*batch"):
        net.test_features({"block3": good["block3"], "block4": good["block4"][:1]})
    with pytest.raises(ValueError, match="test_feats.*half the resolution"):
        net.test_features({"block3": good["block3"], "block4": torch.randn(2, 112, 10, 10)})
    with pytest.raises(ValueError, match="ref_boxes.*batch size"):
        net.reference(good, boxes_around(3, 1))
    with pytest.raises(ValueError, match="ref_boxes.*\\(B, n, 4\\)"):
        net.reference(good, torch.zeros(2, 1, 3))
    with pytest.raises(ValueError, match="proposals.*empty"):
        net.predict(m, f, torch.zeros(2, 0, 4))
    with pytest.raises(ValueError, match="proposals.*\\(B, n, 4\\)"):
        net.predict(m, f, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="proposals.*batch size"):
        net.predict(m, f, boxes_around(1, 4))
    with pytest.raises(ValueError, match="modulation.*batch size"):
        net.predict(m[:1], f, props)
    with pytest.raises(ValueError, match="modulation"):
        net.predict(m[..., :5], f, props)
    with pytest.raises(ValueError, match="features"):
        net.predict(m, f[:, :5], props)
    bad = props.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="proposals.*finite"):
        net.predict(m, f, bad)
    with torch.inference_mode():
        f_inf = net.test_features(good)
    with pytest.raises(ValueError, match="features.*inference_mode.*no_grad"):
        net.predict(m, f_inf, props.clone().requires_grad_(True))
    with torch.no_grad():
        net.predict(m, f_inf, props)  # without box gradients inference tensors are fine
    # float64 proposals (e.g. from NumPy) are accepted and give the same result as float32 ones
    with torch.no_grad():
        torch.testing.assert_close(net.predict(m, f, props.double())[0], net.predict(m, f, props)[0])


def test_models_subcommand_lists_every_variant_and_backbone() -> None:
    from comet_tracker.models.summary import print_summary

    buf = io.StringIO()
    print_summary(load_weights=False, stream=buf)
    text = buf.getvalue()
    for variant in VARIANTS:
        assert f" {variant} " in text
    assert "resnet50" in text and "efficientnet_lite0" in text
    assert "512x36x36" in text and "1024x18x18" in text and "40x36x36" in text and "112x18x18" in text
    # trainable head parameters equal what build_network reports
    n = sum(p.numel() for p in build_network("comet", "efficientnet_lite0").parameters())
    assert f"{n:,}" in text
