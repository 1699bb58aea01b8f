"""Head quality on held-out real frames: is the predicted IoU ranked, calibrated and useful for refinement?

Tracking runs mix many effects (the classifier, the scale updates, drift); this measures the trained
IoU/CLE head alone, frame by frame, on sequences it was not trained on. Protocol, per sequence:

1. **Reference**: the sequence's first visible frame and its ground-truth box. The tracker itself is
   initialised on it (:meth:`Tracker.initialize`), so the head's modulation is exactly the one a
   tracking run uses (first-frame crop at the tracker's scale, ``iounet_augmentation`` as configured).
2. **Test frames**: ``frames_per_sequence`` visible frames, evenly spaced over the rest of the
   sequence. Each is cut like the tracker's search crop (:class:`~comet_tracker.geometry.CropTransform`
   + :func:`~comet_tracker.geometry.sample_crop`, border replication): side ``crop_size *
   target_scale`` with the scale the tracker would have for the *true* target size (clamped to the
   sequence's scale bounds, as ``Tracker._set_scale`` does), centred on the GT centre moved by a
   uniform shift of up to ``center_shift * sqrt(w*h)`` per axis, so that the target is not always
   exactly centred. One backbone pass and the head's test stream follow, as in ``Tracker.track``.
3. **Boxes**: ``boxes`` candidates jittered around the GT (:func:`jitter_gt_boxes`: Gaussian centre
   shift and log-normal width/height jitter, i.e. position, scale and aspect, with a per-box spread
   drawn from :data:`JITTER_SIGMAS`, redrawn while IoU < ``min_iou``; or ``jitter="proposals"``, the
   training proposals of :func:`~comet_tracker.geometry.generate_proposals`). Their true IoU with
   the GT covers roughly 0.1 to 0.97.
4. **Scores**: the head's predicted IoU (and CLE) of every box, with the same predictor the tracker's
   refinement uses (closed-form box-gradient head when available, else ``head.predict``).
5. **Refinement**: from every candidate box, Algorithm 2 exactly as ``Tracker._refine`` runs it
   (:func:`~comet_tracker.track.refine.jitter_boxes` around the box with ``num_init_random_boxes`` /
   ``box_jitter_pos`` / ``box_jitter_sz``, then :func:`~comet_tracker.track.refine.refine_boxes`
   with the tracker's iterations, step lengths, CLE step and objective, top-k, aspect filter, ...).
   The box Algorithm 2 returns is scored against the GT; when every box is rejected, the tracker
   keeps its previous estimate, so the starting box counts (``refine_failed``). The tracker's later
   position clamp and size safeguards (``safeguarded_size``) are not applied: this is Algorithm 2's box.

Every random draw comes from a generator seeded by ``(seed, sequence name, frame index)``, so the
crops and boxes are identical for every model compared in one run (and do not depend on which other
sequences or how many frames are selected), and a run is deterministic for a given seed.

Metrics (:func:`frame_metrics`, :func:`summarize`), per sequence and over all frames pooled:

* ``spearman_frame``: Spearman rank correlation of predicted vs true IoU over the ``K`` boxes of a
  frame, averaged over frames (frames where it is undefined, e.g. constant predictions, are left out
  and counted); ``spearman_pooled``: one Spearman over all (frame, box) pairs, which also asks the
  scores to be comparable across frames;
* ``iou_mae``: mean ``|(s + 1) / 2 - IoU|`` (the heads predict ``2 IoU - 1``);
* ``start_iou``: mean true IoU of the candidates; ``top1_iou``: true IoU of the top-scored candidate
  per frame (how good the ranking is where it matters); ``oracle_iou``: the best candidate's IoU;
* ``refined_iou``: mean true IoU of Algorithm 2's box (over frames x starting boxes), ``refine_gain``
  its mean change from the starting box, ``refine_improved`` the share of starts it improved, and
  ``refine_by_start_iou`` the same split by the starting box's IoU (:data:`START_IOU_BINS`);
* ``refined_size_err`` / ``start_size_err``: median ``|log(area / GT area)|`` of the refined / starting
  boxes; ``cle_mae``: mean absolute error of the predicted CLE (heads with a CLE output) against the
  clamped training target (:func:`~comet_tracker.geometry.center_location_error`, clamp 1).

``train_crops`` sequences (targets stored as crops, GT in crop pixels) are fine here: their crops
are cut around the GT with at least 6 target sizes of context and the sampler replicates borders,
as at a frame edge; full-frame sets (``real/``) work the same way.
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Literal, Mapping, Optional, Sequence as Seq

import numpy as np
import torch

from ..geometry import CropTransform, box_iou, center_location_error, generate_proposals, sample_crop

if TYPE_CHECKING:  # pragma: no cover
    from ..data.sequence import Sequence
    from ..track.tracker import Tracker

__all__ = [
    "HELD_OUT_SEQUENCES",
    "JITTER_SIGMAS",
    "START_IOU_BINS",
    "CalibrationError",
    "CalibrationConfig",
    "FrameRecord",
    "SequenceResult",
    "ModelResult",
    "rankdata",
    "spearman",
    "jitter_gt_boxes",
    "candidate_boxes",
    "select_frames",
    "resolve_model_spec",
    "load_model",
    "calibrate_sequence",
    "calibrate_model",
    "frame_metrics",
    "summarize",
    "format_table",
    "result_to_dict",
    "config_to_dict",
    "METRIC_COLUMNS",
]

#: The train_crops sequences held out from training for model selection (five whole videos).
HELD_OUT_SEQUENCES: tuple[str, ...] = (
    "uavdt_S1001",
    "uav123_car14",
    "uav123_wakeboard4",
    "uav123_person12_1",
    "spbacf_Biker",
)

#: Per-box spreads of :func:`jitter_gt_boxes` (times ``sqrt(w*h)`` for the centre; log-size std is
#: ``1.5 x`` the spread). One is drawn per box, so the candidates mix near-perfect and poor boxes.
JITTER_SIGMAS: tuple[float, ...] = (0.03, 0.07, 0.15, 0.25, 0.4)

#: Start-IoU bins of the refinement breakdown (``refine_by_start_iou``): a tracker's rough box is
#: usually in the upper two.
START_IOU_BINS: tuple[float, ...] = (0.0, 0.5, 0.7, 1.01)

_LOG_SIZE_FACTOR = 1.5
_CLE_CLAMP = 1.0  # the training target's clamp (train.config.ProcessingConfig.cle_clamp)


class CalibrationError(ValueError):
    """Bad input to the calibration benchmark (model, data, options), with a message for the user."""


@dataclass(frozen=True)
class CalibrationConfig:
    """Options of the protocol (see the module docstring).

    Attributes:
        frames_per_sequence: test frames per sequence (evenly spaced visible frames after the reference).
        boxes: candidate boxes per frame (``K``).
        seed: seed of every random draw (crop shifts, boxes, Algorithm 2's initial jitter).
        center_shift: the crop centre moves by ``U(-1, 1) * center_shift * sqrt(w*h)`` per axis.
        jitter: ``"lognormal"`` (:func:`jitter_gt_boxes`) or ``"proposals"`` (the training proposals,
            :func:`~comet_tracker.geometry.generate_proposals` with the default sigma factors).
        min_iou: candidates are redrawn (up to 20 times, then the best draw is kept) below this IoU.
        refine: run Algorithm 2 from every candidate (the slow part: ``K`` refinements per frame).
    """

    frames_per_sequence: int = 10
    boxes: int = 32
    seed: int = 0
    center_shift: float = 0.25
    jitter: Literal["lognormal", "proposals"] = "lognormal"
    min_iou: float = 0.1
    refine: bool = True

    def __post_init__(self) -> None:
        for name, lo in (("frames_per_sequence", 1), ("boxes", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise CalibrationError(f"{name}: expected an integer >= {lo}, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise CalibrationError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.center_shift) and 0.0 <= self.center_shift <= 2.0):
            raise CalibrationError(f"center_shift: expected a value in [0, 2] (target sizes), got {self.center_shift!r}")
        if self.jitter not in ("lognormal", "proposals"):
            raise CalibrationError(f"jitter: expected 'lognormal' or 'proposals', got {self.jitter!r}")
        if not (0.0 <= self.min_iou < 0.9):
            raise CalibrationError(f"min_iou: expected a value in [0, 0.9), got {self.min_iou!r}")


# --------------------------------------------------------------------------------------------------
# rank statistics
# --------------------------------------------------------------------------------------------------
def rankdata(x: Any) -> np.ndarray:
    """Ranks ``1..n`` of a 1-D array, ties sharing the mean of their ranks (float64).

    ``NaN`` values are refused (``ValueError``): a rank correlation over them means nothing.
    """
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if np.isnan(a).any():
        raise ValueError("rankdata: input contains NaN")
    n = a.size
    if n == 0:
        return np.zeros(0)
    order = np.argsort(a, kind="mergesort")
    s = a[order]
    # start of each run of equal values in the sorted order
    starts = np.flatnonzero(np.concatenate([[True], s[1:] != s[:-1]]))
    ends = np.concatenate([starts[1:], [n]])  # exclusive
    mean_rank = (starts + ends + 1) / 2.0  # mean of ranks starts+1 .. ends
    run_len = ends - starts
    ranks = np.empty(n, dtype=np.float64)
    ranks[order] = np.repeat(mean_rank, run_len)
    return ranks


def spearman(a: Any, b: Any) -> float:
    """Spearman's rank correlation of two equally long 1-D samples (Pearson's r of their tie-averaged ranks).

    Returns ``NaN`` when it is undefined: fewer than 2 values or either sample constant.
    Raises ``ValueError`` for different lengths or NaN values.
    """
    x = np.asarray(a, dtype=np.float64).reshape(-1)
    y = np.asarray(b, dtype=np.float64).reshape(-1)
    if x.size != y.size:
        raise ValueError(f"spearman: samples differ in length ({x.size} vs {y.size})")
    if x.size < 2:
        return float("nan")
    rx, ry = rankdata(x), rankdata(y)
    rx -= rx.mean()
    ry -= ry.mean()
    den = math.sqrt(float(np.dot(rx, rx)) * float(np.dot(ry, ry)))
    if den == 0.0:
        return float("nan")
    return float(np.clip(np.dot(rx, ry) / den, -1.0, 1.0))


# --------------------------------------------------------------------------------------------------
# candidate boxes and frames
# --------------------------------------------------------------------------------------------------
def jitter_gt_boxes(
    gt: Any,
    num: int,
    rng: np.random.Generator,
    sigmas: Seq[float] = JITTER_SIGMAS,
    min_iou: float = 0.1,
    max_tries: int = 20,
) -> tuple[np.ndarray, np.ndarray]:
    """``num`` boxes around ``gt`` (xywh) with position, scale and aspect jitter; returns ``(boxes, ious)``.

    Per box a spread ``s`` is drawn uniformly from ``sigmas``; the centre moves by ``N(0, s^2)
    * sqrt(w*h)`` per axis and ``log w``, ``log h`` by ``N(0, (1.5 s)^2)`` each (independently, so
    the aspect changes too). A draw with IoU below ``min_iou`` is redrawn, up to ``max_tries`` draws,
    after which the best one is kept.
    """
    g = np.asarray(gt, dtype=np.float64).reshape(4)
    if not (np.all(np.isfinite(g)) and g[2] > 0 and g[3] > 0):
        raise ValueError(f"gt: expected a finite box with positive size, got {g.tolist()}")
    sig = np.asarray(sigmas, dtype=np.float64)
    side = math.sqrt(g[2] * g[3])
    s = sig[rng.integers(0, sig.size, size=num)][:, None, None]  # (num, 1, 1)
    noise = rng.standard_normal((num, max_tries, 4))
    center = g[:2] + g[2:] / 2.0 + noise[..., :2] * s * side
    wh = g[2:] * np.exp(noise[..., 2:] * s * _LOG_SIZE_FACTOR)
    cand = np.concatenate([center - wh / 2.0, wh], axis=-1)  # (num, tries, 4)
    ious = box_iou(cand, g[None, None, :])
    passed = ious >= min_iou
    idx = np.where(passed.any(axis=1), np.argmax(passed, axis=1), np.argmax(ious, axis=1))
    rows = np.arange(num)
    return cand[rows, idx], ious[rows, idx]


def candidate_boxes(gt: Any, config: CalibrationConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The ``config.boxes`` candidates of one frame (crop coordinates) and their true IoUs."""
    if config.jitter == "proposals":
        boxes, ious = generate_proposals(gt, config.boxes, config.min_iou, 20, rng, integer_rounding=False)
        return boxes, np.asarray(ious, dtype=np.float64)
    return jitter_gt_boxes(gt, config.boxes, rng, min_iou=config.min_iou)


