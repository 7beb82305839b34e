"""Arc length, height, pitch and inputs of a segment, from the raw tracked poses."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from oidviz.kinematics.pose_channels import pose_channels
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
        Tracked frames. An invalid frame has NaN pose channels and only its own samples
        are missing: the arc-length increment bridging it is taken between the valid frames
        on either side (:func:`oidviz.kinematics.pose_channels.pose_channels`).
    velocity : array_like, shape (N, 3)
        Smoothed lab velocity (:class:`oidviz.kinematics.BodyKinematics`), m/s: only its
        horizontal direction is used, to project the position increments on the track.
    inputs : array_like, shape (N, 3)
        Model inputs ``[Φ, β_c, φ_off]`` (rad, Eq 26 sense).
    f_wingbeat : float
        Wingbeat frequency, Hz.
    i0, i1 : int
        Frame range, ``0 <= i0 < i1 <= N``.
    samples_per_wingbeat : int
        Samples are taken every ``round(fs / (samples_per_wingbeat · f_wingbeat))`` frames of
        the trial (counted from its frame 0, so nearby crops share samples).
        With one a wingbeat (default) they fall at nearly the same wingbeat phase, so the
        within-wingbeat body oscillation aliases to near-constant offsets, which the
        restricted likelihood removes.
    smooth_pose : bool
        Average the pose channels over one wingbeat before sampling, over the valid frames
        only (invalid frames stay NaN and do not spread). Off by default: the
        estimator's model takes point samples, and on noise-free synthetic trials the
        average's lag alone raised the K̂ error from 0.056 to 0.112 and from 0.079 to 0.316
        on two trials.

    Returns
    -------
    Measurements
        Arc length is the cumulative horizontal position increment between consecutive
        valid frames, projected on the smoothed horizontal velocity direction, from 0 at
        the first valid frame of the range (its trend, the trim speed, is an offset of the
        restricted likelihood); height from 0 at that frame; pitch is the elevation of the
        body x axis; the inputs as given. NaN where missing: the likelihood
        (:func:`oidviz.ml_lqr.loglik_batch`) skips every sample with any NaN channel.

    Raises
    ------
    ValueError
        ``i0, i1`` out of range, an array of the wrong shape, or no defined horizontal
        velocity in the segment.
    """
    pose = pose_channels(
        fs, position, q_body, valid, velocity, f_wingbeat, i0, i1, smooth=smooth_pose
    )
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
