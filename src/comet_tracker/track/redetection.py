"""Re-detection: finding a lost target anywhere in the frame (``redetection``, beyond the paper;
docs/design.md §2.2 step 9).

The normal search only looks around the last position. After ``redetect_after`` lost frames (or,
with ``redetect_on_state``, frames the state model disbelieves; that search may be kept within a
reach of the current position) the tracker calls :func:`redetect`, on every such frame or, with
``redetect_backoff_after``, on fewer and fewer of them as the search goes on (:func:`search_step`);
with ``redetect_reach_growth`` the search after a loss starts near the lost position and grows to the
whole frame over the lost frames (:func:`loss_reach`):

* coarse (:func:`template_candidates`): normalised cross-correlation over the whole grey, downscaled
  frame of the target's first look, at its own and at the current size, and of its latest
  confidently tracked look (refreshed every ``RECENT_TEMPLATE_EVERY`` tracked frames). It costs
  milliseconds, where classifier tiles at the target's magnification would take hundreds of backbone
  passes for a small target;
* colour (``redetect_colour_tiles`` places per lost frame, off by default;
  :mod:`comet_tracker.track.colour_model`): the places whose colours are more typical of the target
  than of the frame, which the grey template misses when the target's shape has changed while it
  was hidden;
* near (:func:`ring_candidates`, ``redetect_ring_tiles`` per lost frame, off by default): search
  regions tiled around the lost position, nearest ring first, a few more each lost frame, growing
  ring by ring to the whole frame. The template search misses a target whose look has changed while
  it was hidden (a surfer turning in the waves); the classifier on these tiles does not need the
  template, only to be near. Having no template evidence, a ring tile needs the stricter classifier
  score ``redetect_ring_min_score`` (a same-coloured look-alike of another texture scores just above
  ``redetect_min_score``);
* fine: at the ``redetect_tiles_per_frame`` best peaks away from the lost position and at the ring
  tiles, the tracker's own stages on a search crop (backbone, online classifier and, with a head,
  Algorithm 2), all of which must accept the candidate.

With ``redetect_min_agreement`` a candidate must also look like the target pixel for pixel
(:func:`template_agreement`: the grey box against the first and the latest templates): the classifier
and the head see a few-pixel target through stride-16 features and accept a same-coloured object of
another texture. With ``redetect_lookalike_check`` the confirmed candidates are tried best first and one that was a
separate object beside the target in the last confidently tracked frame is refused
(:mod:`comet_tracker.track.lookalikes`). :func:`jump_to` then moves the tracker there. The templates are grey patches of frames
(:func:`grey_patch`), kept in the tracker's ``SequenceState`` (``redetect_template``, ``recent_template``).
"""
from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Optional

import cv2
import numpy as np

from ..geometry import CropTransform, sample_crop
from .box_update import predicted_iou
from .boxes import clamp_position
from .colour_model import ColourModel
from .config import TrackerConfig
from .lookalikes import was_there_before
from .redetect_verifier import Candidate, candidate_features, grey_patch, verifier_probability
from .state_model import patch_correlation

if TYPE_CHECKING:  # pragma: no cover
    from .sequence_state import SequenceState
    from .tracker import Tracker

__all__ = ["RECENT_TEMPLATE_EVERY", "COARSE_TEMPLATE_SIDE", "Found", "grey_patch", "template_candidates",
           "first_colour_model", "refresh_looks", "colour_candidates", "ring_offsets", "ring_candidates", "loss_reach",
           "search_step", "template_agreement", "redetect", "jump_to"]

RECENT_TEMPLATE_EVERY = 10  # frames between refreshes of the re-detection's recent template
COARSE_TEMPLATE_SIDE = 6.0  # px: the re-detection's coarse search runs at the scale that gives the template this short side

#: A confirmed re-detection: ``(position, classifier score, size)`` in image pixels.
Found = tuple[np.ndarray, float, np.ndarray]


