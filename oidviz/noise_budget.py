"""Noise budget: how much of each filtered state and input is tracking noise.

The direct route regresses the inputs on the states; tracking noise in the states biases
K̂ toward zero (errors in variables) by roughly the *reliability* of each state,
``var(true) / var(measured)``. This module estimates the variance that a stated tracking-
noise model alone puts into the pipeline's states and inputs — by propagating pure noise
through the same kinematics and filter (Monte Carlo on a nominal straight, level flight at
the trial's speed, pitch and wingbeat frequency) — and compares it with the measured
variance over the analysed segment.

The default model is :mod:`oidviz.noise_model`, which the synthetic generator also draws from:
Fontaine et al. 2009 RMS errors (position 4.4 % of the body length, body roll/pitch/yaw
6.5°/3.2°/3.4°, stroke/deviation/rotation 3.3°/2.1°/8.8°), 98 % of the variance correlated
(25 ms body, 2 ms wings) and 2 % white. The correlation times are assumptions (the real
tracks only bound them from below; see the generator's docstring), so the budget is an
estimate under a stated model, reported as such.

No UI imports.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from oidviz.filters import FilterSpec, apply_filter
from oidviz.kinematics import BETA_DEFAULT, body_kinematics, wing_angles_to_quat, wing_kinematics
from oidviz.noise_model import (
    TRACK_BODY_RPY_DEG,
    TRACK_POS_RMS_M,
    TRACK_TAU_BODY_S,
    TRACK_TAU_WING_S,
    TRACK_WHITE_FRACTION,
    TRACK_WING_DEG,
    correlated_error,
)
from oidviz.wingbeat_reference import reference_wingbeat

__all__ = ["TrackingNoise", "noise_sd", "reliability"]

DEG = math.pi / 180.0


@dataclass(frozen=True)
class TrackingNoise:
    """A tracking-noise model (RMS errors against ground truth; SI units unless ``_deg``)."""

    position_rms_m: float = TRACK_POS_RMS_M  # 3-D RMS
    body_rpy_deg: tuple[float, float, float] = TRACK_BODY_RPY_DEG
    wing_deg: tuple[float, float, float] = TRACK_WING_DEG  # stroke, deviation, rotation
    tau_body_s: float = TRACK_TAU_BODY_S
    tau_wing_s: float = TRACK_TAU_WING_S
    white_fraction: float = TRACK_WHITE_FRACTION
    source: str = (
        "Fontaine et al. 2009 RMS errors; correlation times 25 ms (body) and 2 ms (wings), "
        "2% white (oidviz.noise_model assumptions)"
    )

    def to_dict(self) -> dict:
        """Plain dict of the model (JSON-ready; tuples stay tuples).

        Returns
        -------
        dict
            ``position_rms_m`` (m, 3-D RMS), ``body_rpy_deg`` and ``wing_deg`` (deg
            RMS of roll/pitch/yaw and of stroke/deviation/rotation), ``tau_body_s`` and
            ``tau_wing_s`` (correlation times, s), ``white_fraction`` (share of the
            variance that is white) and ``source``.
        """
        return asdict(self)


@functools.lru_cache(maxsize=16)
def _noise_realisations(
    fs, n, f_wb, u0, theta, filter_key, noise: TrackingNoise, n_real: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-only filtered states (n_real, n, 4) and inputs (n_real, n, 3); read-only."""
    spec = FilterSpec.from_dict(dict(filter_key))
    t = np.arange(n) / fs
    pos = np.column_stack([u0 * t, np.zeros(n), np.zeros(n)])
    zeros = np.zeros(n)
    rot = Rotation.from_euler("ZYX", np.column_stack([zeros, -np.full(n, theta), zeros]))
    phi_b, th_b, al_b = reference_wingbeat(np.mod(f_wb * t, 1.0))
    rng = np.random.default_rng(seed)
    xs, us = [], []
    x_nom = u_nom = None
    for k in range(n_real + 1):
        scale = 0.0 if k == 0 else 1.0  # realisation 0: the noise-free nominal

        def err(rms, tau, scale=scale):
            e = correlated_error(rng, n, fs, np.asarray(rms, float), tau, noise.white_fraction)
            return scale * e

        p = pos + err(np.full(3, noise.position_rms_m / math.sqrt(3.0)), noise.tau_body_s)
        e_b = err(np.asarray(noise.body_rpy_deg) * DEG, noise.tau_body_s)
        q_body = (rot * Rotation.from_rotvec(e_b)).as_quat(scalar_first=True)
        wings = {}
        for side in ("left", "right"):
            e_w = err(np.asarray(noise.wing_deg) * DEG, noise.tau_wing_s)
            wings[side] = wing_angles_to_quat(
                phi_b + e_w[:, 0], th_b + e_w[:, 1], al_b + e_w[:, 2], side, beta=BETA_DEFAULT
            )
        bk = body_kinematics(p, q_body, fs)
        wk = wing_kinematics(fs, q_body, wings["left"], wings["right"], f_wingbeat=f_wb)
        x = apply_filter(spec, bk.states).y
        u = apply_filter(spec, wk.inputs).y
        if k == 0:
            x_nom, u_nom = x, u
            continue
        xs.append(x - x_nom)
        us.append(u - u_nom)
    x_err, u_err = np.stack(xs), np.stack(us)
    x_err.flags.writeable = False
    u_err.flags.writeable = False
    return x_err, u_err


