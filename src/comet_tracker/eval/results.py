"""Result files of benchmark runs: writing them safely and reading every common text layout.

Layouts written by ``comet-tracker eval`` (one folder per tracker):

* one run: ``<tracker>/<seq>.txt`` (one ``x,y,w,h`` row per frame, ``%.2f``, comma separated; row 0 is
  the init box) and ``<tracker>/<seq>_time.txt`` (seconds per frame, one per line; row 0 is the
  initialisation);
* ``K > 1`` runs: got10k's layout, ``<tracker>/<seq>/<seq>_001.txt`` ... with
  ``<seq>/<seq>_001_time.txt`` ....

Every file is written to a temporary name and renamed into place, so a killed run leaves either a
complete file or none: the existence of ``<seq>.txt`` means "finished".

Layouts read (``find_results``), in this order:

1. ``<seq>.txt`` (OTB / pytracking / TrackingNet; also found case-insensitively, since published OTB
   results often write ``basketball.txt`` for ``Basketball``), with ``<seq>_time.txt`` or got10k OTB's
   ``times/<seq>_time.txt``;
2. ``<seq>/<seq>_NNN.txt`` (got10k, one file per run), with ``<seq>/<seq>_NNN_time.txt`` or the
   got10k ``<seq>/<seq>_time.txt`` (one column per run);
3. ``<seq>_NNN.txt`` (flat multi-run files), with ``<seq>_NNN_time.txt`` or ``<seq>_time.txt``.

Cells may be separated by commas, tabs, spaces or semicolons, in any mix (pytracking writes tabs,
got10k commas, many OTB-era MATLAB trackers spaces).
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional

import numpy as np

from ..files import atomic_write_text
from ..protocol import TrackOutput  # re-exported: the peers and the runner use it from here

__all__ = [
    "TrackOutput",
    "ResultFileWarning",
    "ResultRun",
    "atomic_write_text",
    "format_boxes",
    "write_boxes",
    "write_times",
    "write_states",
    "read_states",
    "state_path",
    "read_table",
    "read_boxes",
    "read_times",
    "fit_rows",
    "count_rows",
    "run_paths",
    "find_results",
    "expected_result_paths",
]


class ResultFileWarning(UserWarning):
    """A result file was usable only after a repair (rows padded or cut)."""


_SPLIT = re.compile(r"[,;\s]+")


# --------------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------------
def format_boxes(boxes: np.ndarray) -> str:
    """``x,y,w,h`` rows with two decimals (float results; pytracking's integer files cost precision)."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes: expected shape (N, 4), got {b.shape}")
    if not np.all(np.isfinite(b)):
        bad = int(np.flatnonzero(~np.isfinite(b).all(axis=1))[0])
        raise ValueError(f"boxes: row {bad} is not finite: {b[bad].tolist()}")
    return "".join(f"{x:.2f},{y:.2f},{w:.2f},{h:.2f}\n" for x, y, w, h in b)


def write_boxes(path: str | Path, boxes: np.ndarray) -> Path:
    """Atomically write a result file (``format_boxes``)."""
    return atomic_write_text(path, format_boxes(boxes))


def state_path(boxes_path: str | Path) -> Path:
    """``<seq>_state.txt`` beside a result file ``<seq>.txt`` (``<seq>_001_state.txt`` for run 1)."""
    p = Path(boxes_path)
    return p.with_name(p.stem + "_state.txt")


def write_states(path: str | Path, states: Iterable[str], scores: Iterable[float]) -> Path:
    """Atomically write one ``state,score`` row per frame (row 0: ``init,1.0000``), so the tracker's
    own confidence can be scored against the ground truth (is ``lost`` right when it says so?)."""
    rows = []
    for st, sc in zip(states, scores):
        sc = float(sc)
        rows.append(f"{st},{sc:.4f}\n" if np.isfinite(sc) else f"{st},nan\n")
    return atomic_write_text(path, "".join(rows))


def read_states(path: str | Path) -> tuple[list[str], np.ndarray]:
    """``(states, scores)`` of a file written by :func:`write_states`."""
    states, scores = [], []
    for lineno, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        st, sep, sc = line.partition(",")
        try:
            scores.append(float(sc) if sep else float("nan"))
        except ValueError:
            raise ValueError(f"{path}:{lineno}: expected 'state,score', got {line!r}") from None
        states.append(st.strip())
    return states, np.asarray(scores, dtype=np.float64)


def write_times(path: str | Path, times: Iterable[float]) -> Path:
    """Atomically write per-frame seconds, one per line."""
    t = np.asarray(list(times), dtype=np.float64).reshape(-1)
    return atomic_write_text(path, "".join(f"{v:.6f}\n" for v in t))


# --------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------
def read_table(path: str | Path, what: str = "values") -> tuple[list[list[float]], list[int]]:
    """Numeric rows of a text file (any mix of ``,`` tab space ``;``) and their 1-based line numbers.

    Blank lines are skipped. A cell that is not a number raises ``ValueError`` naming the file, the
    line and the cell.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"result file not found: {p}")
    rows: list[list[float]] = []
    lines: list[int] = []
    with open(p, "r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            text = line.strip().lstrip("\ufeff")
            if not text:
                continue
            cells = [c for c in _SPLIT.split(text) if c]
            row = []
            for c in cells:
                try:
                    row.append(float(c))
                except ValueError:
                    raise ValueError(f"{p}:{lineno}: non-numeric cell {c!r}; expected {what}") from None
            rows.append(row)
            lines.append(lineno)
    return rows, lines


def read_boxes(path: str | Path) -> np.ndarray:
    """Read a result file as an ``(N, 4)`` float64 array of ``x, y, w, h``.

    Raises ``ValueError`` naming file and line for a non-numeric cell, a row without exactly four
    values, or a NaN/infinite value (as pytracking, which rejects NaN results).
    """
    p = Path(path)
    rows, lines = read_table(p, "4 numbers x,y,w,h per row")
    for row, lineno in zip(rows, lines):
        if len(row) != 4:
            raise ValueError(f"{p}:{lineno}: expected 4 values x,y,w,h, got {len(row)}")
        if not all(np.isfinite(row)):
            raise ValueError(f"{p}:{lineno}: NaN or infinite value in a predicted box: {row}")
    if not rows:
        raise ValueError(f"{p}: empty result file; expected one x,y,w,h row per frame")
    return np.asarray(rows, dtype=np.float64)


def read_times(path: Optional[str | Path], column: Optional[int] = None) -> Optional[np.ndarray]:
    """Per-frame seconds from a time file, or ``None`` when ``path`` is None or missing.

    A got10k multi-run time file has one column per run: ``column`` (0-based) picks one when the file
    has that many columns; otherwise every value is used.
    """
    if path is None or not Path(path).is_file():
        return None
    rows, _ = read_table(path, "seconds per frame")
    if not rows:
        return None
    widths = {len(r) for r in rows}
    if column is not None and len(widths) == 1 and widths.pop() > column >= 0 and len(rows[0]) > 1:
        return np.asarray([r[column] for r in rows], dtype=np.float64)
    return np.asarray([v for r in rows for v in r], dtype=np.float64)


def fit_rows(boxes: np.ndarray, num_frames: int, path: str | Path) -> np.ndarray:
    """Cut or pad a result to ``num_frames`` rows, with a :class:`ResultFileWarning`.

    Extra rows are dropped (pytracking does the same). Missing rows are padded with NaN, which the
    metrics treat as "no prediction": those frames fail every threshold, as pytracking's zero padding
    does. (Repeating the last box instead would reward a result that stops early.)
    """
    n = boxes.shape[0]
    if n == num_frames:
        return boxes
    if n > num_frames:
        warnings.warn(
            f"{path}: {n} rows for {num_frames} frames; the last {n - num_frames} rows are ignored",
            ResultFileWarning,
            stacklevel=2,
        )
        return boxes[:num_frames]
    warnings.warn(
        f"{path}: {n} rows for {num_frames} frames; the missing {num_frames - n} frames count as failures",
        ResultFileWarning,
        stacklevel=2,
    )
    pad = np.full((num_frames - n, 4), np.nan)
    return np.concatenate([boxes, pad], axis=0)


def count_rows(path: str | Path) -> int:
    """Number of non-blank lines (cheap completeness check of a result file)."""
    with open(path, "rb") as fh:
        return sum(1 for line in fh if line.strip())


# --------------------------------------------------------------------------------------------------
# layouts
# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ResultRun:
    """One run's result file of one sequence, with its time file (if any)."""

    boxes: Path
    run: int
    times: Optional[Path] = None
    time_column: Optional[int] = None


def run_paths(tracker_dir: str | Path, sequence: str, run: int, runs: int) -> tuple[Path, Path]:
    """``(boxes, times)`` paths the runner writes for run ``run`` (1-based) of ``runs``."""
    d = Path(tracker_dir)
    if runs <= 1:
        return d / f"{sequence}.txt", d / f"{sequence}_time.txt"
    stem = f"{sequence}_{run:03d}"
    return d / sequence / f"{stem}.txt", d / sequence / f"{stem}_time.txt"


def _first_file(*candidates: Path) -> Optional[Path]:
    for c in candidates:
        if c.is_file():
            return c
    return None


def _numbered(folder: Path, sequence: str) -> list[tuple[int, Path]]:
    if not folder.is_dir():
        return []
    pat = re.compile(rf"^{re.escape(sequence)}_(\d{{3}})\.txt$")
    found = []
    for f in folder.iterdir():
        m = pat.match(f.name)
        if m and f.is_file():
            found.append((int(m.group(1)), f))
    return sorted(found)


def find_results(tracker_dir: str | Path, sequence: str) -> list[ResultRun]:
    """Every run's result file of ``sequence`` under ``tracker_dir`` (module docstring); [] if none."""
    d = Path(tracker_dir)
    single = d / f"{sequence}.txt"
    if not single.is_file() and d.is_dir():
        lower = f"{sequence}.txt".lower()
        single = next((f for f in sorted(d.iterdir()) if f.name.lower() == lower and f.is_file()), single)
    if single.is_file():
        stem = single.name[:-4]
        t = _first_file(d / f"{stem}_time.txt", d / "times" / f"{stem}_time.txt")
        return [ResultRun(single, 1, t)]
    for folder in (d / sequence, d):
        runs = _numbered(folder, sequence)
        if runs:
            shared = folder / f"{sequence}_time.txt"
            out = []
            for idx, (run, f) in enumerate(runs):
                own = folder / f"{sequence}_{run:03d}_time.txt"
                if own.is_file():
                    out.append(ResultRun(f, run, own))
                else:
                    out.append(ResultRun(f, run, shared if shared.is_file() else None, idx))
            return out
    return []


def expected_result_paths(tracker_dir: str | Path, sequence: str) -> list[Path]:
    """The paths ``find_results`` looks at, for error messages."""
    d = Path(tracker_dir)
    return [d / f"{sequence}.txt", d / sequence / f"{sequence}_001.txt", d / f"{sequence}_001.txt"]