def template_candidates(img: np.ndarray, st: "SequenceState", tiles: int, reach: Optional[float] = None) -> list[np.ndarray]:
    """The coarse search: up to ``tiles`` places ``(x, y)`` (image px) where the target's templates
    match ``img`` best, at least a quarter of the search side apart and away from the lost position
    (which the normal pass searches every frame); with ``reach`` (px), only places within that
    distance of it. Needs ``st.redetect_template``."""
    W, H = st.image_wh
    side = st.search_side
    cur = tuple(max(3, int(round(v))) for v in st.target_sz)
    # (grey template, its size in the frame): the first frame's target at its own size and at the
    # current size (the size estimate may have moved), and the latest confidently tracked look
    jobs = [(st.redetect_template, st.redetect_template.shape[::-1])]
    if abs(math.log(cur[0] * cur[1] / float(st.redetect_template.size))) > 0.3:
        jobs.append((st.redetect_template, cur))
    if st.recent_template is not None:
        jobs.append((st.recent_template, st.recent_template.shape[::-1]))
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    smalls: dict[float, np.ndarray] = {1.0: grey}  # the frame at each working scale, resized once per call
    peaks: list[tuple[float, np.ndarray]] = []
    for tmpl, (w, h) in jobs:
        if w >= W or h >= H:
            continue
        # a working scale at which the template's short side is COARSE_TEMPLATE_SIDE px (never above full size)
        sc = min(1.0, max(0.25, COARSE_TEMPLATE_SIDE / min(w, h)))
        if sc not in smalls:  # templates of one size share it (the first look and a recent one, often)
            smalls[sc] = cv2.resize(grey, (max(1, round(W * sc)), max(1, round(H * sc))), interpolation=cv2.INTER_AREA)
        small = smalls[sc]
        tw, th = max(3, round(w * sc)), max(3, round(h * sc))
        if tw >= small.shape[1] or th >= small.shape[0]:
            continue
        patch = cv2.resize(tmpl, (tw, th), interpolation=cv2.INTER_AREA)
        response = np.nan_to_num(cv2.matchTemplate(small, patch, cv2.TM_CCOEFF_NORMED), nan=-1.0)
        lx, ly = (st.pos[0] - w / 2.0) * sc, (st.pos[1] - h / 2.0) * sc
        r = side / 4.0 * sc  # the lost position is searched by the normal pass every frame
        response[max(0, int(ly - r)):max(0, int(ly + r) + 1), max(0, int(lx - r)):max(0, int(lx + r) + 1)] = -1.0
        if reach is not None:  # a response pixel is the template's top-left corner at working scale
            yy, xx = np.ogrid[:response.shape[0], :response.shape[1]]
            response[(xx - lx) ** 2 + (yy - ly) ** 2 > (reach * sc) ** 2] = -1.0
        for _ in range(tiles):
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
        if len(chosen) == tiles:
            break
    return chosen


def first_colour_model(cfg: TrackerConfig, img: np.ndarray, box: np.ndarray) -> Optional[ColourModel]:
    """The colour model of the first frame's target, when re-detection proposes colour places
    (``redetect_colour_tiles``); else None."""
    return ColourModel.from_box(img, box) if cfg.redetection and cfg.redetect_colour_tiles > 0 else None


def refresh_looks(st: "SequenceState", img: np.ndarray, box: np.ndarray) -> None:
    """A confidently tracked frame (every ``RECENT_TEMPLATE_EVERY``-th): its box becomes the recent
    template and is blended into the colour model."""
    st.recent_template = grey_patch(img, box)
    if st.colour_model is not None:
        st.colour_model.update(img, box)


def colour_candidates(img: np.ndarray, st: "SequenceState", tiles: int, taken: list[np.ndarray],
                      reach: Optional[float] = None) -> list[np.ndarray]:
    """Up to ``tiles`` places ``(x, y)`` (image px) the colour model proposes: away from the lost
    position (which the normal pass searches every frame) and from the places already ``taken`` by
    the template search, a quarter of the search side apart, as :func:`template_candidates`."""
    if st.colour_model is None or tiles <= 0:
        return []
    side = st.search_side
    found = st.colour_model.candidates(img, tuple(st.target_sz), st.pos, tiles + len(taken), side / 4.0,
                                       side / 4.0, reach)
    fresh = [c for c in found if all(np.hypot(*(c - o)) > side / 4.0 for o in taken)]
    return fresh[:tiles]


def ring_offsets(rings: int) -> list[tuple[int, int]]:
    """Tile offsets ``(i, j)`` (in search-region sides) of rings 1..``rings`` around the centre, nearest
    ring first and, within a ring, nearest tile first (then by angle, so the order is fixed)."""
    out = [(i, j) for r in range(1, rings + 1) for i in range(-r, r + 1) for j in range(-r, r + 1) if max(abs(i), abs(j)) == r]
    return sorted(out, key=lambda o: (max(abs(o[0]), abs(o[1])), math.hypot(*o), math.atan2(o[1], o[0])))


@functools.lru_cache(maxsize=16)
def _ring_offset_array(rings: int) -> np.ndarray:
    """:func:`ring_offsets` as a read-only ``(n, 2)`` array, built once per ring count: a small target in a
    large frame has thousands of tiles, and sorting them again on every lost frame cost tens of ms."""
    a = np.array(ring_offsets(rings), dtype=np.float64).reshape(-1, 2)
    a.setflags(write=False)
    return a


