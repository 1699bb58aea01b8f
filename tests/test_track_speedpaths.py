"""The tracker's fast paths compute what the reference paths compute.

* closed-form box gradients (``models/box_gradients``) == ``torch.autograd`` on ``CometNet.predict``;
* Algorithm 2 with them gives the refined box of the autograd path;
* the ONNX Runtime test stream == eager ``test_features``;
* the classifier's matrix form of the Fourier upsampling == ``fourier_upsample`` + roll;
* the overlapped pipeline (worker thread) gives bit-identical boxes to the sequential one;
* ``comet-tracker bench`` runs and prints its table.
"""
from __future__ import annotations

import contextlib
import io
import re
import sys

import cv2
import numpy as np
import pytest
import torch

from comet_tracker.models.comet_net import build_network
from comet_tracker.track.refine import cle_objective, jitter_boxes, refine_boxes

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FEATS = {"block3": (40, 36, 36), "block4": (112, 18, 18)}  # EfficientNet-Lite0 maps of a 288 crop


def random_net(variant: str, dtype=torch.float32, seed: int = 0):
    """A head in eval mode with random weights *and* random BatchNorm statistics (so folding them matters)."""
    torch.manual_seed(seed)
    net = build_network(variant, "efficientnet_lite0").eval()
    g = torch.Generator().manual_seed(seed + 1)
    for m in net.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
            n = m.num_features
            m.running_mean.copy_(0.5 * torch.randn(n, generator=g))
            m.running_var.copy_(0.5 + 1.5 * torch.rand(n, generator=g))
            m.weight.data.copy_(0.5 + torch.rand(n, generator=g))
            m.bias.data.copy_(0.3 * torch.randn(n, generator=g))
    return net.to(dtype)


def features(dtype=torch.float32, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.rand(1, *s, generator=g).to(dtype) * 2.0 for k, s in FEATS.items()}


def probe_boxes(dtype=torch.float32) -> torch.Tensor:
    """Ordinary boxes plus boxes that leave the 288 crop, lie outside it, or are degenerate."""
    g = torch.Generator().manual_seed(3)
    b = torch.tensor([[120.0, 110.0, 50.0, 40.0]]).repeat(12, 1) + 15 * torch.randn(12, 4, generator=g)
    b[1] = torch.tensor([-20.0, -30.0, 40.0, 50.0])  # top-left outside the map
    b[2] = torch.tensor([270.0, 250.0, 60.0, 70.0])  # bottom-right outside
    b[3] = torch.tensor([400.0, 390.0, 10.0, 12.0])  # entirely outside
    b[4] = torch.tensor([100.0, 100.0, -5.0, 3.0])  # negative width: empty bins
    b[5] = torch.tensor([140.0, 60.0, 3.0, 2.5])  # tiny
    return b.to(dtype)


def autograd_reference(net, mod, feats, boxes, kind):
    x = boxes.clone().requires_grad_(True)
    iou, cle = net.predict(mod, feats, x[None])
    iou = iou[0, 0]
    (g_iou,) = torch.autograd.grad(iou.sum(), x, retain_graph=cle is not None)
    g_cle = None
    if cle is not None:
        cle = cle[0, 0]
        (g_cle,) = torch.autograd.grad(cle_objective(cle, kind), x)
        cle = cle.detach()
    return iou.detach(), cle, g_iou, g_cle


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-30))


@pytest.mark.parametrize("variant", ["comet", "A1", "atom"])
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 2e-5)])
@pytest.mark.parametrize("crop_pooling", [True, False])
def test_closed_form_box_gradients_equal_autograd(variant, dtype, tol, crop_pooling):
    net = random_net(variant, dtype)
    net.crop_pooling = crop_pooling  # the reference with and without its windowed pooling
    tf = features(dtype)
    with torch.no_grad():
        mod = net.reference(tf, torch.tensor([[[115.0, 105.0, 48.0, 44.0]]], dtype=dtype))
        feats = net.test_features(tf)
    boxes = probe_boxes(dtype)
    head = net.box_gradient_head(mod)
    kinds = ["half_squared_norm", "l1", "sum"] if net.has_cle_head else ["half_squared_norm"]
    for kind in kinds:
        iou, cle, g_iou, g_cle = autograd_reference(net, mod, feats, boxes, kind)
        r = head(feats, boxes, cle_kind=kind)
        assert rel(r.iou, iou) < tol
        assert rel(r.g_iou, g_iou) < tol, kind
        assert float(g_iou.abs().max()) > 0  # the boxes do get a gradient
        if net.has_cle_head:
            assert rel(r.cle, cle) < tol and rel(r.g_cle, g_cle) < tol, kind
        else:
            assert r.cle is None and r.g_cle is None
        # boxes without support (entirely outside, empty bins) get exactly zero, as in autograd
        assert torch.equal(r.g_iou[3], torch.zeros(4, dtype=dtype)) and torch.equal(g_iou[3], torch.zeros(4, dtype=dtype))


