"""OPE metrics: parity with the got10k toolkit, hand-checked thresholds and absent-frame rules."""
from __future__ import annotations

import numpy as np
import pytest

from comet_tracker.eval.metrics import (
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
    SIZE_ERROR_KEYS,
    SUCCESS_THRESHOLDS,
    FrameErrors,
    curves_from_errors,
    dataset_family,
    frame_errors,
    frames_per_second,
    mean_curves,
    mean_size_errors,
    pooled_curves,
    sequence_curves,
    size_errors,
    size_log_ratios,
    target_size,
)

got10k_metrics = pytest.importorskip("got10k.utils.metrics")
got10k_otb = pytest.importorskip("got10k.experiments.otb")
got10k_uav = pytest.importorskip("got10k.experiments.uav123")


def _got10k_experiment(cls):
    """A got10k experiment object without its dataset (only the curve code is used)."""
    exp = object.__new__(cls)
    exp.nbins_iou = 21
    exp.nbins_ce = 51
    return exp


def _random_sequence(rng: np.random.Generator, n: int, integer: bool) -> tuple[np.ndarray, np.ndarray]:
    """GT following a random walk and predictions scattered around it (some far off, some exact)."""
    size = rng.uniform(6, 60, size=2)
    pos = rng.uniform(50, 400, size=2) + np.cumsum(rng.normal(0, 3, size=(n, 2)), axis=0)
    wh = size * np.exp(np.cumsum(rng.normal(0, 0.02, size=(n, 2)), axis=0))
    gt = np.concatenate([pos, wh], axis=1)
    noise = rng.normal(0, 1, size=(n, 4)) * np.array([8, 8, 0.2 * wh.mean(), 0.2 * wh.mean()])
    far = rng.random(n) < 0.15
    noise[far, :2] += rng.uniform(30, 120, size=(far.sum(), 2))
    pred = gt + noise
    pred[:, 2:] = np.maximum(pred[:, 2:], 1.0)
    exact = rng.random(n) < 0.1
    pred[exact] = gt[exact]
    if integer:  # whole-pixel boxes, as in real annotations: exact ties at thresholds become possible
        gt, pred = np.round(gt), np.round(pred)
        gt[:, 2:] = np.maximum(gt[:, 2:], 1)
        pred[:, 2:] = np.maximum(pred[:, 2:], 1)
    return pred, gt


