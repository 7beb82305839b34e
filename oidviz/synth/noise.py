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
    """``0.5 (1 - cos(2 pi (t - t0) / T))`` on ``[t0, t0 + T]`` (T = duration), else 0; peak 1."""
    s = (np.asarray(t, float) - t0) / duration
    out = 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
    out[(s < 0) | (s > 1)] = 0.0
    return out
