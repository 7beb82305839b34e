"""Pre-identification filters: the matched (wingbeat) filter and a zero-phase Butterworth.

The paper removes the wingbeat-frequency oscillation from the inputs and the outputs before
identification with a "matched filter, consisting of a moving average with window size
corresponding to the detected wingbeat frequency" (Sect 5.2.2). :func:`matched_filter`
implements it as a centred moving average over exactly one wingbeat period ``T = 1/f``, also
when ``T`` is not a whole number of frames: the samples are joined linearly and the average is
the exact integral of that piecewise-linear signal over ``[t - T/2, t + T/2]`` divided by ``T``.
Its frequency response is ``sinc(f' T)``, with zeros at the wingbeat frequency and all its
harmonics (a whole-frame window would leave a residue of order ``frac(fs T) / (fs T)``).

:func:`butterworth_filter` is the alternative: a low-pass Butterworth run forwards and
backwards (:func:`scipy.signal.sosfiltfilt`), so it has no phase lag and a squared magnitude
response.

The same :class:`FilterSpec` must be applied to the inputs and to the outputs
(:func:`apply_filter`, :func:`filter_inputs_outputs`), otherwise their relative timing differs
and the identified gains are biased. Every :class:`FilterResult` carries its spec, which
serialises to a plain dict (``spec.to_dict()``, ``FilterSpec.from_dict``).

NaN handling: a sample that is NaN makes every output whose window touches it NaN (the
moving average); the Butterworth filter runs separately over each contiguous finite run and
returns NaN on runs too short for its edge padding. Units: SI (s, Hz); the signals keep theirs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from oidviz.conventions import FILTER_KINDS
from oidviz.series import mask_runs

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "FilterSpec",
    "FilterResult",
    "interval_integral",
    "centred_window_integral",
    "centred_window_integral_rows",
    "moving_average",
    "matched_filter",
    "butterworth_filter",
    "apply_filter",
    "filter_inputs_outputs",
]

EdgeMode = Literal["nan", "shrink"]


@dataclass(frozen=True)
class FilterSpec:
    """What filter was applied, with all its parameters (serialisable).

    Attributes
    ----------
    kind : {"matched", "butterworth", "none"}
    fs : float
        Frame rate, Hz.
    f_wingbeat : float or None
        Wingbeat frequency the matched filter is matched to, Hz (``period_s = periods / f``).
    periods : float
        Window length of the matched filter in wingbeat periods (1 in the paper).
    edges : {"nan", "shrink"}
        Matched filter near the ends / gaps: "nan" leaves incomplete windows undefined, "shrink"
        averages over the part of the window that lies inside the data.
    cutoff_hz : float or None
        Butterworth -3 dB frequency of one pass (the forward-backward response is -6 dB there).
    order : int or None
        Butterworth order of one pass.
    """

    kind: str
    fs: float
    f_wingbeat: float | None = None
    periods: float = 1.0
    edges: str = "nan"
    cutoff_hz: float | None = None
    order: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in FILTER_KINDS:
            raise ValueError(f"FilterSpec.kind: expected one of {FILTER_KINDS}, got {self.kind!r}")
        if not (math.isfinite(self.fs) and self.fs > 0):
            raise ValueError(f"FilterSpec.fs: expected a positive frame rate in Hz, got {self.fs}")
        if self.kind == "matched":
            if self.f_wingbeat is None or not (self.f_wingbeat > 0):
                raise ValueError(
                    f"FilterSpec.f_wingbeat: matched filter needs f > 0 Hz, got {self.f_wingbeat}"
                )
            if not (self.periods > 0):
                raise ValueError(f"FilterSpec.periods: expected > 0, got {self.periods}")
            if self.edges not in ("nan", "shrink"):
                raise ValueError(
                    f"FilterSpec.edges: expected 'nan' or 'shrink', got {self.edges!r}"
                )
        if self.kind == "butterworth":
            if self.cutoff_hz is None or not (0 < self.cutoff_hz < self.fs / 2):
                raise ValueError(
                    f"FilterSpec.cutoff_hz: expected 0 < cutoff < fs/2 = {self.fs / 2} Hz, "
                    f"got {self.cutoff_hz}"
                )
            if self.order is None or int(self.order) != self.order or self.order < 1:
                raise ValueError(f"FilterSpec.order: expected a positive integer, got {self.order}")

    @classmethod
    def matched(
        cls, fs: float, f_wingbeat: float, periods: float = 1.0, edges: EdgeMode = "nan"
    ) -> FilterSpec:
        """Matched filter spec: moving average over ``periods`` wingbeat periods (Sect 5.2.2).

        Parameters
        ----------
        fs : float
            Frame rate, Hz.
        f_wingbeat : float
            Wingbeat frequency, Hz (> 0); the window is ``periods / f_wingbeat`` s.
        periods : float
            Window length in wingbeat periods (> 0; 1 in the paper).
        edges : {"nan", "shrink"}
            Incomplete windows near the ends and gaps: undefined (NaN), or averaged over
            the part inside the data.

        Returns
        -------
        FilterSpec
            A validated spec of kind ``"matched"``.
        """
        return cls(
            "matched", float(fs), f_wingbeat=float(f_wingbeat), periods=float(periods), edges=edges
        )

    @classmethod
    def butterworth(cls, fs: float, cutoff_hz: float, order: int = 4) -> FilterSpec:
        """Zero-phase Butterworth low-pass spec.

        Parameters
        ----------
        fs : float
            Frame rate, Hz.
        cutoff_hz : float
            -3 dB frequency of one pass, Hz, with ``0 < cutoff_hz < fs / 2``.
        order : int
            Order of one pass (≥ 1); run forwards and backwards, the magnitude response
            is its square.

        Returns
        -------
        FilterSpec
            A validated spec of kind ``"butterworth"``.
        """
        return cls("butterworth", float(fs), cutoff_hz=float(cutoff_hz), order=int(order))

    @classmethod
    def none(cls, fs: float) -> FilterSpec:
        """No filtering (the identity), recorded like the others.

        Parameters
        ----------
        fs : float
            Frame rate of the signals, Hz.

        Returns
        -------
        FilterSpec
            A spec of kind ``"none"``.
        """
        return cls("none", float(fs))

    @property
    def period_s(self) -> float | None:
        """Matched-filter window length, s."""
        return None if self.f_wingbeat is None else self.periods / self.f_wingbeat

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON/TOML-ready; ``None`` fields omitted).

        Returns
        -------
        dict
            ``kind`` and ``fs``; for a matched filter also ``f_wingbeat``, ``periods``,
            ``edges`` and the derived window ``period_s`` (s); for a Butterworth
            ``cutoff_hz``, ``order`` and ``zero_phase=True``.
        """
        d: dict[str, Any] = {"kind": self.kind, "fs": self.fs}
        if self.kind == "matched":
            d.update(
                f_wingbeat=self.f_wingbeat,
                periods=self.periods,
                edges=self.edges,
                period_s=self.period_s,
            )
        elif self.kind == "butterworth":
            d.update(cutoff_hz=self.cutoff_hz, order=self.order, zero_phase=True)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FilterSpec:
        """Inverse of :meth:`to_dict` (derived keys such as ``period_s`` are ignored).

        Parameters
        ----------
        d : dict
            A mapping with at least ``kind`` and ``fs``; the keys ``f_wingbeat``,
            ``periods``, ``edges``, ``cutoff_hz`` and ``order`` are used when present and
            any other key is ignored.

        Returns
        -------
        FilterSpec
            The validated spec.

        Raises
        ------
        ValueError
            ``kind`` or ``fs`` missing, or a parameter out of range.
        """
        known = {"kind", "fs", "f_wingbeat", "periods", "edges", "cutoff_hz", "order"}
        if "kind" not in d or "fs" not in d:
            raise ValueError("FilterSpec.from_dict: fields 'kind' and 'fs' are required")
        return cls(**{k: v for k, v in d.items() if k in known})