def test_numpy_and_torch_forms_of_the_pooling_weights_agree(monkeypatch):
    """CPU tensors take the NumPy form of the weight construction; other devices the torch form."""
    from comet_tracker.models import box_gradients as bg

    net = random_net("comet")
    tf = features()
    with torch.no_grad():
        mod = net.reference(tf, torch.tensor([[[115.0, 105.0, 48.0, 44.0]]]))
        feats = net.test_features(tf)
    boxes = probe_boxes()
    fast = net.box_gradient_head(mod)(feats, boxes)
    monkeypatch.setattr(bg, "_NUMPY_DTYPES", {})  # as on a GPU: the torch form
    ref = net.box_gradient_head(mod)(feats, boxes)
    for a, b in zip(fast, ref):
        assert torch.equal(a, b)


def test_predict_box_gradients_method_and_partial_requests():
    net = random_net("comet")
    tf = features()
    with torch.no_grad():
        mod = net.reference(tf, torch.tensor([[[115.0, 105.0, 48.0, 44.0]]]))
        feats = net.test_features(tf)
    boxes = probe_boxes()[:6]
    iou, cle, g_iou, g_cle = net.predict_box_gradients(mod, feats, boxes, cle_kind="l1")
    assert iou.shape == (6,) and cle.shape == (6, 2) and g_iou.shape == (6, 4) and g_cle.shape == (6, 4)
    bound = net.box_gradient_head(mod).bind(feats)
    only_cle = bound.value_and_box_grad(boxes, cle_kind="l1", iou_grad=False)
    only_iou = bound.value_and_box_grad(boxes, cle_grad=False)
    assert only_cle.g_iou is None and torch.allclose(only_cle.g_cle, g_cle, rtol=1e-5, atol=1e-7)
    assert only_iou.g_cle is None and torch.allclose(only_iou.g_iou, g_iou, rtol=1e-5, atol=1e-7)
    values = bound(boxes)
    assert torch.allclose(values[0], iou) and torch.allclose(values[1], cle)


def test_closed_form_refuses_what_it_does_not_cover():
    net = random_net("comet")
    tf = features()
    with torch.no_grad():
        mod2 = net.reference(tf, torch.tensor([[[115.0, 105.0, 48.0, 44.0], [100.0, 90.0, 40.0, 40.0]]]))
        feats = net.test_features(tf)
    with pytest.raises(ValueError, match="R = 1"):
        net.box_gradient_head(mod2)
    mod = mod2[:, :1]
    with pytest.raises(ValueError, match="B = 1"):
        net.box_gradient_head(mod).bind(torch.cat([feats, feats]))
    with pytest.raises(ValueError, match="finite"):
        net.box_gradient_head(mod).bind(feats).value_and_box_grad(torch.tensor([[1.0, float("nan"), 3.0, 4.0]]))
    net.train()
    with pytest.raises(ValueError, match="eval mode"):
        net.box_gradient_head(mod)