def _windowed_sd(e: np.ndarray, length: int | None) -> np.ndarray:
    """RMS deviation of ``e`` (R, n, k) about the mean of windows of ``length`` frames (the
    analysis removes each segment's mean, which also removes the slow part of correlated
    noise); the whole realisation when ``length`` is None or longer. NaN frames skipped."""
    R, n, k = e.shape
    if length is None or length >= n:
        flat = e.reshape(-1, k)
        flat = flat[np.all(np.isfinite(flat), axis=1)]
        return np.std(flat, axis=0)
    length = max(int(length), 2)
    starts = np.arange(0, n - length + 1, max(1, length // 2))
    vals = []
    for r in range(R):
        for s0 in starts:
            w = e[r, s0 : s0 + length]
            w = w[np.all(np.isfinite(w), axis=1)]
            if len(w) > 1:
                vals.append(np.var(w, axis=0))
    return np.sqrt(np.mean(vals, axis=0)) if vals else np.full(k, np.nan)


def noise_sd(
    fs: float,
    n_frames: int,
    f_wingbeat: float,
    u0: float,
    theta: float,
    spec: FilterSpec,
    noise: TrackingNoise | None = None,
    n_real: int = 3,
    seed: int = 0,
    segment_frames: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """SD of the noise-only part of the filtered states ``[u, w, q, θ]`` and inputs
    ``[Φ, β_c, φ_off]`` (SI units), by Monte Carlo through the pipeline's kinematics and
    ``spec`` on a nominal straight, level flight of ``n_frames`` at ``u0`` (m/s), pitch
    ``theta`` (rad) and wingbeat ``f_wingbeat`` (Hz). With ``segment_frames``, about the
    means of windows of that length, as the analysis demeans each segment (this matters for
    θ, whose error is correlated over 25 ms). Realisations are cached (deterministic for
    ``seed``).

    Parameters
    ----------
    fs : float
        Frame rate, Hz.
    n_frames : int
        Length of each simulated realisation, frames.
    f_wingbeat : float
        Wingbeat frequency of the nominal flight, Hz (rounded to 0.1 Hz for the cache).
    u0 : float
        Forward speed of the nominal flight, m/s (rounded to 1 mm/s).
    theta : float
        Body pitch of the nominal flight, rad (rounded to 1 mrad).
    spec : FilterSpec
        The analysis filter, applied to the noisy and the noise-free kinematics alike.
    noise : TrackingNoise, optional
        The tracking-noise model; :class:`TrackingNoise` defaults (Fontaine et al. 2009
        RMS errors) when None.
    n_real : int
        Number of noise realisations.
    seed : int
        Seed of the NumPy random generator drawing them.
    segment_frames : int, optional
        Analysis segment length, frames: the SD is taken about the means of half-
        overlapping windows of this length; of the whole realisation when None.

    Returns
    -------
    x_sd : ndarray, shape (4,)
        Noise SD of the filtered states u, w (m/s), q (rad/s), θ (rad).
    u_sd : ndarray, shape (3,)
        Noise SD of the filtered inputs Φ, β_c, φ_off (rad).
    """
    noise = noise or TrackingNoise()
    key = tuple(sorted((k, _hashable(v)) for k, v in spec.to_dict().items()))
    x, u = _noise_realisations(
        float(fs),
        int(n_frames),
        round(float(f_wingbeat), 1),
        round(float(u0), 3),
        round(float(theta), 3),
        key,
        noise,
        int(n_real),
        int(seed),
    )
    return _windowed_sd(x, segment_frames), _windowed_sd(u, segment_frames)


def _hashable(v):
    if isinstance(v, list):
        return tuple(_hashable(x) for x in v)
    if isinstance(v, dict):
        return tuple(sorted((k, _hashable(x)) for k, x in v.items()))
    return v


def reliability(measured: np.ndarray, noise_sd_: np.ndarray) -> np.ndarray:
    """``1 − var(noise) / var(measured)`` per column, clipped to [0, 1] (NaN without data).

    The share of a measured signal's variance that is not tracking noise: the factor by
    which errors in variables shrink a regression slope on it (for one regressor).

    Parameters
    ----------
    measured : ndarray, shape (N, k)
        The measured (filtered) signals over the analysed segment; NaN frames ignored.
    noise_sd_ : ndarray, shape (k,)
        Noise SD per column in the same units (:func:`noise_sd`).

    Returns
    -------
    ndarray, shape (k,)
        Reliability per column, in [0, 1].
    """
    measured = np.asarray(measured, float)
    var = np.nanvar(measured, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 1.0 - np.asarray(noise_sd_, float) ** 2 / var
    return np.clip(r, 0.0, 1.0)
