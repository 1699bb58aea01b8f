"""One-pass-evaluation (OPE) metrics of single-object tracking: precision, success, AUC, speed.

Definitions (OTB-2015, Wu et al.; the same numbers as the got10k toolkit and pytracking):

* **Precision curve**: for each threshold ``t`` in ``0, 1, ..., 50`` pixels, the fraction of frames
  whose centre error is ``<= t`` (inclusive). The reported precision **P@20** is the value at 20 px.
* **Normalised precision curve**: the same with both centres divided by the ground-truth ``(w, h)``
  before the distance is taken; thresholds ``0, 0.01, ..., 0.5``, reported at **0.2**.
* **Success curve**: for each of the 21 thresholds ``0, 0.05, ..., 1.0`` (``numpy.linspace(0, 1, 21)``,
  got10k's values), the fraction of frames whose IoU is **strictly greater** than the threshold. So a
  frame with IoU exactly 0.5 fails ``S@0.5`` and no frame ever passes the threshold 1.0 unless IoU > 1.
* **AUC** is the mean of those 21 success values (OTB's "area under the curve"; it converges to the
  average overlap as the number of thresholds grows). **Success rate** is the value at 0.5 (index 10);
  the COMET paper's "success" figures are this number.
* **Overall** figures follow OTB: the curves of each sequence are computed first and then averaged over
  sequences (every sequence weighs the same, whatever its length). The scores are read off the mean
  curve, which is the same as averaging the per-sequence scores because both steps are linear.
* **Multiple runs** of a stochastic tracker: the per-sequence curves are averaged over runs (the paper
  averages three runs).
* **Frames per second**: timed frames / total tracker time (initialisation included, image decoding
  excluded); overall figures divide the total frame count by the total time of all sequences.
  got10k instead averages per-frame speeds ``mean(1 / t)``, which over-weights fast frames.

Box convention and where pytracking differs
-------------------------------------------
Boxes are float ``xywh`` in continuous pixels (covering ``[x, x+w) x [y, y+h)``) and the centre is
``(x + w/2, y + h/2)`` (``comet_tracker.geometry``). pytracking and got10k use the inclusive-pixel
centre ``x + (w-1)/2`` and pytracking's IoU uses inclusive corners ``x2 = x + w - 1`` with ``+1`` on the
intersection side. This changes none of the numbers:

* centre error: both boxes shift by the same ``-1/2`` per axis, which cancels in the difference;
* normalised centre error: pytracking divides both shifted centres by the same GT ``(w, h)``, so the
  shift still cancels;
* IoU: ``min(x1+w1-1, x2+w2-1) - max(x1, x2) + 1`` equals ``min(x1+w1, x2+w2) - max(x1, x2)``; the areas
  are ``w*h`` in both. got10k adds machine epsilon to the union and clips to ``[0, 1]`` (a difference
  below 1e-15).

The conventions only diverge where a box is *converted*: a tracker that reports its state as an
inclusive-pixel centre and size and is then written as ``x = cx - (w-1)/2`` (pytracking trackers)
produces boxes 0.5 px off from the same state written as ``x = cx - w/2``. That is a property of the
tracker's output, not of these metrics.

Absent targets
--------------
A ground-truth frame is *valid* when its box is finite with ``w > 0`` and ``h > 0`` and the target is
visible (``Sequence.visible``: LaSOT full occlusion / out of view, GOT-10k absence, NaN rows of
UAV123, zero rows of the folder format). Three conventions are available (``absent=``):

``"exclude"`` (the default)
    Invalid frames are left out of numerator and denominator of every curve. This is what the got10k
    toolkit does for UAV123/UAV20L (it drops NaN rows) and for GOT-10k (``cover > 0``), and it is
    pytracking's rule for precision and success on OTB-style datasets. Each rate then reads "fraction of
    annotated frames on which the tracker was right". For datasets without absent frames (OTB, DTB70,
    the folder validation set) all conventions agree.
``"fail"``
    Invalid frames count in the denominator and fail every threshold (LaSOT protocol in pytracking;
    also what got10k's plain OTB experiment yields when a GT row is NaN, since NaN comparisons are false).
``"pytracking"``
    pytracking's ``calc_seq_err_robust`` per dataset family (``dataset=`` argument):

    * ``uav`` (uav123, uav20l, uav123_10fps): denominator = all frames; invalid frames *pass* precision
      and normalised precision (centre error set to -1) and fail success (IoU set to -1) [QUIRK kept];
    * ``lasot``: denominator = all frames; invalid frames fail all three;
    * otherwise: precision and success exclude invalid frames (as ``"exclude"``). pytracking also counts
      invalid frames as passes in the normalised-precision numerator while leaving them out of its
      denominator, which can push that rate above 1; we exclude them instead (documented deviation).
    * A prediction with ``w == 0`` or ``h == 0`` is replaced by the previous frame's prediction where
      the GT row is not NaN, as pytracking does. (Older pytracking versions also required ``x > 0`` and
      ``y > 0`` for a valid GT frame; the current code checks only ``w, h > 0``, as here.)

In every convention the first frame's prediction is replaced by the ground truth (both toolkits do
this; it is the initialisation box) and, by default, scored (``include_first=True``, OTB/pytracking);
GOT-10k scores from the second frame on (``include_first=False``).

A prediction row that is not finite means "no prediction" (e.g. padding of a too-short result file):
on a valid frame it fails every threshold. Zero- or negative-size predictions (outside the pytracking
rule) get IoU 0 and the centre error of their ``x + w/2`` point, as a zero-size box does in got10k.

Box-size errors
---------------
Centre error and IoU do not say *how* a box is wrong; a tracker that shrinks onto part of the target
(or grows onto the background) keeps a good centre error while its IoU decays. The size figures make
that visible. On every *usable* frame, i.e. a counted frame (the frames that enter the curves above)
with a valid ground truth and a finite prediction with ``w > 0`` and ``h > 0``:

* log area ratio ``a = log(pred_w * pred_h / (true_w * true_h))``;
* log aspect-ratio error ``r = log((pred_w / pred_h) / (true_w / true_h))``.

Per result (one run on one sequence):

* ``size_log_area_median``: median of ``|a|``; ``exp()`` of it is the typical factor by which the box
  area is off (0.693 = a factor of 2, too large or too small);
* ``size_log_area_p90``: 90th percentile of ``|a|`` (numpy's default linear interpolation between
  order statistics), the bad frames;
* ``size_log_area_bias``: median of the signed ``a``: **negative = boxes too small** (shrinking onto
  part of the target), positive = too large; ``exp()`` of it is the typical area factor;
* ``aspect_error_median``: median of ``|r|``; ``exp()`` of it is the factor by which the predicted
  ``w/h`` is off (0.693: twice or half as elongated as the target).

Frames are excluded, and counted, where the prediction has ``w <= 0`` or ``h <= 0``
(``size_invalid_frames``) or is not finite (``size_missing_frames``: no prediction); absent-target
frames are never usable, whatever the ``absent`` rule. Because the curves' frames are used, the init
frame (prediction = ground truth, ``a = r = 0``) is included exactly where the curves include it, and
under ``absent="pytracking"`` a zero-size prediction has already been replaced by the previous one. A
result without any usable frame has NaN figures.

Several runs of one sequence: the per-run figures are averaged over the runs that have usable frames.
**Overall** figures are the mean of the per-sequence figures (the OTB convention of the curves: every
sequence weighs the same), over the sequences that have usable frames; the others are skipped and
counted, so the overall figures are NaN only when no sequence has a usable frame. Frame counts are
totals over runs and sequences.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Literal, Optional, Sequence

import numpy as np

from ..geometry import box_iou, center_error, normalized_center_error

__all__ = [
    "PRECISION_THRESHOLDS",
    "NORM_PRECISION_THRESHOLDS",
    "SUCCESS_THRESHOLDS",
    "PRECISION_INDEX",
    "NORM_PRECISION_INDEX",
    "SUCCESS_RATE_INDEX",
    "ABSENT_RULES",
    "SIZE_BINS",
    "SIZE_ERROR_KEYS",
    "FrameErrors",
    "Curves",
    "SizeErrors",
    "dataset_family",
    "frame_errors",
    "curves_from_errors",
    "sequence_curves",
    "mean_curves",
    "pooled_curves",
    "frames_per_second",
    "target_size",
    "size_log_ratios",
    "size_errors",
    "mean_size_errors",
    "LOST_IOU",
    "LostStateCounts",
    "lost_state_counts",
    "lost_counts",
    "run_spread",
    "on_target_frames",
]

PRECISION_THRESHOLDS = np.arange(0, 51, dtype=np.float64)  # pixels, 0..50
NORM_PRECISION_THRESHOLDS = np.arange(0, 51, dtype=np.float64) / 100.0  # 0..0.5 step 0.01
SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)  # 0, 0.05, ..., 1
PRECISION_INDEX = 20  # P@20 px
NORM_PRECISION_INDEX = 20  # NP@0.2
SUCCESS_RATE_INDEX = 10  # S@IoU>0.5

AbsentRule = Literal["exclude", "fail", "pytracking"]
ABSENT_RULES: tuple[str, ...] = ("exclude", "fail", "pytracking")

# Target-size slices for the size table: sqrt(GT area) in pixels, [low, high).
SIZE_BINS: tuple[tuple[str, float, float], ...] = (
    ("<16px", 0.0, 16.0),
    ("16-32px", 16.0, 32.0),
    ("32-64px", 32.0, 64.0),
    (">=64px", 64.0, float("inf")),
)

# The four box-size figures (module docstring, "Box-size errors"), in metrics.json / table order.
SIZE_ERROR_KEYS: tuple[str, ...] = (
    "size_log_area_median",
    "size_log_area_p90",
    "size_log_area_bias",
    "aspect_error_median",
)

_UAV_FAMILY = {"uav", "uav123", "uav20l", "uav123_10fps"}


def dataset_family(dataset: Optional[str]) -> str:
    """pytracking's dataset family for the invalid-frame rules: ``"uav"``, ``"lasot"`` or ``"otb"``."""
    key = (dataset or "").lower().replace("-", "_").replace("@", "_")
    if key in _UAV_FAMILY:
        return "uav"
    if key == "lasot":
        return "lasot"
    return "otb"


