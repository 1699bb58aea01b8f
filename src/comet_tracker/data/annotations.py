"""Shared parsing for the on-disk formats of tracking datasets.

Every reader in ``comet_tracker.data`` goes through these helpers so that one malformed line, one
missing file or one frame/annotation mismatch is reported the same way everywhere:

* ``read_boxes``: one ``x,y,w,h`` row per frame; comma, tab or whitespace delimited (decided per line,
  since OTB mixes them inside one file); rows of NaN or of zeros mean "target absent" and come back
  as NaN rows. A malformed line raises ``ValueError`` naming the file and its 1-based line number; a
  missing file raises ``FileNotFoundError`` naming the expected path.
* ``read_flags``: 0/1 (or small-integer) per-frame labels, either all on one comma-separated line
  (LaSOT ``full_occlusion.txt``) or one per line (GOT-10k ``absence.label`` / ``cover.label``).
* ``read_attribute_flags``: one line of sequence-level 0/1 attribute flags in a known order
  (UAV123 ``att/``, VisDrone ``attributes/``, UAVDT ``att/``).
* ``read_attributes_file``, ``read_key_values``: free-form metadata (folder ``attributes.txt/json``,
  GOT-10k ``meta_info.ini``).
* ``read_optional_attributes``, ``read_optional_attribute_flags``: the per-sequence attribute files
  that may or may not ship with a download.
* ``list_frames``, ``list_sequence_folders``, ``select_sequences``, ``warn_missing_sequences``,
  ``align_frames_and_boxes``: listing, name filtering, the partial-download policy and the
  frame-count/annotation-count policy.

Nothing here decodes an image: readers only list files and parse text, so loading a dataset stays fast.
"""
from __future__ import annotations

import io
import json
import os
import re
import warnings
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Iterable, Iterator, Mapping, Optional, Sequence as Seq, TypeVar

import numpy as np

__all__ = [
    "DatasetWarning",
    "IMAGE_EXTENSIONS",
    "read_boxes",
    "read_flags",
    "read_attribute_flags",
    "read_optional_attribute_flags",
    "read_attributes_file",
    "read_optional_attributes",
    "read_key_values",
    "read_name_list",
    "natural_key",
    "list_frames",
    "list_sequence_folders",
    "frame_number",
    "require_dir",
    "require_file",
    "select_sequences",
    "warn_missing_sequences",
    "align_frames_and_boxes",
    "pad_boxes",
    "frames_in_range",
    "reject_unknown_options",
    "BrokenSequence",
    "read_each",
    "collect_broken",
]

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp")

# Any run of whitespace, or one comma with optional whitespace around it, separates two fields;
# two commas in a row therefore leave an empty field, which is reported as malformed.
_FIELD_SPLIT = re.compile(r"\s*,\s*|\s+")
_BLANK_LINE = re.compile(r"\n[ \t\r\f\v]*\n")
_DIGITS = re.compile(r"(\d+)")


@dataclass(frozen=True)
class BrokenSequence:
    """A sequence a reader found but could not read: its name and why (the reader's error message)."""

    name: str
    reason: str


_T = TypeVar("_T")
_BROKEN: ContextVar[Optional[list[BrokenSequence]]] = ContextVar("comet_tracker_broken_sequences", default=None)


def read_each(names: Iterable[str], read: Callable[[str], _T]) -> list[_T]:
    """``[read(n) for n in names]``, except inside :func:`collect_broken`: there a sequence whose
    ``read`` raises ``ValueError`` / ``OSError`` (malformed or empty ground truth, missing frames) is
    recorded as a :class:`BrokenSequence` and left out, so one bad sequence never sinks the others.

    Every reader reads its sequences through this, so the rule holds for every dataset layout.
    """
    sink = _BROKEN.get()
    out: list[_T] = []
    for n in names:
        if sink is None:
            out.append(read(n))
            continue
        try:
            out.append(read(n))
        except (ValueError, OSError) as exc:
            sink.append(BrokenSequence(str(n), str(exc)))
    return out


