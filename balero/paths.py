"""Checks made before long work that will write a path: can balero write there, and may it replace what is there.

balero never deletes what it did not write: a library is only saved over a path that is free or holds a balero
library (``balero.library.check_save_target``), and ``balero run`` only writes into a folder that is empty or a
balero output (``balero.study.check_output_folder``); both build on :func:`check_writable_folder`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def check_writable_folder(folder) -> Path:
    """Make sure entries can be created in ``folder`` (which may not exist yet).

    The nearest existing ancestor must be a folder in which a directory can be created: this is probed by
    creating and removing one (``os.access`` is wrong for root and on some network file systems).

    Args:
        folder: the folder a file or directory will be written into.

    Returns:
        ``folder`` as a Path.

    Raises:
        ValueError: naming the folder and why it cannot be written.
    """
    folder = Path(folder)
    existing = folder.absolute()
    while not os.path.lexists(existing):
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"cannot write under {folder}: {existing} is not a folder")
    try:
        probe = tempfile.mkdtemp(prefix=".balero-write-probe-", dir=existing)
    except OSError as err:
        raise ValueError(f"cannot write under {folder}: {err.strerror or err} ({existing})") from None
    os.rmdir(probe)
    return folder


def not_a_zip_archive(path) -> str | None:
    """What a file that should be a zip archive (.npz) is instead, by its first bytes; None when it is one.

    Used before ``np.load`` guesses at a file: a text file would get numpy's misleading hint about ``allow_pickle``.

    Returns:
        None for a zip archive, else "an empty file", "a single .npy array", "a text file (CSV?)" or "a file of
        another format".
    """
    with open(path, "rb") as fh:
        head = fh.read(512)
    if head.startswith(b"PK\x03\x04"):
        return None
    if not head:
        return "an empty file"
    if head.startswith(b"\x93NUMPY"):
        return "a single .npy array"
    if all(32 <= b < 127 or b in (9, 10, 13) for b in head):
        return "a text file (CSV?)"
    return "a file of another format"
