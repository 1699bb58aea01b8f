"""``TrackerConfig``: every online-tracking parameter of ATOM and COMET, as nested frozen dataclasses.

The settings come in three groups (docs/design.md §2.5): :class:`AlgorithmConfig`
(``TrackerConfig.algorithm``: the paper's and ATOM's algorithm), :class:`ExtensionsConfig`
(``.extensions``: additions beyond the paper, each off by default) and :class:`RuntimeConfig`
(``.runtime``: how the computation is executed, and diagnostics). The algorithm's fields are ATOM's
``parameter/atom/default.py`` (docs/design.md §5.8) under their exact, correctly spelled names
(``displacement_scale``, not pytracking's ``dispalcement_scale``), the defaults the ATOM code reads
without setting them, and COMET's additions for Algorithm 2 (docs/design.md §4.3; docs/decisions.md
D5, D6, D9, D10, D12, D13). ``ATOM_PARAMETER_NAMES`` maps every pytracking parameter name to the field (or
argument) that carries it here, so nothing of ATOM is silently missing.

Every field is also reachable by its flat name, an alias of its grouped path kept for compatibility
(:data:`TRACKER_CONFIG_ALIASES`: ``box_refinement_iter`` is ``algorithm.box_refinement_iter``): reading
(``cfg.box_refinement_iter``), constructing (``TrackerConfig(box_refinement_iter=3)``), overriding
(:func:`comet_tracker.config.replace`, ``--set``) and loading (zoo presets, model cards, state files, old
flat ``tracker_config.json`` files). ``backbone_backend`` is a deprecated alias of
``runtime.backbone_runtime`` (the name training uses).

Configs load from TOML with :func:`load_tracker_config` (unknown keys and wrong types are errors that
name the key) and are changed with :func:`comet_tracker.config.replace` (dotted keys reach
``algorithm.*``, ``algorithm.augmentation.*``, ...).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Mapping, Optional

from ..config import ConfigError, check_count as _count, check_positive as _positive, load_toml, replace
from ..config import resolve_alias, unknown_key_message
from .atom_parameters import ATOM_PARAMETER_NAMES
from .runtime_config import RuntimeConfig

__all__ = [
    "AugmentationConfig",
    "AlgorithmConfig",
    "ExtensionsConfig",
    "RuntimeConfig",
    "TrackerConfig",
    "TRACKER_CONFIG_ALIASES",
    "DEPRECATED_ALIASES",
    "grouped_path",
    "canonical_overrides",
    "round_crop_size",
    "ATOM_PARAMETER_NAMES",
    "load_tracker_config",
    "tracker_config_from_dict",
]


@dataclass(frozen=True)
class AugmentationConfig:
    """First-frame data augmentation of the online classifier (docs/design.md §5.1; pytracking's ``augmentation`` dict).

    Attributes:
        shift: absolute shifts ``(dx, dy)`` in crop pixels (pytracking ``shift``; none in ATOM).
        relative_shift: shifts as fractions of half the crop size (pytracking ``relativeshift``):
            ``(0.6, 0.6)`` moves the content by ``int(0.6 * 144) = 86`` px right and down.
        fliplr: one horizontally flipped sample.
        blur: Gaussian blur sigmas ``(sigma_y, sigma_x)`` in crop pixels, one sample each.
        rotate: rotation angles in degrees about the patch centre, one sample each.
        dropout_count, dropout_prob: extra samples made by channel dropout of the identity sample's
            features (pytracking ``dropout = (7, 0.2)``).
    """

    shift: tuple[tuple[float, float], ...] = ()
    relative_shift: tuple[tuple[float, float], ...] = ((0.6, 0.6), (-0.6, 0.6), (0.6, -0.6), (-0.6, -0.6))
    fliplr: bool = True
    blur: tuple[tuple[float, float], ...] = ((2.0, 0.2), (0.2, 2.0), (3.0, 1.0), (1.0, 3.0), (2.0, 2.0))
    rotate: tuple[float, ...] = (5.0, -5.0, 10.0, -10.0, 20.0, -20.0, 30.0, -30.0, 45.0, -45.0, -60.0, 60.0)
    dropout_count: int = 7
    dropout_prob: float = 0.2

    def __post_init__(self) -> None:
        if not isinstance(self.dropout_count, int) or self.dropout_count < 0:
            raise ConfigError(f"augmentation.dropout_count: expected an integer >= 0, got {self.dropout_count!r}")
        if not (0.0 <= float(self.dropout_prob) < 1.0):
            raise ConfigError(f"augmentation.dropout_prob: expected a value in [0, 1), got {self.dropout_prob!r}")
        for s in self.blur:
            if not all(math.isfinite(v) and v > 0 for v in s):
                raise ConfigError(f"augmentation.blur: sigmas must be positive, got {s!r}")
        for name in ("shift", "relative_shift"):
            for s in getattr(self, name):
                if not all(math.isfinite(v) for v in s):
                    raise ConfigError(f"augmentation.{name}: expected finite (dx, dy) pairs, got {s!r}")

    @property
    def num_image_samples(self) -> int:
        """Image-level samples: identity, shifts, flip, blurs and rotations (23 for ATOM)."""
        return 1 + len(self.shift) + len(self.relative_shift) + int(self.fliplr) + len(self.blur) + len(self.rotate)

    @property
    def num_samples(self) -> int:
        """All first-frame training samples, dropout copies included (30 for ATOM)."""
        return self.num_image_samples + self.dropout_count



@dataclass(frozen=True)
class AlgorithmConfig:
    """The paper's tracker: ATOM's online tracker (docs/design.md §2, §5) with COMET's refinement
    (paper Algorithm 2, §4.3); ``TrackerConfig.algorithm``.

    Search region and crop
        max_image_sample_size, min_image_sample_size: bounds on the crop area in crop pixels^2
            (both (18*16)^2 = 82944, so the crop is always 288 x 288).
        search_area_scale: search-region side = ``search_area_scale * sqrt(w*h)`` (the paper's 5).
        feature_size_odd: crop-size rounding rule: odd feature maps if True (ATOM: False, 288 -> 18x18).
        search_area_shape: only ``"square"`` (ATOM's default; the other pytracking shapes are unused).
        scale_factors: scales searched by the classifier (ATOM: ``(1.0,)``; scale comes from the IoU head).

    Online classifier (docs/design.md §5.1-5.4)
        classifier_feature: backbone map the classifier uses; ``"block4"`` (stride 16) of the same
            backbone forward pass as the head (docs/decisions.md D12).
        normalize_power: feature normalisation power (``normalize_power=2`` of ATOM's feature: unit RMS).
        kernel_size, compressed_dim: factorised convolution: 1x1 projection to ``compressed_dim``
            channels, then a ``kernel_size`` filter ("same", even kernels drop the last row/column).
        filter_reg, projection_reg: L2 weights of the filter and of the projection matrix.
        proj_init_method: ``"randn"`` (N(0, 1/C_in)) or ``"pca"`` (top principal directions).
        filter_init_method: ``"randn"`` (N(0, 1/numel)) or ``"zeros"``.
        projection_activation, projection_activation_alpha: activation after the projection
            (ATOM ``'none'``; pytracking's tuple ``(name, alpha)`` split into two fields).
        response_activation, response_activation_alpha: score activation used in the training
            residuals (ATOM ``('mlu', 0.05)``).
        use_projection_matrix, update_projection_matrix: use / jointly optimise the projection in frame 1.
        init_GN_iter, init_CG_iter: frame-1 Gauss-Newton iterations and total CG iterations (6 x 10).
        post_init_CG_iter: extra filter-only CG after frame 1.
        CG_iter: filter-only CG iterations per update after frame 1.
        train_skipping: filter update every ``train_skipping`` frames (frames 11, 21, ...).
        fletcher_reeves: later-frame CG uses Fletcher-Reeves (True) or Polak-Ribiere (False, ATOM).
            Frame 1's Gauss-Newton always uses Fletcher-Reeves (the optimiser default in ATOM).
        standard_alpha: CG step ``rho / <p, Ap>`` (True) or ``<p, r> / <p, Ap>``.
        CG_forgetting_rate: ``None`` resets the CG direction at every run (ATOM); a rate keeps it
            with the forgetting factor ``(1 - rate) ** train_skipping``.
        learning_rate: sample-memory learning rate (weight growth of new samples).
        hard_negative_learning_rate, hard_negative_CG_iter: memory rate and immediate CG iterations
            on hard-negative frames.
        init_samples_minimum_weight: the first-frame samples together keep at least this weight.
        sample_memory_size: training-sample memory slots.
        output_sigma_factor: Gaussian label sigma relative to the target size.
        use_augmentation, augmentation, augmentation_expansion_factor, random_shift_factor:
            first-frame augmentation (docs/design.md §5.1).
        feature_window, window_output: cosine window on features / on scores (ATOM: neither).
        score_upsample_factor: score map size relative to the crop (1: a 288 x 288 map).
        score_interpolation: ``"fourier"`` (trigonometric, ATOM) or ``"bicubic"`` upsampling.
        advanced_localization: distractor / not-found logic (docs/design.md §5.4). Its thresholds:
            target_not_found_threshold, distractor_threshold, hard_negative_threshold,
            target_neighborhood_scale, displacement_scale.
        use_classifier: localise with the classifier (False: only the IoU head moves the box).
        use_iounet_pos_for_learning: centre new memory labels at the refined position.

    Box refinement (ATOM, docs/design.md §5.5 + COMET Algorithm 2, docs/design.md §4.3)
        use_iou_net: refine with the head (False: classifier position, constant size).
        update_scale_when_uncertain: the head also updates the size on 'uncertain' frames.
        iounet_augmentation: average the modulation over the identity, shifted and flipped crops.
        num_init_random_boxes: jittered boxes added to the classifier box (9, so N = 10).
        box_jitter_pos, box_jitter_sz: uniform jitter ranges, times ``sqrt(w*h)``.
        box_refinement_iter: Algorithm 2's ``n`` (5).
        box_refinement_step_length: Algorithm 2's ``beta`` of the IoU ascent (1).
        box_refinement_step_decay: multiplies both steps after every iteration (1: none).
        cle_step: step of the CLE descent (docs/decisions.md D5; default 1 = beta; 0 disables it).
        cle_objective: scalar objective of the CLE descent: ``"half_squared_norm"`` (sum 1/2|CLE|^2,
            docs/decisions.md D5), ``"l1"`` (sum |CLE|) or ``"sum"`` (back-propagating ones, the rejected literal
            reading, kept for ablations).
        iounet_k: average the top K boxes (3).
        topk_weighting: ``"mean"`` (plain mean, docs/decisions.md D9) or ``"iou"`` (weights = predicted IoU).
        rescore_after_last_step: rank the final boxes by a fresh forward pass instead of the last
            in-loop scores (docs/decisions.md D10; False = Algorithm 2 / ATOM).
        maximal_aspect_ratio: refined boxes with ``w/h`` outside ``(1/r, r)`` are dropped.

    """

    # -- search region and crop
    max_image_sample_size: float = float((18 * 16) ** 2)
    min_image_sample_size: float = float((18 * 16) ** 2)
    search_area_scale: float = 5.0
    search_area_shape: Literal["square"] = "square"
    feature_size_odd: bool = False
    scale_factors: tuple[float, ...] = (1.0,)
    # -- classifier features and model
    classifier_feature: Literal["block4", "block3"] = "block4"
    normalize_power: float = 2.0
    kernel_size: tuple[int, int] = (4, 4)
    compressed_dim: int = 64
    filter_reg: float = 1e-1
    projection_reg: float = 1e-4
    use_projection_matrix: bool = True
    update_projection_matrix: bool = True
    proj_init_method: Literal["randn", "pca"] = "randn"
    filter_init_method: Literal["randn", "zeros"] = "randn"
    projection_activation: Literal["none", "relu", "elu", "mlu"] = "none"
    projection_activation_alpha: float = 0.0
    response_activation: Literal["none", "relu", "elu", "mlu"] = "mlu"
    response_activation_alpha: float = 0.05
    # -- optimisation
    init_GN_iter: int = 6
    init_CG_iter: int = 60
    post_init_CG_iter: int = 0
    CG_iter: int = 5
    train_skipping: int = 10
    fletcher_reeves: bool = False
    standard_alpha: bool = True
    CG_forgetting_rate: Optional[float] = None
    # -- sample memory and labels
    learning_rate: float = 0.01
    hard_negative_learning_rate: float = 0.02
    hard_negative_CG_iter: int = 5
    init_samples_minimum_weight: float = 0.25
    sample_memory_size: int = 250
    output_sigma_factor: float = 1.0 / 4.0
    # -- first-frame augmentation
    use_augmentation: bool = True
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)
    augmentation_expansion_factor: float = 2.0
    random_shift_factor: float = 1.0 / 3.0
    # -- windows and score map
    feature_window: bool = False
    window_output: bool = False
    score_upsample_factor: float = 1.0
    score_interpolation: Literal["fourier", "bicubic"] = "fourier"
    # -- localisation
    use_classifier: bool = True
    advanced_localization: bool = True
    target_not_found_threshold: float = 0.25
    distractor_threshold: float = 0.8
    hard_negative_threshold: float = 0.5
    target_neighborhood_scale: float = 2.2
    displacement_scale: float = 0.8
    use_iounet_pos_for_learning: bool = True
    # -- box refinement (ATOM IoU-Net / COMET Algorithm 2)
    use_iou_net: bool = True
    update_scale_when_uncertain: bool = True
    iounet_augmentation: bool = False
    num_init_random_boxes: int = 9
    box_jitter_pos: float = 0.1
    box_jitter_sz: float = 0.5
    box_refinement_iter: int = 5
    box_refinement_step_length: float = 1.0
    box_refinement_step_decay: float = 1.0
    cle_step: float = 1.0
    cle_objective: Literal["half_squared_norm", "l1", "sum"] = "half_squared_norm"
    iounet_k: int = 3
    topk_weighting: Literal["mean", "iou"] = "mean"
    rescore_after_last_step: bool = False
    maximal_aspect_ratio: float = 6.0

    def __post_init__(self) -> None:
        for name in ("max_image_sample_size", "min_image_sample_size", "search_area_scale", "normalize_power",
                     "augmentation_expansion_factor", "score_upsample_factor", "output_sigma_factor",
                     "target_neighborhood_scale", "displacement_scale", "maximal_aspect_ratio",
                     "box_refinement_step_decay"):
            _positive(name, float(getattr(self, name)))
        for name in ("filter_reg", "projection_reg", "random_shift_factor", "box_jitter_pos", "box_jitter_sz",
                     "box_refinement_step_length", "cle_step", "target_not_found_threshold",
                     "distractor_threshold", "hard_negative_threshold", "projection_activation_alpha"):
            _positive(name, float(getattr(self, name)), allow_zero=True)
        if self.response_activation in ("elu", "mlu"):
            _positive("response_activation_alpha", float(self.response_activation_alpha))
        if self.projection_activation in ("elu", "mlu"):
            _positive("projection_activation_alpha", float(self.projection_activation_alpha))
        if self.min_image_sample_size > self.max_image_sample_size:
            raise ConfigError(
                f"min_image_sample_size ({self.min_image_sample_size}) must not exceed "
                f"max_image_sample_size ({self.max_image_sample_size})"
            )
        if self.augmentation_expansion_factor < 1.0:
            raise ConfigError(f"augmentation_expansion_factor: expected >= 1, got {self.augmentation_expansion_factor!r}")
        if self.score_upsample_factor < 1.0 / 16:
            raise ConfigError(f"score_upsample_factor: expected >= 1/16, got {self.score_upsample_factor!r}")
        for name in ("init_GN_iter", "init_CG_iter", "post_init_CG_iter", "CG_iter", "hard_negative_CG_iter",
                     "num_init_random_boxes", "box_refinement_iter"):
            _count(name, getattr(self, name))
        for name in ("compressed_dim", "train_skipping", "iounet_k"):
            _count(name, getattr(self, name), minimum=1)
        if self.init_GN_iter > 0 and self.init_CG_iter % self.init_GN_iter != 0:
            raise ConfigError(
                f"init_CG_iter ({self.init_CG_iter}) must be a multiple of init_GN_iter ({self.init_GN_iter}): "
                "the CG iterations are split evenly over the Gauss-Newton steps"
            )
        if len(self.kernel_size) != 2 or any(isinstance(k, bool) or k < 1 for k in self.kernel_size):
            raise ConfigError(f"kernel_size: expected two positive integers, got {self.kernel_size!r}")
        if tuple(self.scale_factors) != (1.0,):
            # ATOM searches a single scale: the IoU head estimates the size. Several classifier scales
            # would need a per-scale crop batch that the COMET head never consumes.
            raise ConfigError(f"scale_factors: only (1.0,) is supported (scale comes from the IoU head), got {self.scale_factors!r}")
        lr_ok = 0.0 < self.learning_rate <= 1.0 and 0.0 < self.hard_negative_learning_rate <= 1.0
        if not lr_ok:
            raise ConfigError(
                "learning_rate and hard_negative_learning_rate: expected values in (0, 1], got "
                f"{self.learning_rate!r} and {self.hard_negative_learning_rate!r}"
            )
        if not (0.0 <= self.init_samples_minimum_weight < 1.0):
            raise ConfigError(f"init_samples_minimum_weight: expected a value in [0, 1), got {self.init_samples_minimum_weight!r}")
        if self.CG_forgetting_rate is not None and not (0.0 < self.CG_forgetting_rate <= 1.0):
            raise ConfigError(f"CG_forgetting_rate: expected None or a value in (0, 1], got {self.CG_forgetting_rate!r}")
        n_init = self.augmentation.num_samples if self.use_augmentation else 1
        if self.sample_memory_size <= n_init:
            raise ConfigError(
                f"sample_memory_size ({self.sample_memory_size}) must exceed the {n_init} first-frame samples"
            )
        if self.maximal_aspect_ratio < 1.0:
            raise ConfigError(f"maximal_aspect_ratio: expected >= 1, got {self.maximal_aspect_ratio!r}")


@dataclass(frozen=True)
class ExtensionsConfig:
    """Additions beyond the paper and ATOM; ``TrackerConfig.extensions``. Each default is their behaviour.

    Scale-drift safeguards (beyond the paper and ATOM; the defaults are their behaviour: the refined
    box's size replaces the target size on every frame)
        size_update_rate: weight ``a`` of the refined size in the new size, interpolated per axis in
            log space: ``wh_new = wh_old**(1-a) * wh_refined**a`` (1: ATOM, replace; smaller damps the
            size's frame-to-frame noise, which a weak head turns into a random walk that drifts).
        size_update_iou_weighting: multiply ``a`` by the head's predicted IoU of the refined box,
            mapped to [0, 1] (a confident head updates the size, an unsure one barely).
        min_size_update_iou: keep the previous size when the predicted IoU of the refined box is
            below this (0: never; the position is updated either way).
        max_scale_change: bound on the per-frame change of the scale ``sqrt(w*h)``, a factor ``>= 1``
            (the new scale stays within ``[1/r, r]`` times the old; 0: no bound).
        max_aspect_change: the same bound on the aspect ratio ``w/h`` (0: no bound).
        size_update_margin: keep the previous size unless the refined box's predicted IoU beats that of
            the same centre at the previous size by at least this much (IoU units; 0: off). A head
            with a small systematic preference for smaller (or larger) boxes moves the size a few
            percent per frame, which compounds over a video; such moves gain little predicted IoU,
            while a real size change gains more, so a margin stops the drift and keeps real changes.
        size_bias_correction: a log-scale offset added to the refined box's scale ``sqrt(w*h)`` before
            the other safeguards (0: off; 0.03 multiplies the refined width and height by
            ``exp(0.03)``, i.e. 3 %). A head whose IoU ascent settles a few percent inside the target
            (``benchmarks/iou_calibration.py`` prints that bias) shrinks the box a little each frame,
            and since every frame starts from the last one's box the shrink compounds; the offset
            cancels it. Choose it on held-out videos, never on the set you report.
        scale_filter: ``"dsst"`` adds an online scale filter (:mod:`comet_tracker.track.scale_filter`)
            learned from the first frame's box, whose scale estimate is blended with the head's
            (``"none"``: the head alone, as in the paper).
        scale_filter_weight: the filter's share of the blended log scale (1: the filter's scale with
            the head's aspect ratio).
        scale_filter_aspect_weight: with the filter on, the share of a second filter of the same kind
            on the aspect ratio ``w/h`` (patches stretched at constant area) in the blended log aspect
            (0: the head's aspect alone).
        scale_filter_aspect_scales: the aspect filter's sample count (odd; its step and rate are the
            scale filter's).
        scale_filter_scales, scale_filter_step, scale_filter_rate: the filter's scale count (odd),
            the factor between neighbouring scales and its learning rate per confidently found frame
            (the aspect filter's too).

    Asynchronous filter update (beyond the paper and ATOM; ``0`` is their behaviour)
        filter_update_delay: frames by which a filter CG result is applied late. ATOM (``0``) scores
            frame ``t+1`` with the filter trained at the end of frame ``t``, so frame ``t+1`` waits for
            that CG (every ``train_skipping`` frames, and on hard negatives; ``comet-tracker bench``
            shows its share in the classifier stage).
            With ``d > 0`` the sample-memory updates and CG runs still happen in ATOM's order, on a
            training thread of their own, but the filter from the end of frame ``t`` is first used
            to score frame ``t+1+d``; until then frames are scored with the previous filter. Results
            depend on ``d`` only, never on thread timing (``overlap_stages=False`` gives the same boxes).

    Occlusion handling (beyond the paper and ATOM; ``"none"`` is their behaviour)
        lost_motion_model: where the search region goes while the target is lost. ``"none"`` (ATOM):
            it stays where the target was last found, so a target that keeps moving behind an
            occluder leaves the region and is not found again. ``"constant_velocity"``: the region
            keeps moving at the target's recent velocity in the image (camera motion included), for
            at most ``max_extrapolation_frames`` lost frames. ``"out_of_view"``: the same, but only in a
            loss that began with the out-of-view veto (the camera carried the target out of the frame),
            on every lost frame until the target is found; an occluded target's region stays put. With camera-motion
            compensation the velocity is the target's motion relative to the background, which is
            what carries a target that the camera follows back into view. The reported box stays
            the last one found either way (state ``"lost"``).
        velocity_momentum: weight of the newest displacement in the velocity's running average
            (only frames flagged normal or hard-negative, after a tracked frame, update it).
        max_extrapolation_frames: lost frames over which the search region keeps moving.
        camera_motion_compensation: before localising, estimate the camera's motion since the last
            frame (sparse optical flow outside the target, RANSAC similarity; see
            :mod:`comet_tracker.track.camera_motion`) and move the search centre (and a lost target's
            held box) with it. When the estimate is not trusted the frame is not compensated.
            ``False`` is the paper's behaviour.
        cmc_max_side, cmc_max_corners, cmc_min_inliers: the estimator's working size (longer side,
            px), the number of corners followed, and the RANSAC inliers it needs to trust a frame.
        out_of_view_veto: with ``camera_motion_compensation``, once the camera's motion carries a
            tracked target's box wholly out of the frame, every frame until the prediction comes
            back into view is a lost frame whatever the classifier
            finds inside it (the target cannot be there; a look-alike can): nothing is learnt, the
            search follows the predicted position beyond the edge, and re-detection waits until
            the prediction comes back into view or ``out_of_view_patience`` lost frames have passed
            (in case the motion estimate drifted). ``False`` lets the classifier decide, as ATOM.
        redetection: once the target has been lost for ``redetect_after`` frames, search the rest of
            the frame too (:mod:`comet_tracker.track.redetection`): a normalised cross-correlation
            of the target's templates over the whole downscaled frame proposes
            ``redetect_tiles_per_frame`` places per lost frame, and ``redetect_ring_tiles`` more are
            search-region tiles around the lost position, nearest ring first, growing to the whole
            frame over the lost frames (each place costs one backbone pass and one classifier
            scoring; 0 ring tiles: the template search alone). A ring tile, which has no template
            evidence, needs a classifier score of at least ``redetect_ring_min_score``. A candidate is taken only when the classifier scores it
            at least ``redetect_min_score`` and, with an IoU head, the head predicts an IoU of at
            least ``redetect_min_iou`` for the target's box there (look-alikes abound in aerial
            video); the tracker then jumps to it and reports ``uncertain`` for that frame.
            ``False`` is the paper's behaviour (a local search only).
        redetect_min_agreement: a confirmed re-detection candidate must also correlate (normalised
            cross-correlation of its grey box) with the first frame's or the latest confidently tracked
            template at least this much (0 or below: no such check).
        redetect_lookalike_check: reject a re-detection candidate that was already a separate
            target-like object in the last confidently tracked frame (:mod:`comet_tracker.track.lookalikes`:
            the candidate's place is mapped back with the camera's motion since; the classifier scores
            a crop there, outside the target's box then doubled, and a peak of at least
            ``redetect_lookalike_ratio`` of the candidate's score, within ``redetect_lookalike_radius``
            target sizes, marks a look-alike). Costs one backbone pass per candidate about to be taken.
        state_model: where ``TrackOutput.state`` and ``score`` come from. ``"classifier"`` (ATOM):
            the classifier's flag (normal / hard negative -> tracked, uncertain, not found -> lost)
            and its peak response. ``"calibrated"``: ``score`` is the probability that the box is on
            the target from a logistic model of the frame's evidence (``state_weights``, one
            intercept and one weight per :data:`comet_tracker.track.state_model.STATE_FEATURES`,
            fitted on held-out videos by ``scripts/fit_state_model.py``); the state is ``"lost"``
            below ``state_lost_below``, ``"tracked"`` from ``state_tracked_above``, else
            ``"uncertain"``. Only what is reported changes: the boxes are the same either way,
            unless ``state_gates_learning``.
        state_regain_above: with the calibrated state, hysteresis on ``lost``: after a ``"lost"`` frame,
            frames stay ``"lost"`` until the probability reaches this value (0, or up to
            ``state_lost_below``: off); ``score`` stays the frame's own probability.
        redetect_on_state: with ``redetection`` and the calibrated state, re-detection also runs
            when the classifier keeps finding something that the state model has called lost for
            ``redetect_after`` frames running (the tracker has slid onto a look-alike or an
            occluder): the whole frame is searched away from the current position and the tracker
            jumps to a confirmed candidate, as after a loss.
        weak_peak_ratio: a frame whose classifier peak clears ``target_not_found_threshold`` but is
            below this share of the target's typical peak (the running mean over frames flagged
            normal, newest weight ``typical_score_rate``) is flagged ``weak_peak_flag`` (0: off,
            ATOM's absolute threshold alone). A target that moves behind an occluder leaves a weak
            peak on the background there; above ATOM's 0.25 that peak is tracked and learnt, and
            the tracker stays on the background when the target comes out. Relative to the
            sequence's own level, the check does not need to know how strongly a given target scores.
        weak_peak_flag: ``"not_found"`` (the frame is a lost frame: the position is held, nothing is
            learnt, re-detection counts it) or ``"uncertain"`` (the tracker moves to the peak, as
            ATOM does on an uncertain frame, but neither learns from it nor updates the size unless
            ``update_scale_when_uncertain``).
        typical_score_rate: the newest normal frame's weight in the typical peak's running mean.
        typical_score_warmup: normal frames left out of that mean at the start of a sequence (the
            classifier, fitted on the first frame alone, scores the target higher there than later,
            which would make later frames look weak); no frame is weak before the mean starts.
        state_gates_learning: with the calibrated state, a frame whose probability is below
            ``state_lost_below`` is not learnt from (no classifier memory sample, no hard-negative
            update, no re-detection template), whatever the classifier's flag: a patch over the
            target, or a look-alike the tracker slid onto, does not become the target's appearance.
        state_learn_above: with ``state_gates_learning``, the gate's threshold when higher than
            ``state_lost_below``: frames the model doubts, not only those it calls lost, are not learnt from.
    """

    # -- asynchronous filter update (beyond the paper)
    filter_update_delay: int = 0
    # -- scale-drift safeguards (beyond the paper)
    size_update_rate: float = 1.0
    size_update_iou_weighting: bool = False
    min_size_update_iou: float = 0.0
    max_scale_change: float = 0.0
    max_aspect_change: float = 0.0
    size_update_margin: float = 0.0
    size_bias_correction: float = 0.0
    scale_filter: Literal["none", "dsst"] = "none"
    scale_filter_weight: float = 0.5
    scale_filter_aspect_weight: float = 0.0
    scale_filter_aspect_scales: int = 17
    scale_filter_scales: int = 17
    scale_filter_step: float = 1.02
    scale_filter_rate: float = 0.025
    # -- occlusion handling (beyond the paper)
    lost_motion_model: Literal["none", "constant_velocity", "out_of_view"] = "none"
    velocity_momentum: float = 0.2
    max_extrapolation_frames: int = 15
    # -- drone video: camera motion and re-detection (beyond the paper)
    camera_motion_compensation: bool = False
    cmc_max_side: int = 256
    cmc_max_corners: int = 80
    cmc_min_inliers: int = 12
    out_of_view_veto: bool = False
    out_of_view_patience: int = 90
    redetection: bool = False
    redetect_after: int = 5
    redetect_tiles_per_frame: int = 2
    redetect_ring_tiles: int = 0
    redetect_ring_min_score: float = 0.45
    redetect_min_score: float = 0.35
    redetect_min_iou: float = 0.6
    redetect_min_agreement: float = 0.0
    redetect_lookalike_check: bool = False
    redetect_lookalike_ratio: float = 0.6
    redetect_lookalike_radius: float = 1.5
    state_model: Literal["classifier", "calibrated"] = "classifier"
    state_weights: tuple[float, ...] = ()
    state_lost_below: float = 0.5
    state_tracked_above: float = 0.8
    state_regain_above: float = 0.0
    state_gates_learning: bool = False
    state_learn_above: float = 0.0
    redetect_on_state: bool = False
    weak_peak_ratio: float = 0.0
    weak_peak_flag: Literal["not_found", "uncertain"] = "not_found"
    typical_score_rate: float = 0.1
    typical_score_warmup: int = 0

    def __post_init__(self) -> None:
        _count("filter_update_delay", self.filter_update_delay)
        if self.lost_motion_model not in ("none", "constant_velocity", "out_of_view"):
            raise ConfigError("lost_motion_model: expected 'none', 'constant_velocity' or 'out_of_view', "
                              f"got {self.lost_motion_model!r}")
        if not (0.0 < self.velocity_momentum <= 1.0):
            raise ConfigError(f"velocity_momentum: expected a value in (0, 1], got {self.velocity_momentum!r}")
        _count("max_extrapolation_frames", self.max_extrapolation_frames)
        _count("cmc_max_side", self.cmc_max_side, minimum=32)
        _count("cmc_max_corners", self.cmc_max_corners, minimum=4)
        _count("cmc_min_inliers", self.cmc_min_inliers, minimum=3)
        _count("redetect_after", self.redetect_after, minimum=1)
        _count("out_of_view_patience", self.out_of_view_patience)
        _count("redetect_tiles_per_frame", self.redetect_tiles_per_frame, minimum=1)
        _count("redetect_ring_tiles", self.redetect_ring_tiles, minimum=0)
        if not (math.isfinite(float(self.redetect_lookalike_radius)) and self.redetect_lookalike_radius > 0):
            raise ConfigError(f"redetect_lookalike_radius: expected a positive number, got {self.redetect_lookalike_radius!r}")
        if not (math.isfinite(float(self.redetect_min_agreement)) and -1.0 <= self.redetect_min_agreement <= 1.0):
            raise ConfigError(f"redetect_min_agreement: expected a value in [-1, 1], got {self.redetect_min_agreement!r}")
        for name in ("redetect_min_score", "redetect_min_iou", "redetect_ring_min_score", "redetect_lookalike_ratio",
                     "scale_filter_weight", "scale_filter_aspect_weight", "weak_peak_ratio", "state_regain_above",
                     "state_learn_above"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name}: expected a value in [0, 1], got {getattr(self, name)!r}")
        if self.state_model not in ("classifier", "calibrated"):
            raise ConfigError(f"state_model: expected 'classifier' or 'calibrated', got {self.state_model!r}")
        if self.state_model == "calibrated":
            from .state_model import STATE_FEATURES

            weights = tuple(self.state_weights)
            if len(weights) != len(STATE_FEATURES) + 1 or not all(math.isfinite(float(w)) for w in weights):
                raise ConfigError(
                    f"state_weights: state_model='calibrated' needs {len(STATE_FEATURES) + 1} finite weights "
                    f"(an intercept, then one per feature: {', '.join(STATE_FEATURES)}), got {len(weights)}"
                )
        lo, hi = float(self.state_lost_below), float(self.state_tracked_above)
        if not (0.0 <= lo <= hi <= 1.0):
            raise ConfigError(f"state_lost_below and state_tracked_above: expected 0 <= lost_below <= tracked_above <= 1, "
                              f"got {self.state_lost_below!r} and {self.state_tracked_above!r}")
        if self.weak_peak_flag not in ("not_found", "uncertain"):
            raise ConfigError(f"weak_peak_flag: expected 'not_found' or 'uncertain', got {self.weak_peak_flag!r}")
        _count("typical_score_warmup", self.typical_score_warmup)
        for name in ("typical_score_rate", "size_update_rate", "scale_filter_rate"):
            if not (0.0 < getattr(self, name) <= 1.0):
                raise ConfigError(f"{name}: expected a value in (0, 1], got {getattr(self, name)!r}")
        for name in ("size_update_margin", "min_size_update_iou"):
            if not (0.0 <= getattr(self, name) < 1.0):
                raise ConfigError(f"{name}: expected a value in [0, 1), got {getattr(self, name)!r}")
        if not (math.isfinite(float(self.size_bias_correction)) and abs(float(self.size_bias_correction)) <= 0.5):
            raise ConfigError(f"size_bias_correction: expected a log-scale offset in [-0.5, 0.5], got {self.size_bias_correction!r}")
        if self.scale_filter not in ("none", "dsst"):
            raise ConfigError(f"scale_filter: expected 'none' or 'dsst', got {self.scale_filter!r}")
        for name in ("scale_filter_scales", "scale_filter_aspect_scales"):
            _count(name, getattr(self, name), minimum=3)
            if getattr(self, name) % 2 == 0:
                raise ConfigError(f"{name}: expected an odd count >= 3, got {getattr(self, name)!r}")
        if not (1.0 < self.scale_filter_step <= 1.2):
            raise ConfigError(f"scale_filter_step: expected a factor in (1, 1.2], got {self.scale_filter_step!r}")
        for name in ("max_scale_change", "max_aspect_change"):
            v = float(getattr(self, name))
            if not (v == 0.0 or (math.isfinite(v) and v >= 1.0)):
                raise ConfigError(f"{name}: expected 0 (no bound) or a factor >= 1, got {getattr(self, name)!r}")


_GROUPS = {"algorithm": AlgorithmConfig, "extensions": ExtensionsConfig, "runtime": RuntimeConfig}
#: Every flat field name (and deprecated name) -> its grouped path: ``{"box_refinement_iter":
#: "algorithm.box_refinement_iter", ...}``. Flat names are aliases kept for compatibility.
TRACKER_CONFIG_ALIASES: dict[str, str] = {f.name: f"{group}.{f.name}" for group, cls in _GROUPS.items()
                                          for f in fields(cls)}
#: Deprecated names -> their grouped path (accepted everywhere with a ``DeprecationWarning``).
DEPRECATED_ALIASES: dict[str, str] = {"backbone_backend": "runtime.backbone_runtime"}
TRACKER_CONFIG_ALIASES.update(DEPRECATED_ALIASES)


@dataclass(frozen=True)
class TrackerConfig:
    """Every online-tracking setting of ATOM and COMET, in three groups (docs/design.md §2.5).

    algorithm: :class:`AlgorithmConfig`, the paper's tracker (ATOM's machinery and Algorithm 2).
    extensions: :class:`ExtensionsConfig`, additions beyond the paper (each default is its behaviour).
    runtime: :class:`RuntimeConfig`, how the computation is executed (none changes the algorithm) and
        diagnostics.

    Flat names are aliases of the grouped paths (:data:`TRACKER_CONFIG_ALIASES`), kept for
    compatibility: ``cfg.box_refinement_iter`` reads ``cfg.algorithm.box_refinement_iter``, and
    ``TrackerConfig(box_refinement_iter=3, runtime=RuntimeConfig(seed=1))`` mixes both forms (a flat
    name sets its field on top of the group given with it). Serialised (``to_dict``), the config is
    grouped; :func:`tracker_config_from_dict` also reads flat tables.
    """

    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    extensions: ExtensionsConfig = field(default_factory=ExtensionsConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)

    def __init__(self, algorithm: Optional[AlgorithmConfig] = None, extensions: Optional[ExtensionsConfig] = None,
                 runtime: Optional[RuntimeConfig] = None, **flat: Any) -> None:
        given = {"algorithm": algorithm, "extensions": extensions, "runtime": runtime}
        changes: dict[str, dict[str, Any]] = {g: {} for g in _GROUPS}
        for name, value in flat.items():
            group, _, leaf = resolve_alias(TrackerConfig, name).partition(".")
            if group not in _GROUPS or not leaf or "." in leaf:
                raise ConfigError(unknown_key_message(TrackerConfig, [name]))
            changes[group][leaf] = value
        for group, cls in _GROUPS.items():
            value = given[group] if given[group] is not None else cls()
            if not isinstance(value, cls):
                raise ConfigError(f"{group}: expected a {cls.__name__}, got {type(value).__name__}")
            object.__setattr__(self, group, dataclasses.replace(value, **changes[group]) if changes[group] else value)

    @property
    def crop_size(self) -> Optional[int]:
        """Side of the search crop in pixels when it does not depend on the target (min = max sample
        size: 288 for ATOM/COMET), else ``None`` (then it is fixed per sequence at initialisation)."""
        if self.min_image_sample_size != self.max_image_sample_size:
            return None
        return round_crop_size(math.sqrt(self.max_image_sample_size), 16, self.feature_size_odd)

    @property
    def num_refinement_boxes(self) -> int:
        """Algorithm 2's N: the classifier estimate plus the jittered boxes (10)."""
        return 1 + self.num_init_random_boxes

    @property
    def direction_forget_factor(self) -> float:
        """CG direction carry-over between runs: 0 resets (ATOM), else ``(1 - rate) ** train_skipping``."""
        if self.CG_forgetting_rate is None:
            return 0.0
        return (1.0 - self.CG_forgetting_rate) ** self.train_skipping


def _flat_reader(path: str) -> property:
    group, leaf = path.split(".")
    return property(lambda self: getattr(getattr(self, group), leaf), doc=f"Alias of ``{path}``.")


TrackerConfig.__config_aliases__ = TRACKER_CONFIG_ALIASES
TrackerConfig.__config_deprecated__ = frozenset(DEPRECATED_ALIASES)
for _name, _path in TRACKER_CONFIG_ALIASES.items():
    setattr(TrackerConfig, _name, _flat_reader(_path))


def round_crop_size(size: float, stride: int, odd: bool = False) -> int:
    """ATOM's crop-size rounding to the feature stride: a multiple of ``2*stride`` (even feature maps,
    288 -> 18x18 at stride 16) or, with ``odd``, an odd multiple of ``stride``."""
    sz = int(round(size))
    if odd:
        sz += stride - sz % (2 * stride)
    else:
        sz += stride - (sz + stride) % (2 * stride)
    return max(sz, 2 * stride)


def grouped_path(name: str) -> str:
    """The grouped path of a ``TrackerConfig`` key (``"box_refinement_iter"`` -> ``"algorithm.box_refinement_iter"``,
    ``"augmentation.rotate"`` -> ``"algorithm.augmentation.rotate"``); grouped paths and unknown names are returned as given."""
    return resolve_alias(TrackerConfig, name, warn=False)


def canonical_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` keyed by grouped paths, so the same settings given by flat or grouped names compare equal."""
    return {grouped_path(str(k)): v for k, v in overrides.items()}


def _dotted(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, Mapping):  # a (partial) table of a group or of augmentation
            out.update(_dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def tracker_config_from_dict(data: Mapping[str, Any], base: TrackerConfig | None = None) -> TrackerConfig:
    """A config from a (possibly partial) mapping of settings over ``base`` (default: ATOM/COMET defaults).

    Keys are grouped (``{"algorithm": {"box_refinement_iter": 3}}``, ``"algorithm.box_refinement_iter"``)
    or flat (``box_refinement_iter``, as zoo presets, model cards, state files and earlier
    ``tracker_config.json`` files have them); nested tables may be partial. Unknown keys raise
    ``ConfigError`` naming them.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"tracker config: expected a table of TrackerConfig fields, got {type(data).__name__}")
    flat = _dotted(data)
    return replace(base or TrackerConfig(), **flat) if flat else (base or TrackerConfig())


def load_tracker_config(path: str | Path) -> TrackerConfig:
    """Read a TOML file of ``TrackerConfig`` fields (a ``[tracker]`` table or top-level keys).

    Keys left out keep their defaults; unknown keys are an error naming the file and the key.
    """
    data = load_toml(path)
    if set(data) == {"tracker"} and isinstance(data["tracker"], Mapping):
        data = data["tracker"]
    try:
        return tracker_config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None

