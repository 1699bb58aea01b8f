"""The COMET tracker: ATOM's online classifier + COMET's IoU/CLE refinement (docs/design.md §2, paper Alg. 2).

Public contract (docs/design.md §6.2)::

    tracker = load_tracker("comet-lite0", device="cpu", **TrackerConfig overrides)
    tracker.initialize(image, (x, y, w, h))
    out = tracker.track(image)          # TrackOutput(box, score, state)

Per frame (docs/design.md §2.2), one ``Tracker`` method per step, which ``Tracker._track`` calls in this order:

1. ``_crop``: crop the search region (``search_area_scale`` x the target's sqrt-area, resized to the
   crop size) at the previous position and scale, moved with the camera first
   (``camera_motion_compensation``; a target the camera carried out of view is not_found this frame);
2. ``_localize``: one backbone pass; the classifier scores its ``block4`` map (docs/decisions.md D12),
   the score map is upsampled and localised (normal / hard_negative / uncertain / not_found);
3. ``_move_and_refine``: unless not_found: move to the classifier's peak, then refine the box with the
   head (Algorithm 2: 10 boxes, 5 steps of IoU ascent + CLE descent, mean of the top 3), and with
   ``scale_filter`` blend in the online scale filter's size (:mod:`.scale_filter`);
4. ``_found_evidence``: a found target's state evidence (with ``state_gates_learning``, a frame the
   calibrated state model does not believe is kept out of the classifier's memory);
5. ``_learn``: store the frame in the classifier memory when the flag is normal or hard_negative, and
   run the filter CG on hard-negative frames and every ``train_skipping``-th frame;
6. ``_report_box``: the box to report; a lost target's box is held while the search region moves on
   (``lost_motion_model``), and after ``redetect_after`` lost frames the whole frame is searched
   (``redetection``);
7. ``_calibrated_state``: with ``state_model = "calibrated"``, the state and score from the state
   model (and ``redetect_on_state``).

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
counts, the worker threads and the queue of classifier updates), :mod:`.timing` (``StageTimings``),
:mod:`.boxes` (the init box, the position bounds, the reported box), :mod:`.box_update` (from
Algorithm 2's result to the new box: its settings, the predicted IoU, the scale-drift safeguards),
:mod:`.target_motion` (camera motion, the out-of-view veto, lost-target motion), :mod:`.redetection`
(the whole-frame search for a lost target) and :mod:`.lookalikes` (its look-alike check).

One continuous box convention everywhere (``geometry.CropTransform``): the crop is centred exactly
on the target centre ``x + w/2``; there is no ``(w-1)/2`` and no integer rounding of positions.
The reported box is always finite, inside the image and at least 1 x 1 pixel (:mod:`.boxes`).
"""
from __future__ import annotations

import math
import os
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional, Union

import numpy as np
import torch
from torch import Tensor

from ..devices import resolve_device
from ..geometry import CropTransform, as_box, sample_crop
from ..protocol import TrackOutput
from .augmentation import augmented_crops
from .box_update import predicted_iou, refine_kwargs, safeguarded_size, size_change_pays
from .boxes import MIN_INIT_SIZE, clamp_position, clamp_to_image, init_box_in_image, output_box
from .classifier import Localization, OnlineClassifier
from .config import TrackerConfig, round_crop_size
from .frame_evidence import calibrated_state, frame_evidence
from .loading import backbone_runner, check_overrides, head_test_stream, load_model
from .lookalikes import first_sight, follow_last_seen, update_last_seen
from .redetection import (RECENT_TEMPLATE_EVERY, first_colour_model, grey_patch, jump_to, loss_reach, redetect,
                          refresh_looks, search_step)
from .refine import RefineResult, jitter_boxes, refine_boxes
from .scale_filter import filtered_size, make_scale_filter
from .scheduling import StageScheduler, UpdateArgs, call_threads, default_backbone_threads, torch_threads
from .sequence_state import SequenceState, checked_frame, rgb_frame
from .state_model import StateEvidence, state_probability
from .target_motion import camera_motion_estimator, expected_target, motion_update
from .timing import StageTimings

