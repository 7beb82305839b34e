"""Reference wingbeat of *Drosophila*: a low-order Fourier series of the measured mean wingbeat.

The quasi-steady model (:mod:`oidviz.aero`, paper Sect 5.1.2, Fig 9) and the synthetic trials
generator both need one reference wing motion. It is kept here as Fourier coefficients (radians),
never as the measured file itself.

Source
------
The ensemble-mean wingbeat of free-flying *Drosophila* in the Dickinson-lab flight-analysis
code that produced the *D. hydei* data of Muijres et al. 2014 (Science 344:172;
``Matlab_program_Matt/variables/constants.mat``, arrays ``stroke_steady``, ``dev_steady``,
``pitch_steady``), exported as ``steady-wingbeat.csv`` with a ``phase`` column and the means
``stroke_deg``, ``deviation_deg``, ``rotation_deg``, 200 phases uniformly in [0, 1). The file
is not part of the package; the coefficients below are.

Fit
---
Each angle is fitted by linear least squares (:func:`fit_fourier`) with ``N_HARMONICS = 8``
harmonics, i.e. 17 coefficients per angle, 51 in all::

    angle(p) = a0 + sum_k a_k cos(2 pi k p) + b_k sin(2 pi k p),   p = phase in cycles.

RMS residual against the CSV mean (max abs in brackets), degrees:
stroke phi 0.048 (0.19), deviation theta 0.079 (0.31), rotation alpha 0.254 (0.74).
All are below the CSV's mean 95% confidence half-width (0.68, 0.59, 1.19 deg).
Re-derive with ``python -m oidviz.wingbeat_reference path/to/steady-wingbeat.csv``.

Conventions
-----------
* Angles in rad, in the convention of :mod:`oidviz.kinematics.conventions`: wing rotation
  ``R_alpha . R_theta . R_phi . R_beta`` (the order of the Dickinson-lab analysis code of
  Muijres et al. 2014), the (3-1-2) sequence (phi, theta_w, alpha) of Faruque et al. 2018
  (Biol Cybern 112:165), Sect 5.1.2.
  The axis definitions and the left/right mirroring belong to :mod:`oidviz.kinematics`.
* ``phi`` stroke (positive forward), ``theta`` deviation, ``alpha`` wing rotation about the span
  (~pi/2 = wing vertical; alpha > pi/2 during the backward half-stroke, alpha < pi/2 during the
  forward half-stroke in this data set).
* Phase origin as in the CSV: phase 0 is close to the forward stroke reversal (phi near its
  maximum, reached at phase ~0.995; minimum at ~0.565). Phase is in cycles and periodic.
* Eq 1-2 write the stroke as ``Phi cos(2 pi f t) + phi_off``: :data:`STROKE_AMPLITUDE` is the
  half peak-to-peak ``Phi`` and :data:`STROKE_OFFSET` the mid-point ``phi_off`` (what peak
  detection measures); :data:`STROKE_MEAN` is the cycle average ``a0`` (not the same: the
  measured stroke is not a pure cosine).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "N_HARMONICS",
    "COEFFICIENTS",
    "FIT_RMS_DEG",
    "STROKE_MEAN",
    "STROKE_AMPLITUDE",
    "STROKE_OFFSET",
    "STROKE_PEAK_TO_PEAK",
    "STROKE_PLANE_PITCH",
    "STROKE_PLANE_ROLL",
    "IN_PLANE_AMPLITUDE",
    "IN_PLANE_OFFSET",
    "fit_fourier",
    "fit_wingbeat",
    "fourier_eval",
    "fourier_derivative",
    "reference_wingbeat",
    "reference_wingbeat_rates",
    "reference_wingbeat_in_stroke_plane",
    "sect42_measures",
    "stroke_modulation",
    "MODULATION_RANGE",
    "stroke_extremes",
    "load_steady_wingbeat_csv",
]

N_HARMONICS = 8

# Least-squares Fourier coefficients in rad (a0, a[1..8] cosine, b[1..8] sine), fitted by
# ``fit_fourier`` to the mean columns of steady-wingbeat.csv (source in the module docstring).
COEFFICIENTS: dict[str, dict[str, object]] = {
    "phi": {
        "a0": 0.2982678679866458,
        "a": (
            1.0927119574e00,
            -3.8565146433e-03,
            -2.2546650244e-02,
            8.2045021389e-03,
            6.3702415466e-04,
            -6.4588606298e-04,
            4.0426928132e-05,
            7.0316928713e-04,
        ),
        "b": (
            1.7838580618e-01,
            -1.1315273419e-01,
            1.8071654745e-02,
            2.6099989771e-03,
            -7.4449206842e-03,
            -9.7198125133e-04,
            -3.6735835900e-04,
            4.1596798949e-04,
        ),
    },
    "theta": {
        "a0": -0.05312288314892425,
        "a": (
            2.4520520698e-01,
            7.2604494228e-02,
            1.1474963615e-02,
            -1.1502840681e-02,
            4.2010422204e-03,
            8.5283214162e-04,
            -6.0800872362e-03,
            -2.0624640776e-03,
        ),
        "b": (
            -2.0806518316e-02,
            1.4072300818e-02,
            -2.8958404772e-02,
            1.3703945533e-02,
            1.4660707032e-02,
            -2.3112966159e-03,
            1.6326265182e-03,
            3.6180622161e-03,
        ),
    },
    "alpha": {
        "a0": 1.7629158091293091,
        "a": (
            -1.5688097780e-01,
            1.7607950753e-01,
            -2.8224642449e-02,
            2.7362879424e-02,
            5.0107085166e-04,
            -3.0906713841e-02,
            -3.3143730500e-03,
            3.0371533458e-03,
        ),
        "b": (
            9.0763358283e-01,
            7.0976418408e-02,
            7.2113121884e-02,
            9.7722446270e-02,
            -1.5503774048e-02,
            -1.0940844213e-02,
            1.5960011123e-03,
            -9.8018094250e-03,
        ),
    },
}

# RMS residual of the stored series against the CSV mean columns, degrees (tests re-measure it).
FIT_RMS_DEG = {"phi": 0.048, "theta": 0.079, "alpha": 0.254}

_CSV_COLUMNS = {"phi": "stroke_deg", "theta": "deviation_deg", "alpha": "rotation_deg"}


def _coeff_arrays(name: str) -> tuple[float, np.ndarray, np.ndarray]:
    c = COEFFICIENTS[name]
    return float(c["a0"]), np.asarray(c["a"], dtype=float), np.asarray(c["b"], dtype=float)


def fit_fourier(
    phase: np.ndarray, values: np.ndarray, n_harmonics: int
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares Fourier series of a periodic signal sampled at ``phase`` (cycles).

    Parameters
    ----------
    phase : array_like, shape (m,)
        Sample phases in cycles (any real numbers; need not be uniform).
    values : array_like, shape (m,)
        Samples, any unit (the coefficients carry the same unit).
    n_harmonics : int
        Number of harmonics ``N``; needs ``m >= 2N + 1`` samples.

    Returns
    -------
    a0 : float
        Constant term.
    a, b : ndarray, shape (N,)
        Cosine and sine coefficients of harmonics 1..N.

    Raises
    ------
    ValueError
        Mismatched shapes, non-finite samples, or too few samples for ``n_harmonics``.
    """
    phase = np.asarray(phase, dtype=float).ravel()
    values = np.asarray(values, dtype=float).ravel()
    if phase.shape != values.shape:
        raise ValueError(f"values: expected shape {phase.shape} like phase, got {values.shape}")
    if not (np.all(np.isfinite(phase)) and np.all(np.isfinite(values))):
        raise ValueError("phase/values: contain NaN or Inf")
    n_harmonics = int(n_harmonics)
    if n_harmonics < 0:
        raise ValueError(f"n_harmonics: must be >= 0, got {n_harmonics}")
    if phase.size < 2 * n_harmonics + 1:
        raise ValueError(
            f"phase: {phase.size} samples cannot determine {2 * n_harmonics + 1} coefficients"
        )
    k = np.arange(1, n_harmonics + 1)
    arg = 2.0 * np.pi * phase[:, None] * k[None, :]
    M = np.hstack([np.ones((phase.size, 1)), np.cos(arg), np.sin(arg)])
    coef, *_ = np.linalg.lstsq(M, values, rcond=None)
    return float(coef[0]), coef[1 : n_harmonics + 1].copy(), coef[n_harmonics + 1 :].copy()


