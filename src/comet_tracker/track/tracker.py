"""The COMET tracker: ATOM's online classifier + COMET's IoU/CLE refinement (docs/design.md §2, paper Alg. 2).

Public contract (docs/design.md §6.2)::

    tracker = load_tracker("comet-lite0", device="cpu", **TrackerConfig overrides)
    tracker.initialize(image, (x, y, w, h))
    out = tracker.track(image)          # TrackOutput(box, score, state)

Per frame (docs/design.md §2.2):

1. crop the search region (``search_area_scale`` x the target's sqrt-area, resized to the crop size)
   at the previous position and scale;
2. one backbone pass; the classifier scores its ``block4`` map (docs/decisions.md D12), the score map is
   upsampled and localised (normal / hard_negative / uncertain / not_found);
3. unless not_found: move to the classifier's peak, then refine the box with the head
   (Algorithm 2: 10 boxes, 5 steps of IoU ascent + CLE descent, mean of the top 3);
4. store the frame in the classifier memory when the flag is normal or hard_negative, and run the
   filter CG on hard-negative frames and every ``train_skipping``-th frame.

``state`` follows the classifier flag: normal / hard_negative -> ``"tracked"``, uncertain ->
``"uncertain"``, not_found -> ``"lost"`` (the previous box is kept and its low score reported).
With ``state_model = "calibrated"`` the state and score come instead from a logistic model of the
frame's evidence (:mod:`comet_tracker.track.state_model`); ``Tracker.state_features`` holds the
last frame's evidence either way.

Execution (``TrackerConfig`` runtime fields; the computation is the same either way): the backbone
and the head's test stream run in ONNX Runtime, the refinement's box gradients are computed in
closed form (:mod:`comet_tracker.models.box_gradients`), and with ``overlap_stages`` two worker threads
take the work that nothing is waiting for: one the test stream while the classifier localises, the
other the sample-memory update and filter CG of frame ``t`` while frame ``t+1`` is cropped and run
through the backbone (the filter is first read to score frame ``t+1``, so that frame's result is
exactly the sequential one; ``filter_update_delay`` lets it run on through later frames, at the
lowest CPU priority). Torch ops release the GIL and so do ONNX Runtime and OpenCV, so on two cores
the stages really overlap.

This module keeps the algorithm. Around it: :mod:`.sequence_state` (``Tracker.state``, everything
``initialize`` sets and ``track`` updates), :mod:`.loading` (``load_tracker``'s files and config
layers, the shared backbone runners, the head's test-stream runtime), :mod:`.scheduling` (thread
counts, the worker threads and the queue of classifier updates) and :mod:`.timing` (``StageTimings``).

One continuous box convention everywhere (``geometry.CropTransform``): the crop is centred exactly
on the target centre ``x + w/2``; there is no ``(w-1)/2`` and no integer rounding of positions.
The reported box is always finite, inside the image and at least 1 x 1 pixel.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import Future
from typing import Any, Callable, Mapping, Optional, Union

import cv2
import numpy as np
import torch
from torch import Tensor

from ..data.sequence import to_rgb
from ..devices import resolve_device
from ..geometry import CropTransform, as_box, sample_crop
from ..protocol import TrackOutput
from .camera_motion import CameraMotionEstimator, apply_motion
from .classifier import Localization, OnlineClassifier, augmented_crops
from .config import TrackerConfig, round_crop_size
from .loading import backbone_runner, check_overrides, head_test_stream, load_model
from .refine import RefineResult, jitter_boxes, refine_boxes
from .scheduling import StageScheduler, UpdateArgs, default_backbone_threads, frame_threads, torch_threads
from .sequence_state import SequenceState
from .state_model import (
    StateEvidence, outside_share, patch_correlation, state_features, state_of_probability, state_probability,
)
from .timing import StageTimings

__all__ = [
    "TrackOutput",
    "Tracker",
    "SequenceState",
    "StageTimings",
    "load_tracker",
    "check_overrides",
    "resolve_device",
    "default_backbone_threads",
    "STATE_OF_FLAG",
    "clamp_to_image",
    "init_box_in_image",
    "MIN_INIT_SIZE",
]

PathLike = Union[str, "os.PathLike[str]"]

#: Classifier flag -> public tracker state.
STATE_OF_FLAG = {"normal": "tracked", "hard_negative": "tracked", "uncertain": "uncertain", "not_found": "lost"}


def _tree_mean0(x: Any) -> Any:
    """Mean over dim 0 (kept) of every tensor in a tensor / tuple-of-tensors modulation."""
    if isinstance(x, Tensor):
        return x.mean(dim=0, keepdim=True)
    if isinstance(x, (tuple, list)):
        return type(x)(_tree_mean0(v) for v in x)
    raise ValueError(f"modulation: expected a tensor or a tuple of tensors, got {type(x).__name__}")


def refine_kwargs(cfg: TrackerConfig) -> dict[str, Any]:
    """The keyword arguments of :func:`refine_boxes` that a ``TrackerConfig`` sets (Algorithm 2's n, beta, K...)."""
    return dict(
        iterations=cfg.box_refinement_iter,
        step_length=cfg.box_refinement_step_length,
        step_decay=cfg.box_refinement_step_decay,
        cle_step=cfg.cle_step,
        cle_kind=cfg.cle_objective,
        top_k=cfg.iounet_k,
        maximal_aspect_ratio=cfg.maximal_aspect_ratio,
        rescore_after_last_step=cfg.rescore_after_last_step,
        topk_weighting=cfg.topk_weighting,
    )


def predicted_iou(score: float) -> float:
    """The head's refinement score in IoU units, clamped to [0, 1].

    The heads are trained on ``2 * IoU - 1`` targets (IoU-Net's [-1, 1] range, docs/decisions.md D7), so a score
    ``s`` means an IoU of ``(s + 1) / 2``; NaN (no box survived) maps to 0.
    """
    if not math.isfinite(score):
        return 0.0
    return min(1.0, max(0.0, 0.5 * (float(score) + 1.0)))


def safeguarded_size(old: np.ndarray, refined: np.ndarray, score: float, cfg: TrackerConfig) -> np.ndarray:
    """The new target size ``(w, h)`` from the refined box's size under the scale-drift safeguards.

    With the defaults it is ``refined`` itself (ATOM / Algorithm 2). Otherwise, in this order: keep
    ``old`` when the predicted IoU is below ``min_size_update_iou``; interpolate in log space with
    weight ``size_update_rate`` (times the predicted IoU with ``size_update_iou_weighting``); bound
    the change of scale ``sqrt(w*h)`` by ``max_scale_change`` and of aspect ``w/h`` by
    ``max_aspect_change``. Every step works on logs, so the result is positive and finite whenever
    ``old`` is. (``size_update_margin`` is decided before, in ``Tracker._refine``: it needs the head.)
    """
    refined = np.asarray(refined, dtype=np.float64)
    old = np.asarray(old, dtype=np.float64)
    q = predicted_iou(score)
    if cfg.min_size_update_iou > 0.0 and q < cfg.min_size_update_iou:
        return old.copy()
    a = float(cfg.size_update_rate) * (q if cfg.size_update_iou_weighting else 1.0)
    if a >= 1.0 and cfg.max_scale_change == 0.0 and cfg.max_aspect_change == 0.0:
        return refined.copy()
    lo, lr = np.log(old), np.log(refined)
    d = a * (lr - lo)  # per-axis log change
    ds, da = 0.5 * (d[0] + d[1]), d[0] - d[1]  # log scale change, log aspect change
    if cfg.max_scale_change > 0.0:
        m = math.log(cfg.max_scale_change)
        ds = min(m, max(-m, ds))
    if cfg.max_aspect_change > 0.0:
        m = math.log(cfg.max_aspect_change)
        da = min(m, max(-m, da))
    return np.exp(lo + np.array([ds + 0.5 * da, ds - 0.5 * da]))


MIN_INIT_SIZE = 1.0  # px: a smaller target box has no pixels to learn from
_RECENT_TEMPLATE_EVERY = 10  # frames between refreshes of the re-detection's recent template
_COARSE_TEMPLATE_SIDE = 6.0  # px: the re-detection's coarse search runs at the scale that gives the template this short side


def init_box_in_image(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """The init box the tracker starts from: ``box`` itself for every real box, else an error or a cut.

    A box entirely outside the image is a ``ValueError`` naming it and the image size. A width or
    height below ``MIN_INIT_SIZE`` (1 px) is a ``ValueError`` naming the box: there is no
    target to learn (and sizes such as 1e-300 would under- and overflow the search-area arithmetic).
    A box reaching more than a whole image size beyond the image (``--init 0,0,1e30,1e30``) is cut
    to the image expanded by its own size on every side, which keeps the arithmetic finite; a box
    that overhangs the image by less, as ground truth of targets entering the view does, is kept as
    it is (ATOM starts from the raw box).
    """
    b = np.asarray(box, dtype=np.float64)
    if b[0] >= width or b[1] >= height or b[0] + b[2] <= 0 or b[1] + b[3] <= 0:
        raise ValueError(f"box_xywh: {b.tolist()} lies entirely outside the {width}x{height} image")
    if not (b[2] >= MIN_INIT_SIZE and b[3] >= MIN_INIT_SIZE):
        raise ValueError(
            f"box_xywh: width and height must be at least {MIN_INIT_SIZE:g} px, got {b.tolist()}"
        )
    x1, y1 = max(b[0], -float(width)), max(b[1], -float(height))
    x2, y2 = min(b[0] + b[2], 2.0 * width), min(b[1] + b[3], 2.0 * height)
    if (x1, y1, x2, y2) == (b[0], b[1], b[0] + b[2], b[1] + b[3]):
        return b
    return np.array([x1, y1, max(x2 - x1, MIN_INIT_SIZE), max(y2 - y1, MIN_INIT_SIZE)], dtype=np.float64)


def clamp_to_image(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """The box as reported: intersected with the image, keeping at least a 1 x 1 px box inside it."""
    x, y, w, h = (float(v) for v in box)
    vals = [x, y, w, h]
    if not all(math.isfinite(v) for v in vals):
        raise RuntimeError(f"internal error: non-finite box {vals}")
    x1 = min(max(x, 0.0), width - 1.0)
    y1 = min(max(y, 0.0), height - 1.0)
    x2 = min(max(x + w, x1 + 1.0), float(width))
    y2 = min(max(y + h, y1 + 1.0), float(height))
    return np.array([x1, y1, x2 - x1, y2 - y1], dtype=np.float64)


def _state_field(name: str) -> property:
    """A read-only ``Tracker`` attribute for the per-sequence value ``state.<name>`` (``AttributeError``
    before the first ``initialize``)."""

    def get(self: "Tracker") -> Any:
        if self.state is None:
            raise AttributeError(f"Tracker.{name}: no sequence yet; call initialize(image, box) first")
        return getattr(self.state, name)

    return property(get, doc=f"``state.{name}`` (read-only; see :class:`SequenceState`).")


class Tracker:
    """COMET / ATOM single-object tracker (see the module docstring).

    Args:
        backbone: a frozen backbone from :func:`~comet_tracker.models.build_backbone`, or a
            :class:`~comet_tracker.models.BackboneRunner` around one. A plain module is wrapped in a
            runner with ``config.runtime.backbone_runtime``.
        head: the COMET (or ATOM) head network; required when ``config.use_iou_net``.
        config: tracker parameters (default: ATOM's / the paper's).
        device: torch device for every tensor.
        name: a label for results and logs.
        card: the head checkpoint's model card, kept for reference.
    """

    def __init__(
        self,
        backbone: Any,
        head: Any = None,
        config: Optional[TrackerConfig] = None,
        *,
        device: str | torch.device = "cpu",
        name: str = "comet",
        card: Optional[Mapping[str, Any]] = None,
    ) -> None:
        from ..models.backbone_runtime import BackboneRunner
        from ..models.backbones import FrozenBackbone

        self.config = config if config is not None else TrackerConfig()
        if not isinstance(self.config, TrackerConfig):
            raise ValueError(f"config: expected a TrackerConfig, got {type(self.config).__name__}")
        self.device = resolve_device(device)
        self.name = name
        self.card = dict(card) if card else {}
        cfg = self.config
        if not isinstance(backbone, (FrozenBackbone, BackboneRunner)):
            raise ValueError(
                f"backbone: expected a module from build_backbone or a BackboneRunner, got {type(backbone).__name__}"
            )
        spec = backbone.spec
        if cfg.classifier_feature not in spec.channels:
            raise ValueError(f"classifier_feature: backbone {spec.name!r} has no {cfg.classifier_feature!r} map")
        self.feature_stride = int(spec.strides[cfg.classifier_feature])
        # The crop is rounded to the coarsest stride, so every feature map tiles it exactly.
        self.max_stride = int(max(spec.strides.values()))
        if isinstance(backbone, FrozenBackbone):
            backbone = backbone_runner(backbone, cfg, self.device)
        self.backbone = backbone
        if cfg.use_iou_net:
            if head is None:
                raise ValueError("head: use_iou_net=True needs a head network (or pass use_iou_net=False)")
            head_backbone = getattr(getattr(head, "config", None), "backbone", spec.name)
            if head_backbone != spec.name:
                raise ValueError(f"head: trained on {head_backbone!r} features but the backbone is {spec.name!r}")
            head = head.to(self.device).eval()
            head.requires_grad_(False)  # refinement needs gradients w.r.t. boxes only
        self.head = head if cfg.use_iou_net else None
        self._test_stream: Any = head_test_stream(self.head, cfg, self.device) if self.head is not None else None
        self.timings = StageTimings(self.device)
        self._scheduler = StageScheduler(cfg, self.timings)  # worker threads and queued classifier updates
        self.debug_info: dict[str, Any] = {}
        self.state: Optional[SequenceState] = None  # the sequence being tracked, set by initialize

    # The per-sequence values, read-only, as the tracker's attributes (``tracker.pos`` is ``tracker.state.pos``).
    pos = _state_field("pos")
    target_sz = _state_field("target_sz")
    target_scale = _state_field("target_scale")
    base_target_sz = _state_field("base_target_sz")
    crop_size = _state_field("crop_size")
    min_scale_factor = _state_field("min_scale_factor")
    max_scale_factor = _state_field("max_scale_factor")
    image_wh = _state_field("image_wh")
    frame_num = _state_field("frame_num")
    classifier = _state_field("classifier")
    modulation = _state_field("modulation")
    velocity = _state_field("velocity")
    lost_frames = _state_field("lost_frames")
    last_score = _state_field("last_score")
    camera_motion = _state_field("camera_motion")
    state_features = _state_field("state_features")

    # ------------------------------------------------------------------ worker threads
    def close(self) -> None:
        """Stop the worker threads (a later ``track`` starts new ones). Optional: they also end with the tracker."""
        self._scheduler.close()

    def _test_features(self, feats: Mapping[str, Tensor]) -> Any:
        """The head's test stream on this frame's backbone maps (ONNX Runtime or torch)."""
        if self._test_stream is not None and self._test_stream.backend == "onnx":
            return self._test_stream(feats)
        # the torch backbone returns inference tensors; the autograd refinement needs normal ones
        return self.head.test_features({k: v.clone() for k, v in feats.items()})

    # ------------------------------------------------------------------ geometry helpers
    def _to_tensor(self, crops: np.ndarray) -> Tensor:
        """``(N, S, S, 3)`` uint8 or float32 [0, 1] crops -> ``(N, 3, S, S)`` float tensor on the device."""
        t = torch.from_numpy(np.ascontiguousarray(crops)).to(self.device)
        t = t.permute(0, 3, 1, 2).float()
        if crops.dtype == np.uint8:
            t = t / 255.0
        return t.clamp_(0.0, 1.0)

    @staticmethod
    def _as_rgb(image: Any) -> np.ndarray:
        """``image`` as RGB uint8, or a ``ValueError`` saying what it is instead."""
        if not isinstance(image, np.ndarray):
            raise ValueError(f"image: expected an RGB or grayscale uint8 numpy array, got {type(image).__name__}")
        return to_rgb(image, "image")

    @staticmethod
    def _check_image(image: Any, image_wh: tuple[int, int]) -> np.ndarray:
        """``image`` as RGB uint8 if it is ``image_wh`` (width, height) in size, else a ``ValueError``.
        A pure check: the sequence's frame size is set by ``initialize`` (``SequenceState.image_wh``)."""
        img = Tracker._as_rgb(image)
        size = (img.shape[1], img.shape[0])
        if size != tuple(image_wh):
            raise ValueError(
                f"image: frame size {size[0]}x{size[1]} differs from the first frame's "
                f"{image_wh[0]}x{image_wh[1]}; call initialize() again for a new sequence"
            )
        return img

    def _set_scale(self, scale: float) -> None:
        """Set ``target_scale`` within the sequence's bounds, resizing ``target_sz`` to match a clamp."""
        st = self.state
        clamped = float(np.clip(scale, st.min_scale_factor, st.max_scale_factor))
        if clamped != scale and scale > 0:
            st.target_sz = st.target_sz * (clamped / scale)
        st.target_scale = clamped

    def _clamp_position(self, pos: np.ndarray) -> np.ndarray:
        """ATOM's ``update_state``: the centre may leave the image by at most 0.3 x the target size."""
        margin = 0.3 * self.state.target_sz
        lo = -margin
        hi = np.asarray(self.state.image_wh, dtype=np.float64) + margin
        return np.clip(pos, lo, hi)

    def _output_box(self) -> np.ndarray:
        st = self.state
        box = np.concatenate([st.pos - st.target_sz / 2.0, st.target_sz])
        return clamp_to_image(box, *st.image_wh)

    # ------------------------------------------------------------------ initialise
    def initialize(self, image: np.ndarray, box_xywh: Any) -> None:
        """Start a sequence from ``image`` (RGB or grayscale uint8) and the target box ``(x, y, w, h)``.

        Raises ``ValueError`` for a non-finite box, a box without positive width and height, one
        entirely outside the image, or an unusable image.
        """
        with torch_threads(frame_threads(self.config, self.backbone)), self.timings.initialization():
            self._initialize(image, box_xywh)

    def _initialize(self, image: np.ndarray, box_xywh: Any) -> None:
        self.state = None  # a failed initialisation must not leave a half-reset sequence behind
        self._scheduler.reset()  # the previous sequence's classifier updates finish on its classifier
        cfg = self.config
        stages = self.timings.init_stages
        with self.timings.stage("crop", stages):
            img = self._as_rgb(image)
            image_wh = (img.shape[1], img.shape[0])
            box = init_box_in_image(as_box(box_xywh, "box_xywh"), *image_wh)
            gen = torch.Generator()
            gen.manual_seed(cfg.seed if cfg.seed is not None else int(torch.randint(0, 2**62, (1,)).item()))
            st = self._new_sequence(img, image_wh, box, gen)
            T = st.search_transform()
            if cfg.use_augmentation:
                big = int(round(st.crop_size * cfg.augmentation_expansion_factor))
                Tbig = CropTransform(T.center, T.side * big / st.crop_size, big)
                patch = sample_crop(img, Tbig).astype(np.float32) / 255.0
                crops, shifts = augmented_crops(patch, st.crop_size, cfg.augmentation, cfg.random_shift_factor, gen)
            else:
                crops = sample_crop(img, T)[None]
                shifts = np.zeros((1, 2), dtype=np.float32)
            images = self._to_tensor(crops)
        with self.timings.stage("backbone", stages):
            feats = self.backbone(images)
        with self.timings.stage("classifier", stages), torch.no_grad(), torch_threads(cfg.small_op_threads):
            fmap = feats[cfg.classifier_feature]
            st.classifier = OnlineClassifier(
                cfg, fmap.shape[1], tuple(fmap.shape[-2:]), st.crop_size / fmap.shape[-1], gen, self.device
            )
            x = st.classifier.prepare(fmap.clone())
            st.classifier.initialize(x, torch.from_numpy(shifts), float(np.prod(st.base_target_sz)))
            st.score_filter = st.classifier.filter
        with self.timings.stage("refinement", stages), torch.no_grad(), torch_threads(cfg.small_op_threads):
            if self.head is not None:
                st.modulation = self._modulation(feats, T, box, shifts, st.crop_size)
                st.box_head = self._closed_form_head(st.modulation)
                if self._test_stream is not None:
                    # export + verify the ONNX test stream for this crop size now, not in frame 2
                    b3, b4 = feats["block3"], feats["block4"]
                    self._test_stream.prepare(tuple(b3.shape[-2:]), tuple(b4.shape[-2:]))
        self.state = st

    def _new_sequence(self, img: np.ndarray, image_wh: tuple[int, int], box: np.ndarray, gen: torch.Generator
                      ) -> SequenceState:
        """The state at the first frame ``img`` with target ``box`` (docs/design.md §2.1, step 2): position,
        size, the scale that fits the search area between the sample-size bounds, the crop size and the
        scale bounds of later frames, the first look of the target and the camera-motion reference."""
        cfg = self.config
        first_patch = self._grey_patch(img, box)
        evidence = StateEvidence(first_area=float(box[2] * box[3]), first_patch=first_patch)
        estimator = None
        if cfg.camera_motion_compensation:
            estimator = CameraMotionEstimator(
                max_side=cfg.cmc_max_side, max_corners=cfg.cmc_max_corners, min_inliers=cfg.cmc_min_inliers)
            estimator.reset(img)
        pos = np.array([box[0] + box[2] / 2.0, box[1] + box[3] / 2.0])
        target_sz = np.array([box[2], box[3]], dtype=np.float64)
        search_area = float(np.prod(target_sz * cfg.search_area_scale))
        if search_area > cfg.max_image_sample_size:
            target_scale = math.sqrt(search_area / cfg.max_image_sample_size)
        elif search_area < cfg.min_image_sample_size:
            target_scale = math.sqrt(search_area / cfg.min_image_sample_size)
        else:
            target_scale = 1.0
        base_target_sz = target_sz / target_scale
        side = math.sqrt(float(np.prod(base_target_sz * cfg.search_area_scale)))
        crop_size = round_crop_size(side, self.max_stride, cfg.feature_size_odd)
        # Scale bounds: ATOM's (target >= 10 px, <= the image) widened to let small targets
        # shrink to half their initial size and never exclude the initial scale.
        atom_min = float(np.max(10.0 / base_target_sz))
        min_scale_factor = min(atom_min, 0.5 * target_scale)
        max_scale_factor = max(float(np.min(np.asarray(image_wh) / base_target_sz)), target_scale)
        return SequenceState(
            image_wh=image_wh, gen=gen, pos=pos, target_sz=target_sz, target_scale=target_scale,
            base_target_sz=base_target_sz, crop_size=crop_size, min_scale_factor=min_scale_factor,
            max_scale_factor=max_scale_factor, state_evidence=evidence,
            redetect_template=first_patch if cfg.redetection else None, motion_estimator=estimator,
        )

    def _closed_form_head(self, modulation: Any) -> Any:
        """The head's closed-form refinement predictor for this sequence, or None (autograd)."""
        if not self.config.closed_form_box_gradients or not hasattr(self.head, "box_gradient_head"):
            return None
        try:
            return self.head.box_gradient_head(modulation)
        except ValueError:  # a configuration the closed form does not cover: autograd handles it
            return None

    def _modulation(self, feats: Mapping[str, Tensor], T: CropTransform, box: np.ndarray, shifts: np.ndarray,
                    crop_size: int) -> Any:
        """The head's reference modulation from the first frame (R = 1; docs/design.md §2.1)."""
        ref = T.box_to_crop(box)
        cfg = self.config
        if not (cfg.iounet_augmentation and cfg.use_augmentation):
            ref_feats = {k: v[0:1].clone() for k, v in feats.items()}
            boxes = torch.tensor(ref, dtype=torch.float32, device=self.device).reshape(1, 1, 4)
            return self.head.reference(ref_feats, boxes)
        # Identity, shifted and flipped samples: the box moves (and mirrors) with the content.
        aug = cfg.augmentation
        n_shift = 1 + len(aug.shift) + len(aug.relative_shift)
        idx = list(range(n_shift)) + ([n_shift] if aug.fliplr else [])
        boxes = []
        for i in idx:
            b = ref.copy()
            if aug.fliplr and i == n_shift:
                b[0] = crop_size - (b[0] + b[2])
            b[:2] += shifts[i]
            boxes.append(b)
        ref_feats = {k: v[idx].clone() for k, v in feats.items()}
        bt = torch.tensor(np.stack(boxes), dtype=torch.float32, device=self.device).reshape(len(idx), 1, 4)
        return _tree_mean0(self.head.reference(ref_feats, bt))

    # ------------------------------------------------------------------ track
    def track(self, image: np.ndarray) -> TrackOutput:
        """Track the target into ``image`` (same size as the first frame); see the module docstring."""
        if self.state is None:
            raise RuntimeError("track() called before initialize(image, box)")
        with torch_threads(frame_threads(self.config, self.backbone)), self.timings.frame():
            return self._track(image)

    def _track(self, image: np.ndarray) -> TrackOutput:
        cfg = self.config
        tm = self.timings
        st = self.state
        sched = self._scheduler
        overlap = bool(cfg.overlap_stages)
        test_future: Optional[Future] = None
        try:
            with tm.stage("crop"), torch_threads(cfg.small_op_threads):
                img = self._check_image(image, st.image_wh)
                args = sched.take_deferred()
                if args is not None:
                    # the previous frame's memory update and filter CG, next to this frame's crop and
                    # backbone (and, with filter_update_delay, the next frames too)
                    due = st.frame_num + 1 + cfg.filter_update_delay
                    sched.update_in_background(due, self._update_classifier, st.classifier, *args)
                st.frame_num += 1
                # where the last box is expected now (moved with the camera; may lie beyond the frame)
                predicted_centre = (st.virtual_pos if st.virtual_pos is not None else st.pos).copy()
                if st.motion_estimator is not None:
                    predicted_centre = self._compensate_camera_motion(img, predicted_centre)
                predicted_box = np.concatenate([predicted_centre - st.target_sz / 2.0, st.target_sz])
                # the camera carried the last box wholly out of view: the target cannot be in this frame.
                # Only from a tracked target (or one already vetoed): a lost target's predicted position
                # follows the background, which a camera that follows its target leaves behind.
                out_of_view = (cfg.out_of_view_veto and st.motion_estimator is not None
                               and outside_share(predicted_box, st.image_wh) >= 1.0
                               and (st.vetoing or st.lost_frames == 0))
                st.vetoing = out_of_view
                if out_of_view:
                    st.virtual_pos = predicted_centre.copy()
                pos_before = st.pos.copy()
                T = st.search_transform()
                crop = self._to_tensor(sample_crop(img, T)[None])
            with tm.stage("backbone"):
                feats = self.backbone.features(crop)  # our own crop: in range by construction, no pixel scan
            if overlap and self.head is not None:
                test_future = sched.submit(self._test_features, feats)  # needed unless the target is lost
            with tm.stage("classifier"), torch.inference_mode(), torch_threads(cfg.small_op_threads):
                clf = st.classifier
                z = clf.project(clf.prepare(feats[cfg.classifier_feature]))
                st.score_filter = sched.due_filter(st.frame_num, st.score_filter)  # the filter this frame is scored with
                if cfg.use_classifier:
                    loc = clf.localize(clf.scores(z, st.score_filter), tuple(st.target_sz / st.target_scale), st.crop_size)
                else:
                    loc = Localization("normal", (0.0, 0.0), st.last_score)
                if out_of_view:
                    loc = Localization("not_found", (0.0, 0.0), 0.0, 0.0)
            flag = loc.flag
            refined: Optional[RefineResult] = None
            learn_pos = st.pos
            jump_px = 0.0
            if flag != "not_found":
                disp = np.asarray(loc.displacement, dtype=np.float64) * st.target_scale
                jump_px = float(np.hypot(disp[0], disp[1]))
                st.pos = self._clamp_position(st.pos + disp)
                learn_pos = st.pos.copy()
                if self.head is not None:
                    with tm.stage("refinement"), torch_threads(cfg.small_op_threads):
                        update_scale = cfg.update_scale_when_uncertain or flag != "uncertain"
                        if test_future is not None:
                            test = test_future.result()
                            test_future = None
                        else:
                            with torch.no_grad():
                                test = self._test_features(feats)
                        refined = self._refine(test, T, update_scale)
                    if cfg.use_iounet_pos_for_learning:
                        learn_pos = st.pos.copy()
            # A found target's evidence is complete here (its box is final), so the calibrated state
            # can keep a frame the model does not believe out of the classifier's memory.
            believed = True
            if flag != "not_found":
                # lost_frames 0: found this frame (the loss count is reset below, in _motion_update)
                st.state_features = self._evidence(img, loc, flag, refined, jump_px, predicted_box,
                                                   self._output_box(), redetected=False, lost_frames=0)
                if cfg.state_gates_learning and cfg.state_model == "calibrated":
                    believed = state_probability(cfg.state_weights, st.state_features) >= cfg.state_lost_below
            with tm.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
                hard = flag == "hard_negative" and believed
                sample: Optional[Tensor] = None
                d = (0.0, 0.0)
                if flag in ("normal", "hard_negative") and believed:
                    dd = np.asarray(T.points_to_crop(learn_pos), dtype=np.float64) - st.crop_size / 2.0
                    sample, d = z.clone(), (float(dd[0]), float(dd[1]))
                if hard:
                    cg_iter = cfg.hard_negative_CG_iter
                elif (st.frame_num - 1) % cfg.train_skipping == 0:
                    cg_iter = cfg.CG_iter
                else:
                    cg_iter = 0
                if sample is not None or cg_iter > 0:
                    if overlap:
                        sched.deferred = (sample, d, hard, cg_iter)  # runs at the start of the next frame
                    else:
                        self._run_update_now((sample, d, hard, cg_iter))
        except BaseException:
            # never leave work running into the caller's code (or the next call) on an error path
            sched.wait_pending()
            raise
        finally:
            if test_future is not None:
                test_future.exception()
        score = float(loc.score) if math.isfinite(loc.score) else 0.0
        box_out = self._motion_update(flag, pos_before)
        state = STATE_OF_FLAG[flag]
        redetected = False
        if flag != "not_found":
            st.virtual_pos = None
        if (flag == "not_found" and cfg.redetection and st.lost_frames >= cfg.redetect_after
                and not (out_of_view and st.lost_frames <= cfg.out_of_view_patience)):
            with tm.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
                found = self._redetect(img)
            if found is not None:
                score = self._jump_to(found)
                box_out, state = self._output_box(), "uncertain"
                redetected = True
        elif (cfg.redetection and state == "tracked" and score >= cfg.redetect_min_score and believed
              and st.frame_num % _RECENT_TEMPLATE_EVERY == 0):
            st.recent_template = self._grey_patch(img, box_out)
        st.last_score = score
        if flag == "not_found":
            # after the loss bookkeeping and any re-detection jump (the box and lost count are this frame's)
            found_loc = Localization(flag, loc.displacement, score, loc.second_score) if redetected else loc
            st.state_features = self._evidence(img, found_loc, flag, refined, jump_px, predicted_box, box_out,
                                               redetected, st.lost_frames)
        if cfg.state_model == "calibrated":
            score = state_probability(cfg.state_weights, st.state_features)
            state = state_of_probability(score, cfg.state_lost_below, cfg.state_tracked_above)
            # found by the classifier, disbelieved by the state model for redetect_after frames running:
            # the tracker is on something else, so look for the target elsewhere (redetect_on_state)
            st.disbelieved = st.disbelieved + 1 if (state == "lost" and flag != "not_found") else 0
            if cfg.redetection and cfg.redetect_on_state and st.disbelieved >= cfg.redetect_after:
                with tm.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
                    found = self._redetect(img)
                if found is not None:
                    st.disbelieved = 0
                    c_score = self._jump_to(found)
                    box_out = self._output_box()
                    st.last_score = c_score
                    jumped = Localization(flag, (0.0, 0.0), c_score, 0.0)
                    st.state_features = self._evidence(img, jumped, flag, None, 0.0, predicted_box, box_out, True, 0)
                    score = state_probability(cfg.state_weights, st.state_features)
                    state = state_of_probability(score, cfg.state_lost_below, cfg.state_tracked_above)
        out = TrackOutput(box_out, score, state)
        if cfg.debug:
            self.debug_info = {"frame": st.frame_num, "flag": flag, "localization": loc, "refinement": refined}
        return out

    def _jump_to(self, found: tuple[np.ndarray, float, np.ndarray]) -> float:
        """Move to a re-detected ``(position, classifier score, size)``; returns the score."""
        st = self.state
        st.pos, score, size = found
        st.target_sz = size
        self._set_scale(math.sqrt(float(np.prod(st.target_sz)) / float(np.prod(st.base_target_sz))))
        st.lost_frames = 0
        st.held_box = None
        st.virtual_pos = None
        return float(score)

    def _evidence(self, img: np.ndarray, loc: Localization, flag: str, refined: Optional[RefineResult], jump_px: float,
                  predicted_box: np.ndarray, box: np.ndarray, redetected: bool, lost_frames: int) -> np.ndarray:
        """This frame's :data:`~comet_tracker.track.state_model.STATE_FEATURES` for the reported ``box``."""
        st = self.state
        s = float(loc.score) if math.isfinite(loc.score) else 0.0
        iou = predicted_iou(refined.score) if refined is not None and refined.box is not None else None
        return state_features(
            st.state_evidence, score=s, second_score=float(loc.second_score), flag=flag, predicted_iou=iou,
            lost_frames=lost_frames, jump_px=jump_px, box=box, predicted_box=predicted_box,
            image_wh=st.image_wh, redetected=redetected,
            appearance=patch_correlation(self._grey_patch(img, box), st.state_evidence.first_patch),
        )

    @staticmethod
    def _grey_patch(img: np.ndarray, box: np.ndarray) -> Optional[np.ndarray]:
        """The grey pixels of ``box`` (xywh) inside ``img``, or None when fewer than 3 x 3 remain."""
        H, W = img.shape[:2]
        x0, y0 = int(math.floor(max(box[0], 0))), int(math.floor(max(box[1], 0)))
        x1, y1 = int(math.ceil(min(box[0] + box[2], W))), int(math.ceil(min(box[1] + box[3], H)))
        if x1 - x0 < 3 or y1 - y0 < 3:
            return None
        return cv2.cvtColor(np.ascontiguousarray(img[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY)

    def _redetect(self, img: np.ndarray) -> Optional[tuple[np.ndarray, float, np.ndarray]]:
        """Coarse-to-fine search of the whole frame (``redetection``, config docstring).

        Coarse: normalised cross-correlation over the whole (grey, downscaled) frame of the first
        frame's target, at its own and at the current size, and of its latest confidently tracked
        look (refreshed every 10 tracked frames), which costs milliseconds where classifier tiles at
        the target's magnification would take hundreds of backbone passes for a small target.
        Fine: at the ``redetect_tiles_per_frame`` best peaks away from the lost position, a search
        crop through the backbone, the online classifier and (when there is one) the IoU head, all
        of which must accept the candidate; with a head, Algorithm 2 first fits the box from the
        candidate (the target may have changed size while hidden), and the head's predicted IoU of
        the fitted box is what must reach ``redetect_min_iou``. Returns the confirmed
        ``(position, classifier score, size)``.
        """
        st = self.state
        cfg = self.config
        if st.redetect_template is None:
            return None
        W, H = st.image_wh
        side = float(st.crop_size * st.target_scale)
        cur = tuple(max(3, int(round(v))) for v in st.target_sz)
        # (grey template, its size in the frame): the first frame's target at its own size and at the
        # current size (the size estimate may have moved), and the latest confidently tracked look
        jobs = [(st.redetect_template, st.redetect_template.shape[::-1])]
        if abs(math.log(cur[0] * cur[1] / float(st.redetect_template.size))) > 0.3:
            jobs.append((st.redetect_template, cur))
        if st.recent_template is not None:
            jobs.append((st.recent_template, st.recent_template.shape[::-1]))
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        peaks: list[tuple[float, np.ndarray]] = []
        for tmpl, (w, h) in jobs:
            if w >= W or h >= H:
                continue
            # a working scale at which the template's short side is _COARSE_TEMPLATE_SIDE px (never above full size)
            sc = min(1.0, max(0.25, _COARSE_TEMPLATE_SIDE / min(w, h)))
            small = grey if sc == 1.0 else cv2.resize(grey, (max(1, round(W * sc)), max(1, round(H * sc))), interpolation=cv2.INTER_AREA)
            tw, th = max(3, round(w * sc)), max(3, round(h * sc))
            if tw >= small.shape[1] or th >= small.shape[0]:
                continue
            patch = cv2.resize(tmpl, (tw, th), interpolation=cv2.INTER_AREA)
            response = np.nan_to_num(cv2.matchTemplate(small, patch, cv2.TM_CCOEFF_NORMED), nan=-1.0)
            lx, ly = (st.pos[0] - w / 2.0) * sc, (st.pos[1] - h / 2.0) * sc
            r = side / 4.0 * sc  # the lost position is searched by the normal pass every frame
            response[max(0, int(ly - r)):max(0, int(ly + r) + 1), max(0, int(lx - r)):max(0, int(lx + r) + 1)] = -1.0
            for _ in range(cfg.redetect_tiles_per_frame):
                py, px = divmod(int(np.argmax(response)), response.shape[1])
                if response[py, px] <= 0.0:
                    break
                peaks.append((float(response[py, px]), np.array([(px + tw / 2.0) / sc, (py + th / 2.0) / sc])))
                nms = max(tw, th)  # the next peak is another place, not the same one
                response[max(0, py - nms):py + nms + 1, max(0, px - nms):px + nms + 1] = -1.0
        peaks.sort(key=lambda t: -t[0])
        chosen: list[np.ndarray] = []
        for _, c in peaks:
            if all(np.hypot(*(c - o)) > side / 4 for o in chosen):
                chosen.append(c)
            if len(chosen) == cfg.redetect_tiles_per_frame:
                break
        clf = st.classifier
        best: Optional[tuple[np.ndarray, float, np.ndarray]] = None
        tsz_crop = tuple(st.target_sz / st.target_scale)
        for centre in chosen:
            T = CropTransform((float(centre[0]), float(centre[1])), side, int(st.crop_size))
            feats = self.backbone.features(self._to_tensor(sample_crop(img, T)[None]))
            z = clf.project(clf.prepare(feats[cfg.classifier_feature]))
            loc = clf.localize(clf.scores(z, st.score_filter), tsz_crop, st.crop_size)
            if loc.flag == "not_found" or not (loc.score >= cfg.redetect_min_score):
                continue
            pos = centre + np.asarray(loc.displacement, dtype=np.float64) * st.target_scale
            size = st.target_sz.copy()
            if self.head is not None:
                # Algorithm 2 from the candidate (its size may have changed while it was lost); the
                # head must predict a good overlap for the box it ends with
                result, box, _ = self._refine_from(self._test_features(feats), T, pos, size)
                if box is None or predicted_iou(result.score) < cfg.redetect_min_iou:
                    continue
                pos, size = box[:2] + box[2:] / 2.0, np.maximum(box[2:], 1.0)
            if best is None or loc.score > best[1]:
                best = (self._clamp_position(pos), float(loc.score), size)
        return best

    def _compensate_camera_motion(self, img: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Move the search centre (and a lost target's held box) with the camera (config docstring).

        ``centre`` is where the target was (unclamped while it is lost); returns where the camera's
        motion carries it, unclamped (``centre`` itself when the motion is not trusted)."""
        st = self.state
        prev_box = np.concatenate([st.pos - st.target_sz / 2.0, st.target_sz])
        est = st.motion_estimator.estimate(img, prev_box)
        st.camera_motion = est
        if est is None:
            return centre
        # While the target is lost, its position may leave the frame (a pan): it is followed
        # unclamped, so that when the view comes back the search region comes back with it.
        moved = apply_motion(est.matrix, centre)
        st.pos = self._clamp_position(moved)
        st.virtual_pos = moved if (st.lost_frames > 0 and not np.array_equal(moved, st.pos)) else None
        if st.held_box is not None:
            c = apply_motion(est.matrix, st.held_box[:2] + st.held_box[2:] / 2.0)
            st.held_box = clamp_to_image(np.concatenate([c - st.held_box[2:] / 2.0, st.held_box[2:]]), *st.image_wh)
        return moved

    def _motion_update(self, flag: str, pos_before: np.ndarray) -> np.ndarray:
        """The box to report for this frame; keeps the velocity and, while the target is lost, moves
        the search region along it (``lost_motion_model``) while the reported box stays the last one found."""
        st = self.state
        cfg = self.config
        if flag == "not_found":
            if st.held_box is None:
                st.held_box = self._output_box()
            st.lost_frames += 1
            if cfg.lost_motion_model == "constant_velocity" and st.lost_frames <= cfg.max_extrapolation_frames:
                st.pos = self._clamp_position(st.pos + st.velocity)
            return st.held_box.copy()
        if flag in ("normal", "hard_negative") and st.lost_frames == 0:
            # a re-detection jump after a loss is not motion, so only tracked-to-tracked steps count
            m = cfg.velocity_momentum
            st.velocity = (1.0 - m) * st.velocity + m * (st.pos - pos_before)
        st.lost_frames = 0
        st.held_box = None
        return self._output_box()

    @staticmethod
    def _update_classifier(
        clf: OnlineClassifier, sample: Optional[Tensor], displacement: tuple[float, float], hard: bool, cg_iter: int
    ) -> Optional[Tensor]:
        """End of a frame for the classifier: store the sample (if any), then ``cg_iter`` filter CG
        iterations; returns the filter after them (``clf`` is bound when the update is queued, so
        a re-initialisation cannot redirect it)."""
        if sample is not None:
            clf.update_memory(sample, displacement, hard_negative=hard)
        if cg_iter > 0:
            clf.train(cg_iter)
        return clf.filter

    def _run_update_now(self, args: UpdateArgs) -> None:
        """The current frame's classifier update in the calling thread, after the queued ones; its
        filter is due ``1 + filter_update_delay`` frames later, as in the overlapped order."""
        due = self.state.frame_num + 1 + self.config.filter_update_delay
        self._scheduler.update_now(due, self._update_classifier, self.state.classifier, *args)

    def flush(self) -> None:
        """Finish every classifier update queued so far (``overlap_stages``, ``filter_update_delay``);
        ``track`` does it itself.

        Only for code that inspects ``tracker.classifier`` (memory, ``classifier.filter``) between
        frames and wants the state the sequential order would have: the next ``track`` call gives
        identical results either way, as the filter used for scoring still changes at the frame
        ``filter_update_delay`` sets.
        """
        if self.state is None:
            return
        args = self._scheduler.take_deferred()
        if args is not None:
            self._run_update_now(args)
        else:
            self._scheduler.wait_pending()

    def refinement_predictor(self, test: Any) -> Callable[[Tensor], tuple[Tensor, Optional[Tensor]]]:
        """Algorithm 2's predictor on this frame's head ``test`` features: ``boxes (N, 4) -> (iou, cle)``
        in crop pixels, with closed-form box gradients when the head supports them (else autograd)."""
        if self.state.box_head is not None:
            return self.state.box_head.bind(test)  # closed-form values and gradients
        head, modulation = self.head, self.state.modulation

        def predict(b: Tensor) -> tuple[Tensor, Optional[Tensor]]:
            iou, cle = head.predict(modulation, test, b[None])
            return iou[0, 0], (cle[0, 0] if cle is not None else None)

        return predict

    def _size_change_pays(self, predict: Callable[[Tensor], Any], T: CropTransform, box: np.ndarray) -> bool:
        """``size_update_margin``: whether the refined box beats the same centre at the previous size by
        at least the margin in predicted IoU (one forward pass of this frame's refinement ``predict``
        on the two boxes)."""
        keep = np.concatenate([box[:2] + box[2:] / 2.0 - self.state.target_sz / 2.0, self.state.target_sz])
        both = np.stack([T.box_to_crop(box), T.box_to_crop(keep)])
        both = torch.tensor(both, dtype=torch.float32, device=self.device)
        with torch.no_grad():
            iou, _ = predict(both)
        new, old = (0.5 * float(v) for v in iou.reshape(-1)[:2])  # 2 IoU - 1 units -> IoU differences
        return bool(new - old >= self.config.size_update_margin) or not math.isfinite(new - old)

    def _refine_from(self, test: Any, T: CropTransform, pos: np.ndarray, size: np.ndarray
                     ) -> tuple[RefineResult, Optional[np.ndarray], Callable[[Tensor], Any]]:
        """Algorithm 2 in crop ``T`` on the head's ``test`` features, from the box ``(pos, size)``
        jittered: the result, its box in image pixels (None when no box survived or it is not
        finite) and the predictor it used. Changes no tracker state but the random generator's."""
        cfg = self.config
        init = np.concatenate([pos - size / 2.0, size])
        init_crop = torch.tensor(T.box_to_crop(init), dtype=torch.float32, device=self.device)
        boxes = jitter_boxes(init_crop, cfg.num_init_random_boxes, cfg.box_jitter_pos, cfg.box_jitter_sz, self.state.gen)
        predict = self.refinement_predictor(test)
        result = refine_boxes(predict, boxes, **refine_kwargs(cfg))
        if result.box is None:
            return result, None, predict
        box = np.asarray(T.box_to_image(result.box.detach().cpu().double().numpy()), dtype=np.float64)
        return result, (box if np.all(np.isfinite(box)) else None), predict

    def _refine(self, test: Any, T: CropTransform, update_scale: bool) -> RefineResult:
        """Algorithm 2 in this frame's crop on the head's ``test`` features; updates ``pos`` (and the
        size when ``update_scale``)."""
        st = self.state
        cfg = self.config
        result, box, predict = self._refine_from(test, T, st.pos, st.target_sz)
        if box is None:
            return result
        st.pos = self._clamp_position(box[:2] + box[2:] / 2.0)
        if update_scale and cfg.size_update_margin > 0.0 and not self._size_change_pays(predict, T, box):
            update_scale = False
        if update_scale:
            st.target_sz = safeguarded_size(st.target_sz, np.maximum(box[2:], 1e-3), result.score, cfg)
            self._set_scale(math.sqrt(float(np.prod(st.target_sz)) / float(np.prod(st.base_target_sz))))
        return result


def load_tracker(
    name_or_path: str | os.PathLike[str] = "comet-lite0",
    device: str | torch.device = "cpu",
    *,
    head: PathLike | None = None,
    backbone_weights: PathLike | None = None,
    **overrides: Any,
) -> Tracker:
    """Build a ready-to-use :class:`Tracker` (the files are found and loaded by
    :func:`comet_tracker.track.loading.load_model`).

    Args:
        name_or_path: a zoo name (``comet-lite0``, ``comet-r50``, ``atom-lite0``/``atom``,
            ``atom-r50``; see :mod:`comet_tracker.models.zoo`) or the path of a head checkpoint
            (``.safetensors`` written by ``save_head``), whose card names its variant and backbone.
        device: torch device (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ...).
        head: a head checkpoint overriding the zoo entry's (user-supplied models).
        backbone_weights: backbone state dict for backbones without bundled weights (ResNet-50);
            also read from ``COMET_R50_BACKBONE``.
        **overrides: :class:`TrackerConfig` fields, applied after the zoo entry's and the card's
            ``"tracker"`` settings. Unknown names raise ``ValueError`` listing the valid ones.

    ``use_iou_net=False`` builds the classifier-only tracker, which needs no head file. Trackers of
    the same model in one process share one backbone runner (``loading.shared_backbone_runner``).
    """
    m = load_model(name_or_path, device, head=head, backbone_weights=backbone_weights, overrides=overrides)
    return Tracker(m.backbone, m.head, m.config, device=m.device, name=m.name, card=m.card)