def ring_candidates(st: "SequenceState", count: int, redetect_after: int, step: Optional[int] = None,
                    reach: Optional[float] = None) -> list[np.ndarray]:
    """The ``count`` tile centres (image px) of this lost frame: the ring tiles around the lost position
    (one search-region side apart), taken in :func:`ring_offsets` order from where the previous lost
    frame stopped and around again once the frame is covered. Tiles whose centre is off the frame are
    skipped. ``step`` is how many re-detection frames came before this one in the current search
    (``None``: ``lost_frames - redetect_after``, the classifier's loss count; a search started by the
    calibrated state, ``redetect_on_state``, counts its own frames, since the classifier's count stays
    0 while it finds something). With ``reach`` (px), only the tiles whose centre is within that
    distance of the lost position are walked."""
    if count <= 0:
        return []
    W, H = st.image_wh
    side = st.search_side
    rings = max(1, int(math.ceil(max(W, H) / side)))
    tiles = st.pos + side * _ring_offset_array(rings)
    tiles = tiles[(tiles[:, 0] >= 0.0) & (tiles[:, 0] < W) & (tiles[:, 1] >= 0.0) & (tiles[:, 1] < H)]
    if reach is not None:
        tiles = tiles[np.hypot(*(tiles - st.pos).T) <= reach]
    if len(tiles) == 0:
        return []
    done = st.lost_frames - redetect_after if step is None else step  # re-detection frames before this one
    start = (max(0, done) * count) % len(tiles)
    return [tiles[(start + k) % len(tiles)] for k in range(min(count, len(tiles)))]


def loss_reach(st: "SequenceState", cfg: TrackerConfig) -> Optional[float]:
    """How far (image px) from the lost position the search after a loss may look on this frame
    (``redetect_reach_growth``): ``1 + growth * lost_frames`` search-region sides, or None (the whole
    frame) when the growth is 0 or the reach already covers the frame."""
    if cfg.redetect_reach_growth <= 0:
        return None
    side = st.search_side
    reach = side * (1.0 + cfg.redetect_reach_growth * max(0, int(st.lost_frames)))
    W, H = st.image_wh
    return None if reach >= math.hypot(W, H) else reach


def search_step(searched_for: int, backoff_after: int, max_interval: int) -> Optional[int]:
    """Whether a lost frame re-detects (``redetect_backoff_after``): ``searched_for`` frames have passed
    since the search began (0 on its first frame). Returns the index of this frame's search among the
    search's frames (the ring walk's ``step``), or None when the frame skips the search. With
    ``backoff_after`` 0 every frame searches; otherwise every frame for the first ``backoff_after``,
    then every 2nd for as many frames, every 4th, and so on up to every ``max_interval``-th: a target
    that has left for good stops costing the search's backbone passes on every frame, while one that
    returns soon is searched for as before."""
    if searched_for < 0:
        return None
    if backoff_after <= 0:
        return searched_for
    done, start, interval = 0, 0, 1
    while True:
        end = start + backoff_after
        if searched_for < end or interval >= max_interval:
            offset = searched_for - start
            return done + offset // interval if offset % interval == 0 else None
        done += (backoff_after + interval - 1) // interval  # the searches of this phase
        start, interval = end, min(2 * interval, max_interval)


def template_agreement(img: np.ndarray, st: "SequenceState", pos: np.ndarray, size: np.ndarray) -> float:
    """How much a candidate box (centre ``pos``, ``size``) looks like the target: the best normalised
    cross-correlation of its grey pixels with the first frame's template and the latest confidently
    tracked one (each at that template's shape), -1 when no patch can be cut."""
    patch = grey_patch(img, np.concatenate([np.asarray(pos, dtype=np.float64) - size / 2.0, size]))
    scores = [patch_correlation(patch, t) for t in (st.redetect_template, st.recent_template)]
    return max((v for v in scores if v is not None), default=-1.0)