def fit_wingbeat(
    phase: np.ndarray,
    phi: np.ndarray,
    theta: np.ndarray,
    alpha: np.ndarray,
    n_harmonics: int = N_HARMONICS,
) -> dict[str, dict[str, object]]:
    """Fourier coefficients of a wingbeat (e.g. a dataset's ensemble average), rad.

    Returns a mapping of the form of :data:`COEFFICIENTS` (``{"phi": {"a0", "a", "b"}, ...}``),
    accepted by ``oidviz.aero.QSModel(wingbeat=...)``.

    Parameters
    ----------
    phase : array_like, shape (m,)
        Sample phases in cycles (0 to 1 per wingbeat; need not be uniform).
    phi, theta, alpha : array_like, shape (m,)
        Stroke, deviation and rotation at those phases, rad, in the convention of
        :mod:`oidviz.kinematics.conventions` (left wing).
    n_harmonics : int
        Harmonics per angle (default :data:`N_HARMONICS` = 8); needs ``m >= 2 n + 1``.

    Returns
    -------
    dict
        ``{"phi" | "theta" | "alpha": {"a0": float, "a": tuple, "b": tuple}}``: constant term
        and cosine / sine coefficients of harmonics 1..n, rad, as :func:`fit_fourier` gives.

    Raises
    ------
    ValueError
        As :func:`fit_fourier`, the message prefixed with the angle's name.
    """
    out: dict[str, dict[str, object]] = {}
    for name, values in (("phi", phi), ("theta", theta), ("alpha", alpha)):
        try:
            a0, a, b = fit_fourier(phase, values, n_harmonics)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
        out[name] = {"a0": a0, "a": tuple(a.tolist()), "b": tuple(b.tolist())}
    return out


