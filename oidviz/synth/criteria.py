"""The paper's straight-flight acceptance criteria (Sect 4.2), evaluated on TRUE series.

A segment ``[i0, i1)`` is straight when

* body pitch deviates from its segment mean by less than 12°;
* forward speed deviates from its segment mean ``u0`` by at most 10% of ``u0``;
* it ends before the first frame with yaw rate ``|r| > 650°/s`` (the escape).

The generator uses these checks to certify the straight segments it builds and to make sure
the other trials contain no undeclared straight window of at least 20 wingbeats. They read the
generator's true states, not tracked data (that is :mod:`oidviz.segments`' job).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from oidviz.conventions import PITCH_TOL_DEG, SPEED_TOL_FRAC, YAW_RATE_MAX_DEG_S

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "PITCH_DEV_MAX",
    "SPEED_DEV_FRAC",
    "YAW_RATE_ESCAPE",
    "first_escape_index",
    "segment_deviations",
    "segment_is_straight",
    "straight_windows",
]

PITCH_DEV_MAX = float(np.deg2rad(PITCH_TOL_DEG))  # Sect 4.2, rad
SPEED_DEV_FRAC = SPEED_TOL_FRAC  # Sect 4.2
YAW_RATE_ESCAPE = float(np.deg2rad(YAW_RATE_MAX_DEG_S))  # Sect 4.2, rad/s


def first_escape_index(r: np.ndarray) -> int:
    """Index of the first frame with ``|r| > 650°/s``, or ``len(r)`` when there is none.

    Parameters
    ----------
    r : array_like, shape (N,)
        True yaw (heading) rate per frame, rad/s, either sign.

    Returns
    -------
    int
        First frame index with ``|r| >`` :data:`YAW_RATE_ESCAPE` (the escape, Sect 4.2);
        ``N`` when the trial never escapes. Frames before it may be accepted as straight.
    """
    hit = np.flatnonzero(np.abs(np.asarray(r)) > YAW_RATE_ESCAPE)
    return int(hit[0]) if hit.size else int(len(r))


def segment_deviations(speed: ArrayLike, pitch: ArrayLike, i0: int, i1: int) -> tuple[float, float]:
    """``(max |pitch - mean| (rad), max |speed - u0| / u0)`` over frames ``[i0, i1)``.

    Parameters
    ----------
    speed : array_like, shape (N,)
        True forward speed per frame, m/s (positive).
    pitch : array_like, shape (N,)
        True body pitch per frame, rad, nose-up positive.
    i0, i1 : int
        Segment frames ``[i0, i1)`` (``i1`` excluded; must be non-empty).

    Returns
    -------
    dpitch : float
        Largest absolute deviation of pitch from its segment mean, rad.
    dspeed : float
        Largest absolute deviation of speed from its segment mean ``u0``, as a fraction of
        ``u0`` (unitless).
    """
    p = np.asarray(pitch)[i0:i1]
    s = np.asarray(speed)[i0:i1]
    u0 = s.mean()
    return float(np.abs(p - p.mean()).max()), float(np.abs(s - u0).max() / u0)


def segment_is_straight(speed: ArrayLike, pitch: ArrayLike, r: ArrayLike, i0: int, i1: int) -> bool:
    """True when frames ``[i0, i1)`` meet all three criteria.

    Parameters
    ----------
    speed : array_like, shape (N,)
        True forward speed per frame, m/s.
    pitch : array_like, shape (N,)
        True body pitch per frame, rad, nose-up positive.
    r : array_like, shape (N,)
        True yaw rate per frame, rad/s.
    i0, i1 : int
        Segment frames ``[i0, i1)`` (``i1`` excluded).

    Returns
    -------
    bool
        True when the segment ends no later than the first escape frame, its pitch stays
        within :data:`PITCH_DEV_MAX` (strictly) of its mean and its speed within
        :data:`SPEED_DEV_FRAC` of its mean.
    """
    if i1 > first_escape_index(r):
        return False
    dp, ds = segment_deviations(speed, pitch, i0, i1)
    return dp < PITCH_DEV_MAX and ds <= SPEED_DEV_FRAC


def straight_windows(
    speed: ArrayLike, pitch: ArrayLike, r: ArrayLike, min_len: int, step: int
) -> list[tuple[int, int]]:
    """Every straight window ``(i0, i1)`` with length ``min_len + j*step`` (j = 0, 1, …).

    All start frames are tested for each length (exact sliding max/min), so a returned empty
    list means no window of those lengths passes before the first escape frame.

    Parameters
    ----------
    speed : array_like, shape (N,)
        True forward speed per frame, m/s.
    pitch : array_like, shape (N,)
        True body pitch per frame, rad, nose-up positive.
    r : array_like, shape (N,)
        True yaw rate per frame, rad/s; only frames before the first escape are searched.
    min_len : int
        Shortest window tested, frames (e.g. 20 wingbeats at the frame rate).
    step : int
        Increment between tested lengths, frames (values < 1 are taken as 1).

    Returns
    -------
    list of (int, int)
        Half-open frame ranges ``[i0, i1)`` that meet the criteria of
        :func:`segment_is_straight`, ordered by length, then by start frame; windows overlap.
    """
    speed = np.asarray(speed, float)
    pitch = np.asarray(pitch, float)
    n = first_escape_index(r)
    out: list[tuple[int, int]] = []
    cs = np.concatenate([[0.0], np.cumsum(speed[:n])])
    cp = np.concatenate([[0.0], np.cumsum(pitch[:n])])
    for L in range(min_len, n + 1, max(step, 1)):
        h = L // 2
        ns = n - L + 1
        smax = maximum_filter1d(speed[:n], L, mode="nearest")[h : h + ns]
        smin = minimum_filter1d(speed[:n], L, mode="nearest")[h : h + ns]
        pmax = maximum_filter1d(pitch[:n], L, mode="nearest")[h : h + ns]
        pmin = minimum_filter1d(pitch[:n], L, mode="nearest")[h : h + ns]
        sm = (cs[L:] - cs[:-L])[:ns] / L
        pm = (cp[L:] - cp[:-L])[:ns] / L
        ok = (np.maximum(smax - sm, sm - smin) <= SPEED_DEV_FRAC * sm) & (
            np.maximum(pmax - pm, pm - pmin) < PITCH_DEV_MAX
        )
        out.extend((int(i), int(i) + L) for i in np.flatnonzero(ok))
    return out