@pytest.mark.parametrize("variant,kind,decay", [("comet", "half_squared_norm", 1.0), ("comet", "l1", 0.8), ("A1", "half_squared_norm", 1.0)])
@pytest.mark.parametrize("dtype,atol", [(torch.float64, 1e-8), (torch.float32, 2e-3)])
def test_refinement_with_closed_form_gives_the_reference_box(variant, kind, decay, dtype, atol):
    net = random_net(variant, dtype)
    with torch.no_grad():  # output layers scaled so that five steps move the boxes by pixels, as a trained head does
        for h in (net.iou_head, net.cle_head):
            if h is not None:
                h.weight.mul_(0.05)
    tf = features(dtype, seed=5)
    with torch.no_grad():
        mod = net.reference(tf, torch.tensor([[[120.0, 112.0, 46.0, 40.0]]], dtype=dtype))
        feats = net.test_features(tf)
    boxes = jitter_boxes(torch.tensor([121.0, 110.0, 44.0, 42.0], dtype=dtype), 9, 0.1, 0.5, torch.Generator().manual_seed(0))

    def predict(b):
        iou, cle = net.predict(mod, feats, b[None])
        return iou[0, 0], (cle[0, 0] if cle is not None else None)

    kw = dict(iterations=5, step_length=1.0, step_decay=decay, cle_step=1.0, cle_kind=kind, top_k=3)
    ref = refine_boxes(predict, boxes, **kw)
    fast = refine_boxes(net.box_gradient_head(mod).bind(feats), boxes, **kw)
    assert ref.box is not None and fast.box is not None
    moved = float((ref.boxes - boxes).abs().max())
    assert 0.5 < moved < 100  # the refinement really moved the boxes
    assert torch.allclose(fast.boxes, ref.boxes, atol=atol, rtol=0)
    assert torch.allclose(fast.box, ref.box, atol=atol, rtol=0)
    assert torch.equal(fast.keep, ref.keep)
    assert abs(fast.score - ref.score) < 1e-4


def test_refine_prefers_value_and_box_grad_and_can_be_told_not_to():
    calls = {"vag": 0, "fwd": 0}
    target = torch.tensor([10.0, 12.0, 6.0, 5.0])

    class Quadratic:
        """iou = -|b - t|^2 / 100 with its exact gradient, offered both ways."""

        def __call__(self, b):
            calls["fwd"] += 1
            return -((b - target) ** 2).sum(1) / 100.0, None

        def value_and_box_grad(self, b, *, cle_kind, iou_grad, cle_grad):
            calls["vag"] += 1
            return -((b - target) ** 2).sum(1) / 100.0, None, -2.0 * (b - target) / 100.0, None

    boxes = target[None].repeat(4, 1) + torch.tensor([[1.0, -1.0, 0.5, 0.5], [2.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 0.0], [-1.0, 2.0, 1.0, -0.5]])
    a = refine_boxes(Quadratic(), boxes, iterations=3, top_k=2)
    assert calls == {"vag": 3, "fwd": 0}
    b = refine_boxes(Quadratic(), boxes, iterations=3, top_k=2, closed_form=False)
    assert calls["fwd"] == 3
    assert torch.allclose(a.boxes, b.boxes, atol=1e-6)


def test_onnx_test_stream_matches_eager_torch(tmp_path):
    pytest.importorskip("onnxruntime")
    from comet_tracker.models.head_runtime import TestFeatureRunner

    for variant in ("comet", "atom"):
        net = random_net(variant)
        runner = TestFeatureRunner(net, backend="onnx", cache_dir=tmp_path)
        assert runner.prepare((36, 36), (18, 18)) == "onnx"
        tf = features(seed=7)
        got = runner(tf)
        with torch.no_grad():
            want = net.test_features(tf)
        got = got if isinstance(got, tuple) else (got,)
        want = want if isinstance(want, tuple) else (want,)
        for g, w in zip(got, want):
            assert g.shape == w.shape
            assert float((g - w).abs().max()) <= 1e-5 * max(1.0, float(w.abs().max()))
    # a second runner reads the cached export
    assert any(p.suffix == ".onnx" for p in tmp_path.iterdir())
    assert TestFeatureRunner(random_net("comet"), backend="torch").backend == "torch"
    with pytest.raises(ValueError, match="backend"):
        TestFeatureRunner(random_net("comet"), backend="tensorrt")


