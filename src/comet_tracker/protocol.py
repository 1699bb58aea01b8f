"""The single-object tracker protocol every tracker here follows: COMET, ATOM and the OpenCV peers.

A tracker is started once per sequence with ``initialize(image, box)`` and then called once per
frame with ``track(image) -> TrackOutput``. Images are RGB (or grayscale) ``uint8`` arrays of one
size per sequence; boxes are float ``(x, y, w, h)`` in continuous pixel coordinates. The evaluation
runner, the ``track`` command and the benchmarks use nothing else, so any object with these two
methods can be evaluated beside ours.
"""
from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

__all__ = ["TrackOutput", "SingleObjectTracker", "TRACK_STATES"]

#: The states ``TrackOutput.state`` takes.
TRACK_STATES = ("tracked", "uncertain", "lost")


class TrackOutput(NamedTuple):
    """One frame's result.

    Attributes:
        box: ``(4,)`` float64 xywh in image pixels, finite, inside the image, w and h >= 1.
        score: the tracker's confidence. COMET with ``state_model = "calibrated"`` (the bundled
            ``comet-lite0``): the probability, in [0, 1], that the box is on the target (visible,
            IoU >= 0.1), from a model fitted on held-out videos. ``state_model = "classifier"`` (ATOM,
            and the other zoo models): the classifier's peak response (about 1 on a confident match;
            below ``target_not_found_threshold`` (0.25) when the target is lost).
        state: ``"tracked"``, ``"uncertain"`` or ``"lost"``.
    """

    box: np.ndarray
    score: float
    state: str


@runtime_checkable
class SingleObjectTracker(Protocol):
    """What ``eval``, ``track`` and the benchmarks need of a tracker (module docstring)."""

    def initialize(self, image: np.ndarray, box: Any) -> None:
        """Start a sequence at ``image`` with the target's ``(x, y, w, h)`` box."""

    def track(self, image: np.ndarray) -> TrackOutput:
        """The target's box, confidence and state in the next frame."""
