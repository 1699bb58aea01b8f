"""ATOM's online classifier (docs/design.md §5.1-5.4): operators, labels, memory, solvers, localisation, a sequence."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from comet_tracker.config import replace
from comet_tracker.track.classifier import (
    OnlineClassifier,
    SpectralCorrelator,
    score_activation,
    apply_filter,
    augmented_crops,
    bicubic_upsample,
    fourier_upsample,
    gaussian_label,
    normalize_features,
    update_sample_weights,
)
from comet_tracker.track.config import AugmentationConfig, TrackerConfig
from comet_tracker.track.optim import autograd_normal_equations

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_classifier(cfg: TrackerConfig | None = None, channels: int = 16, seed: int = 0) -> OnlineClassifier:
    return OnlineClassifier(cfg or TrackerConfig(), channels, (18, 18), 16.0, torch.Generator().manual_seed(seed))


# --------------------------------------------------------------------------------------------------
# elementary operations
# --------------------------------------------------------------------------------------------------
def test_mlu_activation():
    mlu = score_activation("mlu", 0.05)
    x = torch.tensor([-1.0, -0.05, 0.0, 0.3])
    expected = torch.where(x >= 0, x, 0.05 * (torch.exp(x / 0.05) - 1))
    torch.testing.assert_close(mlu(x), expected)
    assert score_activation("none", 0)(x) is x
    with pytest.raises(ValueError, match="activation"):
        score_activation("tanh", 1.0)


def test_power_normalisation_gives_unit_rms_per_sample():
    x = torch.randn(3, 8, 5, 5) * torch.tensor([1.0, 10.0, 0.1]).view(3, 1, 1, 1)
    y = normalize_features(x, 2.0)
    rms = y.pow(2).mean(dim=(1, 2, 3)).sqrt()
    torch.testing.assert_close(rms, torch.ones(3), atol=1e-5, rtol=1e-5)
    assert bool(torch.isfinite(normalize_features(torch.zeros(1, 4, 3, 3))).all())


def test_even_kernel_same_correlation_drops_last_row_and_column():
    z = torch.randn(2, 3, 18, 18)
    f = torch.randn(1, 3, 4, 4)
    out = apply_filter(z, f)
    assert out.shape == (2, 1, 18, 18)
    zp = F.pad(z, (2, 2, 2, 2))
    i, j = 5, 17
    manual = (zp[:, :, i : i + 4, j : j + 4] * f[0]).sum(dim=(1, 2, 3))
    torch.testing.assert_close(out[:, 0, i, j], manual)


@pytest.mark.parametrize("k", [(4, 4), (5, 5), (3, 4)])
def test_spectral_correlator_equals_apply_filter(k):
    z = torch.randn(7, 6, 18, 18)
    f = torch.randn(1, 6, *k)
    corr = SpectralCorrelator((18, 18), k)
    torch.testing.assert_close(corr.correlate(corr.spectra(z), f), apply_filter(z, f)[:, 0], atol=1e-4, rtol=1e-4)


def test_fourier_upsampling_keeps_nodes_and_is_exact_for_band_limited_maps():
    s = torch.randn(18, 18)
    up = fourier_upsample(s, (288, 288))
    torch.testing.assert_close(up[::16, ::16], s, atol=1e-5, rtol=1e-5)
    # a band-limited periodic signal is reproduced between the nodes as well
    k = torch.arange(18, dtype=torch.float64)
    sig = torch.cos(2 * math.pi * 3 * k / 18)[:, None] * torch.sin(2 * math.pi * 2 * k / 18)[None, :]
    m = torch.arange(288, dtype=torch.float64) / 16
    want = torch.cos(2 * math.pi * 3 * m / 18)[:, None] * torch.sin(2 * math.pi * 2 * m / 18)[None, :]
    torch.testing.assert_close(fourier_upsample(sig, (288, 288)), want, atol=1e-9, rtol=0)
    odd = torch.randn(19, 19)
    torch.testing.assert_close(fourier_upsample(odd, (304, 304))[::16, ::16], odd, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError):
        fourier_upsample(s, (10, 10))


def test_bicubic_upsampling_uses_the_same_grid():
    s = torch.randn(18, 18)
    up = bicubic_upsample(s, (288, 288))
    torch.testing.assert_close(up[::16, ::16], s, atol=1e-4, rtol=1e-4)
    assert up.shape == (288, 288)


def test_labels_peak_at_the_zero_displacement_cell():
    clf = make_classifier()
    clf.sigma = 0.9
    y = clf.label(torch.tensor([[0.0, 0.0], [32.0, -16.0]]))
    # the Gaussian centre sits at index 9 (= 18/2) for a target at the crop centre
    g = gaussian_label((18, 18), 0.9, torch.tensor([[9.0, 9.0]]))
    torch.testing.assert_close(y[0], g[0])
    r, c = np.unravel_index(int(torch.argmax(y[1])), (18, 18))
    assert (r, c) == (9 - 1, 9 + 2)
    assert y.max() == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------------
# sample memory
# --------------------------------------------------------------------------------------------------
def test_sample_weights_follow_atom():
    M, n_init = 250, 30
    w = torch.zeros(M, dtype=torch.float64)
    w[:n_init] = 1.0 / n_init
    prev, stored, slots = None, n_init, []
    for i in range(400):
        lr = 0.02 if i % 7 == 0 else 0.01
        r = update_sample_weights(w, prev, stored, n_init, lr, 0.25)
        slots.append(r)
        prev, stored = r, min(stored + 1, M)
        assert r >= n_init, "first-frame samples are never replaced"
        assert float(w[:n_init].sum()) >= 0.25 - 1e-9
        assert 0.95 < float(w.sum()) <= 1.001  # ATOM's renormalisation leaves the total near 1
    assert slots[:220] == list(range(30, 250))  # empty slots first, in order
    assert slots[220] == 30  # then the oldest
    # the newest sample always has the largest weight among the non-initial ones
    assert int(torch.argmax(w[n_init:])) + n_init == slots[-1]


def test_first_update_scales_then_adds():
    w = torch.zeros(10, dtype=torch.float64)
    w[:4] = 0.25
    r = update_sample_weights(w, None, 4, 4, 0.1, 0.0)
    assert r == 4  # the first minimum-weight (empty) slot
    w = torch.zeros(10, dtype=torch.float64)
    w[:4] = 0.25
    r = update_sample_weights(w, None, 4, 4, 0.1, 0.25)
    assert r == 4
    expected = torch.tensor([0.25 / 0.9] * 4 + [0.1] + [0.0] * 5, dtype=torch.float64)
    torch.testing.assert_close(w, expected / expected.sum())


# --------------------------------------------------------------------------------------------------
# solvers
# --------------------------------------------------------------------------------------------------
def _filled_classifier(n: int = 12, channels: int = 8, seed: int = 0) -> OnlineClassifier:
    cfg = TrackerConfig(sample_memory_size=40, use_augmentation=False, compressed_dim=channels)
    clf = make_classifier(cfg, channels, seed)
    g = torch.Generator().manual_seed(seed)
    clf.sigma = 0.9
    clf.filter = torch.randn(1, channels, 4, 4, generator=g) * 0.05
    z = torch.randn(n, channels, 18, 18, generator=g)
    d = (torch.rand(n, 2, generator=g) - 0.5) * 64
    clf.mem_spectra[:, :n] = clf.correlator.spectra(z)
    clf.mem_labels[:n] = clf.label(d)
    clf.mem_weights[:n] = torch.rand(n, generator=g) + 0.5
    clf.mem_weights /= clf.mem_weights.sum()
    clf.num_stored = clf.num_init_samples = n
    clf._test_z = z  # type: ignore[attr-defined]
    return clf


def test_memory_normal_equations_match_generic_autograd():
    clf = _filled_classifier()
    z, n = clf._test_z, clf.num_stored  # type: ignore[attr-defined]
    w, y, reg = clf.mem_weights[:n], clf.mem_labels[:n], clf.cfg.filter_reg
    mlu = clf.response_act

    def residual(v):
        s = apply_filter(z, v[0])[:, 0]
        return torch.cat([(w.sqrt().view(-1, 1, 1) * (mlu(s) - y)).flatten(), math.sqrt(reg) * v[0].flatten()])

    b_ref, A_ref = autograd_normal_equations(residual, (clf.filter,))
    b, A = clf.memory_normal_equations()
    def rel_err(a, b):
        return float((a - b).norm() / b.norm())

    assert rel_err(b[0], b_ref[0]) < 1e-4  # float32 FFT vs direct convolution round-off
    v = (torch.randn(clf.filter.shape, generator=torch.Generator().manual_seed(5)),)
    assert rel_err(A(v)[0], A_ref(v)[0]) < 1e-4


def test_filter_cg_lowers_the_memory_objective():
    clf = _filled_classifier()
    losses = [clf.training_loss()]
    for _ in range(3):
        clf.train(5)
        losses.append(clf.training_loss())
    assert losses[-1] < 0.5 * losses[0]
    assert all(b <= a + 1e-6 for a, b in zip(losses, losses[1:]))


def test_joint_spectral_residuals_equal_spatial_and_gauss_newton_fits():
    cfg = TrackerConfig(use_augmentation=False)
    clf = make_classifier(cfg, channels=12)
    g = torch.Generator().manual_seed(3)
    clf.sigma = 0.9
    d = (torch.rand(6, 2, generator=g) - 0.5) * 96
    y = clf.label(d)
    # features in which two channels carry the target (a learnable problem), the rest noise
    x = 0.3 * torch.randn(6, 12, 18, 18, generator=g)
    x[:, 0] += 2.0 * y
    x[:, 1] -= 1.0 * y
    x = normalize_features(x)
    w = torch.full((6,), 1 / 6)
    f = torch.randn(1, 64, 4, 4, generator=g) / (64 * 16)
    P = torch.randn(64, 12, 1, 1, generator=g) / math.sqrt(12)
    spectral = clf.joint_residual_fn(x, y, w, spectral=True)
    spatial = clf.joint_residual_fn(x, y, w, spectral=False)
    torch.testing.assert_close(spectral((f, P)), spatial((f, P)), atol=1e-5, rtol=1e-4)
    loss0 = float((spectral((f, P)) ** 2).sum())
    f1, P1 = clf._joint_fit(x, y, w, f, P)
    assert float((spectral((f1, P1)) ** 2).sum()) < 0.3 * loss0
    assert not torch.allclose(P1, P)  # the projection is optimised jointly


def test_initialize_fills_memory_with_first_frame_and_dropout_samples():
    cfg = TrackerConfig()
    clf = make_classifier(cfg, channels=16)
    n_img = cfg.augmentation.num_image_samples
    x = normalize_features(torch.randn(n_img, 16, 18, 18))
    d = torch.zeros(n_img, 2)
    d[1] = torch.tensor([86.0, 86.0])
    clf.initialize(x, d, (288 / 5) ** 2)
    assert clf.num_init_samples == clf.num_stored == 30
    assert clf.sigma == pytest.approx(0.9)
    torch.testing.assert_close(clf.mem_weights[:30].sum(), torch.tensor(1.0))
    assert float(clf.mem_weights[30:].abs().sum()) == 0.0
    assert clf.projection.shape == (64, 16, 1, 1) and clf.filter.shape == (1, 64, 4, 4)
    # the dropout copies are labelled like the identity sample, the shifted one moved
    torch.testing.assert_close(clf.mem_labels[23:30], clf.mem_labels[0:1].expand(7, 18, 18))
    r, c = np.unravel_index(int(torch.argmax(clf.mem_labels[1])), (18, 18))
    assert (r, c) == (9 + 5, 9 + 5)


def test_pca_projection_and_no_projection():
    x = normalize_features(torch.randn(23, 80, 18, 18))
    clf = make_classifier(TrackerConfig(proj_init_method="pca", update_projection_matrix=False), channels=80)
    clf.initialize(x, torch.zeros(23, 2), 3000.0)
    P = clf.projection.flatten(1)
    torch.testing.assert_close(P @ P.T, torch.eye(64), atol=1e-4, rtol=1e-4)  # orthonormal directions
    clf2 = make_classifier(TrackerConfig(use_projection_matrix=False), channels=8)
    clf2.initialize(normalize_features(torch.randn(23, 8, 18, 18)), torch.zeros(23, 2), 3000.0)
    assert clf2.projection is None and clf2.filter.shape == (1, 8, 4, 4)
    with pytest.raises(ValueError, match="compressed_dim"):
        make_classifier(TrackerConfig(proj_init_method="pca"), channels=32)


# --------------------------------------------------------------------------------------------------
# localisation
# --------------------------------------------------------------------------------------------------
def blob_map(*peaks: tuple[float, float, float]) -> torch.Tensor:
    """18x18 coarse map with Gaussian blobs (value, row, col), sigma one cell."""
    r = torch.arange(18.0)[:, None]
    c = torch.arange(18.0)[None, :]
    out = torch.zeros(18, 18)
    for v, pr, pc in peaks:
        out = out + v * torch.exp(-((r - pr) ** 2 + (c - pc) ** 2) / 2.0)
    return out


TARGET = (57.6, 57.6)


@pytest.mark.parametrize(
    "peaks, flag, disp",
    [
        ([(1.0, 9, 9)], "normal", (0.0, 0.0)),
        ([(1.0, 9, 12)], "normal", (48.0, 0.0)),
        ([(1.0, 7, 9)], "normal", (0.0, -32.0)),
        ([(0.2, 9, 9)], "not_found", None),
        ([(1.0, 9, 9), (0.9, 9, 17)], "hard_negative", (0.0, 0.0)),  # distractor far, target near
        ([(1.0, 9, 17), (0.9, 9, 9)], "hard_negative", (0.0, 0.0)),  # far peak is the distractor: take the near one
        ([(1.0, 9, 9), (0.9, 9, 13)], "uncertain", (0.0, 0.0)),  # both near
        ([(1.0, 9, 9), (0.6, 9, 14)], "hard_negative", (0.0, 0.0)),
        ([(1.0, 9, 9), (0.4, 9, 14)], "normal", (0.0, 0.0)),
    ],
)
def test_advanced_localisation_rules(peaks, flag, disp):
    clf = make_classifier()
    loc = clf.localize(blob_map(*peaks), TARGET, 288)
    assert loc.flag == flag
    if disp is not None:
        assert loc.displacement == pytest.approx(disp, abs=1.0)
    assert loc.score == pytest.approx(max(p[0] for p in peaks), abs=0.1)  # interpolation overshoot
    assert loc.score_map.shape == (288, 288)


def test_weak_peak_gets_the_weak_flag_between_the_two_thresholds():
    """weak_below: a peak that clears ATOM's absolute threshold (0.25) but not the relative one gets
    the weak flag, at the peak's displacement; a strong peak keeps ATOM's rules (also a distractor's
    flag); a peak below 0.25 stays not_found whatever the weak flag."""
    clf = make_classifier()
    weak = blob_map((0.4, 9, 12))
    assert clf.localize(weak, TARGET, 288).flag == "normal"  # ATOM: 0.4 >= 0.25
    for weak_flag in ("not_found", "uncertain"):
        loc = clf.localize(weak, TARGET, 288, weak_below=0.5, weak_flag=weak_flag)
        assert loc.flag == weak_flag and loc.displacement == pytest.approx((48.0, 0.0), abs=1.0)
        assert clf.localize(weak, TARGET, 288, weak_below=0.35, weak_flag=weak_flag).flag == "normal"
        assert clf.localize(blob_map((0.2, 9, 9)), TARGET, 288, weak_below=0.5, weak_flag="uncertain").flag == "not_found"
        two = blob_map((1.0, 9, 9), (0.9, 9, 17))
        assert clf.localize(two, TARGET, 288, weak_below=0.5, weak_flag=weak_flag).flag == "hard_negative"


def test_simple_localisation_and_bicubic_option():
    clf = make_classifier(TrackerConfig(advanced_localization=False))
    loc = clf.localize(blob_map((0.1, 9, 11)), TARGET, 288)
    assert loc.flag == "normal" and loc.displacement == pytest.approx((32.0, 0.0), abs=1.0)
    clf = make_classifier(TrackerConfig(score_interpolation="bicubic"))
    loc = clf.localize(blob_map((1.0, 10, 9)), TARGET, 288)
    assert loc.flag == "normal" and loc.displacement == pytest.approx((0.0, 16.0), abs=1.0)


def test_non_finite_scores_mean_not_found():
    clf = make_classifier()
    s = blob_map((1.0, 9, 9))
    s[3, 3] = float("nan")
    assert clf.localize(s, TARGET, 288).flag == "not_found"


# --------------------------------------------------------------------------------------------------
# first-frame augmentation
# --------------------------------------------------------------------------------------------------
def test_augmented_crops_order_shifts_and_windows():
    rng = np.random.default_rng(0)
    patch = rng.random((576, 576, 3), dtype=np.float32)
    aug = AugmentationConfig()
    crops, shifts = augmented_crops(patch, 288, aug, 1 / 3, torch.Generator().manual_seed(0))
    assert crops.shape == (23, 288, 288, 3) and crops.dtype == np.float32
    np.testing.assert_array_equal(crops[0], patch[144:432, 144:432])
    assert shifts[0].tolist() == [0, 0]
    assert shifts[1].tolist() == [86, 86] and shifts[2].tolist() == [-86, 86]
    # content moves by +shift: the patch centre appears at crop (144 + 86, 144 + 86)
    np.testing.assert_array_equal(crops[1], patch[58:346, 58:346])
    # flip, blur and rotation samples have random shifts within +-48 px
    assert np.all(np.abs(shifts[5:]) <= 48) and np.any(shifts[5:] != 0)
    dx, dy = (int(v) for v in shifts[5])
    np.testing.assert_array_equal(crops[5], patch[:, ::-1][144 - dy : 432 - dy, 144 - dx : 432 - dx])
    # blurs keep the mean and lower the variance; rotations keep the centre pixel
    for i in range(6, 11):
        assert crops[i].std() < crops[0].std()
    const = np.full((576, 576, 3), 0.5, np.float32)
    c2, _ = augmented_crops(const, 288, aug, 1 / 3, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(c2, 0.5, atol=1e-5)
    small = replace(TrackerConfig(), **{"augmentation.rotate": [], "augmentation.blur": [], "augmentation.fliplr": False})
    c3, s3 = augmented_crops(patch, 288, small.augmentation, 1 / 3, torch.Generator())
    assert c3.shape[0] == 5 == small.augmentation.num_image_samples


# --------------------------------------------------------------------------------------------------
# a synthetic sequence with the real backbone
# --------------------------------------------------------------------------------------------------
def synthetic_frames(n: int, remove_from: int | None = None, size: int = 20, seed: int = 0):
    """Textured background; a high-contrast textured square moving on a curve; optional removal."""
    rng = np.random.default_rng(seed)
    H, W = 240, 320
    noise = rng.random((H // 8, W // 8, 3)).astype(np.float32)
    import cv2

    bg = (cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC) * 120 + 60).clip(0, 255).astype(np.uint8)
    tex = np.kron(rng.integers(0, 2, (size // 4, size // 4, 1)), np.ones((4, 4, 3))).astype(np.uint8) * 200 + 30
    frames, boxes = [], []
    for t in range(n):
        x = 90 + 3.0 * t + 10 * math.sin(t / 5)
        y = 90 + 1.5 * t
        img = bg.copy()
        xi, yi = int(round(x)), int(round(y))
        if remove_from is None or t < remove_from:
            img[yi : yi + size, xi : xi + size] = tex
        frames.append(img)
        boxes.append((xi, yi, size, size))
    return frames, np.asarray(boxes, dtype=np.float64)


def test_classifier_follows_a_textured_target_and_loses_it_when_removed(lite0):
    from comet_tracker.track.tracker import Tracker

    frames, boxes = synthetic_frames(32, remove_from=24)
    tracker = Tracker(lite0, None, TrackerConfig(use_iou_net=False, backbone_runtime="torch", debug=1))
    tracker.initialize(frames[0], boxes[0])
    gt_centres = boxes[:, :2] + boxes[:, 2:] / 2
    for t in range(1, 24):
        out = tracker.track(frames[t])
        loc = tracker.debug_info["localization"]
        assert out.state == "tracked", (t, loc.flag, loc.score)
        # the score peak, mapped to the image, sits on the target
        centre = out.box[:2] + out.box[2:] / 2
        assert np.hypot(*(centre - gt_centres[t])) < 5.0, t
        assert loc.score > 0.5
    states = [tracker.track(frames[t]).state for t in range(24, 32)]
    assert "lost" in states[:3], states
    lost_scores = [tracker.track(frames[t]).score for t in range(28, 32)]
    assert max(lost_scores) < 0.25