@dataclass(frozen=True)
class FrameErrors:
    """Per-frame errors of one result against one ground truth, with the convention already applied.

    ``iou`` is -1 on frames that must fail every success threshold; ``center_error`` and
    ``norm_center_error`` are ``+inf`` on frames that must fail and -1 on frames that must pass every
    precision threshold. ``counted`` marks the frames in the denominator; ``valid`` the frames with a
    valid ground truth. ``gt`` is kept for slicing by target size; ``pred`` (the predictions as scored:
    frame 0 replaced by the ground truth, pytracking's zero-size substitution applied) for the box-size
    errors. ``pred`` is ``None`` only for objects built by hand without it.
    """

    iou: np.ndarray
    center_error: np.ndarray
    norm_center_error: np.ndarray
    counted: np.ndarray
    valid: np.ndarray
    gt: np.ndarray
    pred: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(self.iou.shape[0])


@dataclass(frozen=True)
class Curves:
    """Precision (51), normalised precision (51) and success (21) curves, as fractions in [0, 1].

    ``frames`` is the number of frames (or, for averaged curves, the total over the averaged items)
    that entered the denominators.
    """

    precision: np.ndarray
    norm_precision: np.ndarray
    success: np.ndarray
    frames: int

    @property
    def precision_score(self) -> float:
        """Precision at 20 px."""
        return float(self.precision[PRECISION_INDEX])

    @property
    def norm_precision_score(self) -> float:
        """Normalised precision at 0.2."""
        return float(self.norm_precision[NORM_PRECISION_INDEX])

    @property
    def success_rate(self) -> float:
        """Success rate at IoU > 0.5."""
        return float(self.success[SUCCESS_RATE_INDEX])

    @property
    def auc(self) -> float:
        """Mean of the 21 success values."""
        return float(np.mean(self.success))

    def scores(self) -> dict[str, float]:
        """The four headline numbers under the ``metrics.json`` keys."""
        return {
            "precision": self.precision_score,
            "norm_precision": self.norm_precision_score,
            "success_rate": self.success_rate,
            "auc": self.auc,
        }

    def to_dict(self) -> dict[str, list[float]]:
        return {
            "precision": [float(v) for v in self.precision],
            "norm_precision": [float(v) for v in self.norm_precision],
            "success": [float(v) for v in self.success],
        }


