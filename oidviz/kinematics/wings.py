"""Wing angles and inputs: wing kinematics of a trial and the longitudinal control inputs.

:func:`wing_kinematics` composes the other stages (Sect 4.2, Eq 1-2 and Eq 22 of Faruque et
al. 2018, Biol Cybern 112:165): the wing angles in the reference stroke plane
(:mod:`~oidviz.kinematics.conventions`), the wingbeat frequency and half-strokes
(:mod:`~oidviz.kinematics.wingbeats`), the fitted stroke plane
(:mod:`~oidviz.kinematics.stroke_plane`), and the collective inputs ``Phi``, ``beta_c``,
``phi_off`` and their perturbations from the trial means.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal

import numpy as np

from oidviz.conventions import beta_c_from_stroke_plane
from oidviz.kinematics.conventions import (
    BETA_DEFAULT,
    SPAN_SIGN,
    _as_quat,
    _span_unit,
    _wing_angles_unit,
    quat_rotate,
    stroke_plane_normal,
)
from oidviz.kinematics.series import (
    _check_fs,
    _clean_quats,
    _interp_fill,
    _valid_mask,
    fillable_gaps,
)
from oidviz.kinematics.stroke_plane import _BLOCK, _THREADED_MIN_FRAMES, fit_stroke_plane
from oidviz.kinematics.wingbeats import (
    HalfStrokes,
    WingbeatFrequency,
    _frequency_from_extrema,
    half_strokes,
    wingbeat_frequency,
)

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["WingSeries", "WingKinematics", "wing_kinematics"]


@dataclass(frozen=True)
class WingSeries:
    """Per-wing kinematics; series of shape (N,), rad, NaN where undefined.

    Attributes
    ----------
    side : str
    phi, theta, alpha : ndarray
        Stroke, deviation, rotation in the reference stroke plane ``beta_ref`` (module
        convention).
    beta : ndarray
        Fitted stroke-plane angle relative to the body axis (moving one-wingbeat window).
    roll : ndarray
        Roll of the fitted plane about its forward axis (:func:`stroke_plane_angles`; positive
        dihedral), rad. Not a model input; the "refit" in-plane angles are measured in the
        plane with this roll.
    normal : ndarray, shape (N, 3)
        Fitted stroke-plane normal, body frame.
    planarity : ndarray
        RMS out-of-plane distance of the tip path in each window (~ rad).
    gamma, xi : ndarray
        In-plane and out-of-plane stroke angle (Eq 22; the exact angles in the fitted plane
        for ``in_plane="refit"``).
    Phi, phi_off : ndarray
        Stroke amplitude and bias from the half-strokes of ``gamma``, interpolated to every frame.
    half_strokes : HalfStrokes
    """

    side: str
    phi: np.ndarray = field(repr=False)
    theta: np.ndarray = field(repr=False)
    alpha: np.ndarray = field(repr=False)
    beta: np.ndarray = field(repr=False)
    roll: np.ndarray = field(repr=False)
    normal: np.ndarray = field(repr=False)
    planarity: np.ndarray = field(repr=False)
    gamma: np.ndarray = field(repr=False)
    xi: np.ndarray = field(repr=False)
    Phi: np.ndarray = field(repr=False)
    phi_off: np.ndarray = field(repr=False)
    half_strokes: HalfStrokes = field(repr=False)


@dataclass(frozen=True)
class WingKinematics:
    """Wing kinematics of one trial and the longitudinal control inputs (Sect 4.2).

    Series have shape (N,), angles in rad, NaN where undefined.

    Attributes
    ----------
    t : ndarray
        Frame times, s.
    left, right : WingSeries
    Phi : ndarray
        Collective stroke amplitude ``(Phi_R + Phi_L) / 2``.
    beta_c : ndarray
        Collective stroke-plane angle ``(beta_R + beta_L) / 2`` (relative to the body axis),
        in the kinematics sense (nose-up positive, :mod:`~oidviz.kinematics.conventions`);
        the model input of Eq 26 has the opposite sign (:attr:`inputs`).
    phi_off : ndarray
        Collective stroke bias ``(phi_off_R + phi_off_L) / 2``.
    beta_d : ndarray
        Differential stroke-plane angle ``(beta_R - beta_L) / 2`` (lateral; not a model input).
    Phi_mean, beta_c_mean, phi_off_mean, beta_d_mean : float
        Trial means over the defined frames (the reference condition).
    dPhi, dbeta_c, dphi_off, dbeta_d : ndarray
        Perturbations from the trial means, in the kinematics sense; the model inputs are
        :attr:`inputs`.
    beta_lab_c : ndarray or None
        Collective stroke-plane pitch in the lab (body pitch + beta_c; 0 = horizontal) when
        ``q_body`` was given.
    f_wingbeat : float
        Wingbeat frequency used, Hz.
    frequency : WingbeatFrequency or None
        The detection result (None when ``f_wingbeat`` was given).
    defined : ndarray of bool
        Frames where ``Phi``, ``beta_c`` and ``phi_off`` are all finite.
    fs : float
    method : dict
        Parameters used (window, reference stroke plane, in-plane method, smoothing, gaps).
    status : str
        "ok" (every frame defined except the ends: the samples before the first and after the
        last complete half-stroke, about 1.5 wingbeats each), "partial" (also frames inside:
        long gaps, windows without a stroke plane) or "failed".
    reason : str
    """

    t: np.ndarray = field(repr=False)
    left: WingSeries = field(repr=False)
    right: WingSeries = field(repr=False)
    Phi: np.ndarray = field(repr=False)
    beta_c: np.ndarray = field(repr=False)
    phi_off: np.ndarray = field(repr=False)
    beta_d: np.ndarray = field(repr=False)
    Phi_mean: float
    beta_c_mean: float
    phi_off_mean: float
    beta_d_mean: float
    dPhi: np.ndarray = field(repr=False)
    dbeta_c: np.ndarray = field(repr=False)
    dphi_off: np.ndarray = field(repr=False)
    dbeta_d: np.ndarray = field(repr=False)
    beta_lab_c: np.ndarray | None = field(repr=False)
    f_wingbeat: float
    frequency: WingbeatFrequency | None
    defined: np.ndarray = field(repr=False)
    fs: float
    method: dict
    status: str
    reason: str

    @property
    def inputs(self) -> np.ndarray:
        """Model inputs ``[Φ, β_c, φ_off]`` of Eq 26 (order and sign), shape (N, 3), rad.

        ``[dPhi, BETA_C_SIGN * dbeta_c, dphi_off]``: the one place where measured wings become
        model inputs; :data:`oidviz.conventions.BETA_C_SIGN` says why β_c changes sign.
        """
        return np.column_stack([self.dPhi, beta_c_from_stroke_plane(self.dbeta_c), self.dphi_off])


def _angles_blocked(q: np.ndarray, side: str, beta_ref: float) -> tuple[np.ndarray, ...]:
    """:func:`_wing_angles_unit` in cache-sized blocks (same result, less memory traffic)."""
    n = q.shape[0]
    out = np.empty((3, n))
    for c0 in range(0, n, _BLOCK):
        c1 = min(n, c0 + _BLOCK)
        out[:, c0:c1] = _wing_angles_unit(q[c0:c1], side, beta_ref)
    return out[0], out[1], out[2]


def _one_wing(
    q,
    side,
    angles,
    valid,
    fill,
    fs,
    f,
    beta_ref,
    in_plane,
    periods,
    through_hinge,
    smooth_periods,
    hysteresis,
) -> WingSeries:
    all_valid = bool(np.all(valid))
    phi, theta, alpha = angles if all_valid else (a.copy() for a in angles)
    tip = _span_unit(q, side)
    fit = fit_stroke_plane(
        tip,
        fs,
        f,
        valid,
        periods=periods,
        n_ref=stroke_plane_normal(beta_ref),
        through_hinge=through_hinge,
    )
    beta = fit.beta
    roll = -SPAN_SIGN[side] * np.arcsin(np.clip(fit.normal[:, 1], -1.0, 1.0))
    if in_plane == "eq22":
        delta = beta - beta_ref
        cd, sd = np.cos(delta), np.sin(delta)
        gamma = cd * phi + sd * theta
        xi = -sd * phi + cd * theta
    else:  # "refit": decompose again in the fitted stroke plane, its pitch and roll (exact)
        ok = np.isfinite(beta)
        gamma, xi, _ = _wing_angles_unit(
            q, side, np.where(ok, beta, beta_ref), np.where(ok, roll, 0.0)
        )
        gamma = np.where(ok, gamma, np.nan)
        xi = np.where(ok, xi, np.nan)
    if not all_valid:
        nan = ~valid
        for a in (phi, theta, alpha, gamma, xi):
            a[nan] = np.nan
    if np.any(fill):
        gamma_f = _interp_fill(gamma, valid & np.isfinite(gamma), fill & np.isfinite(beta))
    else:
        gamma_f = gamma
    hs = half_strokes(gamma_f, fs, f, smooth_periods=smooth_periods, hysteresis=hysteresis)
    return WingSeries(
        side,
        phi,
        theta,
        alpha,
        beta,
        np.where(np.isfinite(beta), roll, np.nan),
        fit.normal,
        fit.planarity,
        gamma,
        xi,
        hs.Phi_t,
        hs.phi_off_t,
        hs,
    )


def wing_kinematics(
    fs: float,
    q_body: ArrayLike | None,
    q_left: ArrayLike,
    q_right: ArrayLike,
    valid: ArrayLike | None = None,
    *,
    f_wingbeat: float | None = None,
    band: tuple[float, float] = (100.0, 400.0),
    beta_ref: float = BETA_DEFAULT,
    in_plane: Literal["refit", "eq22"] = "refit",
    window_periods: float = 1.0,
    through_hinge: bool = True,
    smooth_periods: float = 0.25,
    hysteresis: float = 0.3,
    max_gap_s: float = 0.002,
) -> WingKinematics:
    """Wing kinematics and the collective control inputs Phi, beta_c, phi_off of one trial.

    Parameters
    ----------
    fs : float
        Frame rate, Hz.
    q_body : array_like, shape (N, 4) or None
        Body -> lab quaternions (scalar-first); only used for :attr:`WingKinematics.beta_lab_c`.
    q_left, q_right : array_like, shape (N, 4)
        Wing -> body quaternions, scalar-first (module convention).
    valid : array_like of bool, shape (N,), optional
        Frames where both wings are tracked.
    f_wingbeat : float, optional
        Wingbeat frequency, Hz; detected from both stroke angles when None
        (:func:`wingbeat_frequency` in ``band``).
    band : (float, float)
        Search band of the wingbeat-frequency detection, Hz (default 100-400 Hz); used only
        when ``f_wingbeat`` is None.
    beta_ref : float
        Reference stroke plane (relative to the body) in which phi, theta, alpha are measured,
        rad; default -47.5 deg.
    in_plane : {"refit", "eq22"}
        "refit" (default): the angles recomputed in the fitted plane, with its pitch ``beta``
        and roll (exact: the in- and out-of-plane motion that Sect 4.2 asks Eq 22 for).
        "eq22" (the paper's printed formula): ``gamma = cos(d) phi + sin(d) theta``,
        ``xi = -sin(d) phi + cos(d) theta`` with ``d = beta - beta_ref``, i.e. the (phi, theta)
        pair rotated by ``-d`` as if the angles were Cartesian coordinates (the paper's printed
        matrix is this with its beta sign reversed). That is the small-angle form of the
        rotation: exact for ``d = 0``, but tilting the plane about the lateral axis moves the
        stroke angle by about ``d tan(theta) cos(phi)`` and the deviation by ``-d sin(phi)``,
        not ``d theta`` and ``-d phi``; at the stroke reversals (``|phi|`` 50-80 deg), where the
        amplitude is read, the difference is first order, so the measured Phi changes with the
        stroke plane (-0.08 to -0.14 rad of Phi per rad of beta for the *D. hydei* wingbeat),
        and the fitted plane's roll is ignored.
    window_periods : float
        Stroke-plane fit window in wingbeats (1: "a single wingstroke").
    through_hinge : bool
        Fit planes through the hinge (default; see :func:`fit_stroke_plane`).
    smooth_periods, hysteresis : float
        Peak detection parameters (:func:`half_strokes`).
    max_gap_s : float
        Gaps up to this length are bridged (linear interpolation of gamma) for peak detection.

    Returns
    -------
    WingKinematics
        Per-wing series (wing angles, fitted stroke plane, in-plane angles, half-strokes),
        the collective ``Phi``, ``beta_c``, ``phi_off`` (rad, kinematics sign convention),
        their trial means and perturbations, the wingbeat frequency used, and ``status`` /
        ``reason``; the Eq 26 model inputs are :attr:`WingKinematics.inputs`. A failed
        frequency detection gives ``status="failed"`` and all-NaN series.

    Raises
    ------
    ValueError
        If ``q_left`` and ``q_right`` are not two ``(N, 4)`` arrays of equal shape,
        ``q_body`` is given and not ``(N, 4)``, a frame marked valid has a zero or
        non-finite quaternion, ``fs`` or ``f_wingbeat`` is not positive, or ``in_plane`` is
        not "refit" or "eq22".

    Notes
    -----
    Everything is vectorised over frames (the moving plane fit uses cumulative sums), so the
    cost is O(N): see ``benchmarks/bench_wing_kinematics.py``.

    References
    ----------
    Faruque et al. 2018, Eq 1-2, Eq 22 and Sect 4.2.
    """
    fs = _check_fs(fs)
    ql = _as_quat(q_left, "q_left")
    qr = _as_quat(q_right, "q_right")
    if ql.ndim != 2 or qr.shape != ql.shape:
        raise ValueError(
            f"q_left, q_right: expected two (N, 4) arrays of equal shape, got {ql.shape} and "
            f"{qr.shape}"
        )
    n = ql.shape[0]
    valid = _valid_mask(valid, n)
    if in_plane not in ("refit", "eq22"):
        raise ValueError(f"in_plane: expected 'refit' or 'eq22', got {in_plane!r}")
    ql = _clean_quats(ql, valid, "q_left")
    qr = _clean_quats(qr, valid, "q_right")
    max_gap = int(np.floor(max_gap_s * fs + 1e-9))
    fill = fillable_gaps(valid, max_gap)

    ang_l = _angles_blocked(ql, "left", beta_ref)
    ang_r = _angles_blocked(qr, "right", beta_ref)
    freq = None
    if f_wingbeat is None:
        # spectral estimate of the summed strokes (the wings beat together; one FFT); the
        # reversal-timing refinement reuses the half-strokes of gamma computed below
        freq = wingbeat_frequency(ang_l[0] + ang_r[0], fs, valid, band=band, refine=False)
        if freq.status != "ok":
            return _failed_wings(n, fs, freq, f"wingbeat frequency not detected: {freq.reason}")
        f = freq.f
    else:
        f = float(f_wingbeat)
        if not (f > 0):
            raise ValueError(f"f_wingbeat: expected a positive frequency in Hz, got {f_wingbeat}")

    def both(f_used):
        args = (
            valid,
            fill,
            fs,
            f_used,
            beta_ref,
            in_plane,
            window_periods,
            through_hinge,
            smooth_periods,
            hysteresis,
        )
        if n < _THREADED_MIN_FRAMES:
            return _one_wing(ql, "left", ang_l, *args), _one_wing(qr, "right", ang_r, *args)
        # the wings are independent and numpy releases the GIL in its loops: on a multi-core
        # machine the two run concurrently (same results; only the wall time changes)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=2) as pool:
            fl = pool.submit(_one_wing, ql, "left", ang_l, *args)
            fr = pool.submit(_one_wing, qr, "right", ang_r, *args)
            return fl.result(), fr.result()

    left, right = both(f)
    if freq is not None:
        f_ref, n_used = _frequency_from_extrema([left.half_strokes, right.half_strokes])
        if np.isfinite(f_ref) and abs(f_ref / f - 1) < 0.15:
            freq = replace(
                freq,
                f=float(f_ref),
                method=freq.method + "; refined by the timing of the stroke reversals of gamma",
                reason=freq.reason
                + f"; refined to {f_ref:.2f} Hz from {n_used} reversal-to-reversal periods",
            )
            if abs(f_ref / f - 1) > 0.01:  # window lengths follow f: redo with the refined one
                left, right = both(f_ref)
            f = float(f_ref)
    Phi = 0.5 * (left.Phi + right.Phi)
    beta_c = 0.5 * (left.beta + right.beta)
    phi_off = 0.5 * (left.phi_off + right.phi_off)
    beta_d = 0.5 * (right.beta - left.beta)
    defined = np.isfinite(Phi) & np.isfinite(beta_c) & np.isfinite(phi_off)
    nd = int(np.count_nonzero(defined))

    def mean(a):
        return float(np.mean(a[defined])) if nd else float("nan")

    means = [mean(a) for a in (Phi, beta_c, phi_off, beta_d)]
    beta_lab_c = None
    if q_body is not None:
        qb = np.asarray(q_body, dtype=float)
        if qb.shape != (n, 4):
            raise ValueError(f"q_body: expected shape ({n}, 4), got {qb.shape}")
        qb = _clean_quats(qb, valid, "q_body")
        xb = quat_rotate(qb, np.array([1.0, 0.0, 0.0]))
        beta_lab_c = np.arcsin(np.clip(xb[:, 2], -1, 1)) + beta_c
        beta_lab_c[~valid] = np.nan
    method = {
        "f_wingbeat_hz": f,
        "frequency_source": "given" if freq is None else "detected",
        "beta_ref_rad": beta_ref,
        "in_plane": in_plane,
        "window_periods": window_periods,
        "plane_through_hinge": through_hinge,
        "smooth_periods": smooth_periods,
        "hysteresis": hysteresis,
        "max_gap_frames": max_gap,
    }
    if nd == 0:
        status, reason = "failed", "no frame has amplitude, bias and stroke plane of both wings"
    else:
        i0 = int(np.argmax(defined))
        i1 = n - int(np.argmax(defined[::-1]))
        inner = int(np.count_nonzero(~defined[i0:i1]))
        span = (
            f"frames {i0}-{i1 - 1} defined; the first {i0} and last {n - i1} frames lie outside "
            f"the first/last complete half-stroke ({(i0 + n - i1) * f / fs:.1f} wingbeats)"
        )
        if inner == 0:
            status, reason = "ok", span
        else:
            status = "partial"
            reason = (
                f"{span}; {inner} frames inside are undefined (gaps longer than {max_gap} "
                f"frames, {int(np.count_nonzero(~valid))} invalid frames in all, or windows "
                "without a stroke plane)"
            )
    return WingKinematics(
        t=np.arange(n) / fs,
        left=left,
        right=right,
        Phi=Phi,
        beta_c=beta_c,
        phi_off=phi_off,
        beta_d=beta_d,
        Phi_mean=means[0],
        beta_c_mean=means[1],
        phi_off_mean=means[2],
        beta_d_mean=means[3],
        dPhi=Phi - means[0],
        dbeta_c=beta_c - means[1],
        dphi_off=phi_off - means[2],
        dbeta_d=beta_d - means[3],
        beta_lab_c=beta_lab_c,
        f_wingbeat=f,
        frequency=freq,
        defined=defined,
        fs=fs,
        method=method,
        status=status,
        reason=reason,
    )


def _failed_wings(n: int, fs: float, freq, reason: str) -> WingKinematics:
    nan = np.full(n, np.nan)
    e = np.zeros(0)
    hs = HalfStrokes(e, e, e.astype(int), e, e, e, e.astype(bool), nan, nan)
    ws = {
        s: WingSeries(
            s, nan, nan, nan, nan, nan, np.full((n, 3), np.nan), nan, nan, nan, nan, nan, hs
        )
        for s in ("left", "right")
    }
    return WingKinematics(
        t=np.arange(n) / fs,
        left=ws["left"],
        right=ws["right"],
        Phi=nan,
        beta_c=nan,
        phi_off=nan,
        beta_d=nan,
        Phi_mean=np.nan,
        beta_c_mean=np.nan,
        phi_off_mean=np.nan,
        beta_d_mean=np.nan,
        dPhi=nan,
        dbeta_c=nan,
        dphi_off=nan,
        dbeta_d=nan,
        beta_lab_c=None,
        f_wingbeat=float("nan"),
        frequency=freq,
        defined=np.zeros(n, bool),
        fs=fs,
        method={},
        status="failed",
        reason=reason,
    )