@contextmanager
def collect_broken() -> Iterator[list[BrokenSequence]]:
    """``with collect_broken() as broken: seqs = load_dataset(...)``: unreadable sequences land in
    ``broken`` instead of raising (see :func:`read_each`); errors about the whole dataset (a missing
    root, an unknown option or sequence name) still raise."""
    sink: list[BrokenSequence] = []
    token = _BROKEN.set(sink)
    try:
        yield sink
    finally:
        _BROKEN.reset(token)


class DatasetWarning(UserWarning):
    """A dataset is readable but not exactly as its convention says (e.g. frame/GT count mismatch)."""


def require_file(path: str | Path, what: str) -> Path:
    """Return ``path`` as a Path; raise ``FileNotFoundError`` saying ``what`` was expected there."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what}: expected file {p} (not found)")
    return p


def require_dir(path: str | Path, what: str) -> Path:
    """Return ``path`` as a Path; raise ``FileNotFoundError`` saying ``what`` was expected there."""
    if path is None:
        raise FileNotFoundError(f"{what}: no root folder given")
    p = Path(path).expanduser()
    if not p.is_dir():
        raise FileNotFoundError(f"{what}: expected folder {p} (not found)")
    return p


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a UTF-8/ASCII text file ({exc})") from None


def _content_lines(text: str, path: Path) -> list[str]:
    """Lines of ``text`` without trailing blank lines; an interior blank line is malformed because
    it would shift every later row onto the wrong frame."""
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    for i, line in enumerate(lines, 1):
        if not line.strip():
            raise ValueError(f"{path}, line {i}: empty line inside the annotation (one row per frame expected)")
    return lines


def _parse_row(line: str, path: Path, lineno: int, columns: int) -> list[float]:
    # A trailing delimiter ("1,2,3,4,") closes rows in some exported files; it is not a fifth field.
    parts = _FIELD_SPLIT.split(line.strip().rstrip(",").rstrip())
    if len(parts) != columns:
        raise ValueError(
            f"{path}, line {lineno}: expected {columns} comma/tab/space separated values, "
            f"got {len(parts)}: {line.strip()!r}"
        )
    row = []
    for part in parts:
        try:
            v = float(part)
        except ValueError:
            raise ValueError(f"{path}, line {lineno}: {part!r} is not a number in {line.strip()!r}") from None
        if np.isinf(v):
            raise ValueError(f"{path}, line {lineno}: infinite value in {line.strip()!r}")
        row.append(v)
    return row


def _fast_boxes(text: str, columns: int) -> Optional[np.ndarray]:
    """numpy's C parser for the common uniform files; None when the file needs the per-line path."""
    body = text.strip()
    if not body or _BLANK_LINE.search(body.replace("\r\n", "\n")):
        return None
    delimiter = "," if "," in body else None
    try:
        arr = np.loadtxt(io.StringIO(body), delimiter=delimiter, comments=None, ndmin=2, dtype=np.float64)
    except ValueError:
        return None
    if arr.shape[1] != columns or np.isinf(arr).any():
        return None
    return arr


def read_boxes(
    path: str | Path,
    *,
    columns: int = 4,
    zero_is_absent: bool = True,
    allow_empty: bool = False,
) -> np.ndarray:
    """Read a ground-truth file of one ``x,y,w,h`` row per frame as ``(N, columns)`` float64.

    Delimiters (comma, tab, spaces) are detected per line. Rows containing a NaN, and (when
    ``zero_is_absent``) rows that are all zeros, mark an absent target and are returned as all-NaN.
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` naming the file and the 1-based
    line for a malformed row, an interior blank line, an infinite value or (unless ``allow_empty``)
    an empty file.
    """
    p = require_file(path, "ground-truth file")
    text = _read_text(p)
    arr = _fast_boxes(text, columns)
    if arr is None:
        lines = _content_lines(text, p)
        arr = np.array([_parse_row(line, p, i, columns) for i, line in enumerate(lines, 1)], dtype=np.float64)
        arr = arr.reshape(-1, columns)
    if arr.shape[0] == 0 and not allow_empty:
        raise ValueError(f"{p}: ground-truth file is empty (one x,y,w,h row per frame expected)")
    absent = np.isnan(arr).any(axis=1)
    if zero_is_absent:
        absent |= (arr == 0).all(axis=1)
    if absent.any():
        arr = arr.copy()
        arr[absent] = np.nan
    return arr