def _as_boxes(x: np.ndarray | Sequence, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected an (N, 4) array of x, y, w, h boxes") from None
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name}: expected an (N, 4) array of x, y, w, h boxes, got shape {arr.shape}")
    return arr


def frame_errors(
    pred: np.ndarray | Sequence,
    gt: np.ndarray | Sequence,
    visible: Optional[np.ndarray | Sequence] = None,
    *,
    absent: AbsentRule = "exclude",
    dataset: Optional[str] = None,
    include_first: bool = True,
    name: str = "sequence",
) -> FrameErrors:
    """Per-frame IoU and centre errors of ``pred`` against ``gt`` (both ``(N, 4)`` xywh).

    ``visible`` (``(N,)`` bool) marks frames where the target is visible; with ``None`` every frame
    with a finite, positive-size GT box is. ``absent`` and ``dataset`` choose the absent-target
    convention (module docstring). ``include_first=False`` leaves frame 0 out (GOT-10k). ``name``
    appears in error messages.
    """
    if absent not in ABSENT_RULES:
        raise ValueError(f"absent: expected one of {', '.join(ABSENT_RULES)}, got {absent!r}")
    p = _as_boxes(pred, f"{name}: predictions").copy()
    g = _as_boxes(gt, f"{name}: ground truth")
    n = g.shape[0]
    if p.shape[0] != n:
        raise ValueError(f"{name}: {p.shape[0]} predicted boxes for {n} ground-truth frames")
    if n == 0:
        raise ValueError(f"{name}: no frames")
    gt_finite = np.isfinite(g).all(axis=1)
    valid = gt_finite & (np.nan_to_num(g[:, 2]) > 0) & (np.nan_to_num(g[:, 3]) > 0)
    if visible is not None:
        vis = np.asarray(visible, dtype=bool).reshape(-1)
        if vis.shape[0] != n:
            raise ValueError(f"{name}: visible has {vis.shape[0]} entries for {n} frames")
        valid &= vis
    family = dataset_family(dataset) if absent == "pytracking" else None

    if family is not None:
        # pytracking: a zero-size prediction inherits the previous prediction where the GT is not NaN.
        for i in range(1, n):
            if (p[i, 2] == 0 or p[i, 3] == 0) and gt_finite[i]:
                p[i] = p[i - 1]
    p[0] = g[0]  # the init frame is scored against its own box (OTB, pytracking, got10k)

    has_pred = np.isfinite(p).all(axis=1)
    safe_p = np.where(has_pred[:, None], p, 0.0)
    safe_g = np.where(valid[:, None], g, 1.0)  # only valid rows are used below; avoid NaN warnings
    # Clip: for equal boxes, (x + w) - x can round above w, and an IoU of 1 + 1ulp would pass the
    # threshold 1.0 (got10k clips too).
    iou = np.clip(np.asarray(box_iou(safe_p, safe_g), dtype=np.float64), 0.0, 1.0)
    ce = np.asarray(center_error(safe_p, safe_g), dtype=np.float64)
    nce = np.asarray(normalized_center_error(safe_p, safe_g), dtype=np.float64)
    # No prediction on a valid frame: fail everything.
    iou[~has_pred] = -1.0
    ce[~has_pred] = np.inf
    nce[~has_pred] = np.inf

    invalid = ~valid
    counted = np.ones(n, dtype=bool)
    iou[invalid] = -1.0
    if family == "uav":
        ce[invalid] = -1.0
        nce[invalid] = -1.0
    elif family == "lasot" or absent == "fail":
        ce[invalid] = np.inf
        nce[invalid] = np.inf
    else:  # "exclude", and pytracking's rule for OTB-style datasets
        ce[invalid] = np.inf
        nce[invalid] = np.inf
        counted &= valid
    if not include_first:
        counted[0] = False
    return FrameErrors(
        iou=iou, center_error=ce, norm_center_error=nce, counted=counted, valid=valid, gt=g, pred=p
    )