__all__ = [
    "TrackOutput", "Tracker", "SequenceState", "StageTimings", "load_tracker", "check_overrides", "resolve_device",
    "default_backbone_threads", "STATE_OF_FLAG", "clamp_to_image", "init_box_in_image", "MIN_INIT_SIZE",
    "predicted_iou", "safeguarded_size", "refine_kwargs",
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


@dataclass(eq=False)
class _Frame:
    """One ``track`` call's intermediate results, handed from step to step (module docstring, steps 1-7)."""

    img: Optional[np.ndarray] = None  # the frame, RGB uint8
    predicted_box: Optional[np.ndarray] = None  # where the last box is expected now (moved with the camera)
    out_of_view: bool = False  # the camera carried a tracked target wholly out of view (out_of_view_veto)
    pos_before: Optional[np.ndarray] = None  # the position before this frame's move
    T: Optional[CropTransform] = None  # the search crop
    crop: Optional[Tensor] = None  # the search crop's pixels, (1, 3, S, S) on the device
    feats: Optional[Mapping[str, Tensor]] = None  # the backbone's maps of the crop
    test_future: Optional[Future] = None  # the head's test stream, running on a worker (overlap_stages)
    z: Optional[Tensor] = None  # the classifier's projected sample
    loc: Optional[Localization] = None  # the classifier's localisation
    refined: Optional[RefineResult] = None  # Algorithm 2's result (None: not run)
    learn_pos: Optional[np.ndarray] = None  # where the classifier learns the target to be
    jump_px: float = 0.0  # image px the classifier's peak moved the target
    believed: bool = True  # the state model does not veto learning from this frame (state_gates_learning)
    box: Optional[np.ndarray] = None  # the box reported
    score: float = 0.0  # the score reported
    state: str = ""  # the state reported
    redetected: bool = False  # re-detection moved the target this frame
    # step 6: flag and peak say tracked, and the frame may be learnt from; with step 7's state: kept as last seen
    found_confidently: bool = False

    @property
    def flag(self) -> str:
        """The classifier's flag for this frame (normal / hard_negative / uncertain / not_found)."""
        return self.loc.flag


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

    _as_rgb = staticmethod(rgb_frame)
    _check_image = staticmethod(checked_frame)

    def _set_scale(self, scale: float) -> None:
        """Set ``target_scale`` within the sequence's bounds, resizing ``target_sz`` to match a clamp."""
        st = self.state
        clamped = float(np.clip(scale, st.min_scale_factor, st.max_scale_factor))
        if clamped != scale and scale > 0:
            st.target_sz = st.target_sz * (clamped / scale)
        st.target_scale = clamped

    def _set_size(self, size: np.ndarray) -> None:
        """Set ``target_sz`` and the ``target_scale`` it implies (``_set_scale``'s bounds)."""
        self.state.target_sz = size
        self._set_scale(math.sqrt(float(np.prod(size)) / float(np.prod(self.state.base_target_sz))))

    # ------------------------------------------------------------------ initialise
    def initialize(self, image: np.ndarray, box_xywh: Any) -> None:
        """Start a sequence from ``image`` (RGB or grayscale uint8) and the target box ``(x, y, w, h)``.

        Raises ``ValueError`` for a non-finite box, a box without positive width and height, one
        entirely outside the image, or an unusable image.
        """
        with call_threads(self.config, self.backbone), self.timings.initialization():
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
        first_patch = grey_patch(img, box)
        evidence = StateEvidence(first_area=float(box[2] * box[3]), first_patch=first_patch)
        estimator = camera_motion_estimator(cfg, img)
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
            colour_model=first_colour_model(cfg, img, box),
            last_seen=first_sight(cfg, img, pos, target_sz, target_scale),
            scale_filter=make_scale_filter(cfg, img, pos, target_sz))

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
        with call_threads(self.config, self.backbone), self.timings.frame():
            return self._track(image)

    def _track(self, image: np.ndarray) -> TrackOutput:
        """One frame: the steps of the module docstring, in its order, on one :class:`_Frame`."""
        f = _Frame()
        try:
            self._crop(f, image)  # 1. the search crop, where the camera moved the target
            self._localize(f)  # 2. backbone, classifier scores, localisation
            self._move_and_refine(f)  # 3. to the classifier's peak, then Algorithm 2
            self._found_evidence(f)  # 4. a found target's state evidence
            self._learn(f)  # 5. classifier memory and filter CG
        except BaseException:
            # never leave work running into the caller's code (or the next call) on an error path
            self._scheduler.wait_pending()
            raise
        finally:
            if f.test_future is not None:
                f.test_future.exception()
        self._report_box(f)  # 6. the reported box: lost handling and re-detection
        self._calibrated_state(f)  # 7. the state model's state and score
        # the look-alike check's kept frame: tracked by the final state (sure enough of it), and not a frame
        # that jumped to a re-detected candidate (a look-alike taken so would make the target look like one)
        sure = self.config.state_model != "calibrated" or f.score >= self.config.redetect_lookalike_min_state
        update_last_seen(self.state, f.img, f.found_confidently and f.state == "tracked" and sure and not f.redetected)
        out = TrackOutput(f.box, f.score, f.state)
        if self.config.debug:
            self.debug_info = {"frame": self.state.frame_num, "flag": f.flag, "localization": f.loc,
                               "refinement": f.refined}
        return out

    def _crop(self, f: _Frame, image: np.ndarray) -> None:
        """Step 1: check the frame, start the classifier update the last frame left on its worker, move
        the expected target with the camera (``target_motion.expected_target``) and cut the search crop."""
        cfg = self.config
        st = self.state
        sched = self._scheduler
        with self.timings.stage("crop"), torch_threads(cfg.small_op_threads):
            f.img = self._check_image(image, st.image_wh)
            args = sched.take_deferred()
            if args is not None:
                # the previous frame's memory update and filter CG, next to this frame's crop and
                # backbone (and, with filter_update_delay, the next frames too)
                due = st.frame_num + 1 + cfg.filter_update_delay
                sched.update_in_background(due, st.classifier.frame_update, *args)
            st.frame_num += 1
            f.predicted_box, f.out_of_view = expected_target(st, cfg, f.img)
            f.pos_before = st.pos.copy()
            f.T = st.search_transform()
            f.crop = self._to_tensor(sample_crop(f.img, f.T)[None])

    def _localize(self, f: _Frame) -> None:
        """Step 2: one backbone pass (the head's test stream then starts on its worker), the classifier's
        scores with the filter due at this frame, and their localisation (not_found while out of view)."""
        cfg = self.config
        st = self.state
        with self.timings.stage("backbone"):
            f.feats = self.backbone.features(f.crop)  # our own crop: in range by construction, no pixel scan
        if cfg.overlap_stages and self.head is not None:
            f.test_future = self._scheduler.submit(self._test_features, f.feats)  # needed unless the target is lost
        with self.timings.stage("classifier"), torch.inference_mode(), torch_threads(cfg.small_op_threads):
            clf = st.classifier
            f.z = clf.project(clf.prepare(f.feats[cfg.classifier_feature]))
            st.score_filter = self._scheduler.due_filter(st.frame_num, st.score_filter)  # the filter this frame is scored with
            if cfg.use_classifier:
                f.loc = clf.localize(clf.scores(f.z, st.score_filter), tuple(st.target_sz / st.target_scale), st.crop_size,
                                     st.weak_below(cfg.weak_peak_ratio), cfg.weak_peak_flag)
            else:
                f.loc = Localization("normal", (0.0, 0.0), st.last_score)
            if f.out_of_view:
                f.loc = Localization("not_found", (0.0, 0.0), 0.0, 0.0)
            elif cfg.use_classifier:  # a vetoed frame's peak is something else in view: not the target's level
                st.note_score(f.loc.flag, f.loc.score, cfg.typical_score_rate, cfg.typical_score_warmup)

    def _move_and_refine(self, f: _Frame) -> None:
        """Step 3, unless not_found: move to the classifier's peak, then (with a head) Algorithm 2 in
        this frame's crop, which sets the position and, unless an uncertain flag keeps it, the size."""
        cfg = self.config
        st = self.state
        f.learn_pos = st.pos
        if f.flag == "not_found":
            return
        disp = np.asarray(f.loc.displacement, dtype=np.float64) * st.target_scale
        f.jump_px = float(np.hypot(disp[0], disp[1]))
        st.pos = clamp_position(st, st.pos + disp)
        f.learn_pos = st.pos.copy()
        if self.head is None:
            return
        with self.timings.stage("refinement"), torch_threads(cfg.small_op_threads):
            update_scale = cfg.update_scale_when_uncertain or f.flag != "uncertain"
            if f.test_future is not None:
                test = f.test_future.result()
                f.test_future = None
            else:
                with torch.no_grad():
                    test = self._test_features(f.feats)
            previous = st.target_sz.copy()
            f.refined = self._refine(test, f.T, update_scale)
        if st.scale_filter is not None and update_scale:  # the online scale estimate, blended in
            with self.timings.stage("refinement"):
                self._set_size(filtered_size(st, cfg, f.img, previous, learn=f.flag == "normal"))
        if cfg.use_iounet_pos_for_learning:
            f.learn_pos = st.pos.copy()

    def _found_evidence(self, f: _Frame) -> None:
        """Step 4: a found target's evidence is complete here (its box is final), so the calibrated state
        can keep a frame the model does not believe out of the classifier's memory (``state_gates_learning``)."""
        cfg = self.config
        st = self.state
        if f.flag == "not_found":
            return  # a lost target's evidence waits for the loss bookkeeping and re-detection (_report_box)
        # lost_frames 0: found this frame (the loss count is reset in _report_box's motion_update)
        st.state_features = frame_evidence(st, f.img, f.loc, f.flag, f.refined, f.jump_px, f.predicted_box,
                                           output_box(st), redetected=False, lost_frames=0)
        if cfg.state_gates_learning and cfg.state_model == "calibrated":
            f.believed = state_probability(cfg.state_weights, st.state_features) >= max(cfg.state_lost_below,
                                                                                        cfg.state_learn_above)

    def _learn(self, f: _Frame) -> None:
        """Step 5: the frame's sample (normal or hard_negative flags the state model believes) and filter CG
        iterations (hard negatives, every ``train_skipping``-th frame): run now, or with ``overlap_stages``
        deferred to the start of the next frame (its worker)."""
        cfg = self.config
        st = self.state
        with self.timings.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
            hard = f.flag == "hard_negative" and f.believed
            sample: Optional[Tensor] = None
            d = (0.0, 0.0)
            if f.flag in ("normal", "hard_negative") and f.believed:
                dd = np.asarray(f.T.points_to_crop(f.learn_pos), dtype=np.float64) - st.crop_size / 2.0
                sample, d = f.z.clone(), (float(dd[0]), float(dd[1]))
            if hard:
                cg_iter = cfg.hard_negative_CG_iter
            elif (st.frame_num - 1) % cfg.train_skipping == 0:
                cg_iter = cfg.CG_iter
            else:
                cg_iter = 0
            if sample is not None or cg_iter > 0:
                if cfg.overlap_stages:
                    self._scheduler.deferred = (sample, d, hard, cg_iter)  # runs at the start of the next frame
                else:
                    self._run_update_now((sample, d, hard, cg_iter))

    def _report_box(self, f: _Frame) -> None:
        """Step 6: the box, score and state to report. A lost target's box is held while its search region
        moves on (``target_motion.motion_update``); after ``redetect_after`` lost frames (and once the
        out-of-view patience is over) the whole frame is searched (:mod:`.redetection`). A confidently
        tracked frame refreshes the recent template now and then; whether it is kept for the look-alike
        check waits for step 7's state (``lookalikes.update_last_seen``)."""
        cfg, st = self.config, self.state
        flag, loc = f.flag, f.loc
        f.score = float(loc.score) if math.isfinite(loc.score) else 0.0
        f.box = motion_update(st, cfg, flag, f.pos_before)
        f.state = STATE_OF_FLAG[flag]
        confident = f.state == "tracked" and f.score >= cfg.redetect_min_score and f.believed
        f.found_confidently = confident
        follow_last_seen(st)  # before re-detection, whose look-alike check maps back
        if flag != "not_found":
            st.virtual_pos = None
        step = search_step(st.lost_frames - cfg.redetect_after, cfg.redetect_backoff_after, cfg.redetect_max_interval)
        if (flag == "not_found" and cfg.redetection and step is not None
                and not (f.out_of_view and st.lost_frames <= cfg.out_of_view_patience)):
            with self.timings.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
                found = redetect(self, f.img, step=step, reach=loss_reach(st, cfg))
            if found is not None:
                f.score = jump_to(self, found)
                f.box, f.state = output_box(st), "uncertain"
                f.redetected = True
        elif cfg.redetection and confident and st.frame_num % RECENT_TEMPLATE_EVERY == 0:
            refresh_looks(st, f.img, f.box)
        st.last_score = f.score
        if flag == "not_found":
            # after the loss bookkeeping and any re-detection jump (the box and lost count are this frame's)
            found_loc = Localization(flag, loc.displacement, f.score, loc.second_score) if f.redetected else loc
            st.state_features = frame_evidence(st, f.img, found_loc, flag, f.refined, f.jump_px, f.predicted_box, f.box,
                                               f.redetected, st.lost_frames)

    def _calibrated_state(self, f: _Frame) -> None:
        """Step 7, with ``state_model = "calibrated"``: the state and score from the state model. Found by
        the classifier but disbelieved for ``redetect_after`` frames running, the tracker is on something
        else, so it looks for the target elsewhere (``redetect_on_state``)."""
        cfg = self.config
        st = self.state
        if cfg.state_model != "calibrated":
            return
        f.score, f.state = calibrated_state(cfg, st.state_features, st.state_lost)
        # the frame's own verdict (not the hysteresis' hold): found, but below state_lost_below
        st.disbelieved = st.disbelieved + 1 if (f.score < cfg.state_lost_below and f.flag != "not_found") else 0
        step = search_step(st.disbelieved - cfg.redetect_after, cfg.redetect_backoff_after, cfg.redetect_max_interval)
        if cfg.redetection and cfg.redetect_on_state and step is not None:
            with self.timings.stage("classifier"), torch.no_grad(), torch_threads(cfg.small_op_threads):
                reach = cfg.redetect_on_state_reach * st.crop_size * st.target_scale if cfg.redetect_on_state_reach > 0 else None
                # with the margin, a candidate must outscore the tracker's own place: else the target is
                # hard to see there, not lost
                floor = st.last_score + cfg.redetect_on_state_margin if cfg.redetect_on_state_margin >= 0 else None
                found = redetect(self, f.img, step=step, reach=reach, min_score=floor)  # its ring walk goes on
            if found is not None:
                st.disbelieved = 0
                f.redetected = True
                c_score = jump_to(self, found)
                f.box = output_box(st)
                st.last_score = c_score
                jumped = Localization(f.flag, (0.0, 0.0), c_score, 0.0)
                st.state_features = frame_evidence(st, f.img, jumped, f.flag, None, 0.0, f.predicted_box, f.box, True, 0)
                f.score, f.state = calibrated_state(cfg, st.state_features, st.state_lost)
        st.state_lost = f.state == "lost"

    def _run_update_now(self, args: UpdateArgs) -> None:
        """The current frame's classifier update in the calling thread, after the queued ones; its
        filter is due ``1 + filter_update_delay`` frames later, as in the overlapped order."""
        due = self.state.frame_num + 1 + self.config.filter_update_delay
        self._scheduler.update_now(due, self.state.classifier.frame_update, *args)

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
        st.pos = clamp_position(st, box[:2] + box[2:] / 2.0)
        if update_scale and cfg.size_update_margin > 0.0:
            update_scale = size_change_pays(predict, T, box, st.target_sz, cfg, self.device)
        if update_scale:
            self._set_size(safeguarded_size(st.target_sz, np.maximum(box[2:], 1e-3), result.score, cfg))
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
