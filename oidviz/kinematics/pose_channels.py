"""Arc length, height and pitch of a frame range, from the raw tracked poses.

The measured pose channels of the model-based estimators: the Kalman smoother of the body
states (:func:`oidviz.kinematics.smoother.smooth_body_states`) and the structured ML-LQR
estimator's measurements (:func:`oidviz.ml_lqr.segment_measurements`) both take them from
:func:`pose_channels`.

Arc length is the sum of the horizontal position increments projected on the track
direction, taken between consecutive *valid* frames: a tracking dropout leaves NaN at its
own frames only, and the increment that bridges it is the position change across the gap
(on a straight track, the sum of the increments the missing frames would have given).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from oidviz.filters import moving_average
from oidviz.kinematics.conventions import quat_rotate

__all__ = ["pose_channels"]


def _valid_average(x: np.ndarray, fs: float, window_s: float) -> np.ndarray:
    """Moving average of each column over its finite frames only; NaN frames stay NaN."""
    w = np.isfinite(x)
    num = moving_average(np.where(w, x, 0.0), fs, window_s, edges="shrink")
    den = moving_average(w.astype(float), fs, window_s, edges="shrink")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[~w | ~(den > 0)] = np.nan
    return out


def pose_channels(
    fs: float,
    position: ArrayLike,
    q_body: ArrayLike,
    valid: ArrayLike,
    velocity: ArrayLike,
    f_wingbeat: float,
    i0: int,
    i1: int,
    smooth: bool = False,
) -> np.ndarray:
    """Arc length along the track, height and body pitch at every frame of ``[i0, i1)``.

    Parameters
    ----------
    fs : float
        Frame rate, Hz.
    position : array_like, shape (N, 3)
        Raw tracked centre-of-mass position in the lab (z up), m.
    q_body : array_like, shape (N, 4)
        Raw tracked body → lab quaternions, scalar-first (need not be normalised).
    valid : array_like of bool, shape (N,)
        Tracked frames. An invalid frame, or one with a non-finite position, has no arc
        length or height; an invalid frame, or one with a non-finite or zero quaternion,
        has no pitch.
    velocity : array_like, shape (N, 3)
        Smoothed lab velocity, m/s: only its horizontal direction is used. The track
        direction is that direction averaged over five wingbeats; frames where it is
        undefined take the nearest defined one.
    f_wingbeat : float
        Wingbeat frequency, Hz.
    i0 : int
        First frame of the range.
    i1 : int
        One past the last frame of the range, ``0 <= i0 < i1 <= N``.
    smooth : bool
        Average each channel over one wingbeat (centred, shrinking at the range ends),
        over the frames where that channel is defined only. Frames without a value stay
        NaN and do not spread NaN to their neighbours. Off by default.

    Returns
    -------
    ndarray, shape (i1 - i0, 3)
        Columns arc length (m), height (m, up) and pitch (rad, elevation of the body x
        axis). Arc length is the cumulative horizontal increment between consecutive
        valid frames, projected on the mean of the track directions at its two ends;
        arc length and height are 0 at the first valid frame of the range. NaN where a
        channel is undefined (see ``valid``).

    Raises
    ------
    ValueError
        ``i0, i1`` out of range, an array of the wrong shape, or no defined horizontal
        velocity in the range.
    """
    pos = np.asarray(position, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"position: expected shape (N, 3), got {pos.shape}")
    n_all = pos.shape[0]
    qb = np.asarray(q_body, dtype=float)
    vel = np.asarray(velocity, dtype=float)
    ok = np.asarray(valid, dtype=bool)
    for name, arr, shape in (
        ("q_body", qb, (n_all, 4)),
        ("velocity", vel, (n_all, 3)),
        ("valid", ok, (n_all,)),
    ):
        if arr.shape != shape:
            raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not (0 <= i0 < i1 <= n_all):
        raise ValueError(f"i0, i1: need 0 <= i0 < i1 <= {n_all}, got {i0}, {i1}")
    n = i1 - i0
    p = pos[i0:i1]
    ok = ok[i0:i1]
    good = ok & np.all(np.isfinite(p), axis=1)
    q = qb[i0:i1]
    with np.errstate(invalid="ignore", divide="ignore"):
        qn = q / np.linalg.norm(q, axis=1, keepdims=True)
    qfin = np.all(np.isfinite(qn), axis=1)
    xb = quat_rotate(np.where(qfin[:, None], qn, [1.0, 0.0, 0.0, 0.0]), np.array([1.0, 0, 0]))
    theta = np.arcsin(np.clip(xb[:, 2], -1.0, 1.0))
    theta[~(ok & qfin)] = np.nan
    vh = vel[i0:i1, :2]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = vh / np.linalg.norm(vh, axis=1, keepdims=True)
    dg = np.all(np.isfinite(d), axis=1)
    if not np.any(dg):
        raise ValueError("velocity: no defined horizontal velocity in the frame range")
    gi = np.flatnonzero(dg)
    d = d[gi[np.clip(np.searchsorted(gi, np.arange(n)), 0, gi.size - 1)]]
    T = 1.0 / float(f_wingbeat)
    d = moving_average(d, fs, 5.0 * T, edges="shrink")
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = np.full(n, np.nan)
    h = np.full(n, np.nan)
    v = np.flatnonzero(good)
    if v.size:
        inc = np.sum(np.diff(p[v, :2], axis=0) * 0.5 * (d[v[1:]] + d[v[:-1]]), axis=1)
        s[v] = np.concatenate([[0.0], np.cumsum(inc)])
        h[v] = p[v, 2] - p[v[0], 2]
    pose = np.column_stack([s, h, theta])
    if smooth:
        pose = _valid_average(pose, fs, T)
    return pose