def _fast_flags(text: str, allowed: Optional[set[int]]) -> Optional[np.ndarray]:
    """Vectorised path for well-formed label files; None sends the file to the line-by-line parser,
    which then names the offending line."""
    if ",," in text.replace(" ", "").replace("\t", ""):
        return None
    tokens = text.replace(",", " ").split()
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        return None
    if not np.isfinite(values).all() or (values != np.round(values)).any():
        return None
    ints = values.astype(np.int64)
    if allowed is not None and ints.size and not np.isin(ints, list(allowed)).all():
        return None
    return ints


def read_flags(
    path: str | Path,
    *,
    allowed: Optional[Iterable[int]] = (0, 1),
    what: str = "label file",
) -> np.ndarray:
    """Read per-frame integer labels as ``(N,)`` int64.

    Accepts both LaSOT's one comma-separated line and GOT-10k's one value per line (any mix of
    commas, tabs and spaces). Values must be integers (``"1"`` or ``"1.0"``) within ``allowed`` (pass
    None to accept any integer). Errors name the file and the 1-based line.
    """
    p = require_file(path, what)
    text = _read_text(p)
    allowed_set = None if allowed is None else set(int(a) for a in allowed)
    fast = _fast_flags(text, allowed_set)
    if fast is not None:
        return fast
    lines = text.splitlines()
    values: list[int] = []
    for i, line in enumerate(lines, 1):
        # A trailing comma ends some one-line LaSOT files; it is not an empty label.
        s = line.strip().strip(",").strip()
        if not s:
            continue
        for part in _FIELD_SPLIT.split(s):
            try:
                f = float(part)
            except ValueError:
                raise ValueError(f"{p}, line {i}: {part!r} is not an integer label") from None
            if not np.isfinite(f) or f != int(f):
                raise ValueError(f"{p}, line {i}: {part!r} is not an integer label")
            v = int(f)
            if allowed_set is not None and v not in allowed_set:
                raise ValueError(f"{p}, line {i}: label {v} not in {sorted(allowed_set)}")
            values.append(v)
    return np.asarray(values, dtype=np.int64)


def read_attribute_flags(path: str | Path, names: Seq[str]) -> dict[str, bool]:
    """Read one line of sequence-level 0/1 attribute flags, in the order given by ``names``.

    Raises ``ValueError`` naming the file when the count differs from ``len(names)`` or a value is
    not 0/1.
    """
    p = require_file(path, "attribute file")
    flags = read_flags(p, allowed=(0, 1), what="attribute file")
    if flags.shape[0] != len(names):
        raise ValueError(
            f"{p}: expected {len(names)} attribute flags ({', '.join(names)}), got {flags.shape[0]}"
        )
    return {n: bool(v) for n, v in zip(names, flags)}


def read_optional_attribute_flags(paths: Iterable[Path], names: Seq[str]) -> dict[str, bool]:
    """:func:`read_attribute_flags` of the first of ``paths`` that exists; ``{}`` when none does
    (attribute files are a separate, optional part of most downloads)."""
    for p in paths:
        if p.is_file():
            return read_attribute_flags(p, names)
    return {}


def _parse_scalar(value: str) -> Any:
    v = value.strip()
    low = v.lower()
    if low in ("true", "yes"):
        return True
    if low in ("false", "no"):
        return False
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


