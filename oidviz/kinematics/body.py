"""Body kinematics: longitudinal states in the stability axes from tracked position and pose.

States of Eq 26 in the stability axes of Fig 4 of Faruque et al. 2018 (Biol Cybern 112:165):
``u``, ``w`` (positive down), ``q`` (nose-up), ``theta`` and the heading rate ``r``
(:func:`body_kinematics`). Frames and signs: :mod:`oidviz.kinematics.conventions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.kinematics.conventions import quat_conjugate, quat_multiply, quat_rotate
from oidviz.kinematics.series import (
    _check_fs,
    _clean_quats,
    _hemisphere_continuous,
    _interp_fill,
    _odd_window,
    _savgol_runs,
    _valid_mask,
    fillable_gaps,
)
from oidviz.series import mask_runs

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["BodyKinematics", "body_kinematics"]


@dataclass(frozen=True)
class BodyKinematics:
    """Longitudinal body states from tracked position and orientation.

    All series have shape (N,) unless stated, one value per frame, NaN where undefined.

    Attributes
    ----------
    t : ndarray
        Frame times ``k / fs``, s.
    u : ndarray
        Forward speed ``v . x_s``, m/s (``x_s`` horizontal along the body heading).
    w : ndarray
        Vertical speed ``v . z_s``, m/s, positive DOWN (``z_s = -z_L``), i.e. ``w = -v_z``.
    q : ndarray
        Pitch rate, rad/s, positive nose-up: ``q = -omega_b . y_b`` (``y_b`` points left).
        Equals the pitch-angle rate ``d theta/dt`` when the body does not roll.
    theta : ndarray
        Body pitch, rad: elevation of ``x_b`` above the horizontal, positive nose-up.
    r : ndarray
        Heading rate about the lab vertical, rad/s: ``d psi / dt`` of the heading
        ``psi = atan2(x_b . y_L, x_b . x_L)``, positive counter-clockwise seen from above.
    psi : ndarray
        Heading, rad, unwrapped along each defined run.
    v_lat : ndarray
        Lateral speed ``v . y_s``, m/s, positive to the fly's left (``y_s = z_s x x_s``
        reversed: the horizontal left direction).
    velocity : ndarray, shape (N, 3)
        Smoothed lab-frame velocity, m/s.
    omega_body : ndarray, shape (N, 3)
        Body angular velocity in the body frame, rad/s.
    defined : ndarray of bool
        Frames where all the states are finite.
    filled : ndarray of bool
        Frames that were invalid but interpolated across a short gap.
    fs : float
        Frame rate, Hz.
    method : dict
        Differentiation method and parameters (window in frames and s, polyorder, max gap).
    status : str
        "ok", "partial" (some frames undefined) or "failed" (none defined).
    reason : str
    """

    t: np.ndarray = field(repr=False)
    u: np.ndarray = field(repr=False)
    w: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)
    theta: np.ndarray = field(repr=False)
    r: np.ndarray = field(repr=False)
    psi: np.ndarray = field(repr=False)
    v_lat: np.ndarray = field(repr=False)
    velocity: np.ndarray = field(repr=False)
    omega_body: np.ndarray = field(repr=False)
    defined: np.ndarray = field(repr=False)
    filled: np.ndarray = field(repr=False)
    fs: float
    method: dict
    status: str
    reason: str

    @property
    def states(self) -> np.ndarray:
        """Longitudinal states ``[u, w, q, theta]`` of Eq 26, shape (N, 4), SI units."""
        return np.column_stack([self.u, self.w, self.q, self.theta])


def body_kinematics(
    position: ArrayLike,
    q_body: ArrayLike,
    fs: float,
    valid: ArrayLike | None = None,
    *,
    window_s: float = 0.01,
    polyorder: int = 2,
    max_gap_s: float = 0.002,
) -> BodyKinematics:
    """Forward and vertical speed (u, w), pitch rate q, pitch theta and heading rate r.

    Parameters
    ----------
    position : array_like, shape (N, 3)
        Centre-of-mass position in the lab frame, m.
    q_body : array_like, shape (N, 4)
        Body -> lab quaternions, scalar-first.
    fs : float
        Frame rate, Hz.
    valid : array_like of bool, shape (N,), optional
        Frames whose position and orientation are tracked; default all.
    window_s : float
        Savitzky-Golay window, s (rounded to an odd number of frames, at least
        ``polyorder + 2``). The default 10 ms is about two wingbeats of *D. hydei*: it averages
        out most of the within-wingbeat body oscillation and the tracking noise (Fontaine, Zabala &
        Dickinson 2009, J Exp Biol 212:1307: ~4.4% of a body length in position, ~3 deg in
        orientation, RMS).
    polyorder : int
        Savitzky-Golay polynomial order.
    max_gap_s : float
        Interior gaps of invalid frames up to this length are bridged by linear interpolation
        (positions) and normalised linear interpolation of hemisphere-aligned quaternions before
        differentiating; longer gaps split the trial into runs that are differentiated
        separately, and frames in them are NaN. Runs shorter than the window are NaN.

    Returns
    -------
    BodyKinematics
        Per-frame states ``u, w, q, theta`` (Eq 26 order, SI units), heading ``psi`` and
        heading rate ``r``, the smoothed lab velocity and body angular velocity, NaN where a
        frame is undefined, with ``status`` ("ok", "partial", "failed") and the method used.

    Raises
    ------
    ValueError
        If ``position`` is not ``(N, 3)``, ``q_body`` not ``(N, 4)``, a frame marked valid
        is not finite (or its quaternion has zero norm), ``fs`` is not positive, or
        ``polyorder < 1``.

    Notes
    -----
    Method: Savitzky-Golay (local least-squares polynomial) smoothing and differentiation
    (Savitzky & Golay 1964) of the position and of the quaternion components, run by run over
    the usable frames. The body rate is ``omega_b = 2 vec(conj(q) q')`` with the smoothed
    ``q`` renormalised. The heading rate is computed from ``omega`` analytically,
    ``r = (X_x dX_y - X_y dX_x) / (X_x^2 + X_y^2)`` with ``X = x_b`` in the lab and
    ``dX = omega_L x X``, so no angle unwrapping is needed.

    References
    ----------
    Faruque et al. 2018, Table 1 and Fig 4 (stability-axis states), Eq 26.
    """
    fs = _check_fs(fs)
    pos = np.asarray(position, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"position: expected shape (N, 3) in m, got {pos.shape}")
    n = pos.shape[0]
    qb = np.asarray(q_body, dtype=float)
    if qb.shape != (n, 4):
        raise ValueError(f"q_body: expected shape ({n}, 4) to match position, got {qb.shape}")
    valid = _valid_mask(valid, n)
    bad_pos = valid & ~np.all(np.isfinite(pos), axis=1)
    if np.any(bad_pos):
        raise ValueError(
            f"position: frame {int(np.flatnonzero(bad_pos)[0])} is marked valid but is not finite"
        )
    if polyorder < 1:
        raise ValueError(f"polyorder: expected >= 1 (velocity needs a slope), got {polyorder}")
    window = _odd_window(window_s * fs, polyorder + 2)
    max_gap = int(np.floor(max_gap_s * fs + 1e-9))
    qb = _hemisphere_continuous(_clean_quats(qb, valid, "q_body"), valid)
    fill = fillable_gaps(valid, max_gap)
    usable = valid | fill
    pos_f = _interp_fill(pos, valid, fill)
    q_f = _interp_fill(qb, valid, fill)
    q_f[usable] /= np.linalg.norm(q_f[usable], axis=1, keepdims=True)

    dt = 1.0 / fs
    vel = _savgol_runs(pos_f, usable, window, polyorder, 1, dt)
    qs = _savgol_runs(q_f, usable, window, polyorder, 0, dt)
    qd = _savgol_runs(q_f, usable, window, polyorder, 1, dt)
    nq2 = np.sum(qs * qs, axis=1, keepdims=True)
    omega_b = 2.0 * quat_multiply(quat_conjugate(qs), qd)[:, 1:] / nq2
    qs = qs / np.sqrt(nq2)

    xb = quat_rotate(qs, np.array([1.0, 0.0, 0.0]))
    omega_l = quat_rotate(qs, omega_b)
    dxb = np.cross(omega_l, xb)
    horiz2 = xb[:, 0] ** 2 + xb[:, 1] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (xb[:, 0] * dxb[:, 1] - xb[:, 1] * dxb[:, 0]) / horiz2
    psi = np.arctan2(xb[:, 1], xb[:, 0])
    theta = np.arcsin(np.clip(xb[:, 2], -1.0, 1.0))
    cpsi, spsi = np.cos(psi), np.sin(psi)
    u = vel[:, 0] * cpsi + vel[:, 1] * spsi
    v_lat = -vel[:, 0] * spsi + vel[:, 1] * cpsi
    w = -vel[:, 2]
    q = -omega_b[:, 1]
    defined = np.all(np.isfinite(np.column_stack([u, w, q, theta, r])), axis=1)
    psi_u = np.full(n, np.nan)
    starts, stops = mask_runs(defined)
    for a, b in zip(starts, stops, strict=True):
        psi_u[a:b] = np.unwrap(psi[a:b])
    nd = int(np.count_nonzero(defined))
    method = {
        "differentiation": "savitzky-golay",
        "window_frames": window,
        "window_s": window / fs,
        "polyorder": polyorder,
        "max_gap_frames": max_gap,
        "heading": "body x axis projected on the horizontal",
    }
    if nd == 0:
        status = "failed"
        reason = (
            f"no frame defined: no run of >= {window} usable frames "
            f"({int(np.count_nonzero(valid))} of {n} frames valid)"
        )
    elif nd < n:
        status = "partial"
        reason = (
            f"{nd} of {n} frames defined; {int(np.count_nonzero(fill))} frames bridged across "
            f"gaps <= {max_gap} frames, the rest lie in longer gaps, runs shorter than the "
            f"{window}-frame window, or are invalid"
        )
    else:
        status, reason = "ok", f"all {n} frames defined"
    nan_out = ~defined
    for arr in (u, w, q, theta, r, v_lat):
        arr[nan_out] = np.nan
    vel[nan_out] = np.nan
    omega_b[nan_out] = np.nan
    return BodyKinematics(
        t=np.arange(n) / fs,
        u=u,
        w=w,
        q=q,
        theta=theta,
        r=r,
        psi=psi_u,
        v_lat=v_lat,
        velocity=vel,
        omega_body=omega_b,
        defined=defined,
        filled=fill,
        fs=fs,
        method=method,
        status=status,
        reason=reason,
    )
