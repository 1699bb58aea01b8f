"""``RuntimeConfig``: how the tracker's computation is executed (``TrackerConfig.runtime``).

Kept apart from :mod:`comet_tracker.track.config`, which holds the other groups and re-exports this
one: these settings choose runtimes, threads and diagnostics, and (except ``backbone_precision``)
never change the boxes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

from ..config import ConfigError, check_count as _count

__all__ = ["RuntimeConfig"]


@dataclass(frozen=True)
class RuntimeConfig:
    """How the computation is executed, and diagnostics; ``TrackerConfig.runtime``.

    Runtime (how the same computation is executed; none changes the algorithm)
        backbone_runtime: ``"auto"`` (ONNX Runtime on CPU when it works), ``"onnx"`` or ``"torch"``.
        backbone_threads: ONNX Runtime intra-op threads of the backbone (``None``: the usable cores,
            at most 4 and at most torch's thread count; see ``scheduling.default_backbone_threads``).
        backbone_max_batch: run the first frame's augmented crops through the backbone in chunks of
            this many (``None``: one batch). ONNX Runtime keeps the memory of the largest batch it
            ran for the session's life: one batch of ~30 crops pins ~600 MB, chunks of 2 ~25 MB, for
            ~5 % more initialisation time. Same features either way.
        backbone_precision: ``"float32"``, or ``"int8"``: the backbone quantised with bundled activation
            ranges, ~0.8x its CPU time, features ~0.97 cosine of float (unlike the rest, it changes the
            numbers, not the algorithm); float32 with a warning where int8 cannot be built. README "Speed".
        head_backend: the head's per-frame test stream (``test_features``) in ONNX Runtime
            (``"auto"``: when it imports and matches eager torch within 1e-5; ``"onnx"``; ``"torch"``).
        closed_form_box_gradients: the refinement's IoU and CLE box gradients in closed form
            (:mod:`comet_tracker.models.box_gradients`) instead of two autograd passes; equal up to
            float rounding. Heads that do not support it use autograd.
        overlap_stages: run independent work on a second thread: the head's test stream while the
            classifier localises, and a frame's sample-memory update and (every ``train_skipping``-th
            or hard-negative frame) filter CG while the next frame is cropped and run through the
            backbone (the filter is first needed to score that frame). Results are identical to the
            sequential order.
        small_op_threads: torch intra-op threads while the crop, the classifier and the refinement run (their
            tensors are small: threading them gains little on an idle CPU and costs many times the
            work when the cores are shared, as OpenMP workers spin-wait for descheduled peers);
            ``None`` keeps torch's setting. The backbone keeps the process's thread count.
            The setting is process-wide while a frame is processed.
        opencv_threads: OpenCV threads while ``initialize`` / ``track`` run (``None``: OpenCV's setting).
            The tracker's OpenCV work is on small images, where a second thread buys little wall
            time for much more CPU (``scheduling.opencv_threads``); process-wide during the call.
        seed: seed of the tracker's random draws (augmentation shifts, dropout, box jitter, filter
            init); ``None`` draws a fresh seed per initialisation.
        debug, visualization: keep per-frame diagnostics (``Tracker.debug_info``); no windows are opened.
    """

    # -- runtime
    backbone_runtime: Literal["auto", "onnx", "torch"] = "auto"
    backbone_threads: Optional[int] = None
    backbone_max_batch: Optional[int] = 2
    backbone_precision: Literal["float32", "int8"] = "float32"
    head_backend: Literal["auto", "onnx", "torch"] = "auto"
    closed_form_box_gradients: bool = True
    overlap_stages: bool = True
    small_op_threads: Optional[int] = 1
    opencv_threads: Optional[int] = 1
    seed: Optional[int] = 0

    # -- diagnostics
    debug: int = 0
    visualization: bool = False

    def __post_init__(self) -> None:
        for name in ("small_op_threads", "opencv_threads", "backbone_threads", "backbone_max_batch"):
            if getattr(self, name) is not None:
                _count(name, getattr(self, name), minimum=1)
        for name in ("backbone_runtime", "head_backend"):
            if getattr(self, name) not in ("auto", "onnx", "torch"):
                raise ConfigError(f"{name}: expected 'auto', 'onnx' or 'torch', got {getattr(self, name)!r}")
        if self.backbone_precision not in ("float32", "int8"):
            raise ConfigError(f"backbone_precision: expected 'float32' or 'int8', got {self.backbone_precision!r}")
        if self.seed is not None and (isinstance(self.seed, bool) or self.seed < 0):
            raise ConfigError(f"seed: expected a non-negative integer or None, got {self.seed!r}")
        _count("debug", self.debug)
