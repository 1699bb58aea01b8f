"""PrRoIPool: exact gradients, agreement with a brute-force integral, spec identities, bad input."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from comet_tracker.ops import PrRoIPool2D, prroi_pool2d, prroi_pool2d_grouped


def _bilinear(fmap: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``fmap (C, H, W)`` at points (x, y) (sample (i, j) sits at x=j, y=i),
    with the map zero outside the grid. Written with floor/frac corners, independently of the hat form."""
    C, H, W = fmap.shape
    pad = np.zeros((C, H + 4, W + 4))
    pad[:, 2:-2, 2:-2] = fmap
    # Beyond one cell outside the map both corners are zero, so clipping there changes nothing.
    x = np.clip(x, -2.0, W + 1.0)
    y = np.clip(y, -2.0, H + 1.0)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    tx, ty = x - x0, y - y0
    x0p, y0p = np.clip(x0 + 2, 0, W + 2), np.clip(y0 + 2, 0, H + 2)
    v00 = pad[:, y0p, x0p]
    v01 = pad[:, y0p, x0p + 1]
    v10 = pad[:, y0p + 1, x0p]
    v11 = pad[:, y0p + 1, x0p + 1]
    return v00 * (1 - tx) * (1 - ty) + v01 * tx * (1 - ty) + v10 * (1 - tx) * ty + v11 * tx * ty


