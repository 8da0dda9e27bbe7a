"""balero.atomic.atomic_write: all or nothing, shared permissions, no temporary file left behind."""

import os
import stat

import pytest

from balero.atomic import atomic_write


def test_a_completed_write_replaces_the_file_readable_by_all(tmp_path):
    path = tmp_path / "sub" / "report.md"
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write("first")
    with atomic_write(path, "w", encoding="utf-8", fsync=True) as f:
        f.write("second")
    assert path.read_text() == "second"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o644
    assert os.listdir(path.parent) == ["report.md"]


def test_a_failed_write_keeps_the_old_file_and_leaves_nothing_behind(tmp_path):
    path = tmp_path / "library.npz"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk on fire"):
        with atomic_write(path) as f:
            f.write(b"half a new fi")
            raise RuntimeError("disk on fire")
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["library.npz"]


def test_only_write_modes():
    with pytest.raises(ValueError, match="mode must be"):
        with atomic_write("x", "a"):
            pass
