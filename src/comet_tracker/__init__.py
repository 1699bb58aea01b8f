"""comet-tracker: COMET small-object tracking for aerial and drone video.

The public entry points are ``load_tracker`` (returns a :class:`Tracker` with ``initialize`` /
``track``), the ``comet-tracker`` CLI, and the sub-packages ``geometry``, ``ops``, ``models``,
``data``, ``train``, ``track`` and ``eval``. Heavy modules are imported lazily so that
``import comet_tracker`` stays cheap.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ._version import __version__

__all__ = ["load_tracker", "Tracker", "TrackOutput", "__version__"]

if TYPE_CHECKING:  # pragma: no cover
    from .track.tracker import Tracker, TrackOutput, load_tracker


def __getattr__(name: str) -> Any:
    if name in ("load_tracker", "Tracker", "TrackOutput"):
        from .track import tracker as _tracker

        return getattr(_tracker, name)
    raise AttributeError(f"module 'comet_tracker' has no attribute {name!r}")