def fourier_eval(phase: np.ndarray, a0: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Evaluate ``a0 + sum_k a_k cos(2 pi k p) + b_k sin(2 pi k p)`` at phases ``p`` (cycles).

    Returns an array of the shape of ``phase``.

    Parameters
    ----------
    phase : array_like
        Phases ``p`` in cycles (periodic with period 1), any shape.
    a0 : float
        Constant term (the cycle mean), in the unit of the signal (rad for wing angles).
    a, b : array_like, shape (N,)
        Cosine and sine coefficients of harmonics 1..N, same unit (e.g. from
        :func:`fit_fourier` or :data:`COEFFICIENTS`).

    Returns
    -------
    ndarray
        The series at each phase, shape of ``phase``, in the unit of the coefficients.
    """
    phase = np.asarray(phase, dtype=float)
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    k = np.arange(1, a.size + 1)
    arg = 2.0 * np.pi * phase[..., None] * k
    return a0 + np.cos(arg) @ a + np.sin(arg) @ b


def fourier_derivative(
    phase: np.ndarray, a0: float, a: np.ndarray, b: np.ndarray, order: int = 1
) -> np.ndarray:
    """``order``-th derivative of the series with respect to phase (per cycle**order).

    Multiply by ``f_hz**order`` for the time derivative.

    Parameters
    ----------
    phase : array_like
        Phases in cycles, any shape.
    a0 : float
        Constant term; accepted so a coefficient tuple can be splatted, and ignored (it has
        no derivative, also for ``order = 0``).
    a, b : array_like, shape (N,)
        Cosine and sine coefficients of harmonics 1..N (unit U, e.g. rad).
    order : int
        Derivative order (>= 0); 0 gives the series without ``a0``.

    Returns
    -------
    ndarray
        ``d^order / dp^order`` of the series, shape of ``phase``, unit U per cycle**order
        (e.g. rad/cycle; times ``f_hz`` gives rad/s).

    Raises
    ------
    ValueError
        If ``order < 0``.
    """
    del a0  # the constant term has no derivative
    phase = np.asarray(phase, dtype=float)
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if order < 0:
        raise ValueError(f"order: must be >= 0, got {order}")
    k = np.arange(1, a.size + 1)
    w = 2.0 * np.pi * k
    arg = phase[..., None] * w
    # d^n/dp^n of cos(w p) = w^n cos(w p + n pi/2); same shift for sin.
    shift = order * np.pi / 2.0
    scale = w**order
    return np.cos(arg + shift) @ (a * scale) + np.sin(arg + shift) @ (b * scale)


def reference_wingbeat(
    phase: np.ndarray, *, Phi: float | None = None, phi_off: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference wing angles (phi, theta, alpha) in rad at ``phase`` (cycles, periodic).

    Parameters
    ----------
    phase : array_like
        Wingbeat phase in cycles; any shape.
    Phi, phi_off : float, optional
        Stroke amplitude (half peak-to-peak) and stroke offset (mid-point) of Eq 1-2, rad. When
        given, the measured stroke is scaled about its mid-point and shifted:
        ``phi = phi_off + (Phi / STROKE_AMPLITUDE) (phi_ref - STROKE_OFFSET)``, so its extremes
        are ``phi_off +- Phi``. Defaults: the measured values.

    Returns
    -------
    phi, theta, alpha : ndarray
        Stroke, deviation and rotation, rad, each of the shape of ``phase``.
    """
    phase = np.asarray(phase, dtype=float)
    phi = fourier_eval(phase, *_coeff_arrays("phi"))
    theta = fourier_eval(phase, *_coeff_arrays("theta"))
    alpha = fourier_eval(phase, *_coeff_arrays("alpha"))
    if Phi is not None or phi_off is not None:
        gain = 1.0 if Phi is None else float(Phi) / STROKE_AMPLITUDE
        off = STROKE_OFFSET if phi_off is None else float(phi_off)
        phi = off + gain * (phi - STROKE_OFFSET)
    return phi, theta, alpha


def reference_wingbeat_rates(
    phase: np.ndarray, f_hz: float, *, Phi: float | None = None, order: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time derivatives of the reference angles at wingbeat frequency ``f_hz``.

    Parameters
    ----------
    phase : array_like
        Wingbeat phase in cycles.
    f_hz : float
        Wingbeat frequency, Hz (phase = f t).
    Phi : float, optional
        Stroke amplitude as in :func:`reference_wingbeat` (scales the stroke rate).
    order : int
        1 for rates (rad/s), 2 for accelerations (rad/s^2).

    Returns
    -------
    dphi, dtheta, dalpha : ndarray
        rad/s**order, each of the shape of ``phase``.
    """
    f_hz = float(f_hz)
    if not np.isfinite(f_hz) or f_hz <= 0:
        raise ValueError(f"f_hz: must be a positive frequency, got {f_hz}")
    phase = np.asarray(phase, dtype=float)
    s = f_hz**order
    dphi = s * fourier_derivative(phase, *_coeff_arrays("phi"), order=order)
    if Phi is not None:
        dphi = dphi * (float(Phi) / STROKE_AMPLITUDE)
    dtheta = s * fourier_derivative(phase, *_coeff_arrays("theta"), order=order)
    dalpha = s * fourier_derivative(phase, *_coeff_arrays("alpha"), order=order)
    return dphi, dtheta, dalpha


def stroke_extremes(n: int = 4096) -> tuple[float, float]:
    """(min, max) of the reference stroke angle, rad, on a grid of ``n`` phases.

    Parameters
    ----------
    n : int
        Number of uniformly spaced phases in [0, 1) sampled (no sub-sample refinement, so
        the extremes are underestimated by at most about ``(pi / n)^2 / 2`` of the
        amplitude).

    Returns
    -------
    lo, hi : float
        Smallest and largest stroke angle ``phi`` of :data:`COEFFICIENTS`, rad (the back and
        front stroke reversals in the reference frame).
    """
    p = np.arange(n) / n
    phi = fourier_eval(p, *_coeff_arrays("phi"))
    return float(phi.min()), float(phi.max())


_lo, _hi = stroke_extremes()
STROKE_MEAN: float = float(COEFFICIENTS["phi"]["a0"])  # cycle average, rad (~ +17.1 deg)
STROKE_AMPLITUDE: float = 0.5 * (_hi - _lo)  # Eq 1 Phi: half peak-to-peak, rad (~ 64.1 deg)
STROKE_OFFSET: float = 0.5 * (_hi + _lo)  # Eq 1 phi_off: mid-point, rad (~ +14.8 deg)
STROKE_PEAK_TO_PEAK: float = _hi - _lo  # rad (~ 128.2 deg)
del _lo, _hi

_N_PLANE = 4096  # phases of the reference's plane fit and in-plane extremes


def _extremes_periodic(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) along the last axis of uniformly sampled periodic signals, refined by a
    parabola through each extreme sample and its two neighbours (error ~ (2 pi / n)^3)."""

    def refined(k):
        y0 = np.take_along_axis(g, (k - 1)[..., None] % g.shape[-1], -1)[..., 0]
        y1 = np.take_along_axis(g, k[..., None], -1)[..., 0]
        y2 = np.take_along_axis(g, (k + 1)[..., None] % g.shape[-1], -1)[..., 0]
        den = y0 - 2 * y1 + y2
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(den != 0, 0.5 * (y0 - y2) / den, 0.0)
        return y1 - 0.25 * (y0 - y2) * np.clip(d, -0.5, 0.5)

    return refined(np.argmin(g, axis=-1)), refined(np.argmax(g, axis=-1))


def sect42_measures(
    gamma: np.ndarray, xi: np.ndarray, alpha: np.ndarray, roll: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stroke plane, amplitude and offset of steady wingbeats as Sect 4.2 defines them.

    Parameters
    ----------
    gamma, xi, alpha : array_like, shape (..., n)
        Wing angles of one whole cycle per row, sampled uniformly in phase, in a frame with
        stroke-plane angle 0 and roll ``roll`` (left wing; the right wing mirrors it), rad.
    roll : float
        Roll of that frame, rad.

    Returns
    -------
    pitch, roll_fit, Phi, phi_off : ndarray, shape (...)
        The least-squares plane through the hinge of each cycle's wing-tip path (Sect 4.2):
        its angle relative to the frame (nose-up positive) and its roll; then half the
        peak-to-peak and the mid-point of the stroke angle measured in that plane (Eq 1-2 with
        the in-plane angle of Eq 22), rad.
    """
    from oidviz.kinematics import (
        quat_to_wing_angles,
        stroke_plane_angles,
        wing_angles_to_quat,
        wing_span_body,
    )

    g, x, a = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (gamma, xi, alpha)))
    lead, n = g.shape[:-1], g.shape[-1]
    q = wing_angles_to_quat(g.ravel(), x.ravel(), a.ravel(), "left", beta=0.0, roll=roll)
    tip = wing_span_body(q, "left").reshape(lead + (n, 3))
    _, vec = np.linalg.eigh(np.einsum("...ni,...nj->...ij", tip, tip) / n)
    normal = vec[..., :, 0] * np.sign(vec[..., 2:3, 0])
    pitch, roll_fit = stroke_plane_angles(normal, "left")
    rep = lambda v: np.repeat(np.asarray(v)[..., None], n, axis=-1).ravel()  # noqa: E731
    g_fit, _, _ = quat_to_wing_angles(q, "left", beta=rep(pitch), roll=rep(roll_fit))
    lo, hi = _extremes_periodic(g_fit.reshape(lead + (n,)))
    return pitch, roll_fit, 0.5 * (hi - lo), 0.5 * (hi + lo)


def _reference_stroke_plane(n: int = _N_PLANE) -> tuple[float, float]:
    pitch, roll, _, _ = sect42_measures(*reference_wingbeat(np.arange(n) / n))
    return float(pitch), float(roll)


#: Least-squares stroke plane of the reference wingbeat (Sect 4.2: plane through the hinge
#: fitted to one wingstroke of the tip path), relative to the frame of its angles: pitch in the
#: kinematics sense (nose-up positive, ~ +12.2 deg) and roll (:func:`oidviz.kinematics.
#: wing_angles_to_quat`; ~ -9.4 deg, anhedral). In the body frame the reference wingbeat's
#: stroke plane is therefore at ``beta_frame + STROKE_PLANE_PITCH`` (~ -35.3 deg for the
#: default -47.5 deg frame).
STROKE_PLANE_PITCH, STROKE_PLANE_ROLL = _reference_stroke_plane()


def reference_wingbeat_in_stroke_plane(
    phase: np.ndarray, *, Phi: ArrayLike | None = None, phi_off: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference wing angles measured in the reference wingbeat's own stroke plane, rad.

    The same wing motion as :func:`reference_wingbeat`, expressed in the frame pitched by
    :data:`STROKE_PLANE_PITCH` and rolled by :data:`STROKE_PLANE_ROLL`: ``gamma`` is the
    in-plane stroke angle and ``xi`` the out-of-plane deviation of Sect 4.2 (Eq 22), ``alpha``
    the rotation. Composed with ``oidviz.kinematics.wing_angles_to_quat(gamma, xi, alpha, side,
    beta=beta_frame + STROKE_PLANE_PITCH, roll=STROKE_PLANE_ROLL)`` they give the same
    quaternions as the reference angles with ``beta=beta_frame``.

    Parameters
    ----------
    phase : array_like
        Wingbeat phase in cycles; any shape.
    Phi, phi_off : float or array_like, optional
        Scale and shift of the in-plane stroke (Eq 1-2), rad: ``gamma = phi_off + (Phi /
        IN_PLANE_AMPLITUDE) (gamma_ref - IN_PLANE_OFFSET)``, so its extremes are
        ``phi_off +- Phi``. Defaults: :data:`IN_PLANE_AMPLITUDE`, :data:`IN_PLANE_OFFSET`.
        Deviation and rotation are not changed. (With a scaled stroke and the deviation held,
        the least-squares plane moves slightly: :func:`stroke_modulation` gives the
        parameters for prescribed Sect 4.2 measures.)

    Returns
    -------
    gamma, xi, alpha : ndarray
        In-plane stroke, out-of-plane deviation and rotation, rad, each of the shape of
        ``phase`` (``gamma`` broadcast with ``Phi`` and ``phi_off`` when given).
    """
    from oidviz.kinematics import quat_to_wing_angles, wing_angles_to_quat

    phase = np.asarray(phase, dtype=float)
    q = wing_angles_to_quat(*(a.ravel() for a in reference_wingbeat(phase)), "left", beta=0.0)
    gamma, xi, alpha = (
        a.reshape(phase.shape)
        for a in quat_to_wing_angles(q, "left", beta=STROKE_PLANE_PITCH, roll=STROKE_PLANE_ROLL)
    )
    if Phi is not None or phi_off is not None:
        amp, mid = IN_PLANE_AMPLITUDE, IN_PLANE_OFFSET
        gain = 1.0 if Phi is None else np.asarray(Phi, dtype=float) / amp
        off = mid if phi_off is None else np.asarray(phi_off, dtype=float)
        gamma = off + gain * (gamma - mid)
    return gamma, xi, alpha


def _in_plane_extremes(n: int = _N_PLANE) -> tuple[float, float]:
    g, _, _ = reference_wingbeat_in_stroke_plane(np.arange(n) / n)
    lo, hi = _extremes_periodic(g)
    return 0.5 * float(hi - lo), 0.5 * float(hi + lo)


#: Eq 1 ``Phi`` and ``phi_off`` of the reference wingbeat as Sect 4.2 measures them: half
#: peak-to-peak and mid-point of the in-plane angle ``gamma`` (rad; ~ 65.1 deg and ~ 14.6 deg).
IN_PLANE_AMPLITUDE, IN_PLANE_OFFSET = _in_plane_extremes()

#: Range of the :func:`stroke_modulation` tables about the reference values, rad (+-50 deg);
#: values outside are clipped to it.
MODULATION_RANGE = float(np.deg2rad(50.0))
_N_GRID, _N_CYCLE = 21, 512


@functools.lru_cache(maxsize=1)
def _modulation_tables():
    """Splines of the Sect 4.2 measures of the scaled-and-shifted reference wingbeat over a
    grid of (scale, shift) parameters: (pitch, Phi, phi_off) as functions of (Phi_c, off_c)."""
    from scipy.interpolate import RectBivariateSpline

    ax_A = IN_PLANE_AMPLITUDE + np.linspace(-MODULATION_RANGE, MODULATION_RANGE, _N_GRID)
    ax_O = IN_PLANE_OFFSET + np.linspace(-MODULATION_RANGE, MODULATION_RANGE, _N_GRID)
    g, xi, al = reference_wingbeat_in_stroke_plane(np.arange(_N_CYCLE) / _N_CYCLE)
    A, O = np.meshgrid(ax_A, ax_O, indexing="ij")
    gam = O[..., None] + (A[..., None] / IN_PLANE_AMPLITUDE) * (g - IN_PLANE_OFFSET)
    pitch, _, Phi, off = sect42_measures(gam, xi, al, roll=STROKE_PLANE_ROLL)
    return tuple(RectBivariateSpline(ax_A, ax_O, v, kx=3, ky=3) for v in (pitch, Phi, off))


def stroke_modulation(
    Phi: ArrayLike, phi_off: ArrayLike, iterations: int = 4
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scale and shift of the reference in-plane stroke that give prescribed Sect 4.2 measures.

    Scaling the reference stroke (:func:`reference_wingbeat_in_stroke_plane`) with its
    deviation held moves the least-squares stroke plane of the path a little (about 1 % of
    the amplitude change, since the measured tip path is not planar), and with it the
    in-plane amplitude and offset. This returns the composition parameters for which the
    steady wingbeat has exactly the stroke amplitude ``Phi`` and offset ``phi_off`` of Eq 1-2
    as Sect 4.2 measures them, and the pitch of its least-squares plane relative to the
    composition frame (subtract it from the frame's stroke-plane angle to place the fitted
    plane at a prescribed angle).

    Parameters
    ----------
    Phi, phi_off : float or array_like
        Prescribed in-plane amplitude and offset, rad (same shape, or broadcastable).
    iterations : int
        Fixed-point steps of the inversion (each reduces the error by ~100x).

    Returns
    -------
    Phi_c, phi_off_c, pitch : ndarray
        For ``reference_wingbeat_in_stroke_plane(phase, Phi=Phi_c, phi_off=phi_off_c)``
        composed with roll :data:`STROKE_PLANE_ROLL`; pitch in rad (nose-up positive).
        Parameters are clipped to :data:`MODULATION_RANGE` about the reference.
    """
    f_pitch, f_Phi, f_off = _modulation_tables()
    Phi, phi_off = np.broadcast_arrays(np.asarray(Phi, float), np.asarray(phi_off, float))
    shape = Phi.shape
    tgt_A, tgt_O = Phi.ravel(), phi_off.ravel()

    def clip(v, ref):
        return np.clip(v, ref - MODULATION_RANGE, ref + MODULATION_RANGE)

    A, O = clip(tgt_A, IN_PLANE_AMPLITUDE), clip(tgt_O, IN_PLANE_OFFSET)
    for _ in range(max(int(iterations), 1)):
        dA = tgt_A - f_Phi(A, O, grid=False)
        dO = tgt_O - f_off(A, O, grid=False)
        A, O = clip(A + dA, IN_PLANE_AMPLITUDE), clip(O + dO, IN_PLANE_OFFSET)
    pitch = f_pitch(A, O, grid=False)
    return A.reshape(shape), O.reshape(shape), pitch.reshape(shape)


def load_steady_wingbeat_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read ``steady-wingbeat.csv``: returns ``phase`` and the mean ``phi, theta, alpha`` in rad.

    Parameters
    ----------
    path : str or Path
        The CSV (comma separated, one header row) with columns ``phase`` (cycles),
        ``stroke_deg``, ``deviation_deg`` and ``rotation_deg`` (degrees); other columns are
        ignored.

    Returns
    -------
    dict of str to ndarray
        ``phase`` (cycles, as in the file) and ``phi``, ``theta``, ``alpha`` (converted to
        rad), each shape (m,) for m data rows.

    Raises
    ------
    ValueError
        A required column is missing or a value is not numeric; the message names file and column.
    """
    path = Path(path)
    try:
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=float)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from None
    names = data.dtype.names or ()
    out = {}
    for key, col in [("phase", "phase"), *_CSV_COLUMNS.items()]:
        if col not in names:
            raise ValueError(f"{path}: missing column '{col}'")
        v = np.asarray(data[col], dtype=float)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: column '{col}' has non-numeric or missing values")
        out[key] = v if key == "phase" else np.deg2rad(v)
    return out


def _refit_report(path: str | Path, n_harmonics: int = N_HARMONICS) -> str:
    d = load_steady_wingbeat_csv(path)
    lines = [f"# fit of {path} with {n_harmonics} harmonics (rad)"]
    for name in ("phi", "theta", "alpha"):
        a0, a, b = fit_fourier(d["phase"], d[name], n_harmonics)
        r = np.rad2deg(d[name] - fourier_eval(d["phase"], a0, a, b))
        lines.append(f"{name}: a0 = {a0!r}")
        lines.append(f"  a = ({', '.join(f'{v:.10e}' for v in a)})")
        lines.append(f"  b = ({', '.join(f'{v:.10e}' for v in b)})")
        lines.append(
            f"  RMS residual {np.sqrt(np.mean(r**2)):.4f} deg, max {np.abs(r).max():.3f} deg"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Re-derive and print the coefficients: ``python -m oidviz.wingbeat_reference CSV [N]``."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        print(
            "usage: python -m oidviz.wingbeat_reference STEADY_WINGBEAT_CSV [N_HARMONICS]",
            file=sys.stderr,
        )
        return 2
    path = Path(argv[0])
    n = int(argv[1]) if len(argv) > 1 else N_HARMONICS
    print(_refit_report(path, n))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