def select_frames(seq: "Sequence", n: int) -> tuple[Optional[int], np.ndarray]:
    """``(reference index, test indices)``: the first visible frame and ``n`` evenly spaced later visible ones.

    The reference is ``None`` when no frame is visible; the test indices are empty when only one is.
    """
    vis = np.flatnonzero(np.asarray(seq.visible, dtype=bool))
    if vis.size == 0:
        return None, np.zeros(0, dtype=int)
    rest = vis[1:]
    if rest.size == 0:
        return int(vis[0]), np.zeros(0, dtype=int)
    pick = np.unique(np.round(np.linspace(0, rest.size - 1, min(n, rest.size))).astype(int))
    return int(vis[0]), rest[pick]


def _frame_rng(seed: int, name: str, frame: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8")), int(frame)])


# --------------------------------------------------------------------------------------------------
# models
# --------------------------------------------------------------------------------------------------
def resolve_model_spec(spec: str) -> tuple[str, str]:
    """``(label, name_or_path)`` for ``load_tracker`` from a ``--model`` value.

    Accepts a zoo name (``comet-lite0``, ``atom-lite0``, ``atom``, ...), a head checkpoint file
    (``.safetensors``), a checkpoint folder holding ``head.safetensors``, or a training run folder
    (its newest complete checkpoint, see :func:`~comet_tracker.train.checkpointing.latest_checkpoint`).
    Raises :class:`CalibrationError` naming what was expected.
    """
    from ..models import zoo

    text = str(spec).strip()
    if not text:
        raise CalibrationError("model: empty name")
    p = Path(text).expanduser()
    if p.is_dir():
        from ..models.checkpoint import head_file

        try:
            head = head_file(p)
        except FileNotFoundError as exc:
            raise CalibrationError(f"model: {exc}") from None
        return _path_label(head), str(head)
    if p.is_file():
        if p.suffix != ".safetensors":
            raise CalibrationError(f"model: {p} is not a .safetensors head checkpoint")
        return _path_label(p), str(p)
    if p.suffix == ".safetensors" or "/" in text or "\\" in text:
        raise CalibrationError(f"model: checkpoint not found: {p}")
    try:
        entry = zoo.get_entry(text)
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None
    return entry.name, entry.name


def _path_label(head: Path) -> str:
    """A short label of a head file: ``run/step_00000200`` for run checkpoints, else the folder or stem."""
    if head.name == "head.safetensors":
        folder = head.parent
        if folder.parent.name == "checkpoints":
            return f"{folder.parent.parent.name}/{folder.name}"
        return folder.name or head.stem
    return head.stem


def load_model(spec: str, device: str = "cpu", **overrides: Any) -> tuple[str, "Tracker"]:
    """``(label, tracker)`` for a ``--model`` value (:func:`resolve_model_spec`), with ``TrackerConfig`` overrides;
    ``PRESET+HEAD`` (``comet-lite0+runs/ft``) runs the head checkpoint HEAD under zoo model PRESET's settings.

    The tracker must have an IoU head (``use_iou_net``); any loading problem (unknown name, missing or
    corrupted file, bad override) becomes a :class:`CalibrationError` with the loader's message.
    """
    from ..config import ConfigError
    from ..track.tracker import load_tracker

    preset, sep, head = str(spec).partition("+")
    if not (sep and Path(head).expanduser().exists()):  # else PRESET+HEAD: a trained head under a zoo preset
        preset, head = str(spec), None
    label, target = resolve_model_spec(preset)
    try:
        tracker = load_tracker(target, device, head=head, **overrides)
    except (ValueError, FileNotFoundError, RuntimeError, ConfigError) as exc:
        raise CalibrationError(f"model {spec!r}: {exc}") from None
    if tracker.head is None:
        raise CalibrationError(f"model {spec!r}: the tracker has no IoU head (use_iou_net=False?); nothing to calibrate")
    return (label if head is None else tracker.name), tracker  # the loader labels a preset's head (comet-lite0+ft)


# --------------------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------------------
@dataclass
class FrameRecord:
    """One test frame: ``K`` candidates in crop coordinates and what the head made of them.

    Attributes:
        frame: frame index in the sequence.
        gt: ``(4,)`` GT box in crop pixels.
        boxes: ``(K, 4)`` candidates; ``true_iou (K,)`` their IoU with ``gt``.
        pred_iou: ``(K,)`` head scores (``2 IoU - 1`` units).
        pred_cle, true_cle: ``(K, 2)`` predicted and target CLE (``pred_cle`` None without a CLE head).
        refined: ``(K, 4)`` Algorithm 2's box from each candidate (None when refinement was off);
            ``refined_iou (K,)``; ``refine_failed (K,)`` True where every box was rejected and the
            starting box was kept.
    """

    frame: int
    gt: np.ndarray
    boxes: np.ndarray
    true_iou: np.ndarray
    pred_iou: np.ndarray
    true_cle: np.ndarray
    pred_cle: Optional[np.ndarray] = None
    refined: Optional[np.ndarray] = None
    refined_iou: Optional[np.ndarray] = None
    refine_failed: Optional[np.ndarray] = None

    @property
    def spearman(self) -> float:
        """Spearman correlation of predicted vs true IoU over this frame's candidates."""
        return spearman(self.pred_iou, self.true_iou)


@dataclass
class SequenceResult:
    """A sequence's frames, or why it was skipped (``note``)."""

    name: str
    frames: list[FrameRecord] = field(default_factory=list)
    note: str = ""
    seconds: float = 0.0

    @property
    def skipped(self) -> bool:
        return not self.frames


@dataclass
class ModelResult:
    """All sequences of one model."""

    label: str
    spec: str
    variant: str
    sequences: list[SequenceResult]
    seconds: float

    @property
    def frames(self) -> list[FrameRecord]:
        return [f for s in self.sequences for f in s.frames]


# --------------------------------------------------------------------------------------------------
# the protocol
# --------------------------------------------------------------------------------------------------
def tracker_crop(tracker: "Tracker", box: np.ndarray, center: np.ndarray) -> CropTransform:
    """The search crop the tracker cuts when its size estimate is ``box``'s (the scale clamped to the
    sequence's bounds, as ``Tracker._set_scale`` does), at ``center``."""
    scale = math.sqrt(float(box[2] * box[3]) / float(np.prod(tracker.base_target_sz)))
    scale = float(np.clip(scale, tracker.min_scale_factor, tracker.max_scale_factor))
    return CropTransform((float(center[0]), float(center[1])), float(tracker.crop_size * scale), int(tracker.crop_size))


def _search_transform(tracker: "Tracker", gt: np.ndarray, rng: np.random.Generator, center_shift: float) -> CropTransform:
    """The tracker's search crop for a target of the GT's size, centred near the GT centre."""
    side_t = math.sqrt(float(gt[2] * gt[3]))
    center = gt[:2] + gt[2:] / 2.0 + rng.uniform(-1.0, 1.0, size=2) * center_shift * side_t
    return tracker_crop(tracker, gt, center)


def _run_frame(
    tracker: "Tracker", image: np.ndarray, gt: np.ndarray, frame: int, name: str, config: CalibrationConfig
) -> FrameRecord:
    from ..track.refine import jitter_boxes, refine_boxes
    from ..track.tracker import refine_kwargs

    rng = _frame_rng(config.seed, name, frame)
    T = _search_transform(tracker, gt, rng, config.center_shift)
    gt_crop = np.asarray(T.box_to_crop(gt), dtype=np.float64)
    boxes, true_iou = candidate_boxes(gt_crop, config, rng)
    refine_seed = int(rng.integers(0, 2**62))
    crop = tracker._to_tensor(sample_crop(image, T)[None])
    with torch.no_grad():
        feats = tracker.backbone.features(crop)
        test = tracker._test_features(feats)
    predict = tracker.refinement_predictor(test)
    bt = torch.tensor(boxes, dtype=torch.float32, device=tracker.device)
    with torch.no_grad():
        iou, cle = predict(bt)
    pred_iou = iou.detach().reshape(-1).cpu().double().numpy()
    pred_cle = cle.detach().reshape(-1, 2).cpu().double().numpy() if cle is not None else None
    true_cle = np.asarray(center_location_error(gt_crop[None], boxes, clamp=_CLE_CLAMP), dtype=np.float64)
    rec = FrameRecord(frame, gt_crop, boxes, np.asarray(true_iou, dtype=np.float64), pred_iou, true_cle, pred_cle)
    if config.refine:
        cfg = tracker.config
        kw = refine_kwargs(cfg)
        gen = torch.Generator()
        gen.manual_seed(refine_seed)
        refined = boxes.copy()
        failed = np.zeros(len(boxes), dtype=bool)
        for i in range(len(boxes)):
            init = bt[i]
            start = jitter_boxes(init, cfg.num_init_random_boxes, cfg.box_jitter_pos, cfg.box_jitter_sz, gen)
            res = refine_boxes(predict, start, **kw)
            box = None if res.box is None else res.box.detach().cpu().double().numpy()
            if box is None or not np.all(np.isfinite(box)):
                failed[i] = True  # the tracker keeps its previous estimate
            else:
                refined[i] = box
        rec.refined = refined
        rec.refined_iou = np.asarray(box_iou(refined, gt_crop[None]), dtype=np.float64)
        rec.refine_failed = failed
    return rec


def calibrate_sequence(tracker: "Tracker", seq: "Sequence", config: CalibrationConfig) -> SequenceResult:
    """Run the protocol (module docstring) on one sequence; a sequence that cannot be used is
    returned with no frames and a ``note`` saying why."""
    t0 = time.perf_counter()
    ref, tests = select_frames(seq, config.frames_per_sequence)
    if ref is None:
        return SequenceResult(seq.name, note="skipped: no frame with a visible target")
    if tests.size == 0:
        return SequenceResult(seq.name, note="skipped: only one frame with a visible target (the reference)")
    try:
        tracker.initialize(seq.frame(ref), seq.boxes[ref])
    except ValueError as exc:
        return SequenceResult(seq.name, note=f"skipped: the tracker cannot start on frame {ref}: {exc}")
    frames = [_run_frame(tracker, seq.frame(int(i)), seq.boxes[int(i)], int(i), seq.name, config) for i in tests]
    return SequenceResult(seq.name, frames, seconds=time.perf_counter() - t0)


def calibrate_model(
    tracker: "Tracker",
    sequences: Iterable["Sequence"],
    config: CalibrationConfig,
    *,
    label: str = "",
    spec: str = "",
    progress: Optional[Callable[[str], None]] = None,
) -> ModelResult:
    """:func:`calibrate_sequence` on every sequence for one model (``progress`` gets a line per sequence)."""
    t0 = time.perf_counter()
    out = []
    for seq in sequences:
        r = calibrate_sequence(tracker, seq, config)
        out.append(r)
        if progress is not None:
            progress(f"{label or tracker.name}: {seq.name}: " + (r.note or f"{len(r.frames)} frames in {r.seconds:.1f} s"))
    variant = str(getattr(getattr(tracker.head, "config", None), "variant", "?"))
    return ModelResult(label or tracker.name, spec or tracker.name, variant, out, time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------------
# metrics and output
# --------------------------------------------------------------------------------------------------
def _log_area_ratio(boxes: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return np.abs(np.log(np.maximum(boxes[:, 2] * boxes[:, 3], 1e-12) / (gt[2] * gt[3])))


def frame_metrics(rec: FrameRecord) -> dict[str, float]:
    """Per-frame figures: Spearman, top-1 / oracle / mean IoU of the candidates, refinement means."""
    out = {
        "spearman": rec.spearman,
        "top1_iou": float(rec.true_iou[int(np.argmax(rec.pred_iou))]),
        "oracle_iou": float(rec.true_iou.max()),
        "start_iou": float(rec.true_iou.mean()),
    }
    if rec.refined_iou is not None:
        out["refined_iou"] = float(rec.refined_iou.mean())
    return out


def summarize(frames: Seq[FrameRecord]) -> dict[str, Any]:
    """Metrics (module docstring) over ``frames``: per-frame ones averaged with every frame weighted alike."""
    if not frames:
        return {"frames": 0}
    rhos = np.array([f.spearman for f in frames])
    ok = np.isfinite(rhos)
    pred = np.concatenate([f.pred_iou for f in frames])
    true = np.concatenate([f.true_iou for f in frames])
    start_size = np.concatenate([_log_area_ratio(f.boxes, f.gt) for f in frames])
    out: dict[str, Any] = {
        "frames": len(frames),
        "boxes": int(true.size),
        "spearman_frame": float(rhos[ok].mean()) if ok.any() else float("nan"),
        "spearman_frame_std": float(rhos[ok].std()) if ok.any() else float("nan"),
        "spearman_undefined_frames": int((~ok).sum()),
        "spearman_pooled": spearman(pred, true),
        "iou_mae": float(np.abs((pred + 1.0) / 2.0 - true).mean()),
        "start_iou": float(true.mean()),
        "top1_iou": float(np.mean([frame_metrics(f)["top1_iou"] for f in frames])),
        "oracle_iou": float(np.mean([f.true_iou.max() for f in frames])),
        "start_size_err": float(np.median(start_size)),
        "true_iou_min": float(true.min()),
        "true_iou_max": float(true.max()),
    }
    cles = [np.abs(f.pred_cle - f.true_cle) for f in frames if f.pred_cle is not None]
    out["cle_mae"] = float(np.concatenate(cles).mean()) if cles else None
    refined = [f for f in frames if f.refined_iou is not None]
    if refined:
        r_iou = np.concatenate([f.refined_iou for f in refined])  # type: ignore[misc]
        s_iou = np.concatenate([f.true_iou for f in refined])
        sizes = np.concatenate([_log_area_ratio(f.refined, f.gt) for f in refined])  # type: ignore[arg-type]
        failed = np.concatenate([f.refine_failed for f in refined])  # type: ignore[misc]
        bins = []
        for lo, hi in zip(START_IOU_BINS[:-1], START_IOU_BINS[1:]):
            sel = (s_iou >= lo) & (s_iou < hi)
            n = int(sel.sum())
            bins.append(
                {
                    "start_lo": lo,
                    "start_hi": min(hi, 1.0),
                    "n": n,
                    "start_iou": float(s_iou[sel].mean()) if n else None,
                    "refined_iou": float(r_iou[sel].mean()) if n else None,
                    "refined_size_err": float(np.median(sizes[sel])) if n else None,
                }
            )
        out.update(
            refined_iou=float(r_iou.mean()),
            refine_gain=float((r_iou - s_iou).mean()),
            refine_improved=float((r_iou > s_iou).mean()),
            refined_size_err=float(np.median(sizes)),
            refine_failed=int(failed.sum()),
            refine_by_start_iou=bins,
        )
    return out


def _bins_line(m: Mapping[str, Any]) -> str:
    parts = []
    for b in m.get("refine_by_start_iou") or []:
        if b["n"]:
            parts.append(
                f"[{b['start_lo']:.1f},{b['start_hi']:.1f}{']' if b['start_hi'] >= 1.0 else ')'} "
                f"{b['start_iou']:.3f} -> {b['refined_iou']:.3f} (lgA_r {b['refined_size_err']:.3f}, n={b['n']})"
            )
    return "; ".join(parts)


#: (key, header, format) of the printed table.
METRIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("frames", "fr", "{:>4d}"),
    ("spearman_frame", "rho_f", "{:>6.3f}"),
    ("spearman_pooled", "rho_p", "{:>6.3f}"),
    ("iou_mae", "mae", "{:>6.3f}"),
    ("start_iou", "start", "{:>6.3f}"),
    ("top1_iou", "top1", "{:>6.3f}"),
    ("oracle_iou", "best", "{:>6.3f}"),
    ("refined_iou", "refnd", "{:>6.3f}"),
    ("refine_gain", "gain", "{:>+6.3f}"),
    ("start_size_err", "lgA_s", "{:>6.3f}"),
    ("refined_size_err", "lgA_r", "{:>6.3f}"),
    ("cle_mae", "cle", "{:>6.3f}"),
)


def _cells(m: Mapping[str, Any]) -> list[str]:
    cells = []
    for key, head, fmt in METRIC_COLUMNS:
        v = m.get(key)
        width = max(len(head), 4 if key == "frames" else 6)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            cells.append("-".rjust(width))
        else:
            cells.append(fmt.format(v).rjust(width))
    return cells


def format_table(results: Seq[ModelResult]) -> str:
    """The benchmark's text table: per model, one row per sequence and an ``ALL`` row (frames pooled);
    with several models, a last block comparing their ``ALL`` rows."""
    name_w = max([len("sequence"), 3] + [len(s.name) for r in results for s in r.sequences])
    model_w = max([len("model")] + [len(r.label) for r in results])
    head = "  ".join(h.rjust(max(len(h), 4 if k == "frames" else 6)) for k, h, _ in METRIC_COLUMNS)
    lines: list[str] = []
    for r in results:
        lines.append(f"model {r.label} ({r.variant}; {r.spec}), {r.seconds:.1f} s")
        lines.append(f"  {'sequence'.ljust(name_w)}  {head}")
        for s in r.sequences:
            if s.skipped:
                lines.append(f"  {s.name.ljust(name_w)}  {s.note}")
            else:
                lines.append(f"  {s.name.ljust(name_w)}  " + "  ".join(_cells(summarize(s.frames))))
        overall = summarize(r.frames)
        lines.append(f"  {'ALL'.ljust(name_w)}  " + "  ".join(_cells(overall)))
        if _bins_line(overall):
            lines.append(f"  Algorithm 2 by start IoU (mean start -> refined IoU): {_bins_line(overall)}")
        lines.append("")
    if len(results) > 1:
        lines.append(f"  {'model'.ljust(model_w)}  {head}")
        for r in results:
            lines.append(f"  {r.label.ljust(model_w)}  " + "  ".join(_cells(summarize(r.frames))))
        lines.append("")
    lines.append(
        "rho_f: Spearman(pred, true IoU) over a frame's boxes, mean over frames; rho_p: pooled over all boxes; "
        "mae: |(s+1)/2 - IoU|; start/top1/best: mean / top-scored / best true IoU of the candidates; "
        "refnd: true IoU of Algorithm 2's box started from each candidate, gain = refnd - start; "
        "lgA_s/lgA_r: median |log(area/GT area)| of start / refined boxes; cle: CLE mean abs error; "
        "ALL: frames of all sequences pooled, each frame weighted alike"
    )
    return "\n".join(lines)


def result_to_dict(result: ModelResult, per_frame: bool = False) -> dict[str, Any]:
    """JSON-ready summary of one model (per sequence and overall; per-frame figures with ``per_frame``)."""
    seqs = []
    for s in result.sequences:
        d: dict[str, Any] = {"name": s.name, "seconds": s.seconds}
        if s.skipped:
            d["note"] = s.note
        else:
            d["metrics"] = _json_clean(summarize(s.frames))
            if per_frame:
                d["frames"] = [dict(frame=f.frame, **_json_clean(frame_metrics(f))) for f in s.frames]
        seqs.append(d)
    return {
        "label": result.label,
        "spec": result.spec,
        "variant": result.variant,
        "seconds": result.seconds,
        "overall": _json_clean(summarize(result.frames)),
        "sequences": seqs,
    }


def config_to_dict(config: CalibrationConfig) -> dict[str, Any]:
    """The protocol options, for JSON output."""
    return asdict(config)


def _json_clean(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf -> None so that the JSON is strict."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