def redetect(tracker: "Tracker", img: np.ndarray, step: Optional[int] = None, reach: Optional[float] = None,
             min_score: Optional[float] = None) -> Optional[Found]:
    """Coarse-to-fine search of the whole frame ``img`` for ``tracker``'s lost target (module docstring).

    Each candidate (template peak, colour place or ring tile) gets a search crop through the tracker's
    backbone and online classifier (score at least ``redetect_min_score``, for a colour place or a ring
    tile ``redetect_ring_min_score``) and, when there is a head, Algorithm 2 from the candidate
    (the target may have changed size while hidden), whose fitted box must have a predicted IoU of at
    least ``redetect_min_iou``. Returns the best confirmed ``(position, classifier score, size)`` (with
    ``redetect_lookalike_check``, the best one that was not a look-alike beside the target), or
    None. ``step``: the ring tiles' place in the search (:func:`ring_candidates`); ``reach`` (px): search
    only that far from the current position (both candidate kinds); ``min_score``: a classifier score
    every candidate needs besides the configured ones (checked before the head's refinement, which a
    refused candidate then does not cost). Changes no tracker state but the random generator's (and the look-alike check's list of
    refused look-alikes).
    """
    st = tracker.state
    cfg = tracker.config
    if st.redetect_template is None:
        return None
    side = st.search_side
    # (centre, the classifier score it needs, ring tile or not): a colour place or a ring tile has no
    # pixel-level template evidence, so its classifier confirmation is the stricter redetect_ring_min_score
    floor = -math.inf if min_score is None else float(min_score)
    strict = max(cfg.redetect_min_score, cfg.redetect_ring_min_score, floor)
    places = template_candidates(img, st, cfg.redetect_tiles_per_frame, reach)
    chosen = [(c, max(cfg.redetect_min_score, floor), False) for c in places]
    chosen += [(c, strict, False) for c in colour_candidates(img, st, cfg.redetect_colour_tiles, places, reach)]
    chosen += [(c, strict, True) for c in ring_candidates(st, cfg.redetect_ring_tiles, cfg.redetect_after, step, reach)]
    clf = st.classifier
    weights = tuple(cfg.redetect_verifier_weights)
    log = st.candidate_log
    confirmed: list[Candidate] = []
    tsz_crop = tuple(st.target_sz / st.target_scale)
    for centre, min_score, ring in chosen:
        T = CropTransform((float(centre[0]), float(centre[1])), side, int(st.crop_size))
        feats = tracker.backbone.features(tracker._to_tensor(sample_crop(img, T)[None]))
        z = clf.project(clf.prepare(feats[cfg.classifier_feature]))
        loc = clf.localize(clf.scores(z, st.score_filter), tsz_crop, st.crop_size)
        if loc.flag == "not_found" or not (loc.score >= min_score):
            continue
        pos = centre + np.asarray(loc.displacement, dtype=np.float64) * st.target_scale
        size = st.target_sz.copy()
        iou: Optional[float] = None
        if tracker.head is not None:
            # Algorithm 2 from the candidate (its size may have changed while it was lost); the
            # head must predict a good overlap for the box it ends with
            result, box, _ = tracker._refine_from(tracker._test_features(feats), T, pos, size)
            if box is None or predicted_iou(result.score) < cfg.redetect_min_iou:
                continue
            iou = predicted_iou(result.score)
            pos, size = box[:2] + box[2:] / 2.0, np.maximum(box[2:], 1.0)
        if cfg.redetect_min_agreement > 0 and template_agreement(img, st, pos, size) < cfg.redetect_min_agreement:
            continue  # the classifier and the head accept a same-coloured object; its pixels are not the target's
        cand = Candidate(clamp_position(st, pos), size, float(loc.score), np.zeros(0), True)
        if weights or log is not None:
            cand.features = candidate_features(st, img, pos, size, float(loc.score), float(loc.second_score), iou, ring)
        if weights:
            cand.probability = verifier_probability(weights, cand.features)
        if log is not None:
            log.append(cand)
        if weights and cand.probability < cfg.redetect_verifier_min:
            continue  # the verifier takes it for a look-alike
        confirmed.append(cand)
    confirmed.sort(key=lambda c: (-c.probability, -c.score) if weights else (-c.score,))
    for c in confirmed:
        # the best candidate that was not already a separate object beside the target (lookalikes)
        if not (cfg.redetect_lookalike_check and was_there_before(tracker, c.position, c.score)):
            return (c.position, c.score, c.size)
    return None


def jump_to(tracker: "Tracker", found: Found) -> float:
    """Move ``tracker`` to a re-detected ``(position, classifier score, size)`` (the target counts as
    found again); returns the score."""
    st = tracker.state
    st.pos, score, size = found
    st.target_sz = size
    tracker._set_scale(math.sqrt(float(np.prod(st.target_sz)) / float(np.prod(st.base_target_sz))))
    st.lost_frames = 0
    st.held_box = None
    st.virtual_pos = None
    st.left_view = False
    st.loss_in_image = False
    return float(score)