def test_matrix_fourier_upsampling_equals_fft_and_roll():
    from comet_tracker.track.classifier import fourier_upsample, fourier_upsample_matrix

    g = torch.Generator().manual_seed(0)
    for (h, w), (ho, wo) in [((18, 18), (288, 288)), ((17, 19), (272, 300)), ((4, 5), (9, 5))]:
        s = torch.randn(h, w, generator=g, dtype=torch.float64)
        want = fourier_upsample(s, (ho, wo))
        got = fourier_upsample_matrix(h, ho, torch.float64) @ s @ fourier_upsample_matrix(w, wo, torch.float64).T
        assert float((got - want).abs().max()) < 1e-12
    with pytest.raises(ValueError, match="n_out"):
        fourier_upsample_matrix(18, 10)


# --------------------------------------------------------------------------------------------------
# the tracker
# --------------------------------------------------------------------------------------------------
def moving_target_frames(n: int, size=(360, 480), box=(200.0, 150.0, 22.0, 18.0), step=(2.5, 1.5), seed: int = 0):
    rng = np.random.default_rng(seed)
    H, W = size
    noise = rng.random((H // 8, W // 8, 3)).astype(np.float32)
    bg = (cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC) * 90 + 70).clip(0, 255).astype(np.uint8)
    tex = (rng.random((int(box[3]), int(box[2]), 3)) * 255).astype(np.uint8)
    frames = []
    for t in range(n):
        img = bg.copy()
        x, y = int(round(box[0] + step[0] * t)), int(round(box[1] + step[1] * t))
        img[y : y + tex.shape[0], x : x + tex.shape[1]] = tex
        frames.append(img)
    return frames, np.array(box)


def light_config(**overrides):
    from comet_tracker.config import replace
    from comet_tracker.track.config import TrackerConfig

    cfg = TrackerConfig(backbone_runtime="torch", train_skipping=3, **overrides)
    return replace(cfg, **{"augmentation.rotate": [10.0], "augmentation.blur": [[2.0, 2.0]], "augmentation.dropout_count": 2})


def run_tracker(tracker, frames, box):
    tracker.initialize(frames[0], box)
    first_filter = tracker.classifier.filter.clone()
    outs = [tracker.track(f) for f in frames[1:]]
    tracker.flush()
    assert not torch.equal(first_filter, tracker.classifier.filter)  # the filter CG ran
    return outs


@pytest.mark.parametrize("delay", [0, 2])
def test_overlapped_pipeline_is_bit_identical_to_the_sequential_one(lite0, delay):
    from comet_tracker.track.tracker import Tracker

    frames, box = moving_target_frames(12)
    net = random_net("comet", seed=2)
    results = {}
    for overlap in (False, True):
        tr = Tracker(lite0, net, light_config(overlap_stages=overlap, head_backend="torch", filter_update_delay=delay))
        outs = run_tracker(tr, frames, box)
        results[overlap] = (np.array([o.box for o in outs]), [o.score for o in outs], [o.state for o in outs],
                            tr.classifier.filter.clone(), tr.classifier.mem_weights.clone())
        tr.close()
    seq, ovl = results[False], results[True]
    assert "tracked" in seq[2]  # the memory update and the CG really ran
    assert np.array_equal(seq[0], ovl[0])
    assert seq[1] == ovl[1] and seq[2] == ovl[2]
    assert torch.equal(seq[3], ovl[3]) and torch.equal(seq[4], ovl[4])


def test_fast_tracker_follows_the_reference_tracker(lite0):
    """Closed-form gradients + the ONNX test stream vs autograd + eager torch, stage by stage, inside
    two real trackers on the same frames.

    Each stage is compared to a float tolerance on the same inputs: the reference modulation, the
    head's test features of the same backbone maps, and the IoU / CLE values and box gradients of
    the same boxes. End-to-end boxes are not compared: with a random-weight head the refinement
    picks among near-tied boxes, and which one wins depends on the CPU's float rounding (AVX2 vs
    AVX-512 kernels), not on the fast paths.
    """
    pytest.importorskip("onnxruntime")
    from comet_tracker.geometry import sample_crop
    from comet_tracker.track.tracker import Tracker

    frames, box = moving_target_frames(6, seed=1)
    net = random_net("comet", seed=4)
    ref = Tracker(lite0, net, light_config(overlap_stages=False, closed_form_box_gradients=False, head_backend="torch"))
    fast = Tracker(lite0, net, light_config())
    assert fast._test_stream.backend == "onnx" and ref.state is None
    ref.initialize(frames[0], box)
    fast.initialize(frames[0], box)
    assert fast.state.box_head is not None and ref.state.box_head is None
    for a, b in zip(ref.modulation, fast.modulation):
        assert float((a - b).abs().max()) <= 1e-5 * max(1.0, float(a.abs().max()))
    kind = fast.config.cle_objective
    for f in frames[1:4]:
        T = fast.state.search_transform()
        with torch.no_grad():
            feats = fast.backbone(fast._to_tensor(sample_crop(f, T)[None]))
        want = ref._test_features(feats)
        got = fast._test_features(feats)
        for g, w in zip(got if isinstance(got, tuple) else (got,), want if isinstance(want, tuple) else (want,)):
            assert g.shape == w.shape
            assert float((g - w).abs().max()) <= 1e-4 * max(1.0, float(w.abs().max()))
        init = np.concatenate([fast.pos - fast.target_sz / 2.0, fast.target_sz])
        boxes = jitter_boxes(torch.tensor(T.box_to_crop(init), dtype=torch.float32), 10, 0.1, 0.5, torch.Generator().manual_seed(0))
        iou, cle, g_iou, g_cle = autograd_reference(ref.head, ref.modulation, want, boxes, kind)
        r = fast.state.box_head.bind(got).value_and_box_grad(boxes, cle_kind=kind)
        assert float(g_iou.abs().max()) > 0
        assert rel(r.iou, iou) < 1e-3 and rel(r.g_iou, g_iou) < 1e-3
        assert rel(r.cle, cle) < 1e-3 and rel(r.g_cle, g_cle) < 1e-3
        a, b = ref.track(f), fast.track(f)  # both keep running on their own paths
        assert np.all(np.isfinite(a.box)) and np.all(np.isfinite(b.box))
    fast.close()


def test_backbone_thread_default(monkeypatch):
    import os

    from comet_tracker.track import tracker as T

    monkeypatch.setattr(torch, "get_num_threads", lambda: 16)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(2)), raising=False)
    assert T.default_backbone_threads() == 2
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)), raising=False)
    assert T.default_backbone_threads() == 4
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)  # a caller that limits torch limits the backbone
    assert T.default_backbone_threads() == 1


