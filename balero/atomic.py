"""Writing files atomically: a temporary file beside the target, then ``os.replace``.

A reader sees either the old file or the complete new one, never a half-written file, and a failed write
(an exception, Ctrl-C) leaves the old file as it was and no temporary file behind.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_write(path, mode: str = "wb", *, encoding: str | None = None, fsync: bool = False):
    """Opens a temporary file that replaces ``path`` when the block ends without an exception.

    Args:
        path: the file to write; its folder is created if needed.
        mode: ``"wb"`` or ``"w"``.
        encoding: text encoding for ``"w"``.
        fsync: flush the data to disk before the rename (for files whose loss would cost a long computation).

    Yields:
        The open file object. The file is made readable by everyone (0644; ``mkstemp`` makes it private),
        since balero's outputs (libraries, datasets, reports, figures, replays) are meant to be shared.
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