def read_attributes_file(path: str | Path) -> dict[str, Any]:
    """Read a per-sequence attribute file of the ``folder`` layout.

    ``attributes.json``: an object (``{"SV": true, "class": "car"}``) or a list of the attribute
    names that apply (``["SV", "LR"]``). ``attributes.txt``: one entry per line, either a bare
    attribute name (set True), ``NAME: value`` or ``NAME=value`` (value parsed as bool/int/float/str),
    or a single line of names separated by commas/whitespace. ``#`` starts a comment.
    """
    p = require_file(path, "attribute file")
    text = _read_text(p)
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{p}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
        if isinstance(data, dict):
            return {str(k): v for k, v in data.items()}
        if isinstance(data, list) and all(isinstance(x, str) for x in data):
            return {x: True for x in data}
        raise ValueError(f"{p}: expected a JSON object or a list of attribute names")
    out: dict[str, Any] = {}
    for i, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        m = re.match(r"^([^:=]+?)\s*[:=]\s*(.*)$", s)
        if m:
            key = m.group(1).strip()
            if not key:
                raise ValueError(f"{p}, line {i}: empty attribute name in {line.strip()!r}")
            out[key] = _parse_scalar(m.group(2))
        else:
            for name in _FIELD_SPLIT.split(s):
                if name:
                    out[name] = True
    return out


def read_optional_attributes(seq_dir: Path, names: Iterable[str]) -> dict[str, Any]:
    """Every attribute file ``seq_dir/<name>`` of ``names`` that exists, merged in that order (later
    files win); ``{}`` when there is none."""
    attributes: dict[str, Any] = {}
    for name in names:
        if (seq_dir / name).is_file():
            attributes.update(read_attributes_file(seq_dir / name))
    return attributes


def read_key_values(path: str | Path) -> dict[str, str]:
    """Read ``key: value`` / ``key = value`` lines (INI-like, section headers ignored), as in
    GOT-10k's ``meta_info.ini``. The value keeps everything after the first separator."""
    p = require_file(path, "metadata file")
    out: dict[str, str] = {}
    for line in _read_text(p).splitlines():
        s = line.strip()
        if not s or s.startswith(("[", "#", ";")):
            continue
        m = re.match(r"^([^:=]+?)\s*[:=]\s*(.*)$", s)
        if m:
            out[m.group(1).strip()] = m.group(2).strip()
    return out


def read_name_list(path: str | Path, what: str = "sequence list") -> list[str]:
    """One name per line (blank lines and ``#`` comments ignored), e.g. GOT-10k ``list.txt``."""
    p = require_file(path, what)
    names = []
    for line in _read_text(p).splitlines():
        s = line.split("#", 1)[0].strip()
        if s:
            names.append(s)
    return names


def natural_key(name: str) -> tuple:
    """Sort key that orders embedded numbers numerically (``img2`` < ``img10``)."""
    return tuple(int(t) if t.isdigit() else t.lower() for t in _DIGITS.split(name))


def list_frames(
    directory: str | Path,
    *,
    extensions: Seq[str] = IMAGE_EXTENSIONS,
    prefix: str = "",
    what: str = "frames",
) -> list[Path]:
    """Image files of ``directory`` in temporal order (numbers inside names sorted numerically).

    Only names starting with ``prefix`` and ending in one of ``extensions`` (case-insensitive) are
    kept. Raises ``FileNotFoundError`` naming the folder when it is missing or holds no such file.
    """
    d = require_dir(directory, what)
    exts = tuple(e.lower() for e in extensions)
    with os.scandir(d) as it:
        names = [e.name for e in it if e.name.startswith(prefix) and e.name.lower().endswith(exts)
                 and not e.name.startswith(".") and e.is_file()]
    if not names:
        raise FileNotFoundError(
            f"{what}: no {'/'.join(exts)} frames{f' named {prefix}*' if prefix else ''} in {d}"
        )
    # Zero-padded names of one length already sort numerically, and plain sorting is far cheaper
    # than a natural key on datasets with millions of frames.
    if len({len(n) for n in names}) == 1:
        names.sort()
    else:
        names.sort(key=natural_key)
    return [d / n for n in names]