@dataclass(frozen=True, kw_only=True)
class FilterResult:
    """A filtered signal and how it was obtained.

    Attributes
    ----------
    y : ndarray, shape (N,) or (N, k)
        Filtered signal, same units as the input; NaN where undefined.
    spec : FilterSpec
    defined : ndarray of bool, shape (N,)
        Frames where every channel of ``y`` is finite.
    status : str
        "ok", or "empty" when no output frame is defined.
    reason : str
    """

    y: np.ndarray = field(repr=False)
    spec: FilterSpec
    defined: np.ndarray = field(repr=False)
    status: str
    reason: str

    def to_dict(self) -> dict[str, Any]:
        """Spec and summary (not the samples).

        Returns
        -------
        dict
            ``spec`` (:meth:`FilterSpec.to_dict`), ``n_frames``, ``n_defined`` (frames
            where every channel is finite), ``status`` and ``reason``.
        """
        return {
            "spec": self.spec.to_dict(),
            "n_frames": int(self.defined.size),
            "n_defined": int(np.count_nonzero(self.defined)),
            "status": self.status,
            "reason": self.reason,
        }


def _as_signal(x, name: str = "x") -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[0] == 0:
        raise ValueError(f"{name}: expected shape (N,) or (N, k) with N > 0, got {arr.shape}")
    return arr


