"""Wingbeat detection: the wingbeat frequency and the half-strokes of the stroke angle.

:func:`wingbeat_frequency` finds the wingbeat in the spectrum of the stroke angles and refines
it by the timing of the stroke reversals; :func:`half_strokes` finds those reversals (the
extrema of the in-plane stroke angle between its zero crossings) and reads the stroke
amplitude ``Phi`` and bias ``phi_off`` of Eq 1-2 of Faruque et al. 2018 (Biol Cybern
112:165) per half-stroke.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.kinematics.series import _check_fs, _odd_window, _savgol_runs, _valid_mask
from oidviz.series import mask_runs

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["WingbeatFrequency", "wingbeat_frequency", "HalfStrokes", "half_strokes"]

#: Fewest (valid) frames :func:`wingbeat_frequency` estimates a frequency from.
MIN_FRAMES = 8


@dataclass(frozen=True)
class WingbeatFrequency:
    """Detected wingbeat frequency of one trial.

    Attributes
    ----------
    f : float
        Frequency, Hz (NaN when not detected).
    band : tuple of float
        Search band, Hz.
    prominence : float
        Peak power over the median power in the band (>> 1 for a clear wingbeat).
    method : str
    status : str
        "ok" or "failed".
    reason : str
    f_spectral : float
        The spectral-peak estimate before the reversal-timing refinement, Hz.
    """

    f: float
    band: tuple[float, float]
    prominence: float
    method: str
    status: str
    reason: str
    f_spectral: float = float("nan")


def wingbeat_frequency(
    x: ArrayLike,
    fs: float,
    valid: ArrayLike | None = None,
    *,
    band: tuple[float, float] = (100.0, 400.0),
    refine: bool = True,
) -> WingbeatFrequency:
    """Wingbeat frequency from the spectrum of wing-angle signal(s).

    Parameters
    ----------
    x : array_like, shape (N,) or (N, k)
        Periodic signal(s), e.g. the stroke angle of both wings (the power spectra are summed).
    fs : float
        Frame rate, Hz.
    valid : array_like of bool, shape (N,), optional
        Invalid frames are linearly interpolated over before the transform.
    band : (float, float)
        Search band, Hz (default 100-400 Hz covers *D. hydei*, ~189 Hz, and *D. melanogaster*,
        ~220-300 Hz).
    refine : bool
        Refine the spectral estimate by the timing of the stroke reversals (see Notes).

    Returns
    -------
    WingbeatFrequency
        The frequency ``f`` (Hz; NaN and ``status="failed"`` when fewer than 8 valid frames,
        the band is too narrow or the peak lies on its edge), the spectral estimate before
        refinement, the peak's prominence and a one-line ``reason``.

    Raises
    ------
    ValueError
        If ``x`` has fewer than 8 frames or more than 2 dimensions, ``fs`` is not positive,
        or ``band`` is not ``0 < lo < hi <= fs / 2``.

    Notes
    -----
    Method: remove the mean and linear trend, apply a Hann window, zero-pad to the next power
    of two (at least 4096 points), take the largest power in the band and refine it by a
    parabola through the log-power of the three bins around it. The Hann window keeps the
    leakage of the negative-frequency image and of the harmonics small, so ~5 wingbeats suffice
    for a fraction-of-a-percent estimate of a steady wingbeat.

    A transient (take-off, a wing not yet flapping) in a short record biases the spectral peak
    by several percent. The refinement therefore detects the stroke reversals of every channel
    (:func:`half_strokes` at the spectral estimate), keeps the full periods (same-kind reversal
    to same-kind reversal, since down- and upstroke durations differ) within 25% of the median
    period, and fits one common period to the reversal times of each run of consecutive good
    periods by least squares (a pooled slope). It is used when at least 3 periods qualify and it
    lies within 15% of the spectral peak.
    """
    fs = _check_fs(fs)
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < MIN_FRAMES:
        raise ValueError(f"x: expected shape (N,) or (N, k) with N >= {MIN_FRAMES}, got {x.shape}")
    n = x.shape[0]
    lo, hi = float(band[0]), float(band[1])
    if not (0 < lo < hi <= fs / 2):
        raise ValueError(f"band: expected 0 < lo < hi <= fs/2 = {fs / 2} Hz, got {band}")
    valid = _valid_mask(valid, n) & np.all(np.isfinite(x), axis=1)
    method = "hann-windowed zero-padded FFT peak, parabolic log-power refinement"
    if np.count_nonzero(valid) < MIN_FRAMES:
        return WingbeatFrequency(
            np.nan,
            (lo, hi),
            np.nan,
            method,
            "failed",
            f"fewer than 8 valid frames ({int(np.count_nonzero(valid))})",
        )
    if np.all(valid):
        xs = x.copy()
    else:
        idx = np.arange(n)
        xs = np.column_stack([np.interp(idx, idx[valid], x[valid, j]) for j in range(x.shape[1])])
    # remove mean and linear trend (closed-form least squares), then taper
    tt = np.linspace(-1.0, 1.0, n)
    xs -= xs.mean(axis=0)
    xs -= np.outer(tt, (tt @ xs) / (tt @ tt))
    xs *= np.hanning(n)[:, None]
    # zero padding to a power of two, at least 4096 bins (short records); the log-parabola
    # through the Hann-windowed peak does the rest
    nfft = max(4096, int(2 ** np.ceil(np.log2(n))))
    spec = np.fft.rfft(xs, nfft, axis=0)
    power = np.sum(spec.real**2 + spec.imag**2, axis=1)
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs)
    inband = np.flatnonzero((freqs >= lo) & (freqs <= hi))
    if inband.size < 3:
        return WingbeatFrequency(
            np.nan, (lo, hi), np.nan, method, "failed", "band narrower than three frequency bins"
        )
    k = int(inband[np.argmax(power[inband])])
    prom = float(power[k] / max(np.median(power[inband]), 1e-300))
    f = freqs[k]
    if 0 < k < power.size - 1 and power[k - 1] > 0 and power[k + 1] > 0:
        l0, l1, l2 = np.log(power[k - 1 : k + 2])
        den = l0 - 2 * l1 + l2
        if den < 0:
            f = freqs[k] + 0.5 * (l0 - l2) / den * (freqs[1] - freqs[0])
    if k in (inband[0], inband[-1]):
        return WingbeatFrequency(
            float(f),
            (lo, hi),
            prom,
            method,
            "failed",
            f"the spectral peak is at the band edge ({f:.1f} Hz): widen band",
        )
    f_spec = float(f)
    reason = f"spectral peak at {f_spec:.2f} Hz, {prom:.0f}x the median in-band power"
    if refine:
        sig = np.where(valid[:, None], x, np.nan)
        f_ref, n_used = _frequency_from_extrema(
            [half_strokes(sig[:, j], fs, f_spec) for j in range(sig.shape[1])]
        )
        if np.isfinite(f_ref) and abs(f_ref / f_spec - 1) < 0.15:
            method += "; refined by the timing of the stroke reversals"
            reason += f"; refined to {f_ref:.2f} Hz from {n_used} reversal-to-reversal periods"
            f = f_ref
        else:
            reason += "; reversal-timing refinement not used (too few regular reversals)"
    return WingbeatFrequency(float(f), (lo, hi), prom, method, "ok", reason, f_spec)


# --------------------------------------------------------------------------------------------
# Half-strokes: amplitude and bias from the peaks and zero crossings of gamma
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HalfStrokes:
    """Stroke extrema and per-half-stroke amplitude/bias of one wing.

    Attributes
    ----------
    t_peak : ndarray, shape (M,)
        Times of the detected extrema (sub-frame, parabolic), s.
    peak : ndarray, shape (M,)
        Stroke at the extrema, rad.
    kind : ndarray of int, shape (M,)
        +1 for a maximum (front reversal for a forward-positive stroke), -1 for a minimum.
    t_mid : ndarray, shape (M-1,)
        Half-stroke mid times ``(t_k + t_k+1) / 2`` (~ the zero crossing), s.
    Phi : ndarray, shape (M-1,)
        Half-stroke amplitude ``|peak_k - peak_k+1| / 2``, rad (Eq 1/2: Phi cos(2 pi f t)).
    phi_off : ndarray, shape (M-1,)
        Half-stroke bias ``(peak_k + peak_k+1) / 2``, rad.
    ok : ndarray of bool, shape (M-1,)
        Half-stroke between adjacent, complete, opposite extrema no more than 0.75 wingbeat
        apart (False across gaps and missed reversals).
    Phi_t, phi_off_t : ndarray, shape (N,)
        Linearly interpolated to every frame between the first and the last good half-stroke
        mid time; NaN outside that span and across missing half-strokes.
    """

    t_peak: np.ndarray = field(repr=False)
    peak: np.ndarray = field(repr=False)
    kind: np.ndarray = field(repr=False)
    t_mid: np.ndarray = field(repr=False)
    Phi: np.ndarray = field(repr=False)
    phi_off: np.ndarray = field(repr=False)
    ok: np.ndarray = field(repr=False)
    Phi_t: np.ndarray = field(repr=False)
    phi_off_t: np.ndarray = field(repr=False)


def half_strokes(
    gamma: ArrayLike,
    fs: float,
    f_wingbeat: float,
    *,
    smooth_periods: float = 0.25,
    hysteresis: float = 0.3,
) -> HalfStrokes:
    """Stroke amplitude and bias per half-stroke from the extrema of the in-plane angle.

    Parameters
    ----------
    gamma : array_like, shape (N,)
        In-plane stroke angle, rad; NaN where missing (lobes touching NaN are discarded).
    fs, f_wingbeat : float
        Frame rate and wingbeat frequency, Hz.
    smooth_periods : float
        Savitzky-Golay (order 4) smoothing window before peak picking, in wingbeat periods
        (default 1/4: reduces the upward bias of the maximum of noisy samples; the order-4 fit
        is unbiased to ~1e-4 of the amplitude for a sinusoid over that window).
    hysteresis : float
        Zero crossings of ``gamma`` minus its one-wingbeat moving average are detected with a
        Schmitt trigger at +-``hysteresis`` times the signal's amplitude (sqrt(2) x RMS), so
        tracking noise near a crossing cannot split a half-stroke.

    Returns
    -------
    HalfStrokes
        The M detected reversals (times in s, stroke in rad, kind +1/-1) and the M-1
        half-strokes between them (mid time, amplitude ``Phi`` and bias ``phi_off`` in rad,
        ``ok`` flag), plus ``Phi`` and ``phi_off`` interpolated to all N frames. Empty
        arrays (and all-NaN per-frame series) when fewer than two reversals are found.

    Raises
    ------
    ValueError
        If ``gamma`` is not one-dimensional or ``fs`` is not positive.

    References
    ----------
    Faruque et al. 2018, Eq 1-2 and Sect 4.2 ("peak and zero-crossing detection ... linearly
    interpolated to the sample frequency").
    """
    from oidviz.filters import moving_average

    fs = _check_fs(fs)
    g = np.asarray(gamma, dtype=float)
    if g.ndim != 1:
        raise ValueError(f"gamma: expected shape (N,), got {g.shape}")
    n = g.size
    period = fs / f_wingbeat
    fin = np.isfinite(g)
    win = _odd_window(smooth_periods * period, 1)
    gs = _savgol_runs(g, fin, win, 4, 0, 1.0) if win >= 7 else g.copy()
    gs = np.where(np.isfinite(gs), gs, np.where(fin, g, np.nan))
    centre = moving_average(gs, fs, 1.0 / f_wingbeat, edges="shrink")
    o = gs - centre
    of = np.isfinite(o)
    empty = np.zeros(0)
    t = np.arange(n) / fs
    if np.count_nonzero(of) < 3:
        nan = np.full(n, np.nan)
        return HalfStrokes(
            empty,
            empty,
            empty.astype(int),
            empty,
            empty,
            empty,
            empty.astype(bool),
            nan,
            nan.copy(),
        )
    h = hysteresis * np.sqrt(2.0) * np.sqrt(np.mean(o[of] ** 2))
    # Schmitt trigger, vectorised: +1 above h, -1 below -h, 2 on NaN, forward-filled
    s = np.zeros(n, dtype=np.int8)
    s[o > h] = 1
    s[o < -h] = -1
    s[~of] = 2
    last = np.maximum.accumulate(np.where(s != 0, np.arange(n), -1))
    state = np.where(last >= 0, s[np.maximum(last, 0)], 0)
    starts = np.flatnonzero(np.diff(np.r_[99, state]) != 0)
    stops = np.r_[starts[1:], n]
    lobe_state = state[starts]
    # a lobe is complete when both neighbours are lobes of the opposite sign
    prev_s = np.r_[0, lobe_state[:-1]]
    next_s = np.r_[lobe_state[1:], 0]
    is_lobe = np.isin(lobe_state, (-1, 1))
    complete = is_lobe & (prev_s == -lobe_state) & (next_s == -lobe_state)
    # per-lobe argmax of sign * gs
    v = np.where(of, gs, 0.0) * np.repeat(lobe_state.astype(float), stops - starts)
    v = np.where(np.repeat(is_lobe, stops - starts), v, -np.inf)
    mx = np.maximum.reduceat(v, starts)
    lobe_id = np.repeat(np.arange(starts.size), stops - starts)
    hits = np.flatnonzero(v == mx[lobe_id])
    _, first = np.unique(lobe_id[hits], return_index=True)
    kidx = np.full(starts.size, -1)
    kidx[np.unique(lobe_id[hits])] = hits[first]
    sel = complete & (kidx >= 0)
    k = kidx[sel]
    kind = lobe_state[sel].astype(int)
    y0 = gs[np.maximum(k - 1, 0)]
    y1 = gs[k]
    y2 = gs[np.minimum(k + 1, n - 1)]
    den = y0 - 2 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(
            (k > 0) & (k < n - 1) & np.isfinite(den) & (den != 0), 0.5 * (y0 - y2) / den, 0.0
        )
    d = np.clip(np.nan_to_num(d), -0.5, 0.5)
    peak = y1 - 0.25 * (y0 - y2) * d
    peak = np.where(np.isfinite(peak), peak, y1)
    t_peak = (k + d) / fs
    lobe_index = np.flatnonzero(sel)
    if t_peak.size < 2:
        nan = np.full(n, np.nan)
        return HalfStrokes(
            t_peak, peak, kind, empty, empty, empty, empty.astype(bool), nan, nan.copy()
        )
    t_mid = 0.5 * (t_peak[1:] + t_peak[:-1])
    Phi = 0.5 * np.abs(peak[:-1] - peak[1:])
    phi_off = 0.5 * (peak[:-1] + peak[1:])
    ok = (
        (np.diff(lobe_index) == 1)
        & (kind[1:] == -kind[:-1])
        & (np.diff(t_peak) <= 0.75 / f_wingbeat)
    )
    Phi_t = np.full(n, np.nan)
    off_t = np.full(n, np.nan)
    if np.count_nonzero(ok) >= 1:
        tm = t_mid[ok]
        inside = (t >= tm[0]) & (t <= tm[-1])
        Phi_t[inside] = np.interp(t[inside], tm, Phi[ok])
        off_t[inside] = np.interp(t[inside], tm, phi_off[ok])
        # across a missing half-stroke (gap between good mid times > 0.75 wingbeat): undefined
        big = np.flatnonzero(np.diff(tm) > 0.75 / f_wingbeat)
        for j in big:
            cut = (t > tm[j]) & (t < tm[j + 1])
            Phi_t[cut] = np.nan
            off_t[cut] = np.nan
    return HalfStrokes(t_peak, peak, kind, t_mid, Phi, phi_off, ok, Phi_t, off_t)


def _frequency_from_extrema(strokes: list[HalfStrokes]) -> tuple[float, int]:
    """Common wingbeat frequency from the reversal times of several signals' half-strokes.

    Full periods only (front-to-front and back-to-back reversals), because the downstroke and
    the upstroke need not last equally long. Returns (f, number of periods used)."""
    sxx = sxy = 0.0
    n_used = 0
    for hs in strokes:
        m = hs.t_peak.size
        if m < 3:
            continue
        # period i spans reversals i and i+2 (same kind) with both half-strokes good
        per_ok = hs.ok[:-1] & hs.ok[1:]
        dt = hs.t_peak[2:] - hs.t_peak[:-2]
        if np.count_nonzero(per_ok) == 0:
            continue
        med = np.median(dt[per_ok])
        per_ok &= np.abs(dt - med) <= 0.25 * med
        for parity in (0, 1):
            ok_p = per_ok[parity::2]
            t_p = hs.t_peak[parity::2]
            starts, stops = mask_runs(ok_p)
            if starts.size == 0:
                continue
            # run r covers reversals starts[r] .. stops[r] (L = stops - starts periods);
            # pooled least-squares slope of t against the reversal count, in closed form
            L = (stops - starts).astype(float)
            npts = L + 1
            ct = np.r_[0.0, np.cumsum(t_p)]
            ckt = np.r_[0.0, np.cumsum(np.arange(t_p.size) * t_p)]
            sum_t = ct[stops + 1] - ct[starts]
            sum_kt = (ckt[stops + 1] - ckt[starts]) - starts * sum_t  # k counted from 0 per run
            kbar = L / 2
            sxy += float(np.sum(sum_kt - kbar * sum_t))
            sxx += float(np.sum(npts * (npts * npts - 1) / 12))
            n_used += int(L.sum())
    if n_used < 3 or sxx <= 0:
        return float("nan"), n_used
    return sxx / sxy, n_used