def list_sequence_folders(
    base: Path,
    keep: Callable[[Path], bool],
    *,
    dataset: str,
    gt_name: str,
    placeholder: str = "<seq>",
) -> list[Path]:
    """The sub-folders of ``base`` that ``keep`` accepts, sorted by name.

    None at all raises ``FileNotFoundError`` naming ``dataset`` and the layout that was expected
    (``base/<seq>/img/`` and ``base/<seq>/<gt_name>``).
    """
    folders = sorted((d for d in base.iterdir() if d.is_dir() and keep(d)), key=lambda d: d.name)
    if not folders:
        raise FileNotFoundError(
            f"{dataset}: no sequence folders under {base} "
            f"(expected {base}/{placeholder}/img/ and {base}/{placeholder}/{gt_name})"
        )
    return folders


def frame_number(path: Path) -> Optional[int]:
    """The last integer in a frame's file stem (``img0000012.jpg`` -> 12), or None."""
    nums = _DIGITS.findall(Path(path).stem)
    return int(nums[-1]) if nums else None


def _norm(name: str) -> str:
    return re.sub(r"[-_.\s]+", "-", name.strip().lower())


def select_sequences(
    available: Seq[str],
    requested: Optional[Iterable[str]],
    *,
    dataset: str,
    root: str | Path | None = None,
    prefixes: Seq[str] = (),
) -> list[str]:
    """Resolve ``requested`` sequence names against ``available`` (all of them when None).

    Matching is exact first, then case-insensitive treating ``-``, ``_`` and ``.`` alike (so
    pytracking's ``Jogging_1`` finds OTB's ``Jogging-1``), then with a dataset-specific prefix such as
    ``uav_`` removed. Raises ``ValueError`` listing what exists when a name matches nothing.
    """
    avail = list(available)
    if requested is None:
        return avail
    req = [requested] if isinstance(requested, str) else list(requested)
    by_norm: dict[str, str] = {}
    for a in avail:
        by_norm.setdefault(_norm(a), a)
    chosen: list[str] = []
    missing: list[str] = []
    avail_set = set(avail)
    for r in req:
        r = str(r)
        hit = r if r in avail_set else by_norm.get(_norm(r))
        if hit is None:
            for pre in prefixes:
                if r.lower().startswith(pre.lower()):
                    stripped = r[len(pre):]
                    hit = stripped if stripped in avail_set else by_norm.get(_norm(stripped))
                    if hit is not None:
                        break
        if hit is None:
            missing.append(r)
        elif hit not in chosen:
            chosen.append(hit)
    if missing:
        shown = ", ".join(avail[:50]) + (f", ... and {len(avail) - 50} more" if len(avail) > 50 else "")
        where = f" under {root}" if root is not None else ""
        raise ValueError(
            f"{dataset}: no sequence named {', '.join(repr(m) for m in missing)}{where}; "
            f"available ({len(avail)}): {shown or 'none'}"
        )
    return chosen


def warn_missing_sequences(
    wanted: Collection[str],
    present: Seq[str],
    requested: Optional[Iterable[str]],
    *,
    dataset: str,
    missing_from: str,
    examples: int = 5,
) -> None:
    """Warn (``DatasetWarning``) that only ``present`` of the ``wanted`` sequences are on disk.

    Partial downloads are common (LaSOT by class, GOT-10k train in 19 archives), so the ones there are
    read. Nothing is said when the caller named the sequences (``requested``): ``select_sequences``
    then reports any of those that are missing. The message reads ``"<dataset>: 3 of 10
    <missing_from> (e.g. ...); reading the 7 present"``.
    """
    if len(present) < len(wanted) and requested is None:
        have = set(present)
        missing = [n for n in wanted if n not in have]
        warnings.warn(
            f"{dataset}: {len(missing)} of {len(wanted)} {missing_from} (e.g. {', '.join(missing[:examples])}); "
            f"reading the {len(present)} present",
            DatasetWarning,
            stacklevel=3,  # the caller of the reader's load()
        )