def _pieces(a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Midpoints and lengths of [a, b] cut at every integer: the interpolated map is linear on each piece."""
    cuts = np.concatenate([[a], np.arange(np.floor(a) + 1, np.ceil(b)), [b]])
    return 0.5 * (cuts[1:] + cuts[:-1]), np.diff(cuts)


def _brute_force(fmap: np.ndarray, box: np.ndarray, bins: tuple[int, int], scale: float) -> np.ndarray:
    """Mean of the interpolated surface over each bin, by a midpoint sum over a partition of the bin.

    The partition cuts at every integer coordinate, where the bilinear surface has its kinks, so on each
    rectangle the surface is bilinear and the midpoint rule is exact: a numerical integral with no
    quadrature error, sharing nothing with the closed form under test.
    """
    ph, pw = bins
    x1, y1, x2, y2 = np.asarray(box, dtype=np.float64) * scale
    bw, bh = max(x2 - x1, 0.0) / pw, max(y2 - y1, 0.0) / ph
    out = np.zeros((fmap.shape[0], ph, pw))
    if bw * bh == 0:
        return out
    for i in range(ph):
        ym, yl = _pieces(y1 + i * bh, y1 + (i + 1) * bh)
        for j in range(pw):
            xm, xl = _pieces(x1 + j * bw, x1 + (j + 1) * bw)
            X, Y = np.meshgrid(xm, ym)
            area = np.outer(yl, xl).ravel()
            out[:, i, j] = (_bilinear(fmap, X.ravel(), Y.ravel()) * area).sum(axis=1) / (bw * bh)
    return out


def _riemann(fmap: np.ndarray, box: np.ndarray, scale: float, n: int = 400) -> np.ndarray:
    """Plain midpoint Riemann sum over a whole 1x1-bin roi (``n x n`` samples), for a coarse cross-check."""
    x1, y1, x2, y2 = np.asarray(box, dtype=np.float64) * scale
    u = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(x1 + u * (x2 - x1), y1 + u * (y2 - y1))
    return _bilinear(fmap, X.ravel(), Y.ravel()).mean(axis=1)


def _random_rois(gen: np.random.Generator, k: int, batch: int, extent: float) -> np.ndarray:
    """Rois over an ``extent``-pixel image: many partly outside, a few tiny, a few large."""
    c = gen.uniform(-0.2 * extent, 1.2 * extent, size=(k, 2))
    wh = extent * np.exp(gen.uniform(np.log(0.02), np.log(1.2), size=(k, 2)))
    b = gen.integers(0, batch, size=(k, 1)).astype(np.float64)
    return np.concatenate([b, c - wh / 2, c + wh / 2], axis=1)


# --------------------------------------------------------------------------------------------------
# correctness
# --------------------------------------------------------------------------------------------------
def test_matches_brute_force_integral_on_random_maps_and_rois():
    gen = np.random.default_rng(0)
    B, C, H, W, stride = 3, 4, 9, 11, 8.0
    fmap = gen.standard_normal((B, C, H, W))
    rois = _random_rois(gen, 40, B, extent=W * stride)
    # Degenerate, inverted and far-outside rois too.
    rois[0, 1:] = [20.0, 16.0, 20.0, 50.0]  # zero width
    rois[1, 1:] = [30.0, 40.0, 70.0, 40.0]  # zero height
    rois[2, 1:] = [60.0, 10.0, 20.0, 50.0]  # inverted in x
    rois[3, 1:] = [-100.0, -90.0, -30.0, -20.0]  # more than one cell outside: zero
    rois[4, 1:] = [-12.0, -12.0, 4.0, 4.0]  # straddles the fading border
    got = prroi_pool2d(torch.from_numpy(fmap), torch.from_numpy(rois), (3, 4), 1 / stride).numpy()
    for k, r in enumerate(rois):
        want = _brute_force(fmap[int(r[0])], r[1:], (3, 4), 1 / stride)
        np.testing.assert_allclose(got[k], want, atol=1e-12, rtol=0, err_msg=f"roi {k}: {r}")
    assert np.all(got[:4] == 0.0)
    assert np.abs(got[4]).max() > 0
    # And a plain fine Riemann sum, which knows nothing about where the kinks are.
    one_bin = prroi_pool2d(torch.from_numpy(fmap), torch.from_numpy(rois[5:15]), 1, 1 / stride).numpy()
    for k, r in enumerate(rois[5:15]):
        np.testing.assert_allclose(one_bin[k, :, 0, 0], _riemann(fmap[int(r[0])], r[1:], 1 / stride), atol=1e-4, rtol=0)


def test_avg_pool_identity_of_spec_2_3():
    gen = torch.Generator().manual_seed(1)
    fmap = torch.randn(2, 3, 9, 9, generator=gen, dtype=torch.float64)
    rois = torch.tensor([[0, 0, 0, 14, 14], [1, 0, 0, 14, 14]], dtype=torch.float64)
    got = prroi_pool2d(fmap, rois, 7, 0.5)
    want = F.avg_pool2d(fmap, kernel_size=2, stride=1)[:, :, :7, :7]
    torch.testing.assert_close(got, want, atol=1e-12, rtol=0)


def test_constant_map_gives_the_constant_inside_the_grid():
    gen = np.random.default_rng(2)
    H, W, stride = 10, 12, 16.0
    fmap = torch.full((1, 2, H, W), 3.25, dtype=torch.float64)
    # Boxes whose bins all lie inside [0, W-1] x [0, H-1] in feature units.
    x1 = gen.uniform(0, (W - 1) * 0.6, 20)
    y1 = gen.uniform(0, (H - 1) * 0.6, 20)
    x2 = x1 + gen.uniform(0.01, 1.0, 20) * ((W - 1) - x1)
    y2 = y1 + gen.uniform(0.01, 1.0, 20) * ((H - 1) - y1)
    rois = torch.from_numpy(np.stack([np.zeros(20), x1, y1, x2, y2], 1) * np.array([1, stride, stride, stride, stride]))
    got = prroi_pool2d(fmap, rois, (5, 3), 1 / stride)
    torch.testing.assert_close(got, torch.full_like(got, 3.25), atol=1e-12, rtol=0)


def test_grouped_path_equals_contract_path():
    gen = np.random.default_rng(3)
    B, n, C, H, W = 4, 6, 5, 8, 8
    fmap = torch.from_numpy(gen.standard_normal((B, C, H, W)))
    boxes = torch.from_numpy(_random_rois(gen, B * n, B, 64.0)[:, 1:]).view(B, n, 4)
    rois = torch.cat([torch.arange(B, dtype=torch.float64).repeat_interleave(n)[:, None], boxes.reshape(-1, 4)], 1)
    grouped = prroi_pool2d_grouped(fmap, boxes, (2, 3), 1 / 8)
    contract = prroi_pool2d(fmap, rois, (2, 3), 1 / 8)
    assert grouped.shape == (B, n, C, 2, 3)
    torch.testing.assert_close(grouped.reshape(B * n, C, 2, 3), contract, atol=1e-12, rtol=0)
    # Shuffled rois, unequal counts per image and unused images give the same rows.
    perm = torch.from_numpy(gen.permutation(B * n))
    sub = perm[: B * n - 7]
    torch.testing.assert_close(prroi_pool2d(fmap, rois[sub], (2, 3), 1 / 8), contract[sub], atol=1e-12, rtol=0)
    only_two = rois[rois[:, 0] == 2]
    torch.testing.assert_close(prroi_pool2d(fmap, only_two, (2, 3), 1 / 8), contract[rois[:, 0] == 2], atol=1e-12, rtol=0)


def test_very_unequal_roi_counts_per_image():
    gen = np.random.default_rng(4)
    fmap = torch.from_numpy(gen.standard_normal((3, 2, 7, 7)))
    rois = torch.from_numpy(_random_rois(gen, 42, 1, 56.0))
    rois[40, 0], rois[41, 0] = 1.0, 2.0  # 40 rois on image 0, one each on images 1 and 2
    got = prroi_pool2d(fmap, rois, 3, 1 / 8)
    for k in (0, 17, 40, 41):
        want = _brute_force(fmap[int(rois[k, 0])].numpy(), rois[k, 1:].numpy(), (3, 3), 1 / 8)
        np.testing.assert_allclose(got[k].numpy(), want, atol=1e-12, rtol=0)


def test_float32_agrees_with_float64_and_module_wrapper():
    gen = np.random.default_rng(5)
    fmap = gen.standard_normal((2, 8, 18, 18))
    rois = _random_rois(gen, 30, 2, 288.0)
    want = prroi_pool2d(torch.from_numpy(fmap), torch.from_numpy(rois), 5, 1 / 16)
    pool = PrRoIPool2D(5, 1 / 16)
    got = pool(torch.from_numpy(fmap).float(), torch.from_numpy(rois).float())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), want, atol=1e-5, rtol=1e-5)
    assert "output_size=(5, 5)" in repr(pool)


def test_empty_rois():
    out = prroi_pool2d(torch.zeros(1, 3, 4, 4), torch.zeros(0, 5), 2, 1.0)
    assert out.shape == (0, 3, 2, 2)
    assert prroi_pool2d_grouped(torch.zeros(2, 3, 4, 4), torch.zeros(2, 0, 4), 2, 1.0).shape == (2, 0, 3, 2, 2)


# --------------------------------------------------------------------------------------------------
# gradients
# --------------------------------------------------------------------------------------------------
def test_gradcheck_features_and_roi_coordinates():
    gen = torch.Generator().manual_seed(6)
    fmap = torch.randn(2, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    # Non-degenerate rois, some partly outside the map, edges off the integer grid.
    coords = torch.tensor(
        [[3.3, 5.1, 30.7, 35.9], [-9.4, 11.2, 22.6, 30.3], [35.2, -6.1, 56.4, 20.8], [7.7, 9.9, 12.1, 13.3]],
        dtype=torch.float64,
        requires_grad=True,
    )
    idx = torch.tensor([[0.0], [1.0], [0.0], [1.0]], dtype=torch.float64)

    def fn(f, c):
        return prroi_pool2d(f, torch.cat([idx, c], 1), (2, 3), 1 / 8)

    assert torch.autograd.gradcheck(fn, (fmap, coords), eps=1e-6, atol=1e-7)

    def grouped(f, c):
        return prroi_pool2d_grouped(f, c.view(2, 2, 4), 3, 1 / 8)

    assert torch.autograd.gradcheck(grouped, (fmap, coords), eps=1e-6, atol=1e-7)


def test_roi_gradient_matches_the_edge_formula():
    """d out / d x1 for a 1x1 bin = (-(1/bh) * integral over y of f(x1, y) + out) / bw (docs/design.md §5.6)."""
    gen = np.random.default_rng(7)
    fmap = gen.standard_normal((1, 1, 6, 6))
    x1, y1, x2, y2 = 1.3, 0.7, 3.9, 4.2
    rois = torch.tensor([[0.0, x1, y1, x2, y2]], dtype=torch.float64, requires_grad=True)
    out = prroi_pool2d(torch.from_numpy(fmap), rois, 1, 1.0)
    out.sum().backward()
    ys = y1 + (np.arange(4000) + 0.5) / 4000 * (y2 - y1)
    edge_mean = _bilinear(fmap[0], np.full_like(ys, x1), ys).mean()
    want = (-edge_mean + float(out.detach())) / (x2 - x1)
    assert rois.grad[0, 1].item() == pytest.approx(want, abs=1e-6)
    assert rois.grad[0, 0].item() == 0.0  # the batch index has no gradient


def test_degenerate_and_inverted_rois_have_zero_output_and_gradient():
    fmap = torch.randn(1, 2, 6, 6, dtype=torch.float64, requires_grad=True)
    coords = torch.tensor([[10.0, 8.0, 10.0, 30.0], [30.0, 8.0, 12.0, 30.0], [8.0, 30.0, 30.0, 9.0]], dtype=torch.float64, requires_grad=True)
    out = prroi_pool2d(fmap, torch.cat([torch.zeros(3, 1, dtype=torch.float64), coords], 1), 2, 1 / 8)
    assert torch.equal(out, torch.zeros_like(out))
    out.sum().backward()
    assert torch.isfinite(coords.grad).all() and torch.isfinite(fmap.grad).all()
    # Inverted boxes: exactly zero gradient everywhere (docs/design.md §5.6).
    assert torch.equal(coords.grad[1:], torch.zeros_like(coords.grad[1:]))
    assert torch.equal(fmap.grad, torch.zeros_like(fmap.grad))


# --------------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "rois, match",
    [
        (torch.zeros(3, 4), "\\(K, 5\\)"),
        (torch.zeros(2, 3, 5), "\\(K, 5\\)"),
        (torch.zeros(3, 5, dtype=torch.float64), "dtype"),
        (torch.tensor([[0.0, 1.0, float("nan"), 3.0, 4.0]]), "finite"),
        (torch.tensor([[0.0, 1.0, 2.0, float("inf"), 4.0]]), "finite"),
        (torch.tensor([[2.0, 1.0, 2.0, 3.0, 4.0]]), "batch indices"),
        (torch.tensor([[-1.0, 1.0, 2.0, 3.0, 4.0]]), "batch indices"),
        (torch.tensor([[0.5, 1.0, 2.0, 3.0, 4.0]]), "batch indices"),
        ([[0, 1, 2, 3, 4]], "\\(K, 5\\)"),
    ],
)
def test_bad_rois_raise_value_error_naming_rois(rois, match):
    with pytest.raises(ValueError, match="rois") as e:
        prroi_pool2d(torch.zeros(2, 3, 4, 4), rois, 2, 0.5)
    assert e.match(match)


def test_bad_features_sizes_scales_and_boxes():
    with pytest.raises(ValueError, match="features.*\\(B, C, H, W\\)"):
        prroi_pool2d(torch.zeros(3, 4, 4), torch.zeros(1, 5), 2, 0.5)
    with pytest.raises(ValueError, match="features.*floating"):
        prroi_pool2d(torch.zeros(1, 3, 4, 4, dtype=torch.long), torch.zeros(1, 5), 2, 0.5)
    with pytest.raises(ValueError, match="output_size"):
        prroi_pool2d(torch.zeros(1, 3, 4, 4), torch.zeros(1, 5), 0, 0.5)
    with pytest.raises(ValueError, match="output_size"):
        prroi_pool2d(torch.zeros(1, 3, 4, 4), torch.zeros(1, 5), "big", 0.5)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="spatial_scale"):
            prroi_pool2d(torch.zeros(1, 3, 4, 4), torch.zeros(1, 5), 2, bad)
    feats = torch.zeros(2, 3, 4, 4)
    with pytest.raises(ValueError, match="boxes.*\\(B, n, 4\\)"):
        prroi_pool2d_grouped(feats, torch.zeros(2, 4), 2, 0.5)
    with pytest.raises(ValueError, match="boxes.*batch size"):
        prroi_pool2d_grouped(feats, torch.zeros(3, 1, 4), 2, 0.5)
    with pytest.raises(ValueError, match="boxes.*dtype"):
        prroi_pool2d_grouped(feats, torch.zeros(2, 1, 4, dtype=torch.float64), 2, 0.5)
    nan_boxes = torch.zeros(2, 1, 4)
    nan_boxes[1, 0, 2] = float("nan")
    with pytest.raises(ValueError, match="boxes.*finite"):
        prroi_pool2d_grouped(feats, nan_boxes, 2, 0.5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    gen = np.random.default_rng(8)
    fmap = torch.from_numpy(gen.standard_normal((2, 4, 9, 9)))
    rois = torch.from_numpy(_random_rois(gen, 20, 2, 72.0))
    cpu = prroi_pool2d(fmap, rois, 3, 1 / 8)
    gpu = prroi_pool2d(fmap.cuda(), rois.cuda(), 3, 1 / 8)
    assert gpu.device.type == "cuda"
    torch.testing.assert_close(gpu.cpu(), cpu, atol=1e-10, rtol=0)
