"""Atomic, permission-respecting file writes (``comet_tracker.files``) and every writer built on them."""
from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from comet_tracker.config import save_json
from comet_tracker.eval.results import write_boxes, write_times
from comet_tracker.files import atomic_open, atomic_write_bytes, atomic_write_text, sha256_file


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    """Run a test under a chosen umask, restoring the process's afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda m: os.umask(m)
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_written_files_follow_the_umask_not_0600(tmp_path, umask, mask):
    umask(mask)
    want = 0o666 & ~mask
    paths = [
        atomic_write_text(tmp_path / "a.txt", "x\n"),
        atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01"),
        write_boxes(tmp_path / "seq.txt", np.ones((2, 4))),
        write_times(tmp_path / "seq_time.txt", [0.1, 0.2]),
    ]
    save_json({"k": 1}, tmp_path / "c.json")
    paths.append(tmp_path / "c.json")
    for p in paths:
        assert _mode(p) == want, (p, oct(_mode(p)))
    # what open(..., "w") gives, for comparison: the same permissions
    with open(tmp_path / "plain.txt", "w") as fh:
        fh.write("x")
    assert _mode(tmp_path / "plain.txt") == want


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = atomic_write_text(tmp_path / "r.txt", "old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(p) as fh:
            fh.write("half of the new")
            raise RuntimeError("killed")
    assert p.read_text() == "old\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["r.txt"]

    def die(tmp):
        assert tmp.read_text() == "new\n" and p.read_text() == "old\n"  # complete, not yet in place
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        with atomic_open(p, before_replace=die) as fh:
            fh.write("new\n")
    assert p.read_text() == "old\n" and sorted(f.name for f in tmp_path.iterdir()) == ["r.txt"]


def test_sha256_and_bad_mode(tmp_path):
    p = atomic_write_bytes(tmp_path / "x", b"abc")
    assert sha256_file(p) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    with pytest.raises(ValueError, match="mode"):
        with atomic_open(tmp_path / "y", "a"):
            pass