@pytest.mark.slow
def test_bench_command_prints_the_table(tmp_path):
    from comet_tracker.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["bench", "--frames", "10", "--threads", "1", "--set", "box_refinement_iter=2"])
    out = buf.getvalue()
    assert rc == 0
    for word in ("decode", "crop", "backbone", "classifier", "refinement", "rest", "total", "fps", "CSRT",
                 "speed ratio", "onnxruntime", "torch", "cores"):
        assert word in out, word
    assert "10 tracked frames" in out
    # the instruction-set level the model runs at, and COMET's and CSRT's CPU ms from the same run
    from comet_tracker.hardware import cpu_isa

    isa = cpu_isa()
    assert f"instruction set: hardware {isa['hardware']}, torch {isa['torch']}" in out
    assert re.search(r"CPU ms per frame, decode excluded, same run \[[\w, ]+\]: COMET \d+\.\d, CSRT \d+\.\d "
                     r"\(COMET/CSRT \d+\.\d\dx\)", out), out
    assert "overrides: box_refinement_iter=2" in out and "n=2 iterations" in out
    if "RANDOM WEIGHTS" not in out:  # the trained head is installed
        assert "head: comet-lite0" in out


def test_cpu_isa_levels_from_the_flags(monkeypatch):
    from comet_tracker.hardware import cpu_isa

    assert cpu_isa({"sse2", "avx2", "fma"})["hardware"] == "avx2"
    assert cpu_isa({"avx2", "avx512f", "avx512bw"})["hardware"] == "avx512"
    assert cpu_isa({"avx2", "avx512f", "amx_tile"})["hardware"] == "amx"
    assert cpu_isa({"asimd"})["hardware"] == "neon"
    assert cpu_isa({"avx2", "fma"})["int8_dot"] == "none" and cpu_isa({"avx512f", "avx512_vnni"})["int8_dot"] == "vnni"
    assert cpu_isa({"avx2", "avx_vnni"})["int8_dot"] == "vnni" and cpu_isa({"asimd", "asimddp"})["int8_dot"] == "dotprod"
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    levels = cpu_isa({"avx512f"})
    assert levels["onednn"] == "avx2" and levels["onnxruntime"] == "avx512 (no switch)"
    assert levels["torch"] == torch.backends.cpu.get_cpu_capability().lower()
    from comet_tracker.eval.speed import _isa_label

    assert _isa_label({"hardware": "avx512", "torch": "avx2"}) == "avx512, torch avx2"
    assert _isa_label({"hardware": "avx2", "torch": "avx2"}) == "avx2"


