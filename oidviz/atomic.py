"""Crash-safe file writes: a temporary file in the target folder, fsync, then ``os.replace``.

A crash (or ``kill -9``) at any moment leaves either the old file or the new one at the
target path, never a torn one; a failed write removes its temporary file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success fsync it and rename it over ``path``.

    The temporary file lives in the same folder (``os.replace`` is atomic only within one
    file system) and gets the mode of the file it replaces, or the mode a normally created
    file would have (``mkstemp`` makes it 0600). Use it for writers that need a file name
    (h5py); :func:`atomic_write_bytes` covers in-memory data.

    Parameters
    ----------
    path : str or os.PathLike
        The target file; its folder must exist. An existing file keeps its mode.

    Yields
    ------
    Path
        A temporary file ``.<name>.<random>.tmp`` in the same folder for the caller to
        write; removed if the block raises.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~umask)
        yield Path(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or os.PathLike
        The target file; replaced whole, never left torn.
    data : bytes
        The new contents.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """UTF-8 text form of :func:`atomic_write_bytes`.

    Parameters
    ----------
    path : str or os.PathLike
        The target file; replaced whole, never left torn.
    text : str
        The new contents, encoded as UTF-8 (newlines written as given).
    """
    atomic_write_bytes(path, text.encode("utf-8"))
