"""Arc length, height, pitch and inputs of a segment, from the raw tracked poses."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from oidviz.filters import moving_average
from oidviz.kinematics import quat_rotate
from oidviz.ml_lqr.likelihood import Measurements


def segment_measurements(
    fs: float,
    position: ArrayLike,
    q_body: ArrayLike,
    valid: ArrayLike,
    velocity: ArrayLike,
    inputs: ArrayLike,
    f_wingbeat: float,
    i0: int,
    i1: int,
    samples_per_wingbeat: int = 1,
    smooth_pose: bool = False,
) -> Measurements:
    """Arc length, height, pitch and inputs of frames ``[i0, i1)``, for :func:`fit_ml_lqr`.

    Parameters
    ----------
    fs : float
        Frame rate, Hz.
    position : array_like, shape (N, 3)
        Raw tracked centre-of-mass position in the lab (z up), m.
    q_body : array_like, shape (N, 4)
        Raw tracked body → lab quaternions, scalar-first.
    valid : array_like of bool, shape (N,)
    velocity : array_like, shape (N, 3)
        Smoothed lab velocity (:class:`oidviz.kinematics.BodyKinematics`), m/s: only its
        horizontal direction is used, to project the position increments on the track.
    inputs : array_like, shape (N, 3)
        Model inputs ``[Φ, β_c, φ_off]`` (rad, Eq 26 sense).
    f_wingbeat : float
        Wingbeat frequency, Hz.
    i0, i1 : int
        Frame range.
    samples_per_wingbeat : int
        Samples are taken every ``round(fs / (samples_per_wingbeat · f_wingbeat))`` frames of
        the trial (counted from its frame 0, so nearby crops share samples).
        With one a wingbeat (default) they fall at nearly the same wingbeat phase, so the
        within-wingbeat body oscillation aliases to near-constant offsets, which the
        restricted likelihood removes.
    smooth_pose : bool
        Average the pose channels over one wingbeat before sampling. Off by default: the
        estimator's model takes point samples, and on noise-free synthetic trials the
        average's lag alone doubled the K̂ error (0.112 → 0.056 and 0.316 → 0.079 on two
        trials).

    Returns
    -------
    Measurements
        Arc length is the cumulative horizontal position increment projected on the smoothed
        horizontal velocity direction, from 0 at ``i0`` (its trend, the trim speed, is an
        offset of the restricted likelihood); height from 0 at ``i0``; pitch is the
        elevation of the body x axis; the inputs as given.
    """
    pos = np.array(position, dtype=float)
    n = pos.shape[0]
    if not (0 <= i0 < i1 <= n):
        raise ValueError(f"i0, i1: need 0 <= i0 < i1 <= {n}, got {i0}, {i1}")
    ok = np.asarray(valid, bool)
    pos[~ok] = np.nan
    qb = np.asarray(q_body, float)
    with np.errstate(invalid="ignore"):
        qn = qb / np.linalg.norm(qb, axis=1, keepdims=True)
    xb = quat_rotate(np.where(np.isfinite(qn), qn, [1.0, 0, 0, 0]), np.array([1.0, 0.0, 0.0]))
    theta = np.arcsin(np.clip(xb[:, 2], -1.0, 1.0))
    theta[~ok | ~np.all(np.isfinite(qn), axis=1)] = np.nan
    # track direction over the segment: the smoothed horizontal velocity, averaged over
    # five wingbeats; frames where it is undefined take the nearest defined direction
    vh = np.asarray(velocity, float)[i0:i1, :2]
    with np.errstate(invalid="ignore"):
        d = vh / np.linalg.norm(vh, axis=1, keepdims=True)
    good = np.all(np.isfinite(d), axis=1)
    if not np.any(good):
        raise ValueError("velocity: no defined horizontal velocity in the segment")
    near = np.flatnonzero(good)[
        np.clip(np.searchsorted(np.flatnonzero(good), np.arange(d.shape[0])), 0, good.sum() - 1)
    ]
    d = d[near]
    T = 1.0 / float(f_wingbeat)
    d = moving_average(d, fs, 5.0 * T, edges="shrink")
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ds = np.sum(np.diff(pos[i0:i1, :2], axis=0) * 0.5 * (d[1:] + d[:-1]), axis=1)
    s = np.concatenate([[0.0], np.cumsum(ds)])
    h = pos[i0:i1, 2] - pos[i0, 2]
    pose = np.column_stack([s, h, theta[i0:i1]])
    if smooth_pose:
        pose = moving_average(pose, fs, T, edges="shrink")
    u = np.asarray(inputs, float)[i0:i1]
    dec = max(1, int(round(fs / (samples_per_wingbeat * float(f_wingbeat)))))
    # samples on the trial's own frame grid (every dec-th frame from frame 0), so that a
    # crop moved by a few frames shares all its other samples with the previous crop
    idx = np.arange(-(-i0 // dec) * dec, i1, dec) - i0
    y = np.column_stack([pose, u])[idx]
    return Measurements(
        t=idx / fs,
        y=y,
        dt=dec / fs,
        source={
            "channels": ["arc length (m)", "height (m)", "pitch (rad)", "Phi", "beta_c", "phi_off"],
            "frames_per_sample": dec,
            "pose_smoothing": "one-wingbeat moving average" if smooth_pose else "none",
            "frames": [int(i0), int(i1)],
        },
    )
