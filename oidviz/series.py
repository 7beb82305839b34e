"""Neutral helpers on per-frame series (NumPy only, so any module may import them)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["mask_runs"]


def mask_runs(mask: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop indices of the runs of True in a 1-D boolean mask.

    Parameters
    ----------
    mask : array_like of bool, shape (N,)
        The mask (any array convertible to bool, e.g. 0/1).

    Returns
    -------
    starts, stops : ndarray of int, each shape (R,)
        The first index (inclusive) and the end (exclusive) of each of the ``R`` maximal runs
        of True, in increasing order: ``mask[starts[k]:stops[k]]`` is all True, and every
        other element of ``mask`` is False. Both are empty if ``mask`` has no True element.

    Raises
    ------
    ValueError
        If ``mask`` is not 1-D.

    Examples
    --------
    >>> starts, stops = mask_runs([True, True, False, True])
    >>> starts.tolist(), stops.tolist()
    ([0, 3], [2, 4])
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 1:
        raise ValueError(f"mask: expected a 1-D array, got shape {m.shape}")
    d = np.diff(np.r_[0, m.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)