def interval_integral(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact integral of the piecewise-linear interpolant of ``x`` over ``[lo, hi]``.

    Positions are in samples (sample ``k`` at position ``k``), clipped to ``[0, N-1]``.

    Parameters
    ----------
    x : ndarray, shape (N,) or (N, k)
        Finite samples.
    lo, hi : ndarray, shape (M,)
        Interval ends in (fractional) samples.

    Returns
    -------
    ndarray, shape (M,) or (M, k)
        Integral in sample units (divide by the interval length for a mean).
    """
    n = x.shape[0]
    xs = x.reshape(n, -1)
    # F(k) = integral from 0 to k (trapezoids), F(k+f) = F(k) + x_k f + (x_{k+1}-x_k) f^2/2
    cum = np.zeros((n, xs.shape[1]))
    if n > 1:
        np.cumsum(0.5 * (xs[1:] + xs[:-1]), axis=0, out=cum[1:])

    def prim(s):
        s = np.clip(s, 0.0, n - 1.0)
        k = np.minimum(np.floor(s).astype(np.intp), max(n - 2, 0))
        f = (s - k)[:, None]
        x0 = xs[k]
        x1 = xs[np.minimum(k + 1, n - 1)]
        return cum[k] + x0 * f + (x1 - x0) * (0.5 * f * f)

    out = prim(np.asarray(hi, dtype=float)) - prim(np.asarray(lo, dtype=float))
    return out.reshape((out.shape[0],) + x.shape[1:])


def centred_window_integral(x: np.ndarray, half: float) -> np.ndarray:
    """Integral of the piecewise-linear interpolant of ``x`` over ``[i - half, i + half]``
    (clipped to the data) for every sample ``i``; same result as :func:`interval_integral`.

    Interior windows share one fractional offset, so they are evaluated with shifted slices
    (no gathers); only the few clipped windows at each end use the general formula.

    Parameters
    ----------
    x : ndarray, shape (N,) or (N, k)
        Finite samples.
    half : float
        Half-width in samples (>= 0).

    Returns
    -------
    ndarray, shape like ``x``
        The integral of each window in sample units (divide by the clipped window length
        for a mean).
    """
    n = x.shape[0]
    rows = np.ascontiguousarray(np.reshape(x, (n, -1)).T)
    return centred_window_integral_rows(rows, half).T.reshape(x.shape)


def centred_window_integral_rows(rows: np.ndarray, half: float) -> np.ndarray:
    """:func:`centred_window_integral` for channel-major data ``rows`` of shape (k, N).

    Channel-major, C-contiguous input keeps every pass over the data sequential in memory
    (about twice as fast as (N, k) for the cumulative sum).

    Parameters
    ----------
    rows : ndarray, shape (k, N)
        Finite samples, one channel per row (C-contiguous for speed).
    half : float
        Half-width of the window in samples (≥ 0; fractional allowed).

    Returns
    -------
    ndarray, shape (k, N)
        For each channel and sample ``i``, the integral in sample units of the linearly
        joined samples over ``[i - half, i + half]`` clipped to ``[0, N - 1]``.
    """
    k, n = rows.shape
    m = int(np.ceil(half))
    if n < 2 * m + 4 or half <= 0:
        pos = np.arange(n, dtype=float)
        return interval_integral(rows.T, pos - half, pos + half).T
    # trapezoid primitive at the samples: F(j) = C(j) + (x_j - x_0) / 2, C(j) = sum_{i<j} x_i
    cum = np.empty((k, n))
    cum[:, 0] = 0.0
    np.cumsum(rows[:, :-1], axis=1, out=cum[:, 1:])
    cum += 0.5 * (rows - rows[:, :1])
    # interior i in [m, n-m): hi = (i + m - 1) + fh, fh = half - m + 1 in (0, 1];
    # lo = (i - m) + fl, fl = m - half in [0, 1).  F(j + f) = F(j) + x_j f + (x_j+1 - x_j) f^2/2
    fh = half - (m - 1)
    fl = m - half
    i0, i1 = m, n - m
    jh, jl = i0 + m - 1, i0 - m
    L = i1 - i0
    out = np.empty((k, n))
    o = out[:, i0:i1]
    np.subtract(cum[:, jh : jh + L], cum[:, jl : jl + L], out=o)
    o += (fh - 0.5 * fh * fh) * rows[:, jh : jh + L]
    o += (0.5 * fh * fh) * rows[:, jh + 1 : jh + 1 + L]
    o -= (fl - 0.5 * fl * fl) * rows[:, jl : jl + L]
    o -= (0.5 * fl * fl) * rows[:, jl + 1 : jl + 1 + L]
    # clipped windows at the ends: only the samples they can reach enter the primitive
    span = min(n, i0 + m + 2)
    head = np.arange(i0, dtype=float)
    out[:, :i0] = interval_integral(rows[:, :span].T, head - half, head + half).T
    tail0 = max(0, i1 - m - 2)
    tail = np.arange(i1, n, dtype=float) - tail0
    out[:, i1:] = interval_integral(rows[:, tail0:].T, tail - half, tail + half).T
    return out


def moving_average(x: ArrayLike, fs: float, window_s: float, edges: EdgeMode = "nan") -> np.ndarray:
    """Centred moving average over ``window_s`` seconds of the linearly joined samples.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, k)
        Signal(s) sampled at ``fs``, one channel per column; NaN marks missing samples.
    fs : float
        Frame rate, Hz.
    window_s : float
        Window length, s (any positive value; need not be whole frames).
    edges : {"nan", "shrink"}
        "nan": frames whose window reaches past the data or touches a NaN sample are NaN;
        "shrink": near the ends the average is over the part of the window inside the data
        (NaN samples still make the output NaN).

    Returns
    -------
    ndarray, same shape as ``x``
        The average in the units of ``x``; NaN where the window is incomplete
        (``edges="nan"``) or touches a NaN sample.
    """
    x = _as_signal(x)
    if not (fs > 0 and window_s > 0):
        raise ValueError(f"fs/window_s: expected positive values, got fs={fs}, window_s={window_s}")
    if edges not in ("nan", "shrink"):
        raise ValueError(f"edges: expected 'nan' or 'shrink', got {edges!r}")
    n = x.shape[0]
    half = 0.5 * window_s * fs
    pos = np.arange(n, dtype=float)
    lo, hi = pos - half, pos + half
    lo_c, hi_c = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    bad = ~np.isfinite(x)
    x0 = np.where(bad, 0.0, x)
    integ = centred_window_integral(x0, half)
    length = hi_c - lo_c
    shape = (n,) + (1,) * (x.ndim - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        y = integ / length.reshape(shape)
    if n == 1:
        y = x.copy()
    # any NaN sample whose linear pieces overlap the window poisons the output
    bad_any = bad.reshape(n, -1)
    cbad = np.concatenate([np.zeros((1, bad_any.shape[1])), np.cumsum(bad_any, axis=0)])
    i0 = np.clip(np.floor(lo_c).astype(np.intp), 0, n - 1)
    i1 = np.clip(np.ceil(hi_c).astype(np.intp), 0, n - 1)
    touched = (cbad[i1 + 1] - cbad[i0]) > 0
    y = np.where(touched.reshape(y.shape) if x.ndim == 1 else touched, np.nan, y)
    if edges == "nan":
        incomplete = (lo < -1e-9) | (hi > n - 1 + 1e-9)
        y[incomplete] = np.nan
    return y


def _result(y: np.ndarray, spec: FilterSpec, note: str) -> FilterResult:
    defined = np.isfinite(y) if y.ndim == 1 else np.all(np.isfinite(y), axis=1)
    nd = int(np.count_nonzero(defined))
    if nd == 0:
        return FilterResult(
            y=y,
            spec=spec,
            defined=defined,
            status="empty",
            reason=f"no output frame is defined ({note})",
        )
    return FilterResult(
        y=y,
        spec=spec,
        defined=defined,
        status="ok",
        reason=f"{nd} of {defined.size} frames defined ({note})",
    )


def matched_filter(
    x: ArrayLike, fs: float, f_wingbeat: float, *, periods: float = 1.0, edges: EdgeMode = "nan"
) -> FilterResult:
    """Matched filter of Sect 5.2.2: centred moving average over one wingbeat period.

    Parameters
    ----------
    x : array_like, shape (N,) or (N, k)
        Signal(s) sampled at ``fs``; NaN marks missing samples.
    fs : float
        Frame rate, Hz.
    f_wingbeat : float
        Detected wingbeat frequency, Hz (e.g. ``WingKinematics.f_wingbeat``).
    periods : float
        Window in wingbeat periods (1 in the paper).
    edges : {"nan", "shrink"}
        See :func:`moving_average`.

    Returns
    -------
    FilterResult
        The filtered signal (same shape and units as ``x``), its :class:`FilterSpec`
        and the frames where it is defined.

    References
    ----------
    Faruque et al. 2018, Sect 5.2.2 ("matched filtering, consisting of a moving average with
    window size corresponding to the detected wingbeat frequency").
    """
    spec = FilterSpec.matched(fs, f_wingbeat, periods=periods, edges=edges)
    return apply_filter(spec, x)


def _sos_runs(x: np.ndarray, sos: np.ndarray, padlen: int) -> np.ndarray:
    from scipy.signal import sosfiltfilt

    n = x.shape[0]
    xs = x.reshape(n, -1)
    out = np.full_like(xs, np.nan)
    ok = np.all(np.isfinite(xs), axis=1)
    for a, b in zip(*mask_runs(ok), strict=True):
        if b - a > padlen:
            out[a:b] = sosfiltfilt(sos, xs[a:b], axis=0, padlen=padlen)
    return out.reshape(x.shape)


def butterworth_filter(x: ArrayLike, fs: float, cutoff_hz: float, order: int = 4) -> FilterResult:
    """Zero-phase Butterworth low-pass (forward-backward, :func:`scipy.signal.sosfiltfilt`).

    Parameters
    ----------
    x : array_like, shape (N,) or (N, k)
        Signal(s) sampled at ``fs``, one channel per column; NaN marks missing samples.
    fs : float
        Frame rate, Hz.
    cutoff_hz : float
        -3 dB frequency of one pass, Hz (``0 < cutoff_hz < fs/2``). For a comparison with the
        matched filter a cutoff of about half the wingbeat frequency is a natural choice.
    order : int
        Order of one pass (the forward-backward magnitude is the square of it).

    Returns
    -------
    FilterResult
        Contiguous finite runs are filtered separately (odd extension of
        ``3 * (2 * len(sos) + 1)`` samples at each end); shorter runs are NaN.
    """
    spec = FilterSpec.butterworth(fs, cutoff_hz, order)
    return apply_filter(spec, x)


def apply_filter(spec: FilterSpec, x: ArrayLike) -> FilterResult:
    """Apply a :class:`FilterSpec` to signal(s) of shape (N,) or (N, k).

    Parameters
    ----------
    spec : FilterSpec
        The filter: ``"none"`` (a copy), ``"matched"`` (:func:`moving_average` over
        ``spec.period_s``) or ``"butterworth"`` (zero-phase, per finite run).
    x : array_like, shape (N,) or (N, k)
        Signal(s) sampled at ``spec.fs``; NaN marks missing samples.

    Returns
    -------
    FilterResult
        The filtered signal, same shape and units as ``x``, with ``status`` ``"empty"``
        when no frame is defined.

    Raises
    ------
    ValueError
        ``x`` not of shape (N,) or (N, k) with N > 0.
    """
    x = _as_signal(x)
    if spec.kind == "none":
        return _result(x.copy(), spec, "unfiltered")
    if spec.kind == "matched":
        y = moving_average(x, spec.fs, spec.period_s, edges=spec.edges)  # type: ignore[arg-type]
        return _result(y, spec, f"moving average over {spec.period_s * 1e3:.3f} ms")
    from scipy.signal import butter

    sos = butter(spec.order, spec.cutoff_hz, btype="low", fs=spec.fs, output="sos")
    padlen = 3 * (2 * len(sos) + 1)
    y = _sos_runs(x, sos, padlen)
    return _result(y, spec, f"zero-phase Butterworth order {spec.order} at {spec.cutoff_hz} Hz")


def filter_inputs_outputs(
    spec: FilterSpec, x: ArrayLike, u: ArrayLike
) -> tuple[FilterResult, FilterResult]:
    """Filter states/outputs ``x`` (N, n) and inputs ``u`` (N, p) identically (Sect 5.2.2).

    One filter on both keeps their relative timing, which the identified gains depend on.

    Parameters
    ----------
    spec : FilterSpec
        The filter applied to both.
    x : array_like, shape (N,) or (N, n)
        States or outputs (e.g. u, w in m/s, q in rad/s, θ in rad).
    u : array_like, shape (N,) or (N, p)
        Inputs at the same N frames (e.g. stroke angles, rad).

    Returns
    -------
    x_filtered : FilterResult
        The filtered states.
    u_filtered : FilterResult
        The filtered inputs.

    Raises
    ------
    ValueError
        ``x`` and ``u`` with different frame counts, or of a wrong shape.
    """
    x = _as_signal(x, "x")
    u = _as_signal(u, "u")
    if x.shape[0] != u.shape[0]:
        raise ValueError(
            f"x, u: expected the same number of frames, got {x.shape[0]} and {u.shape[0]}"
        )
    return apply_filter(spec, x), apply_filter(spec, u)
