"""Size ceilings of the readers, checked before anything is read.

A file declares its own sizes (an HDF5 dataset's shape, a ``.mat`` variable's dimensions, an
``.npz`` member's length, a text file's byte count); each reader compares them with these
ceilings first, so a small hostile file cannot make a reader allocate gigabytes. The ceilings
are generous for real data: the lab's free-flight sequences are 5588 frames at 7500 fps
(Faruque et al. 2018, Sect 5.2), and :data:`MAX_FRAMES` is about 180 times that.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from oidviz.io.errors import DatasetError

__all__ = [
    "MAX_FRAMES",
    "MAX_ARRAY_BYTES",
    "MAX_CSV_BYTES",
    "MAX_MAT_BYTES",
    "MAX_TEXT_BYTES",
    "check_regular_file",
    "check_array_size",
    "memory_error",
]

#: Frames of one trial (133 s at 7500 fps).
MAX_FRAMES = 1_000_000
#: Bytes of any one array a reader allocates (a (MAX_FRAMES, 4) float64 array is 32 MB).
MAX_ARRAY_BYTES = 256 * 2**20
#: Bytes of a CSV trial file (about 600 000 frames of the 17 documented columns).
MAX_CSV_BYTES = 128 * 2**20
#: Bytes of a MATLAB file (compressed variables may expand: their declared sizes are checked too).
MAX_MAT_BYTES = 512 * 2**20
#: Bytes of a small text file (plant files, a project file).
MAX_TEXT_BYTES = 4 * 2**20


def _mib(n: float) -> str:
    """A size in words: whole MiB when exact, else to 0.1 MiB with the bytes (so a size just
    over a limit never reads as equal to it)."""
    if n < 2**20:
        return f"{int(n)} bytes"
    if int(n) % 2**20 == 0:
        return f"{int(n) // 2**20} MiB"
    return f"{n / 2**20:.1f} MiB ({int(n)} bytes)"


def check_regular_file(path: str | os.PathLike, max_bytes: int) -> int:
    """Raise :class:`DatasetError` unless ``path`` is a regular file of at most ``max_bytes``.

    A symlink is followed (its target must be a regular file): ``/dev/zero``, a FIFO or a
    directory is refused before it is opened. Returns the size in bytes.

    Parameters
    ----------
    path : str or os.PathLike
        The file about to be read.
    max_bytes : int
        Largest size accepted, bytes (e.g. :data:`MAX_CSV_BYTES`).

    Returns
    -------
    int
        The file's size, bytes.

    Raises
    ------
    DatasetError
        Missing or unreadable, not a regular file, or larger than ``max_bytes``.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise DatasetError(path, "file", "does not exist") from None
    except OSError as exc:
        raise DatasetError(path, "file", f"cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "a device, FIFO or socket"
        raise DatasetError(path, "file", f"not a regular file ({kind})")
    if st.st_size > max_bytes:
        raise DatasetError(
            path, "file", f"{_mib(st.st_size)} exceeds the reader's limit of {_mib(max_bytes)}"
        )
    return st.st_size


def check_array_size(
    path: str | os.PathLike,
    field: str,
    shape: tuple[int, ...],
    itemsize: int,
    max_bytes: int = MAX_ARRAY_BYTES,
) -> None:
    """Raise :class:`DatasetError` if an array of the declared ``shape`` exceeds ``max_bytes``.

    Parameters
    ----------
    path : str or os.PathLike
        The file declaring the array, named in the error.
    field : str
        The array's name in the file (an HDF5 dataset, a ``.mat`` variable), named in
        the error.
    shape : tuple of int
        The declared shape, read from the file's header before any data.
    itemsize : int
        Bytes per element (8 for float64).
    max_bytes : int
        Largest array accepted, bytes.

    Raises
    ------
    DatasetError
        The array would need more than ``max_bytes``.
    """
    n = 1
    for s in shape:
        n *= int(s)
    if n * int(itemsize) > max_bytes:
        raise DatasetError(
            path,
            field,
            f"declared shape {tuple(int(s) for s in shape)} ({_mib(n * itemsize)}) exceeds the "
            f"reader's limit of {_mib(max_bytes)} per array",
        )


def memory_error(path: str | os.PathLike, field: str) -> DatasetError:
    """The error for a read that ran out of memory (the same one-line form as bad input).

    Parameters
    ----------
    path : str or os.PathLike
        The file being read.
    field : str
        What was being read (``"file"`` or an array's name).

    Returns
    -------
    DatasetError
        The error to raise in place of the :class:`MemoryError`.
    """
    return DatasetError(path, field, "out of memory while reading (too large for this machine)")