def test_parity_with_got10k_otb_curves():
    rng = np.random.default_rng(7)
    exp = _got10k_experiment(got10k_otb.ExperimentOTB)
    ours, theirs_succ, theirs_prec = [], [], []
    for k in range(8):
        pred, gt = _random_sequence(rng, int(rng.integers(20, 300)), integer=k % 2 == 1)
        boxes = pred.copy()
        boxes[0] = gt[0]  # what got10k's report() does before scoring
        ious = got10k_metrics.rect_iou(boxes, gt)
        ces = got10k_metrics.center_error(boxes, gt)
        succ, prec = exp._calc_curves(ious, ces)
        c = sequence_curves(pred, gt)
        np.testing.assert_allclose(c.success, succ, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.precision, prec, rtol=0, atol=1e-9)
        assert c.auc == pytest.approx(float(np.mean(succ)), abs=1e-9)  # got10k 'success_score'
        assert c.precision_score == pytest.approx(float(prec[20]), abs=1e-9)  # 'precision_score'
        assert c.success_rate == pytest.approx(float(succ[exp.nbins_iou // 2]), abs=1e-9)  # 'success_rate'
        ours.append(c)
        theirs_succ.append(succ)
        theirs_prec.append(prec)
    overall = mean_curves(ours)
    np.testing.assert_allclose(overall.success, np.mean(theirs_succ, axis=0), rtol=0, atol=1e-9)
    np.testing.assert_allclose(overall.precision, np.mean(theirs_prec, axis=0), rtol=0, atol=1e-9)
    # the thresholds are got10k's
    np.testing.assert_array_equal(SUCCESS_THRESHOLDS, np.linspace(0, 1, exp.nbins_iou))
    np.testing.assert_array_equal(PRECISION_THRESHOLDS, np.arange(0, exp.nbins_ce))


def test_parity_with_got10k_iou_and_center_error():
    rng = np.random.default_rng(3)
    pred, gt = _random_sequence(rng, 500, integer=False)
    err = frame_errors(pred, gt, include_first=False)
    # frame 0 is replaced by the GT in both; compare the rest elementwise
    np.testing.assert_allclose(err.iou[1:], got10k_metrics.rect_iou(pred[1:], gt[1:]), rtol=0, atol=1e-9)
    np.testing.assert_allclose(err.center_error[1:], got10k_metrics.center_error(pred[1:], gt[1:]), rtol=0,
                               atol=1e-9)


def test_parity_with_got10k_uav123_nan_frames():
    rng = np.random.default_rng(11)
    exp = _got10k_experiment(got10k_uav.ExperimentUAV123)
    for _ in range(4):
        pred, gt = _random_sequence(rng, 120, integer=True)
        gt[rng.random(120) < 0.2] = np.nan
        gt[0] = np.round(gt[0]) if np.isfinite(gt[0]).all() else [10, 10, 20, 20]
        boxes = pred.copy()
        boxes[0] = gt[0]
        ious, ces = exp._calc_metrics(boxes, gt)
        succ, prec = exp._calc_curves(ious, ces)
        c = sequence_curves(pred, gt, absent="exclude", dataset="uav123")
        np.testing.assert_allclose(c.success, succ, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.precision, prec, rtol=0, atol=1e-9)
        assert c.frames == int(np.isfinite(gt).all(axis=1).sum())


# --------------------------------------------------------------------------------------------------
# hand-checked examples
# --------------------------------------------------------------------------------------------------
GT = np.array([10.0, 10.0, 10.0, 10.0])


def _two_frames(pred_box, gt_box=GT):
    """Frame 0 is the init frame (always right); frame 1 carries the case under test."""
    gt = np.stack([gt_box, gt_box])
    pred = np.stack([gt_box, np.asarray(pred_box, dtype=float)])
    return pred, gt


def test_success_is_strictly_greater():
    pred, gt = _two_frames([10, 10, 10, 5])  # IoU exactly 0.5
    err = frame_errors(pred, gt)
    assert err.iou[1] == 0.5
    c = curves_from_errors(err)
    assert SUCCESS_THRESHOLDS.size == 21
    assert c.success[10] == 0.5  # frame 1 fails IoU > 0.5; only the init frame passes
    assert c.success[9] == 1.0  # both pass IoU > 0.45
    assert c.success[20] == 0.0  # IoU > 1 never holds, not even for the init frame
    # AUC = mean of 21 values: init frame passes 20 thresholds (0..0.95), frame 1 passes 10 (0..0.45)
    assert c.auc == pytest.approx((20 + 10) / 2 / 21)
    assert c.success_rate == 0.5


def test_precision_is_inclusive_at_20px():
    pred, gt = _two_frames([22, 26, 10, 10])  # centre moved by (12, 16): error exactly 20
    c = sequence_curves(pred, gt)
    assert c.precision[20] == 1.0
    assert c.precision[19] == 0.5
    assert c.precision_score == 1.0
    assert PRECISION_THRESHOLDS[0] == 0 and PRECISION_THRESHOLDS[-1] == 50 and PRECISION_THRESHOLDS.size == 51


def test_normalised_precision_at_0_2():
    gt_box = np.array([0.0, 0.0, 10.0, 20.0])
    pred, gt = _two_frames([2, 0, 10, 20], gt_box)  # (2/10, 0/20): normalised error exactly 0.2
    c = sequence_curves(pred, gt)
    assert NORM_PRECISION_THRESHOLDS[20] == pytest.approx(0.2)
    assert c.norm_precision_score == 1.0
    assert c.norm_precision[19] == 0.5
    pred, gt = _two_frames([0, 5, 10, 20], gt_box)  # (0, 5/20) = 0.25
    c = sequence_curves(pred, gt)
    assert c.norm_precision_score == 0.5 and c.norm_precision[25] == 1.0


def test_center_convention_is_x_plus_half_w():
    # Same top-left, different widths: centres differ by half the width difference.
    pred, gt = _two_frames([10, 10, 30, 10])
    err = frame_errors(pred, gt)
    assert err.center_error[1] == pytest.approx(10.0)


def test_first_frame_is_forced_to_ground_truth():
    gt = np.tile(GT, (3, 1))
    pred = np.array([[200.0, 200, 5, 5], [10, 10, 10, 10], [200, 200, 5, 5]])
    c = sequence_curves(pred, gt)
    assert c.precision_score == pytest.approx(2 / 3)
    c = sequence_curves(pred, gt, include_first=False)  # GOT-10k: score from frame 1 on
    assert c.precision_score == 0.5 and c.frames == 2


def _absent_case():
    """5 frames: init, hit, absent (NaN GT), miss, absent (zero GT), with predictions on every frame."""
    gt = np.array([GT, GT, [np.nan] * 4, GT, [0, 0, 0, 0]], dtype=float)
    pred = np.array([GT, GT, GT, [100, 100, 10, 10], GT], dtype=float)
    return pred, gt


def test_absent_frames_excluded_by_default():
    pred, gt = _absent_case()
    c = sequence_curves(pred, gt)
    assert c.frames == 3
    assert c.precision_score == pytest.approx(2 / 3)
    assert c.success_rate == pytest.approx(2 / 3)
    assert c.norm_precision_score == pytest.approx(2 / 3)


def test_absent_frames_fail():
    pred, gt = _absent_case()
    c = sequence_curves(pred, gt, absent="fail")
    assert c.frames == 5
    assert c.precision_score == pytest.approx(2 / 5)
    assert c.success_rate == pytest.approx(2 / 5)
    assert c.norm_precision_score == pytest.approx(2 / 5)


def test_absent_frames_pytracking_uav_quirk():
    pred, gt = _absent_case()
    assert dataset_family("uav123") == "uav" and dataset_family("UAV20L") == "uav"
    c = sequence_curves(pred, gt, absent="pytracking", dataset="uav123")
    assert c.frames == 5  # denominator: every frame
    assert c.precision_score == pytest.approx(4 / 5)  # absent frames pass precision (error -1)
    assert c.norm_precision_score == pytest.approx(4 / 5)
    assert c.success_rate == pytest.approx(2 / 5)  # and fail success (IoU -1)


def test_absent_frames_pytracking_lasot_and_otb():
    pred, gt = _absent_case()
    visible = np.array([True, True, True, False, True])  # frame 3: fully occluded (LaSOT)
    c = sequence_curves(pred, gt, visible, absent="pytracking", dataset="lasot")
    assert c.frames == 5
    assert c.precision_score == pytest.approx(2 / 5)
    assert c.success_rate == pytest.approx(2 / 5)
    c = sequence_curves(pred, gt, absent="pytracking", dataset="otb")
    assert c.frames == 3 and c.precision_score == pytest.approx(2 / 3)
    c = sequence_curves(pred, gt, visible, absent="exclude")
    assert c.frames == 2 and c.precision_score == 1.0


def test_pytracking_zero_size_prediction_takes_previous_box():
    gt = np.tile(GT, (3, 1))
    pred = np.array([GT, GT, [50, 50, 0, 0]], dtype=float)
    assert sequence_curves(pred, gt).success_rate == pytest.approx(2 / 3)
    assert sequence_curves(pred, gt, absent="pytracking", dataset="otb").success_rate == 1.0


def test_missing_prediction_fails_every_threshold():
    gt = np.tile(GT, (4, 1))
    pred = np.array([GT, GT, [np.nan] * 4, [np.nan] * 4])
    c = sequence_curves(pred, gt)
    assert c.precision[-1] == 0.5 and c.success[0] == 0.5 and c.norm_precision[-1] == 0.5


def test_overall_is_mean_of_sequence_curves_not_pooled_frames():
    long_gt = np.tile(GT, (8, 1))
    long_pred = long_gt.copy()  # 8/8 right
    short_gt = np.tile(GT, (2, 1))
    short_pred = np.array([GT, [100, 100, 10, 10]])  # 1/2 right
    a = sequence_curves(long_pred, long_gt)
    b = sequence_curves(short_pred, short_gt)
    assert mean_curves([a, b]).precision_score == pytest.approx(0.75)
    pooled = pooled_curves([frame_errors(long_pred, long_gt), frame_errors(short_pred, short_gt)])
    assert pooled.precision_score == pytest.approx(9 / 10)


def test_fps_and_target_size():
    assert frames_per_second([0.5, 0.25, 0.25]) == pytest.approx(3.0)
    assert frames_per_second([0.0, np.nan]) is None
    assert frames_per_second(None) is None
    s = target_size(np.array([[0, 0, 4, 9], [0, 0, np.nan, 1], [0, 0, 0, 5]]))
    assert s[0] == 6.0 and np.isnan(s[1]) and np.isnan(s[2])


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="absent"):
        frame_errors(np.zeros((2, 4)), np.ones((2, 4)), absent="ignore")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seqA: 3 predicted boxes for 2"):
        frame_errors(np.ones((3, 4)), np.ones((2, 4)), name="seqA")
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        frame_errors(np.ones((2, 3)), np.ones((2, 4)))
    gt = np.array([GT, [np.nan] * 4])
    with pytest.raises(ValueError, match="no frame with a valid ground truth"):
        sequence_curves(gt.copy(), gt, include_first=False)


def test_identical_float_boxes_never_pass_iou_threshold_one():
    # (x + w) - x rounds above w for these values, so an unclipped IoU would be 1 + 1 ulp.
    box = np.array([191.0885061964363, 80.9360141291611, 12.292057180858407, 4.958290658558728])
    gt = np.stack([box, box])
    err = frame_errors(gt.copy(), gt)
    assert err.iou.max() <= 1.0
    assert curves_from_errors(err).success[-1] == 0.0


# --------------------------------------------------------------------------------------------------
# box-size errors
# --------------------------------------------------------------------------------------------------
LOG2 = float(np.log(2.0))


def _scaled(gt: np.ndarray, log_area: np.ndarray, log_aspect: np.ndarray) -> np.ndarray:
    """Predictions centred on ``gt`` whose area and w/h are off by exactly ``exp(log_area)``, ``exp(log_aspect)``."""
    w = gt[:, 2] * np.exp((log_area + log_aspect) / 2)
    h = gt[:, 3] * np.exp((log_area - log_aspect) / 2)
    cx, cy = gt[:, 0] + gt[:, 2] / 2, gt[:, 1] + gt[:, 3] / 2
    return np.stack([cx - w / 2, cy - h / 2, w, h], axis=1)


def test_half_area_on_every_frame_gives_log2_and_negative_bias():
    gt = np.tile([10.0, 10.0, 20.0, 10.0], (6, 1))
    pred = _scaled(gt, np.full(6, -LOG2), np.zeros(6))  # area / 2, same w/h: boxes too small
    e = size_errors(frame_errors(pred, gt, include_first=False))  # frames 1..5, all half the area
    assert e.frames == 5 and e.invalid_frames == 0 and e.missing_frames == 0
    assert e.log_area_median == pytest.approx(LOG2)
    assert e.log_area_p90 == pytest.approx(LOG2)
    assert e.log_area_bias == pytest.approx(-LOG2)  # negative: shrinking
    assert e.aspect_median == pytest.approx(0.0, abs=1e-12)
    assert list(e.scores()) == list(SIZE_ERROR_KEYS)
    # twice the area: same magnitude, positive bias
    grow = size_errors(frame_errors(_scaled(gt, np.full(6, LOG2), np.zeros(6)), gt, include_first=False))
    assert grow.log_area_median == pytest.approx(LOG2) and grow.log_area_bias == pytest.approx(LOG2)
    # the init frame (prediction = GT, error 0) counts where the curves count it
    a, r, _, _ = size_log_ratios(frame_errors(pred, gt))
    assert a[0] == 0.0 and r[0] == 0.0 and a[1] == pytest.approx(-LOG2)


def test_aspect_error_of_two_on_some_frames():
    gt = np.tile([0.0, 0.0, 20.0, 10.0], (6, 1))
    # frames 1..5: three with w/h doubled (same area), one with w/h halved, one exact
    log_aspect = np.array([0.0, LOG2, LOG2, -LOG2, LOG2, 0.0])
    pred = _scaled(gt, np.zeros(6), log_aspect)
    assert pred[1, 2] / pred[1, 3] == pytest.approx(4.0)  # GT w/h is 2: twice as elongated
    e = size_errors(frame_errors(pred, gt, include_first=False))
    assert e.frames == 5
    assert e.aspect_median == pytest.approx(LOG2)  # |r| = log2 on 4 of 5 frames
    assert np.exp(e.aspect_median) == pytest.approx(2.0)  # exp() is the factor
    assert e.log_area_median == pytest.approx(0.0, abs=1e-12)
    assert e.log_area_bias == pytest.approx(0.0, abs=1e-12)
    # a pure size error is no aspect error, and a box 2x too wide is both (area x2, w/h x2)
    wide = gt.copy()
    wide[1:, 2] *= 2
    e = size_errors(frame_errors(wide, gt, include_first=False))
    assert e.log_area_median == pytest.approx(LOG2) and e.aspect_median == pytest.approx(LOG2)


def test_percentile_median_and_signed_bias_by_hand():
    gt = np.tile([5.0, 5.0, 8.0, 16.0], (11, 1))
    a = np.array([0.0, -0.1, 0.2, -0.3, 0.4, -0.5, 0.6, -0.7, 0.8, -0.9, 1.0])  # frames 1..10
    e = size_errors(frame_errors(_scaled(gt, a, np.zeros(11)), gt, include_first=False))
    assert e.frames == 10
    # |a| = 0.1, 0.2, ..., 1.0: median (0.5 + 0.6) / 2; p90 at rank 0.9 * 9 = 8.1 -> 0.9 + 0.1 * 0.1
    assert e.log_area_median == pytest.approx(0.55)
    assert e.log_area_p90 == pytest.approx(0.91)
    # signed: -0.9 -0.7 -0.5 -0.3 -0.1 | 0.2 0.4 0.6 0.8 1.0 -> median (-0.1 + 0.2) / 2
    assert e.log_area_bias == pytest.approx(0.05)


def test_size_errors_exclude_absent_zero_size_and_missing_frames():
    gt = np.tile([10.0, 10.0, 10.0, 10.0], (7, 1))
    gt[2] = np.nan  # absent target: never usable, never counted
    gt[6] = [0, 0, 0, 0]  # folder-format absent row
    pred = _scaled(gt, np.full(7, -LOG2), np.zeros(7))
    pred[2] = [10, 10, 5, 5]
    pred[3] = [10, 10, 0, 10]  # zero width
    pred[4] = [10, 10, 10, -3]  # negative height
    pred[5] = np.nan  # no prediction
    pred[6] = [10, 10, 5, 5]
    e = size_errors(frame_errors(pred, gt))
    # usable: frame 0 (init, error 0) and frame 1 (half area)
    assert (e.frames, e.invalid_frames, e.missing_frames) == (2, 2, 1)
    assert e.log_area_median == pytest.approx(LOG2 / 2)
    assert e.log_area_bias == pytest.approx(-LOG2 / 2)
    assert e.log_area_p90 == pytest.approx(0.9 * LOG2)
    assert e.usable and e.items == 1 and e.skipped == 0
    assert e.counts() == {"size_frames": 2, "size_invalid_frames": 2, "size_missing_frames": 1}
    # pytracking's rule replaces the zero-width box by the previous prediction: it becomes usable
    pyt = size_errors(frame_errors(pred, gt, absent="pytracking", dataset="otb"))
    assert pyt.frames == 3 and pyt.invalid_frames == 1


def test_no_usable_frame_is_nan_and_null_and_skipped_in_the_mean():
    gt = np.tile([10.0, 10.0, 10.0, 10.0], (4, 1))
    dead = gt.copy()
    dead[1:, 2:] = 0.0  # every scored frame has a zero-size prediction
    none = size_errors(frame_errors(dead, gt, include_first=False))
    assert not none.usable and none.frames == 0 and none.invalid_frames == 3
    assert all(np.isnan(v) for v in none.values())
    assert none.scores() == {k: None for k in SIZE_ERROR_KEYS}  # JSON null, not NaN
    assert (none.items, none.skipped) == (0, 1)

    half = size_errors(frame_errors(_scaled(gt, np.full(4, -LOG2), np.zeros(4)), gt, include_first=False))
    exact = size_errors(frame_errors(gt.copy(), gt, include_first=False))
    m = mean_size_errors([half, none, exact])
    assert m.usable and (m.items, m.skipped) == (2, 1)  # the sequence without frames is skipped, and counted
    assert m.log_area_median == pytest.approx(LOG2 / 2)  # mean over sequences, not pooled frames
    assert m.log_area_bias == pytest.approx(-LOG2 / 2)
    assert (m.frames, m.invalid_frames) == (6, 3)
    all_none = mean_size_errors([none, none])
    assert not all_none.usable and (all_none.items, all_none.skipped) == (0, 2)
    assert all(v is None for v in all_none.scores().values())
    with pytest.raises(ValueError, match="no size figures"):
        mean_size_errors([])


def test_overall_size_is_mean_over_sequences_not_pooled_frames():
    long_gt = np.tile(GT, (9, 1))
    short_gt = np.tile(GT, (3, 1))
    long_e = size_errors(frame_errors(long_gt.copy(), long_gt, include_first=False))  # 8 exact frames
    short_e = size_errors(frame_errors(_scaled(short_gt, np.full(3, LOG2), np.zeros(3)), short_gt,
                                       include_first=False))  # 2 frames at twice the area
    m = mean_size_errors([long_e, short_e])
    assert m.log_area_median == pytest.approx(LOG2 / 2)  # pooled frames would give a median of 0
    assert m.frames == 10


def test_size_errors_need_predictions():
    e = frame_errors(np.tile(GT, (2, 1)), np.tile(GT, (2, 1)))
    bare = FrameErrors(e.iou, e.center_error, e.norm_center_error, e.counted, e.valid, e.gt)
    with pytest.raises(ValueError, match="no predictions"):
        size_errors(bare)


def test_lost_state_counts_against_visibility_and_iou():
    from comet_tracker.eval.metrics import LostStateCounts, lost_state_counts

    gt = np.array([[10, 10, 10, 10]] * 6, dtype=float)
    visible = np.array([True, True, True, False, True, True])
    pred = gt.copy()
    pred[2] = [40, 40, 10, 10]  # IoU 0: truly lost although visible
    pred[5] = [11, 10, 10, 10]  # IoU 0.82: found
    states = ["init", "tracked", "lost", "lost", "lost", "tracked"]
    c = lost_state_counts(states, pred, gt, visible)
    # frames 1..5: truly lost = {2 (IoU 0), 3 (absent)}; said lost = {2, 3, 4}
    assert (c.frames, c.reported, c.actual, c.correct) == (5, 3, 2, 2)
    assert c.precision == pytest.approx(2 / 3) and c.recall == 1.0
    total = c + LostStateCounts(frames=4, reported=0, actual=1, correct=0)
    assert total.recall == pytest.approx(2 / 3) and np.isnan(LostStateCounts().precision)
