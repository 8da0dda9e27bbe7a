"""Reading an ``.npz`` archive of untrusted bytes: every member checked, one ``ValueError`` naming the file and the
member for anything else, never numpy's own error text (which, for a damaged header, advises loading the file
"unsafely" with ``allow_pickle``: balero never loads pickled data).

Used by the model file (:mod:`balero.learn.persistence`) and the plain ``.npz`` recordings
(:mod:`balero.recordings`).
"""

from __future__ import annotations

import io
import os
import zipfile

import numpy as np


def read_npz(source, name=None) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` archive, by name (without ``.npy``), in the archive's order.

    Args:
        source: a path, or the archive's bytes.
        name: how messages name the file (default ``source`` as a path).

    Returns:
        {member name: array}; no array holds Python objects.

    Raises:
        ValueError: naming the file (and the member): not a zip archive, a damaged or truncated one (CRC), a member
            that is not a ``.npy`` array (or is one twice), an array of Python objects, or an unreadable array.
    """
    where = str(name if name is not None else os.fspath(source))
    handle = io.BytesIO(source) if isinstance(source, (bytes, bytearray, memoryview)) else source
    try:
        archive = zipfile.ZipFile(handle)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError) as err:
        raise ValueError(f"{where}: not a readable .npz archive ({_why(err)})") from None
    except OSError as err:
        raise ValueError(f"{where}: cannot read it: {err.strerror or _why(err)}") from None
    arrays = {}
    with archive:
        for info in archive.infolist():
            member = info.filename
            if info.is_dir():
                continue
            if not member.endswith(".npy"):
                raise ValueError(f"{where}: member {member!r} is not a numpy array (.npy); an .npz holds arrays only")
            key = member[: -len(".npy")]
            if key in arrays:
                raise ValueError(f"{where}: member {member!r} appears twice in the archive")
            try:
                raw = archive.read(info)
            except (zipfile.BadZipFile, EOFError, OSError, RuntimeError, NotImplementedError, ValueError) as err:
                raise ValueError(f"{where}, member {member!r}: damaged or truncated ({_why(err)})") from None
            except Exception as err:  # noqa: BLE001 (zlib.error and friends: a damaged archive, whatever the module)
                raise ValueError(f"{where}, member {member!r}: damaged or truncated ({_why(err)})") from None
            arrays[key] = _read_npy(raw, f"{where}, member {member!r}")
    return arrays


def _read_npy(raw: bytes, where: str) -> np.ndarray:
    """One ``.npy`` member: the header checked (no Python objects) before the data are read."""
    fmt = np.lib.format
    stream = io.BytesIO(raw)
    try:
        version = fmt.read_magic(stream)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(stream)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(stream)
        else:
            raise ValueError(f"format version {version}")
    except Exception as err:  # noqa: BLE001 (numpy raises ValueError, SyntaxError, TypeError... for a bad header)
        raise ValueError(f"{where}: not a readable numpy array (damaged header: {_why(err)})") from None
    if dtype.hasobject:
        raise ValueError(f"{where}: holds Python objects (dtype {dtype}), which balero never reads; an .npz for "
                         "balero holds numbers and strings only")
    stream.seek(0)
    try:
        array = fmt.read_array(stream, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 (a truncated or inconsistent member)
        raise ValueError(f"{where}: not a readable numpy array ({_why(err)})") from None
    return array


def _why(err: BaseException) -> str:
    """An error's text, without any advice to load a file with pickle."""
    text = " ".join(str(err).split()) or type(err).__name__
    return type(err).__name__ if "pickle" in text.lower() else text
