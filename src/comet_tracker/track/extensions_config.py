"""``ExtensionsConfig``: the tracker's additions beyond the paper and ATOM (``TrackerConfig.extensions``).

Kept apart from :mod:`comet_tracker.track.config`, which holds the other groups and re-exports this
one, so that each module stays small enough to read. Every field's default is the paper's (and
ATOM's) behaviour; the zoo presets turn on what their cards measured.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

from ..config import ConfigError, check_count as _count

__all__ = ["ExtensionsConfig"]


def _check_weights(name: str, weights: Sequence[float], features: Sequence[str], expected: str) -> None:
    """``ConfigError`` unless ``weights`` are a fitted logistic model's: an intercept and one finite weight
    per name of ``features`` (the state model's and the re-detection verifier's); ``expected`` opens the
    message's account of what is needed."""
    weights = tuple(weights)
    if len(weights) != len(features) + 1 or not all(math.isfinite(float(w)) for w in weights):
        raise ConfigError(f"{name}: {expected} {len(features) + 1} finite weights "
                          f"(an intercept, then one per feature: {', '.join(features)}), got {len(weights)}")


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
            the last one found either way (state ``"lost"``). ``"adaptive"``: each loss picks one of
            two predictions, by which of them missed the found target less over the tracked frames
            before it (running means of the miss, ``velocity_momentum``): the ground's (the camera's
            motion alone, as ``"none"``) or the image's (no camera motion: the region moves at the
            target's recent velocity in the image for at most ``max_extrapolation_frames`` lost frames,
            then stays, as when the camera follows the target, or over water whose flow the
            camera-motion estimate follows); a loss the out-of-view veto holds always the ground's (with
            ``out_of_view_keeps_velocity``, plus the target's velocity over it).
        adaptive_miss_ratio: with ``"adaptive"``, the image's prediction is taken only when its miss
            is below this share of the ground's (1: whichever missed less). Two predictions that
            missed about as much say nothing about which to follow, and the image's then carries the
            search region away at the target's last velocity; a camera that follows its target
            gives an image miss far below the ground's (a quarter on ``dtb70_Surfing06``).
        out_of_view_keeps_velocity: in a loss that began with the out-of-view veto, the search
            region moves at the target's velocity over the ground on every lost frame until it is
            found (``"out_of_view"``'s rule), whatever ``lost_motion_model`` does with other losses.
            With camera-motion compensation the region then moves by the camera's motion plus that
            velocity: right for a target the camera follows (the camera's own motion cancels the
            target's, so what remains is the pan that took it out of view) and for one that crosses
            a still view alike.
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
        out_of_view_veto_needs_motion: the veto holds only while the camera's motion is measured.
            A vetoed frame whose motion estimate fails (too few corners, as over water, sky or a
            flat field, and no sharp phase-correlation peak) ends it: the prediction can no longer
            follow the view back, and the target may be in the frame again. From then on the loss
            is an ordinary one (the classifier where the target left, and re-detection). ``False``:
            the veto holds through failed estimates, up to ``out_of_view_patience`` lost frames.
        out_of_view_veto_grace: the veto may also start from a target lost for at most this many
            frames (0: only from a tracked one). A target that slides out of the frame is often lost
            a frame or two before it is wholly out (only a sliver is left in view); its position is
            still the one the camera's motion carries out. Longer losses are not vetoed: a lost
            target's position follows the background, which a camera that follows its target leaves
            behind.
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
        redetect_colour_tiles: re-detection also tries this many places per lost frame where the
            target's colour model (:mod:`comet_tracker.track.colour_model`: a histogram of the target's
            box against the frame's) finds a compact blob of the target's colours, confirmed as a
            ring tile is, with ``redetect_ring_min_score`` (0: off). It finds a target whose shape
            changed while it was hidden, which the grey template search misses; each place costs one
            backbone pass.
        redetect_min_agreement: a confirmed re-detection candidate must also correlate (normalised
            cross-correlation of its grey box) with the first frame's or the latest confidently tracked
            template at least this much (0 or below: no such check).
        redetect_lookalike_check: reject a re-detection candidate that was already a separate
            target-like object in the last confidently tracked frame (:mod:`comet_tracker.track.lookalikes`:
            the candidate's place is mapped back with the camera's motion since; the classifier scores
            a crop there, outside the target's box then doubled, and a peak of at least
            ``redetect_lookalike_ratio`` of the candidate's score, within ``redetect_lookalike_radius``
            target sizes, marks a look-alike). Costs one backbone pass per candidate about to be taken.
        redetect_lookalike_min_state: with ``redetect_lookalike_check`` and the calibrated state, a
            frame is kept as the last confidently tracked one only when its score (the probability
            that the box is on the target) reaches this value (0: a ``tracked`` state suffices). A
            tracker sliding onto the background stays just ``tracked`` for a few frames; kept, such a
            frame makes the target itself, found again, look like an object beside the kept place.
        redetect_verifier_weights: the re-detection verifier (:mod:`comet_tracker.track.redetect_verifier`):
            an intercept and one weight per ``REDETECT_FEATURES`` of a logistic model that gives each
            candidate clearing the floors above a probability of being the target; only a candidate
            with at least ``redetect_verifier_min`` is taken, the most probable first. ``()``: no
            verifier (the floors decide, the best classifier score first). The zoo's models bring
            weights fitted on other videos (``<model>.verifier.json``).
        redetect_verifier_min: the verifier probability a re-detection candidate needs.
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
        redetect_backoff_after: a search that has run this many frames without finding the target
            thins out (:func:`comet_tracker.track.redetection.search_step`): every 2nd frame for as
            many frames, then every 4th, up to every ``redetect_max_interval``-th (0: every lost
            frame searches, however long the target has been gone). Each searching frame costs
            ``redetect_tiles_per_frame + redetect_ring_tiles`` extra backbone passes, so a target
            that has left for good would otherwise cost several times a tracked frame on every frame.
        redetect_max_interval: the longest gap, in frames, between searches once they have thinned out.
        redetect_on_state: with ``redetection`` and the calibrated state, re-detection also runs
            when the classifier keeps finding something that the state model has called lost for
            ``redetect_after`` frames running (the tracker has slid onto a look-alike or an
            occluder): the frame is searched away from the current position (the whole of it, or
            within ``redetect_on_state_reach``) and the tracker jumps to a confirmed candidate, as
            after a loss (with ``redetect_on_state_margin``, only to one that outscores its place).
        redetect_on_state_margin: with ``redetect_on_state``, the jump is taken only when the
            candidate's classifier score beats the current position's by at least this much (a
            negative value: never compared, the candidate's own confirmation alone). The state model
            also disbelieves a true target that is hard to see (a few-pixel car in dense traffic);
            the tracker is then still on it, scoring higher than the look-alike a whole-frame search
            finds, and must not leave it for that look-alike.
        redetect_on_state_reach: with ``redetect_on_state``, search only this far from the current
            position, in search-region sides (0: the whole frame, as after a loss). The state's
            search starts a few frames after the tracker slid off the target, which is then still
            near; a whole-frame search there mostly finds look-alikes.
        redetect_reach_growth: how fast the search after a loss grows, in search-region sides per lost
            frame: it covers ``1 + redetect_reach_growth * lost_frames`` sides around the lost
            position (where the lost-motion model has carried it), every candidate kind alike, until
            that covers the whole frame (0: the whole frame from the first search, the previous
            behaviour). A hidden target moves some distance per frame, so a candidate far beyond that
            after a few frames is a look-alike, however well it scores.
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
    lost_motion_model: Literal["none", "constant_velocity", "out_of_view", "adaptive"] = "none"
    velocity_momentum: float = 0.2
    adaptive_miss_ratio: float = 1.0
    out_of_view_keeps_velocity: bool = False
    max_extrapolation_frames: int = 15
    # -- drone video: camera motion and re-detection (beyond the paper)
    camera_motion_compensation: bool = False
    cmc_max_side: int = 256
    cmc_max_corners: int = 80
    cmc_min_inliers: int = 12
    out_of_view_veto: bool = False
    out_of_view_patience: int = 90
    out_of_view_veto_needs_motion: bool = False
    out_of_view_veto_grace: int = 0
    redetection: bool = False
    redetect_after: int = 5
    redetect_tiles_per_frame: int = 2
    redetect_ring_tiles: int = 0
    redetect_ring_min_score: float = 0.45
    redetect_colour_tiles: int = 0
    redetect_min_score: float = 0.35
    redetect_min_iou: float = 0.6
    redetect_min_agreement: float = 0.0
    redetect_lookalike_check: bool = False
    redetect_lookalike_ratio: float = 0.6
    redetect_lookalike_radius: float = 1.5
    redetect_lookalike_min_state: float = 0.0
    redetect_verifier_weights: tuple[float, ...] = ()
    redetect_verifier_min: float = 0.5
    state_model: Literal["classifier", "calibrated"] = "classifier"
    state_weights: tuple[float, ...] = ()
    state_lost_below: float = 0.5
    state_tracked_above: float = 0.8
    state_regain_above: float = 0.0
    state_gates_learning: bool = False
    state_learn_above: float = 0.0
    redetect_backoff_after: int = 0
    redetect_max_interval: int = 8
    redetect_on_state: bool = False
    redetect_on_state_margin: float = -1.0
    redetect_on_state_reach: float = 0.0
    redetect_reach_growth: float = 0.0
    weak_peak_ratio: float = 0.0
    weak_peak_flag: Literal["not_found", "uncertain"] = "not_found"
    typical_score_rate: float = 0.1
    typical_score_warmup: int = 0

    def __post_init__(self) -> None:
        _count("filter_update_delay", self.filter_update_delay)
        if self.lost_motion_model not in ("none", "constant_velocity", "out_of_view", "adaptive"):
            raise ConfigError("lost_motion_model: expected 'none', 'constant_velocity', 'out_of_view' or 'adaptive', "
                              f"got {self.lost_motion_model!r}")
        for name in ("adaptive_miss_ratio", "velocity_momentum"):
            if not (0.0 < getattr(self, name) <= 1.0):
                raise ConfigError(f"{name}: expected a value in (0, 1], got {getattr(self, name)!r}")
        for name, minimum in (("max_extrapolation_frames", 0), ("cmc_max_side", 32), ("cmc_max_corners", 4),
                              ("cmc_min_inliers", 3), ("redetect_after", 1), ("out_of_view_patience", 0),
                              ("out_of_view_veto_grace", 0), ("redetect_tiles_per_frame", 1), ("redetect_ring_tiles", 0),
                              ("redetect_colour_tiles", 0), ("redetect_backoff_after", 0), ("redetect_max_interval", 1)):
            _count(name, getattr(self, name), minimum=minimum)
        if not (math.isfinite(float(self.redetect_lookalike_radius)) and self.redetect_lookalike_radius > 0):
            raise ConfigError(f"redetect_lookalike_radius: expected a positive number, got {self.redetect_lookalike_radius!r}")
        for name in ("redetect_min_agreement", "redetect_on_state_margin"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and -1.0 <= v <= 1.0):
                raise ConfigError(f"{name}: expected a value in [-1, 1], got {getattr(self, name)!r}")
        if tuple(self.redetect_verifier_weights):
            from .redetect_verifier import REDETECT_FEATURES

            _check_weights("redetect_verifier_weights", self.redetect_verifier_weights, REDETECT_FEATURES,
                           "expected () (no verifier) or")
        for name in ("redetect_min_score", "redetect_min_iou", "redetect_ring_min_score", "redetect_lookalike_ratio",
                     "redetect_lookalike_min_state",
                     "redetect_verifier_min",
                     "scale_filter_weight", "scale_filter_aspect_weight", "weak_peak_ratio", "state_regain_above",
                     "state_learn_above"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"{name}: expected a value in [0, 1], got {getattr(self, name)!r}")
        for name in ("redetect_on_state_reach", "redetect_reach_growth"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name}: expected 0 (the whole frame) or a positive number of search-region sides, "
                                  f"got {getattr(self, name)!r}")
        if self.state_model not in ("classifier", "calibrated"):
            raise ConfigError(f"state_model: expected 'classifier' or 'calibrated', got {self.state_model!r}")
        if self.state_model == "calibrated":
            from .state_model import STATE_FEATURES

            _check_weights("state_weights", self.state_weights, STATE_FEATURES, "state_model='calibrated' needs")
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