def _selected(errors: FrameErrors, mask: Optional[np.ndarray]) -> np.ndarray:
    """The counted frames of ``errors``, only where ``mask`` when one is given."""
    return errors.counted if mask is None else errors.counted & np.asarray(mask, dtype=bool)


def _passes(errors: FrameErrors, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How many of the ``sel`` frames pass each threshold of the precision, normalised precision and
    success curves (centre errors pass at ``<=``, IoUs only when strictly ``>``)."""
    return (
        (errors.center_error[sel][:, None] <= PRECISION_THRESHOLDS[None, :]).sum(axis=0),
        (errors.norm_center_error[sel][:, None] <= NORM_PRECISION_THRESHOLDS[None, :]).sum(axis=0),
        (errors.iou[sel][:, None] > SUCCESS_THRESHOLDS[None, :]).sum(axis=0),
    )


def curves_from_errors(
    errors: FrameErrors,
    mask: Optional[np.ndarray] = None,
    name: str = "sequence",
) -> Curves:
    """The three curves of one result over its counted frames (optionally only where ``mask``)."""
    sel = _selected(errors, mask)
    total = int(sel.sum())
    if total == 0:
        raise ValueError(f"{name}: no frame with a valid ground truth to score")
    prec, nprec, succ = _passes(errors, sel)
    return Curves(precision=prec / total, norm_precision=nprec / total, success=succ / total, frames=total)


def sequence_curves(
    pred: np.ndarray | Sequence,
    gt: np.ndarray | Sequence,
    visible: Optional[np.ndarray | Sequence] = None,
    *,
    absent: AbsentRule = "exclude",
    dataset: Optional[str] = None,
    include_first: bool = True,
    name: str = "sequence",
) -> Curves:
    """Curves of one tracking result on one sequence (``frame_errors`` then ``curves_from_errors``)."""
    err = frame_errors(
        pred, gt, visible, absent=absent, dataset=dataset, include_first=include_first, name=name
    )
    return curves_from_errors(err, name=name)


def mean_curves(curves: Iterable[Curves], weights: Optional[Sequence[float]] = None) -> Curves:
    """OTB-style average: the element-wise mean of per-sequence (or per-run) curves."""
    items = list(curves)
    if not items:
        raise ValueError("mean_curves: no curves to average")
    w = np.ones(len(items)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(items),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"mean_curves: expected {len(items)} non-negative weights, got {weights!r}")
    w = w / w.sum()
    return Curves(
        precision=np.einsum("i,ij->j", w, np.stack([c.precision for c in items])),
        norm_precision=np.einsum("i,ij->j", w, np.stack([c.norm_precision for c in items])),
        success=np.einsum("i,ij->j", w, np.stack([c.success for c in items])),
        frames=int(sum(c.frames for c in items)),
    )


def pooled_curves(
    errors: Sequence[FrameErrors],
    masks: Optional[Sequence[np.ndarray]] = None,
    weights: Optional[Sequence[float]] = None,
) -> Optional[Curves]:
    """Frame-pooled curves: every selected frame of every result weighs ``weights[i]`` (default 1).

    Used for target-size slices, where a sequence may contribute only a few frames to a slice and the
    per-sequence mean would be dominated by those. ``weights`` lets several runs of one sequence share
    one sequence's worth of votes. Returns ``None`` when no frame is selected.
    """
    if masks is not None and len(masks) != len(errors):
        raise ValueError(f"pooled_curves: {len(masks)} masks for {len(errors)} results")
    w_all = np.ones(len(errors)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w_all.shape != (len(errors),):
        raise ValueError(f"pooled_curves: {w_all.shape[0]} weights for {len(errors)} results")
    prec = np.zeros_like(PRECISION_THRESHOLDS)
    nprec = np.zeros_like(NORM_PRECISION_THRESHOLDS)
    succ = np.zeros_like(SUCCESS_THRESHOLDS)
    total_w = 0.0
    frames = 0
    for i, e in enumerate(errors):
        sel = _selected(e, None if masks is None else masks[i])
        k = int(sel.sum())
        if k == 0:
            continue
        w = float(w_all[i])
        p, n, s = _passes(e, sel)
        prec += w * p
        nprec += w * n
        succ += w * s
        total_w += w * k
        frames += k
    if total_w <= 0:
        return None
    return Curves(precision=prec / total_w, norm_precision=nprec / total_w, success=succ / total_w, frames=frames)


def frames_per_second(times: Optional[np.ndarray | Sequence[float]]) -> Optional[float]:
    """Timed frames / total seconds over the positive, finite per-frame times; ``None`` if there are none."""
    if times is None:
        return None
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    t = t[np.isfinite(t) & (t > 0)]
    if t.size == 0:
        return None
    return float(t.size / t.sum())


def target_size(gt: np.ndarray) -> np.ndarray:
    """Per-frame target size ``sqrt(w * h)`` of ``(N, 4)`` GT boxes (NaN where the box is not valid)."""
    g = _as_boxes(gt, "ground truth")
    with np.errstate(invalid="ignore"):
        area = g[:, 2] * g[:, 3]
        size = np.sqrt(np.where(np.isfinite(area) & (g[:, 2] > 0) & (g[:, 3] > 0), area, np.nan))
    return size


# --------------------------------------------------------------------------------------------------
# box-size errors (module docstring, "Box-size errors")
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SizeErrors:
    """Box-size figures of one result, of one sequence (runs averaged) or of a tracker (sequences averaged).

    ``log_area_median``, ``log_area_p90``, ``log_area_bias`` and ``aspect_median`` are the
    ``size_log_area_median``, ``size_log_area_p90``, ``size_log_area_bias`` and ``aspect_error_median``
    of the module docstring (natural logs; ``exp()`` gives the factor); NaN when nothing was usable.
    ``frames`` counts the usable frames, ``invalid_frames`` the frames left out for a prediction with
    ``w <= 0`` or ``h <= 0`` and ``missing_frames`` those left out for no (non-finite) prediction, all
    totals over the averaged items. ``items`` is how many results or sequences entered the figures and
    ``skipped`` how many were left out for having no usable frame (for one result: 1 and 0, or 0 and 1).
    """

    log_area_median: float
    log_area_p90: float
    log_area_bias: float
    aspect_median: float
    frames: int
    invalid_frames: int = 0
    missing_frames: int = 0
    items: int = 1
    skipped: int = 0

    @property
    def usable(self) -> bool:
        """Whether the figures are numbers (at least one usable frame went into them)."""
        return self.items > 0 and math.isfinite(self.log_area_median)

    def values(self) -> tuple[float, float, float, float]:
        """The four figures in ``SIZE_ERROR_KEYS`` order (NaN where not usable)."""
        return (self.log_area_median, self.log_area_p90, self.log_area_bias, self.aspect_median)

    def scores(self) -> dict[str, Optional[float]]:
        """The four figures under their ``metrics.json`` keys, ``None`` (JSON ``null``) where NaN."""
        return {k: (float(v) if math.isfinite(v) else None) for k, v in zip(SIZE_ERROR_KEYS, self.values())}

    def counts(self) -> dict[str, int]:
        """Frame counts under their ``metrics.json`` keys."""
        return {
            "size_frames": int(self.frames),
            "size_invalid_frames": int(self.invalid_frames),
            "size_missing_frames": int(self.missing_frames),
        }

    def to_dict(self) -> dict[str, Any]:
        """``scores()`` and ``counts()`` together: the size entries of one ``metrics.json`` block."""
        return {**self.scores(), **self.counts()}


def size_log_ratios(errors: FrameErrors) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame ``(log_area, log_aspect, invalid, missing)`` of a scored result.

    ``log_area`` is ``log(pred area / true area)`` and ``log_aspect`` is
    ``log((pred_w / pred_h) / (true_w / true_h))`` on the usable frames (counted, valid ground truth,
    finite prediction with ``w, h > 0``) and NaN elsewhere. ``invalid`` marks the counted valid frames
    whose prediction is finite with ``w <= 0`` or ``h <= 0``; ``missing`` those without a finite one.
    """
    if errors.pred is None:
        raise ValueError("size_log_ratios: these frame errors carry no predictions (build them with frame_errors)")
    p = np.asarray(errors.pred, dtype=np.float64)
    g = np.asarray(errors.gt, dtype=np.float64)
    considered = errors.counted & errors.valid
    finite = np.isfinite(p).all(axis=1)
    positive = finite & (np.nan_to_num(p[:, 2]) > 0) & (np.nan_to_num(p[:, 3]) > 0)
    usable = considered & positive
    missing = considered & ~finite
    invalid = considered & finite & ~positive
    pw = np.where(usable, p[:, 2], 1.0)
    ph = np.where(usable, p[:, 3], 1.0)
    gw = np.where(usable, g[:, 2], 1.0)
    gh = np.where(usable, g[:, 3], 1.0)
    # Ratios first, then one log: equal areas (or w/h) give exactly 0, not a rounding residue.
    log_area = np.where(usable, np.log((pw * ph) / (gw * gh)), np.nan)
    log_aspect = np.where(usable, np.log((pw * gh) / (ph * gw)), np.nan)
    return log_area, log_aspect, invalid, missing


def size_errors(errors: FrameErrors) -> SizeErrors:
    """Box-size figures of one result (module docstring, "Box-size errors"); NaN without usable frames."""
    log_area, log_aspect, invalid, missing = size_log_ratios(errors)
    a = log_area[np.isfinite(log_area)]
    r = log_aspect[np.isfinite(log_aspect)]
    n_inv, n_miss = int(invalid.sum()), int(missing.sum())
    if a.size == 0:
        nan = float("nan")
        return SizeErrors(nan, nan, nan, nan, frames=0, invalid_frames=n_inv, missing_frames=n_miss,
                          items=0, skipped=1)
    abs_a = np.abs(a)
    return SizeErrors(
        log_area_median=float(np.median(abs_a)),
        log_area_p90=float(np.percentile(abs_a, 90.0)),
        log_area_bias=float(np.median(a)),
        aspect_median=float(np.median(np.abs(r))),
        frames=int(a.size),
        invalid_frames=n_inv,
        missing_frames=n_miss,
    )


def mean_size_errors(items: Iterable[SizeErrors]) -> SizeErrors:
    """Mean of per-run or per-sequence size figures over the items that have usable frames.

    Items without usable frames are skipped and counted in ``skipped`` (never averaged in as NaN);
    the result is NaN only when every item was skipped. Frame counts are summed over all items.
    """
    all_items = list(items)
    if not all_items:
        raise ValueError("mean_size_errors: no size figures to average")
    used = [e for e in all_items if e.usable]
    if used:
        means = np.mean(np.array([e.values() for e in used], dtype=np.float64), axis=0)
    else:
        means = np.full(4, np.nan)
    return SizeErrors(
        log_area_median=float(means[0]),
        log_area_p90=float(means[1]),
        log_area_bias=float(means[2]),
        aspect_median=float(means[3]),
        frames=int(sum(e.frames for e in all_items)),
        invalid_frames=int(sum(e.invalid_frames for e in all_items)),
        missing_frames=int(sum(e.missing_frames for e in all_items)),
        items=len(used),
        skipped=len(all_items) - len(used),
    )


# --------------------------------------------------------------------------------------------------
# the tracker's own "lost" state
# --------------------------------------------------------------------------------------------------
LOST_IOU = 0.1  # a frame where the box overlaps the target less than this counts as "lost" too


@dataclass(frozen=True)
class LostStateCounts:
    """How well a tracker's ``lost`` state says that the target is not where its box is.

    On every frame after the first with a recorded state: the tracker said ``lost`` (``reported``);
    the truth is "lost" when the target is not visible or the box overlaps it with IoU below
    ``LOST_IOU`` (``actual``). ``precision`` = correct ``lost`` / every ``lost``; ``recall`` =
    correct ``lost`` / every truly lost frame (NaN when the denominator is zero).
    """

    frames: int = 0
    reported: int = 0
    actual: int = 0
    correct: int = 0

    def __add__(self, other: "LostStateCounts") -> "LostStateCounts":
        return LostStateCounts(self.frames + other.frames, self.reported + other.reported,
                               self.actual + other.actual, self.correct + other.correct)

    @property
    def precision(self) -> float:
        return self.correct / self.reported if self.reported else float("nan")

    @property
    def recall(self) -> float:
        return self.correct / self.actual if self.actual else float("nan")


def on_target_frames(pred: np.ndarray, gt: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per frame, whether box ``pred`` is on the target: visible, finite, IoU >= ``LOST_IOU`` (the
    complement is what the ``lost`` state is scored against)."""
    p, g, v = np.asarray(pred, np.float64), np.asarray(gt, np.float64), np.asarray(visible, bool)
    ok = v & np.isfinite(g).all(axis=1) & np.isfinite(p).all(axis=1)
    iou = np.zeros(len(ok))
    if ok.any():
        iou[ok] = box_iou(p[ok], g[ok])
    return ok & (iou >= LOST_IOU)


def lost_counts(said_lost: np.ndarray, on_target_frames: np.ndarray) -> LostStateCounts:
    """:class:`LostStateCounts` of frames where the tracker said ``lost`` (``said_lost``) against the truth."""
    reported, actual = np.asarray(said_lost, bool), ~np.asarray(on_target_frames, bool)
    return LostStateCounts(frames=int(actual.size), reported=int(reported.sum()), actual=int(actual.sum()),
                           correct=int((reported & actual).sum()))


def lost_state_counts(states: Sequence[str], pred: np.ndarray, gt: np.ndarray, visible: np.ndarray) -> LostStateCounts:
    """:class:`LostStateCounts` of one run: ``states`` per frame (row 0, the init, is skipped)."""
    n = min(len(states), pred.shape[0], gt.shape[0], visible.shape[0])
    if n <= 1:
        return LostStateCounts()
    reported = np.array([s == "lost" for s in states[1:n]], dtype=bool)
    return lost_counts(reported, on_target_frames(pred[1:n], gt[1:n], visible[1:n]))


def run_spread(values: Sequence[float]) -> dict[str, Any]:
    """``auc_runs`` (each run's AUC, in run order) and ``auc_run_sd`` (their sample standard deviation;
    None below two runs), the ``metrics.json`` keys of how much the runs of one evaluation differ."""
    vals = [float(v) for v in values]
    return {"auc_runs": vals, "auc_run_sd": float(np.std(vals, ddof=1)) if len(vals) > 1 else None}
