"""``TrackerConfig``: every online-tracking parameter of ATOM and COMET, as nested frozen dataclasses.

The settings come in three groups (docs/design.md §2.5): :class:`AlgorithmConfig`
(``TrackerConfig.algorithm``: the paper's and ATOM's algorithm), :class:`ExtensionsConfig`
(``.extensions``: additions beyond the paper, each off by default; defined in
:mod:`comet_tracker.track.extensions_config`) and :class:`RuntimeConfig` (``.runtime``: how the
computation is executed, and diagnostics; :mod:`comet_tracker.track.runtime_config`). The algorithm's fields are ATOM's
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
from .extensions_config import ExtensionsConfig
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

