"""Box geometry: conventions, IoU, CLE, the crop transform and sample_crop, Algorithm 1 proposals."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from comet_tracker.geometry import (
    CropTransform,
    as_box,
    box_area,
    box_center,
    box_iou,
    center_error,
    center_location_error,
    crop_transform,
    cxcywh_to_xywh,
    generate_proposals,
    normalized_center_error,
    sample_crop,
    validate_box,
    xywh_to_cxcywh,
    xywh_to_xyxy,
    xyxy_to_xywh,
)


def _random_boxes(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    xy = rng.uniform(-50, 150, size=(*shape, 2))
    wh = rng.uniform(0.5, 80, size=(*shape, 2))
    return np.concatenate([xy, wh], axis=-1)


# --------------------------------------------------------------------------------------------------
# conversions
# --------------------------------------------------------------------------------------------------
def test_conversions_round_trip_and_follow_the_convention(rng):
    b = _random_boxes(rng, (5, 3))
    np.testing.assert_allclose(xyxy_to_xywh(xywh_to_xyxy(b)), b, atol=1e-12)
    np.testing.assert_allclose(cxcywh_to_xywh(xywh_to_cxcywh(b)), b, atol=1e-12)
    box = np.array([10.0, 20.0, 4.0, 6.0])
    np.testing.assert_array_equal(xywh_to_xyxy(box), [10, 20, 14, 26])  # covers [x, x+w)
    np.testing.assert_array_equal(box_center(box), [12, 23])  # x + w/2, no (w-1)/2
    t = torch.tensor(b, requires_grad=True)
    out = xyxy_to_xywh(xywh_to_xyxy(t))
    assert isinstance(out, torch.Tensor)
    torch.testing.assert_close(out, t)
    out.sum().backward()
    assert t.grad is not None
    assert box_area(np.array([0, 0, -2.0, 3.0])) == 0.0


def test_wrong_last_dimension_is_value_error():
    with pytest.raises(ValueError, match="box.*\\(\\.\\.\\., 4\\)"):
        xywh_to_xyxy(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="a: expected boxes"):
        box_iou(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="b: expected boxes"):
        box_iou(torch.zeros(4), torch.zeros(2, 3))


# --------------------------------------------------------------------------------------------------
# IoU
# --------------------------------------------------------------------------------------------------
def _raster_iou(a: np.ndarray, b: np.ndarray, res: float) -> float:
    """IoU by counting cells of a ``res`` grid (exact for coordinates on that grid)."""
    lo = np.minimum(a[:2], b[:2])
    hi = np.maximum(a[:2] + a[2:], b[:2] + b[2:])
    xs = np.arange(lo[0], hi[0], res) + res / 2
    ys = np.arange(lo[1], hi[1], res) + res / 2
    X, Y = np.meshgrid(xs, ys)

    def inside(box):
        return (X >= box[0]) & (X < box[0] + box[2]) & (Y >= box[1]) & (Y < box[1] + box[3])

    ia, ib = inside(a), inside(b)
    union = (ia | ib).sum()
    return float((ia & ib).sum() / union) if union else 0.0


def test_box_iou_matches_rasterised_iou(rng):
    res = 0.25
    for _ in range(60):
        a = np.round(rng.uniform([-10, -10, 0.25, 0.25], [20, 20, 15, 15]) / res) * res
        b = a + np.round(rng.normal(0, 4, 4) / res) * res
        b[2:] = np.maximum(b[2:], res)
        assert box_iou(a, b) == pytest.approx(_raster_iou(a, b, res), abs=1e-12)


def test_box_iou_arrays_tensors_and_broadcasting(rng):
    a = _random_boxes(rng, (4, 1))
    b = _random_boxes(rng, (1, 6))
    iou = box_iou(a, b)
    assert iou.shape == (4, 6)
    for i in range(4):
        for j in range(6):
            assert iou[i, j] == pytest.approx(float(box_iou(a[i, 0], b[0, j])), abs=1e-12)
    t = box_iou(torch.from_numpy(a), torch.from_numpy(b))
    assert isinstance(t, torch.Tensor) and t.shape == (4, 6)
    np.testing.assert_allclose(t.numpy(), iou, atol=1e-12)
    mixed = box_iou(torch.from_numpy(a).float(), b)  # numpy operand follows the tensor's dtype
    assert mixed.dtype == torch.float32
    np.testing.assert_allclose(mixed.numpy(), iou, atol=1e-5)
    assert np.all((iou >= 0) & (iou <= 1))
    assert box_iou(a[0, 0], a[0, 0]) == pytest.approx(1.0)
    assert box_iou([0, 0, 1, 1], [1, 0, 1, 1]) == 0.0  # touching edges share no area


def test_box_iou_zero_size_boxes_give_zero_not_nan():
    z = np.array([[5, 5, 0, 0], [5, 5, 0, 3], [5, 5, -1, 2]], dtype=np.float64)
    assert np.all(box_iou(z, z) == 0.0)
    assert np.all(box_iou(z, np.array([0, 0, 10, 10.0])) == 0.0)
    zt = torch.tensor(z, requires_grad=True)
    out = box_iou(zt, zt.detach())
    assert torch.equal(out, torch.zeros(3, dtype=torch.float64))
    out.sum().backward()
    assert torch.isfinite(zt.grad).all()


def test_box_iou_is_differentiable(rng):
    a = torch.tensor(_random_boxes(rng, (6,)), requires_grad=True)
    b = (a.detach() + torch.from_numpy(rng.normal(0, 3, (6, 4)))).requires_grad_(True)
    assert torch.autograd.gradcheck(box_iou, (a, b), eps=1e-6, atol=1e-8)


# --------------------------------------------------------------------------------------------------
# centre errors
# --------------------------------------------------------------------------------------------------
def test_cle_sign_and_normalisation_by_gt_size():
    gt = np.array([100.0, 50.0, 20.0, 10.0])  # centre (110, 55)
    left = np.array([95.0, 50.0, 20.0, 10.0])  # proposal shifted 5 px left: centre (105, 55)
    np.testing.assert_allclose(center_location_error(gt, left), [5 / 20, 0.0])  # dx > 0, over w_G
    below = np.array([100.0, 52.0, 40.0, 4.0])  # centre (120, 54): right of and above the GT centre
    np.testing.assert_allclose(center_location_error(gt, below), [-10 / 20, 1 / 10])
    far = np.array([0.0, 0.0, 20.0, 10.0])
    np.testing.assert_allclose(center_location_error(gt, far, clamp=1.0), [1.0, 1.0])
    t = center_location_error(torch.tensor(gt), torch.tensor(left, requires_grad=True))
    assert isinstance(t, torch.Tensor)
    torch.testing.assert_close(t, torch.tensor([0.25, 0.0], dtype=torch.float64))
    assert center_error(gt, left) == pytest.approx(5.0)
    assert normalized_center_error(left, gt) == pytest.approx(0.25)


@pytest.mark.parametrize("gt", [[0, 0, 0, 5], [0, 0, 5, -1], [0, 0, float("nan"), 5], [0, 0, 5, float("inf")]])
def test_cle_rejects_degenerate_gt(gt):
    with pytest.raises(ValueError, match="gt"):
        center_location_error(np.array(gt, dtype=float), np.array([0, 0, 5, 5.0]))
    with pytest.raises(ValueError, match="gt"):
        normalized_center_error(np.array([0, 0, 5, 5.0]), np.array(gt, dtype=float))
    with pytest.raises(ValueError, match="gt"):
        center_location_error(torch.tensor(gt, dtype=torch.float64), torch.tensor([0, 0, 5, 5.0], dtype=torch.float64))


def test_cle_rejects_non_finite_prediction():
    with pytest.raises(ValueError, match="pred"):
        center_location_error(np.array([0, 0, 5, 5.0]), np.array([np.nan, 0, 5, 5.0]))


# --------------------------------------------------------------------------------------------------
# crop transform and sample_crop
# --------------------------------------------------------------------------------------------------
def test_crop_transform_round_trips_boxes_exactly(rng):
    T = crop_transform((321.7, 140.2), (23.0, 17.0), search_area_factor=5.0, output_size=288)
    assert T.side == pytest.approx(5.0 * math.sqrt(23 * 17))
    assert T.scale == pytest.approx(288 / T.side)
    boxes = _random_boxes(rng, (10,)) + np.array([250, 100, 0, 0])
    np.testing.assert_allclose(T.box_to_image(T.box_to_crop(boxes)), boxes, atol=1e-10)
    np.testing.assert_allclose(T.box_to_crop(T.box_to_image(boxes)), boxes, atol=1e-10)
    # The target box lands centred in the crop with side 288/5 * its aspect.
    target = np.array([321.7 - 11.5, 140.2 - 8.5, 23.0, 17.0])
    c = T.box_to_crop(target)
    np.testing.assert_allclose(xywh_to_cxcywh(c)[:2], [144.0, 144.0], atol=1e-10)
    np.testing.assert_allclose(c[2] * c[3], (288 / 5) ** 2, rtol=1e-12)
    pts = rng.uniform(0, 500, (7, 2))
    np.testing.assert_allclose(T.points_to_image(T.points_to_crop(pts)), pts, atol=1e-10)
    tb = torch.tensor(boxes)
    assert isinstance(T.box_to_crop(tb), torch.Tensor)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"target_wh": (0.0, 5.0)}, "target_wh"),
        ({"target_wh": (float("nan"), 5.0)}, "target_wh"),
        ({"center": (float("inf"), 3.0)}, "center"),
        ({"search_area_factor": 0.0}, "search_area_factor"),
        ({"search_area_factor": float("nan")}, "search_area_factor"),
        ({"output_size": 0}, "output_size"),
        ({"output_size": 12.5}, "output_size"),
    ],
)
def test_crop_transform_bad_arguments(kwargs, match):
    args = {"center": (10.0, 10.0), "target_wh": (5.0, 5.0), "search_area_factor": 5.0, "output_size": 64}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        crop_transform(**args)


def _centroid(a: np.ndarray) -> tuple[float, float]:
    """Intensity centroid in continuous coordinates (pixel i's centre at i + 0.5)."""
    a = a.astype(np.float64)
    if a.ndim == 3:
        a = a.mean(axis=2)
    ys, xs = np.mgrid[: a.shape[0], : a.shape[1]]
    m = a.sum()
    return float(((xs + 0.5) * a).sum() / m), float(((ys + 0.5) * a).sum() / m)


@pytest.mark.parametrize("side, out", [(40.0, 288), (288.0, 288), (97.3, 64), (2000.0, 288), (3100.0, 100)])
def test_sample_crop_puts_a_bright_box_where_the_transform_says(rng, side, out):
    H, W = 1400, 1800
    img = np.zeros((H, W, 3), np.uint8)
    size = max(1, int(side / 12))  # big enough to survive the strongest downscale
    x0, y0 = int(rng.integers(300, W - 300)), int(rng.integers(300, H - 300))
    img[y0 : y0 + size, x0 : x0 + size] = 255
    center = (x0 + size / 2 + rng.uniform(-side / 8, side / 8), y0 + size / 2 + rng.uniform(-side / 8, side / 8))
    T = CropTransform(center, side, out)
    crop = sample_crop(img, T)
    assert crop.shape == (out, out, 3) and crop.dtype == np.uint8
    want = T.points_to_crop(np.array([x0 + size / 2, y0 + size / 2]))
    got = _centroid(crop)
    assert got == pytest.approx(tuple(want), abs=0.1)
    # Mass is kept (area averaging, no aliasing away of the box).
    mass = crop.astype(np.float64).mean(axis=2).sum() / 255
    assert mass == pytest.approx(size * size * T.scale**2, rel=0.05)


def test_sample_crop_single_bright_pixel_upscaled(rng):
    img = np.zeros((60, 80), np.uint8)
    img[23, 41] = 255  # covers [41, 42) x [23, 24), centre (41.5, 23.5)
    T = CropTransform((40.3, 25.1), 16.0, 128)  # 8x upscale
    crop = sample_crop(img, T, antialias=True)
    assert crop.shape == (128, 128)  # grayscale in, grayscale out
    iy, ix = np.unravel_index(np.argmax(crop), crop.shape)
    want = T.points_to_crop(np.array([41.5, 23.5]))
    assert abs(ix + 0.5 - want[0]) <= 4.0 and abs(iy + 0.5 - want[1]) <= 4.0
    # cv2 quantises source coordinates to 1/32 px: 0.25 crop px at 8x.
    assert _centroid(crop) == pytest.approx(tuple(want), abs=0.25)


def test_sample_crop_grayscale_shapes_and_dtypes():
    g2 = np.zeros((50, 60), np.uint8)
    g3 = np.zeros((50, 60, 1), np.uint8)
    f = np.random.default_rng(0).random((50, 60, 3)).astype(np.float32)
    T = CropTransform((30.0, 25.0), 300.0, 16)  # antialias path
    assert sample_crop(g2, T).shape == (16, 16)
    assert sample_crop(g3, T).shape == (16, 16, 1)
    out = sample_crop(f, T)
    assert out.shape == (16, 16, 3) and out.dtype == np.float32
    with pytest.raises(ValueError, match="image"):
        sample_crop(np.zeros((5, 5, 2), np.uint8), T)
    with pytest.raises(ValueError, match="image"):
        sample_crop([[1, 2], [3, 4]], T)


def test_sample_crop_replicates_the_border_outside_the_image():
    img = np.tile((np.arange(100) * 2).astype(np.uint8)[None, :, None], (50, 1, 3))  # value 2*x
    img[:, :, 1] = (np.arange(50) * 4).astype(np.uint8)[:, None]  # green = 4*y
    T = CropTransform((10.0, 25.0), 40.0, 40)  # 1:1, window x in [-10, 30), y in [5, 45)
    crop = sample_crop(img, T)
    np.testing.assert_array_equal(crop[:, :10, 0], 0)  # left of the image: column 0 repeated
    np.testing.assert_array_equal(crop[0, 10:, 0], (np.arange(30) * 2).astype(np.uint8))
    np.testing.assert_array_equal(crop[:, 0, 1], (np.arange(5, 45) * 4).astype(np.uint8))
    T2 = CropTransform((-500.0, -500.0), 100.0, 20)  # entirely outside: the corner pixel everywhere
    np.testing.assert_array_equal(sample_crop(img, T2), np.broadcast_to(img[0, 0], (20, 20, 3)))
    # Strong downscale of a window hanging over two sides: the antialias path replicates too.
    T3 = CropTransform((95.0, 45.0), 400.0, 40)
    crop3 = sample_crop(img, T3)
    right = crop3[:, 25:, 0].astype(int)
    assert np.all(np.abs(right - int(img[0, -1, 0])) <= 10)


def test_sample_crop_antialias_prevents_aliasing():
    checker = ((np.indices((700, 700)).sum(0) % 2) * 255).astype(np.uint8)
    T = CropTransform((350.0, 350.0), 700.0, 100)  # 7x downscale
    smooth = sample_crop(checker, T).astype(int)
    aliased = sample_crop(checker, T, antialias=False).astype(int)
    assert np.abs(smooth - 127.5).max() <= 20  # averaged to mid-grey
    assert np.abs(aliased - 127.5).max() > 100  # point sampling hits black or white


# --------------------------------------------------------------------------------------------------
# Algorithm 1
# --------------------------------------------------------------------------------------------------
def test_proposals_meet_min_iou_and_report_their_iou(rng):
    box = np.array([120.0, 80.0, 58.0, 40.0])
    props, ious = generate_proposals(box, 16, 0.1, 20, rng)
    assert props.shape == (16, 4) and ious.shape == (16,)
    assert np.all(ious >= 0.1)
    np.testing.assert_allclose(ious, box_iou(props, box), atol=1e-12)
    assert np.all(props[:, 2:] > 0)
    ref, ref_ious = generate_proposals(box, 7, 0.8, 200, rng)
    assert np.mean(ref_ious >= 0.8) >= 5 / 7  # the best-draw fallback is rare at T2 = 0.8
    np.testing.assert_allclose(ref_ious, box_iou(ref, box), atol=1e-12)


def test_proposals_are_reproducible_and_seed_dependent():
    box = [10.0, 20.0, 30.0, 40.0]
    a = generate_proposals(box, 8, 0.5, 50, 123)
    b = generate_proposals(box, 8, 0.5, 50, np.random.default_rng(123))
    c = generate_proposals(box, 8, 0.5, 50, 124)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def _draws(box, num, max_iter, seed, sigma_factors, integer_rounding=True):
    """Every candidate Algorithm 1 draws, rebuilt from the documented noise model (same RNG order)."""
    b = np.asarray(box, dtype=np.float64)
    rng = np.random.default_rng(seed)
    sig = np.asarray(sigma_factors)[rng.integers(0, len(sigma_factors), size=num)]
    p = (sig * math.sqrt(b[2] * b[3]))[:, None]
    noise = rng.standard_normal((num, max_iter, 4))
    fallback = rng.uniform(0.15, 0.5, size=(num, max_iter, 4))
    cx, cy = b[0] + b[2] / 2 + p * noise[..., 0], b[1] + b[3] / 2 + p * noise[..., 1]
    w, h = b[2] + p * noise[..., 2], b[3] + p * noise[..., 3]
    w = np.where(w <= 1, b[2] * fallback[..., 0], w)
    h = np.where(h <= 1, b[3] * fallback[..., 1], h)
    cand = np.stack([cx - w / 2, cy - h / 2, w, h], -1)
    if integer_rounding:
        cand = np.round(cand)
        cand[..., 2] = np.where(cand[..., 2] <= 1, b[2] * fallback[..., 2], cand[..., 2])
        cand[..., 3] = np.where(cand[..., 3] <= 1, b[3] * fallback[..., 3], cand[..., 3])
    return cand, box_iou(cand, b)


@pytest.mark.parametrize("on_exhaust", ["best", "last"])
def test_exhaustion_keeps_best_or_last_draw(on_exhaust):
    box = [100.0, 100.0, 50.0, 30.0]
    sigmas = (0.3,)
    # IoU >= 0.97 with sigma 0.3 practically never happens in 5 draws.
    props, ious = generate_proposals(box, 12, 0.97, 5, 7, sigma_factors=sigmas, on_exhaust=on_exhaust)
    cand, cand_iou = _draws(box, 12, 5, 7, sigmas)
    for i in range(12):
        passed = np.nonzero(cand_iou[i] >= 0.97)[0]
        if passed.size:
            k = passed[0]
        else:
            k = int(np.argmax(cand_iou[i])) if on_exhaust == "best" else 4
        np.testing.assert_array_equal(props[i], cand[i, k])
        assert ious[i] == cand_iou[i, k]
    if on_exhaust == "best":
        np.testing.assert_array_equal(ious, np.where((cand_iou >= 0.97).any(1), ious, cand_iou.max(1)))


def test_first_passing_draw_is_kept():
    box = [0.0, 0.0, 40.0, 40.0]
    props, ious = generate_proposals(box, 10, 0.6, 30, 3, sigma_factors=(0.1, 0.2, 0.3))
    cand, cand_iou = _draws(box, 10, 30, 3, (0.1, 0.2, 0.3))
    for i in range(10):
        k = int(np.argmax(cand_iou[i] >= 0.6))
        np.testing.assert_array_equal(props[i], cand[i, k])


@pytest.mark.parametrize(
    "box",
    [[0, 0, float("nan"), 5], [0, 0, 5, float("inf")], [0, 0, 0, 5], [0, 0, 5, -2], [0, 0, 5], [[0, 0, 5, 5], [1, 1, 2, 2]], "abcd"],
)
def test_bad_boxes_raise_value_error_naming_box(box):
    with pytest.raises(ValueError, match="box"):
        generate_proposals(box, 4, 0.5, 10, 0)
    with pytest.raises(ValueError, match="target"):
        as_box(box, "target")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num": -1}, "num"),
        ({"num": 2.5}, "num"),
        ({"max_iter": 0}, "max_iter"),
        ({"min_iou": 1.5}, "min_iou"),
        ({"on_exhaust": "first"}, "on_exhaust"),
        ({"sigma_factors": ()}, "sigma_factors"),
        ({"sigma_factors": (0.1, -0.2)}, "sigma_factors"),
    ],
)
def test_bad_proposal_arguments(kwargs, match):
    args = {"box": [0, 0, 10, 10], "num": 4, "min_iou": 0.5, "max_iter": 10, "rng": 0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        generate_proposals(**args)


def test_zero_proposals():
    p, i = generate_proposals([0, 0, 10, 10], 0, 0.5, 10, 0)
    assert p.shape == (0, 4) and i.shape == (0,)


def test_validate_box():
    validate_box(torch.tensor([[0.0, 0.0, 1.0, 2.0]]))
    with pytest.raises(ValueError, match="boxes"):
        validate_box(torch.tensor([[0.0, 0.0, 0.0, 2.0]]), "boxes")
