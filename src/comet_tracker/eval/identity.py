"""Which data a results folder was made on, so results are never reused or scored against other data.

``eval`` records, in ``<output>/<tracker>/settings.json``, the dataset root and one
:meth:`~comet_tracker.data.Sequence.digest` per sequence (``sequence_digests``: ground truth,
visibility, frame names and sizes). Two datasets can have the same sequence names and lengths but
different frames or boxes (another split, another version, a copy edited by hand). Without the digests
a resumed ``eval`` would skip every sequence as "finished earlier" and score old boxes against new
ground truth, and ``report`` would do the same. With them, both refuse and name the sequences.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional

from ..data.sequence import Sequence
from .results import find_results

__all__ = ["SETTINGS_FILE", "read_settings", "sequence_digests", "identity_mismatch", "check_identity"]

SETTINGS_FILE = "settings.json"


def read_settings(folder: str | Path) -> Optional[dict[str, Any]]:
    """``folder/settings.json`` as a dict, or None when absent or unreadable."""
    path = Path(folder) / SETTINGS_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def sequence_digests(sequences: Iterable[Sequence]) -> dict[str, str]:
    """``{name: digest}`` of the sequences (``Sequence.digest``)."""
    return {s.name: s.digest() for s in sequences}


def identity_mismatch(folder: str | Path, digests: Mapping[str, str], settings: Optional[Mapping[str, Any]],
                      root: Optional[str | Path] = None) -> list[str]:
    """Names among ``digests`` (today's ``{sequence: digest}``) that have results in ``folder`` made on
    other data, according to its ``settings`` (``read_settings(folder)``; None: nothing recorded).

    A sequence counts when its recorded digest differs from today's; or, for a ``settings.json``
    written before digests were recorded, when the recorded dataset root is another folder. Only
    sequences with result files in ``folder`` count: a digest without results harms nothing.
    """
    if not settings:
        return []
    recorded = settings.get("sequence_digests")
    bad = []
    for name, digest in digests.items():
        if not find_results(folder, name):
            continue
        if isinstance(recorded, Mapping):
            want = recorded.get(name)
            if want is not None and want != digest:
                bad.append(name)
        elif root is not None and settings.get("root") not in (None, str(Path(root).resolve())):
            bad.append(name)
    return bad


def check_identity(folder: str | Path, digests: Mapping[str, str], settings: Optional[Mapping[str, Any]],
                   root: str | Path, flag: str) -> None:
    """Raise ``ValueError`` when ``identity_mismatch`` finds any sequence (message names the root ``flag``,
    e.g. ``--root`` from the CLI or ``root`` from Python)."""
    bad = identity_mismatch(folder, digests, settings, root)
    if not bad:
        return
    shown = ", ".join(bad[:10]) + (f" and {len(bad) - 10} more" if len(bad) > 10 else "")
    made_on = (settings or {}).get("root")
    raise ValueError(
        f"{flag}: the results in {folder} of {len(bad)} sequence(s) ({shown}) were made on other data "
        f"than {root} has (ground truth or frames differ"
        + (f"; they were made on {made_on}" if made_on else "")
        + f"). Scoring them against this root would report wrong numbers: point {flag} at the data they "
        "were made on, or use another results folder"
    )
