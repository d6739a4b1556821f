"""Atomic file writes and JSON conversion: every file the package writes goes through here.

A write goes to a temporary file in the destination's folder (same file system), is flushed and
fsynced, then renamed over the destination (``os.replace``, atomic on POSIX): a reader, or a
process killed mid-write, sees the old file or the new one, never a torn one. On an exception
the temporary file is removed and the destination is untouched. Temporary files are named
``.<name>.<random>.tmp<suffix>`` (the real suffix last, so writers that infer the format from
the name still do) so :func:`remove_stale_temps` can find what a SIGKILL left.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["FILE_MODE", "atomic_path", "atomic_write", "file_sha256", "jsonable",
           "remove_stale_temps", "write_json", "write_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp makes 0600 files; what the package writes is an ordinary file (0666 minus umask)
FILE_MODE = 0o666 & ~_umask()
_TMP_SUFFIX = ".tmp"


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a writer that wants a file name (PIL, SB3,
    imageio, numpy); on a clean exit it is renamed to ``path``. The temporary name ends with
    ``path``'s suffix (``.x.png.abc.tmp.png``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=_TMP_SUFFIX + path.suffix,
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, FILE_MODE)
        yield tmp_path
        if tmp_path.is_file():
            with open(tmp_path, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w") -> Iterator[IO[Any]]:
    """``with atomic_write(path, "wb") as fh: ...``: an open file that replaces ``path`` when
    the block ends without an exception."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp, open(tmp, mode) as fh:
        yield fh
        fh.flush()


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_write(path) as fh:
        fh.write(text)
    return Path(path)


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """Write ``jsonable(data)`` as indented, key-sorted JSON, atomically; returns the path."""
    return write_text(path, json.dumps(jsonable(data), indent=2, sort_keys=True) + "\n")


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays as Python numbers/lists, tuples as lists, mapping
    keys as strings and non-finite floats as ``None`` (JSON has no NaN)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def remove_stale_temps(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that killed atomic writes left in ``folder`` (not
    recursive); returns what was removed. Only call it where no other writer is active."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = [p for p in folder.iterdir() if p.name.startswith(".") and p.is_file()
             and (p.name.endswith(_TMP_SUFFIX) or _TMP_SUFFIX + "." in p.name)]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 (hex) of a file's bytes, read in 1 MiB blocks."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
