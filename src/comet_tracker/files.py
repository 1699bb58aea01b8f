"""Writing result, config and checkpoint files so that a killed process never leaves half a file.

Every writer here goes through a temporary file in the target's folder and an atomic ``os.replace``:
a reader sees the old file or the complete new one, never a torn one, and the existence of a file
means it was written to the end. Temporary names are ``.<name>.<pid>.<random>.tmp`` (hidden, unique
per writer, so two processes writing the same file cannot collide); they are removed on failure.

Files get the usual permissions of the process's umask (``0o666 & ~umask``, typically ``0o644``),
exactly as ``open(path, "w")`` would give them: results in a shared folder stay readable by the
other users of that folder. (``tempfile.mkstemp`` would create them ``0o600``.)
"""
from __future__ import annotations

import hashlib
import os
import secrets
from pathlib import Path
from typing import Callable, Iterator, Optional
from contextlib import contextmanager

__all__ = [
    "atomic_write_bytes", "atomic_write_text", "atomic_open", "sha256_file", "fsync_dir", "temp_name",
    "check_output_dir",
]


def temp_name(path: Path) -> Path:
    """A fresh hidden temporary name beside ``path``."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def fsync_dir(folder: str | os.PathLike[str]) -> None:
    """Flush a folder's entry table (the rename of a file into it) to disk, where the OS allows it."""
    try:
        fd = os.open(os.fspath(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", *, fsync: bool = True,
                before_replace: Optional[Callable[[Path], None]] = None) -> Iterator:
    """``with atomic_open(p) as fh: ...``: write ``fh``, and ``p`` appears complete on success only.

    ``mode`` is ``"w"`` (UTF-8 text, ``\\n`` line ends) or ``"wb"``. The parent folder is created.
    On an exception the temporary file is removed and ``p`` is left as it was. ``before_replace``
    (tests: simulating a kill) is called with the finished temporary path before the rename.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open: mode must be 'w' or 'wb', got {mode!r}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(p)
    # O_EXCL on a fresh random name; 0o666 lets the umask decide the final permissions
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        if mode == "w":
            fh = os.fdopen(fd, "w", encoding="utf-8", newline="\n")
        else:
            fh = os.fdopen(fd, "wb")
        with fh:
            yield fh
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        if before_replace is not None:
            before_replace(tmp)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (module docstring); returns ``path``."""
    with atomic_open(path, "wb", fsync=fsync) as fh:
        fh.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str, *, fsync: bool = True) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (module docstring); returns ``path``."""
    with atomic_open(path, "w", fsync=fsync) as fh:
        fh.write(text)
    return Path(path)


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def check_output_dir(path: str | os.PathLike[str], flag: str = "--output") -> Path:
    """Check, without creating anything, that ``path`` is or can become a writable folder.

    Raises ``ValueError`` with one line naming ``flag`` when ``path`` (or one of its parents) is a
    file, or when the folder (or the nearest existing parent, where it would be created) is not
    writable. Commands call this before any slow work (loading a model), so a typo in the output
    path costs a second, not a model load and a traceback.
    """
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag}: {p} exists and is not a folder")
    probe = p
    while not probe.exists():
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if probe.exists() and not probe.is_dir():
        raise ValueError(f"{flag}: cannot create {p}: {probe} is a file, not a folder")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        what = "folder" if probe == p else f"folder {probe}, where it would be created,"
        raise ValueError(f"{flag}: cannot write to {p}: the {what} is not writable (permission denied)")
    return p
