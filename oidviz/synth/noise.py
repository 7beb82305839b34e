"""Random signals for the synthetic generator: band-limited noise and correlated tracking error.

The tracking error's process and magnitudes are :mod:`oidviz.noise_model`'s (shared with the
noise budget); :func:`correlated_error` is re-exported from there.

All generators take a ``numpy.random.Generator`` so a trial is reproducible from its seed.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from oidviz.noise_model import correlated_error  # the tracking-error process (re-exported)

__all__ = ["band_limited", "correlated_error", "raised_cosine_bump"]


def band_limited(
    rng: np.random.Generator,
    n: int,
    fs: float,
    f_hi: float,
    k: int = 1,
    *,
    f_lo: float = 0.0,
    burn: int | None = None,
) -> np.ndarray:
    """Zero-mean, unit-RMS Gaussian noise, band-limited to ``[f_lo, f_hi]`` Hz, shape (n, k).

    White Gaussian noise through a 2nd-order Butterworth low-pass at ``f_hi`` (and a 1st-order
    high-pass at ``f_lo`` when ``f_lo > 0``), run through a burn-in so the output is
    stationary from its first sample, then scaled to unit RMS per column.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the white noise (advanced by ``(n + burn) * k`` normal draws).
    n : int
        Number of samples returned.
    fs : float
        Sample rate, Hz (the frame rate).
    f_hi : float
        Low-pass corner, Hz (clipped to ``0.45 fs``).
    k : int
        Number of independent columns.
    f_lo : float
        High-pass corner, Hz; 0 (default) for no high-pass.
    burn : int, optional
        Samples run through the filters and discarded; default ``4 fs / min(f_hi, f_lo)``
        (``4 fs / f_hi`` without a high-pass), at most ``20 n + 1000``.

    Returns
    -------
    ndarray, shape (n, k)
        Unitless noise with an RMS of exactly 1 in each column (sample mean close to, but not
        exactly, 0).
    """
    burn = int(4 * fs / max(min(f_hi, f_lo or f_hi), 1e-3)) if burn is None else burn
    burn = min(burn, 20 * n + 1000)
    w = rng.standard_normal((n + burn, k))
    sos = signal.butter(2, min(f_hi, 0.45 * fs), fs=fs, output="sos")
    x = signal.sosfilt(sos, w, axis=0)
    if f_lo > 0:
        x = signal.sosfilt(signal.butter(1, f_lo, "high", fs=fs, output="sos"), x, axis=0)
    x = x[burn:]
    rms = np.sqrt(np.mean(x**2, axis=0))
    return x / np.where(rms > 0, rms, 1.0)


def raised_cosine_bump(t: np.ndarray, t0: float, duration: float) -> np.ndarray:
    """``0.5 (1 - cos(2 pi (t - t0) / T))`` on ``[t0, t0 + T]`` (T = duration), else 0; peak 1.

    A smooth (C1) pulse that starts and ends with zero value and slope: the shape of the
    voluntary pitch excursions and doublets of the controller's set-point
    (:mod:`oidviz.synth.flight`).

    Parameters
    ----------
    t : array_like, shape (N,)
        Times, s.
    t0 : float
        Start of the bump, s.
    duration : float
        Length ``T`` of the bump, s (positive); the peak is at ``t0 + T / 2``.

    Returns
    -------
    ndarray, shape (N,)
        Unitless weights in ``[0, 1]``.
    """
    s = (np.asarray(t, float) - t0) / duration
    out = 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
    out[(s < 0) | (s > 1)] = 0.0
    return out