def pad_boxes(boxes: np.ndarray, n: int) -> np.ndarray:
    """Extend ``boxes`` with NaN rows to ``n`` rows (first-frame-only ground truth)."""
    out = np.full((n, boxes.shape[1]), np.nan, dtype=np.float64)
    out[: boxes.shape[0]] = boxes[:n]
    return out


def align_frames_and_boxes(
    name: str,
    frames: list[Path],
    boxes: np.ndarray,
    *,
    gt_path: str | Path,
    extra: Optional[Mapping[str, np.ndarray]] = None,
) -> tuple[list[Path], np.ndarray, dict[str, np.ndarray]]:
    """Make the frame list and the ground truth the same length, OTB-style: truncate both to the
    shorter and warn (``DatasetWarning``) when they differ. ``extra`` per-frame arrays are cut to
    the same length. A sequence left with no frames raises ``ValueError``."""
    n_f, n_b = len(frames), int(boxes.shape[0])
    extra = dict(extra or {})
    n = min([n_f, n_b] + [len(v) for v in extra.values()])
    if n_f != n_b or any(len(v) != n_b for v in extra.values()):
        lens = ", ".join(f"{k}: {len(v)}" for k, v in extra.items())
        warnings.warn(
            f"sequence {name!r}: {n_f} frames but {n_b} ground-truth rows in {gt_path}"
            f"{' (' + lens + ')' if lens else ''}; using the first {n}",
            DatasetWarning,
            stacklevel=3,
        )
    if n == 0:
        raise ValueError(f"sequence {name!r}: no frames left after matching frames to {gt_path}")
    return frames[:n], boxes[:n], {k: np.asarray(v)[:n] for k, v in extra.items()}



def reject_unknown_options(options: Mapping[str, Any], dataset: str, accepted: Seq[str] = ()) -> None:
    """Raise ``ValueError`` naming any reader option the dataset does not take (typos fail early)."""
    if options:
        raise ValueError(
            f"{dataset}: unknown option(s) {', '.join(sorted(options))}; "
            f"accepted: {', '.join(accepted) if accepted else 'none'}"
        )


def frames_in_range(
    name: str,
    frames: Seq[Path],
    first: int,
    last: int,
    boxes: np.ndarray,
    *,
    gt_path: str | Path,
) -> tuple[list[Path], np.ndarray]:
    """Pair ground-truth row ``i`` with the frame numbered ``first + i`` (benchmark frame tables).

    A ground truth longer or shorter than the range is cut to the shorter; frames missing from disk
    drop their rows. Both cases warn (``DatasetWarning``); no frame at all raises
    ``FileNotFoundError``.
    """
    by_number = {k: f for f in frames if (k := frame_number(f)) is not None}
    numbers = list(range(first, last + 1))
    if boxes.shape[0] != len(numbers):
        warnings.warn(
            f"sequence {name!r}: frames {first}-{last} ({len(numbers)}) but {boxes.shape[0]} ground-truth rows "
            f"in {gt_path}; using the first {min(len(numbers), boxes.shape[0])}",
            DatasetWarning,
            stacklevel=3,
        )
        n = min(len(numbers), boxes.shape[0])
        numbers, boxes = numbers[:n], boxes[:n]
    keep = [i for i, k in enumerate(numbers) if k in by_number]
    if not keep:
        folder = Path(frames[0]).parent if frames else "its frame folder"
        raise FileNotFoundError(f"sequence {name!r}: no frames numbered {first}-{last} in {folder}")
    if len(keep) < len(numbers):
        warnings.warn(
            f"sequence {name!r}: {len(numbers) - len(keep)} of frames {numbers[0]}-{numbers[-1]} missing on disk; "
            "their ground-truth rows are dropped",
            DatasetWarning,
            stacklevel=3,
        )
    return [by_number[numbers[i]] for i in keep], boxes[keep]