@pytest.mark.parametrize("overlap", [False, True])
def test_filter_update_delay_scores_with_the_filter_trained_d_frames_earlier(lite0, overlap):
    """``filter_update_delay = d``: frame ``s`` is scored with the filter the classifier had after
    frame ``s - 1 - d`` (ATOM: ``d = 0``), and the updates themselves still run in frame order."""
    from comet_tracker.track.tracker import Tracker

    d = 2
    frames, box = moving_target_frames(12)
    tr = Tracker(lite0, random_net("comet", seed=2), light_config(overlap_stages=overlap, head_backend="torch", filter_update_delay=d))
    tr.initialize(frames[0], box)
    after = {1: tr.classifier.filter}  # frame -> classifier filter once that frame's update ran
    used = {}
    for k, f in enumerate(frames[1:], start=2):
        tr.track(f)
        used[k] = tr.state.score_filter
        tr.flush()  # the update of frame k (and all before it) has run
        after[k] = tr.classifier.filter
    tr.close()
    changed = 0
    for s_, filt in used.items():
        src = max(1, s_ - 1 - d)
        assert torch.equal(filt, after[src]), s_
        changed += not torch.equal(after[src], after[max(1, s_ - 1)])
    assert changed > 0  # the delay really made some frames use an older filter than ATOM would


def test_reinitialising_with_classifier_updates_in_flight_starts_clean(lite0):
    """A second ``initialize`` while delayed updates of the first sequence are queued: they finish
    on the old classifier and the new sequence tracks exactly like a fresh tracker."""
    from comet_tracker.track.tracker import Tracker

    frames, box = moving_target_frames(10)
    other, obox = moving_target_frames(6, seed=3, step=(-2.0, 1.0))
    net = random_net("comet", seed=2)
    cfg = light_config(head_backend="torch", filter_update_delay=3)
    used = Tracker(lite0, net, cfg)
    used.initialize(frames[0], box)
    for f in frames[1:]:
        used.track(f)
    assert used._scheduler.pending or used._scheduler.deferred is not None
    fresh = Tracker(lite0, net, cfg)
    for tr in (used, fresh):
        tr.initialize(other[0], obox)
    a = [used.track(f) for f in other[1:]]
    b = [fresh.track(f) for f in other[1:]]
    assert [o.state for o in a] == [o.state for o in b]
    assert np.array_equal(np.array([o.box for o in a]), np.array([o.box for o in b]))
    used.close()
    fresh.close()


def test_filter_update_delay_is_checked():
    from comet_tracker.config import ConfigError
    from comet_tracker.track.config import TrackerConfig

    with pytest.raises(ConfigError, match="filter_update_delay"):
        TrackerConfig(filter_update_delay=-1)
    with pytest.raises(ConfigError, match="filter_update_delay"):
        TrackerConfig(filter_update_delay=1.5)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread nice values are Linux-only")
def test_delayed_filter_updates_run_on_a_low_priority_thread(lite0):
    """With ``filter_update_delay > 0`` the CG thread takes only idle cycles (nice 19); with 0 it
    keeps the process priority, as the next frame waits for it."""
    import os
    import threading

    from comet_tracker.track.tracker import Tracker

    def nice_of_training_thread(delay):
        tr = Tracker(lite0, random_net("comet", seed=2), light_config(head_backend="torch", filter_update_delay=delay))
        fut = tr._scheduler.submit(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id()), training=True)
        value = fut.result()
        tr.close()
        return value

    base = os.getpriority(os.PRIO_PROCESS, 0)
    assert nice_of_training_thread(0) == base
    assert nice_of_training_thread(1) == 19
