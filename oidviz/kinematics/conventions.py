"""Body and wing kinematics: raw orientations and positions -> model states and inputs.

This module owns the project's frame and wing-angle conventions. Every other module composes
or decomposes wing quaternions only through :func:`wing_angles_to_quat` and
:func:`quat_to_wing_angles`.

Conventions
-----------
Quaternions
    Scalar-first ``(w, x, y, z)``, unit norm, shape ``(..., 4)``. A quaternion ``q`` "of frame F in
    frame G" maps F-vectors to G-vectors, ``v_G = R(q) v_F``. Functions here return the
    representative with ``w >= 0``.
Lab frame L
    Right-handed, ``z_L`` up (against gravity), metres.
Body frame b
    Origin at the centre of mass, ``x_b`` forward along the body long axis (towards the head),
    ``y_b`` to the fly's left, ``z_b`` dorsal. ``q_body`` maps body -> lab. Body pitch is the
    elevation of ``x_b`` above the horizontal, positive nose-up. Because ``y_b`` points left, a
    nose-up rotation is a *negative* rotation about ``y_b``.
Stroke-plane frame s (per wing)
    ``R_bs = R_y(-beta)``: the body frame pitched about ``y_b`` by the stroke-plane angle
    ``beta``, measured like body pitch (positive = the stroke plane's forward axis ``x_s`` tilted
    dorsally, nose-up, from ``x_b``). The stroke-plane normal in the body frame is
    ``z_s = (-sin beta, 0, cos beta)``. The default ``beta = -47.5 deg`` (facts.md, "stroke plane
    relative to body axis") makes the stroke plane horizontal when the body is pitched up by the
    free-flight 47.5 deg, so stroke-plane pitch in the lab = body pitch + beta.
    Optionally the plane is also rolled about ``x_s``: ``R_bs = R_y(-beta) R_x(roll)`` for the
    left wing (mirrored for the right, so a positive roll raises the lateral direction of
    either wing's plane dorsally); a fitted plane that does not contain the body's lateral
    axis has a roll (:func:`stroke_plane_angles`).
Wing frame w (per wing)
    ``q_left`` / ``q_right`` map wing -> body. At zero wing angles the wing frame coincides with
    the stroke-plane frame for both wings: ``x_w`` points from the trailing to the leading edge
    (forward), ``z_w`` is the dorsal surface normal, ``y_w = y_s`` (the fly's left).
    The **span** (root -> tip) is therefore ``+y_w`` for the LEFT wing and ``-y_w`` for the RIGHT
    wing (``SPAN_SIGN``); :func:`wing_span_body` applies this, so callers never need to.
Wing angles (the (3-1-2) sequence of Sect 5.1.2: stroke phi, deviation theta_w, rotation alpha)
    Left wing, wing -> body::

        R_bw = R_y(-beta) . R_z(-phi) . R_x(theta) . R_y(-alpha)

    (``R_y(-beta) . R_x(roll) . R_z(-phi) ...`` in a rolled plane.) Right wing: the mirror
    image in the body's x-z plane, ``R_bw,right = M R_bw,left M`` with
    ``M = diag(1, -1, 1)``, i.e.::

        R_bw = R_y(-beta) . R_z(+phi) . R_x(-theta) . R_y(-alpha)

    The transpose (body -> wing) is the lab's ``R_alpha . R_theta . R_phi . R_beta`` (facts.md):
    stroke-plane tilt first, then stroke about the stroke-plane normal, then deviation, then
    rotation about the span. With this mirroring the same signs mean the same motion on both
    wings:

    * ``phi`` > 0: the wing is swept forward (towards the head) within the stroke plane;
    * ``theta`` > 0: the tip is raised out of the stroke plane, dorsally (towards ``z_s``);
    * ``alpha``: angle of the chord (trailing -> leading edge) above the stroke plane, measured
      from ``x_s`` towards ``z_s``: 0 = wing flat with the leading edge forward, 90 deg = wing
      perpendicular to the stroke plane, ~45 deg on the downstroke and ~135 deg on the upstroke
      of the measured steady wingbeat (``shared/data/steady-wingbeat.csv``).

    Ranges returned: ``phi, alpha`` in ``(-pi, pi]``, ``theta`` in ``[-pi/2, pi/2]``; the
    decomposition is singular (gimbal lock) at ``theta = +-pi/2`` (span along the stroke-plane
    normal).
Units
    Time in s, angles in rad, lengths in m, frame rate in Hz. Degrees only at the edges.

Body kinematics (:func:`body_kinematics`)
-----------------------------------------
States of Eq 26 in the stability axes of Fig 4 (``x_s`` horizontal along the body heading,
``z_s`` down): ``u``, ``w`` (positive down), ``q`` (nose-up), ``theta`` and the heading rate
``r``. Positions and quaternion components are smoothed and differentiated by Savitzky-Golay
filters run by run over the valid frames; short gaps are bridged by interpolation, frames in
long gaps are NaN.

Wing kinematics and control inputs (:func:`wing_kinematics`, Sect 4.2, Eq 1-2, Eq 22)
-------------------------------------------------------------------------------------
1. ``phi, theta_w, alpha`` per wing in the reference stroke plane ``beta_ref``;
2. wingbeat frequency from the spectrum of both stroke angles, refined by the reversal times;
3. the stroke plane per frame: a least-squares plane through the hinge fitted to the wing-tip
   path over a centred one-wingbeat window (O(N) via cumulative sums), ``beta`` from its
   normal;
4. the wing angles in that fitted plane: in-plane ``gamma`` and out-of-plane ``xi`` (the
   exact decomposition in the fitted plane, its pitch and roll; Eq 22's rotation of the
   ``(phi, theta_w)`` pair is the option ``in_plane="eq22"``);
5. amplitude ``Phi`` and bias ``phi_off`` per half-stroke from the extrema of ``gamma``
   between its (hysteresis) zero crossings, linearly interpolated to every frame;
6. collective ``Phi``, ``beta_c``, ``phi_off``, differential ``beta_d``, and their
   perturbations from the trial means (the model inputs).

These are the paper's definitions of the inputs (Eq 1-2 read in the fitted plane, Sect 4.2):
``beta`` is the plane that best contains one wingstroke of the tip path, ``Phi`` and
``phi_off`` the half peak-to-peak and mid-point of the stroke within it. They are not the
angles of the frame in which a wingbeat's (phi, theta_w, alpha) happen to be given: the
measured reference wingbeat (:mod:`oidviz.wingbeat`, given in the -47.5 deg frame) has its tip
higher at the front reversal and lower at mid-stroke, so its least-squares plane is pitched by
+12.2 deg and rolled by -9.4 deg from that frame, and its in-plane amplitude is 65.1 deg against
the stroke angle's 64.1 deg (:data:`oidviz.wingbeat.STROKE_PLANE_PITCH` and its neighbours).
A wingbeat modulated per Eq 1-2 in any other frame moves its fitted plane whenever its
amplitude or offset changes.

Temporal resolution: a wingbeat shows its stroke plane over a whole cycle and its amplitude
and offset only at the reversals, so the inputs are wingbeat-resolution quantities. For a
sinusoidal input of frequency ``f`` the peak-based ``Phi`` and ``phi_off`` have the gain of
the half-stroke pairs and the linear interpolation, ``cos(pi f / 2 f_wb) sinc^2(f / 2 f_wb)``
(0.994 at 10 Hz, 0.91 at 40 Hz for *D. hydei*), and the plane fit that of its one-wingbeat
window, ``sinc(f / f_wb)`` (0.995, 0.93); content above ``f_wb / 2`` cannot be recovered from
the reversals and aliases. Neither mixes the inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

__all__ = [
    "BETA_DEFAULT",
    "SPAN_SIGN",
    "Side",
    "quat_normalize",
    "quat_multiply",
    "quat_conjugate",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_mirror_xz",
    "wing_angles_to_quat",
    "quat_to_wing_angles",
    "wing_span_body",
    "wing_tip_body",
    "wing_axes_body",
    "stroke_plane_normal",
    "stroke_plane_angles",
    "fillable_gaps",
    "BodyKinematics",
    "body_kinematics",
    "WingbeatFrequency",
    "wingbeat_frequency",
    "StrokePlaneFit",
    "fit_stroke_plane",
    "in_plane_angle",
    "HalfStrokes",
    "half_strokes",
    "WingSeries",
    "WingKinematics",
    "wing_kinematics",
]

Side = Literal["left", "right"]

#: Default stroke-plane angle relative to the body axis, rad (facts.md: "stroke plane relative to
#: body axis ~ -47.5 deg", Dickinson-lab analysis code; unverified, so always a parameter).
BETA_DEFAULT: float = float(np.deg2rad(-47.5))

#: Sign of the wing-frame y axis along the span (root -> tip), per wing.
SPAN_SIGN: dict[str, float] = {"left": 1.0, "right": -1.0}


# --------------------------------------------------------------------------------------------
# Quaternion helpers (scalar-first, vectorised over leading axes)
# --------------------------------------------------------------------------------------------


def _as_quat(q, name: str = "q") -> np.ndarray:
    arr = np.asarray(q, dtype=float)
    if arr.shape[-1:] != (4,):
        raise ValueError(
            f"{name}: expected shape (..., 4) scalar-first quaternions, got {arr.shape}"
        )
    return arr


def _check_side(side: str) -> str:
    if side not in SPAN_SIGN:
        raise ValueError(f"side: expected 'left' or 'right', got {side!r}")
    return side


def quat_normalize(q, name: str = "q") -> np.ndarray:
    """Unit quaternions with ``w >= 0``; shape ``(..., 4)``.

    Raises
    ------
    ValueError
        If any quaternion has (near-)zero or non-finite norm.
    """
    q = _as_quat(q, name)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = ~np.isfinite(n) | (n < 1e-12)
    if np.any(bad):
        raise ValueError(f"{name}: {int(np.count_nonzero(bad))} quaternion(s) with zero/NaN norm")
    out = q / n
    return np.where(out[..., :1] < 0, -out, out)


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``); shape ``(..., 4)``."""
    a = _as_quat(a, "a")
    b = _as_quat(b, "b")
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion); shape ``(..., 4)``."""
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q, v) -> np.ndarray:
    """Rotate vectors: ``R(q) v``; ``q`` shape ``(..., 4)`` (unit), ``v`` shape ``(..., 3)``."""
    q = _as_quat(q)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices of unit quaternions; shape ``(..., 3, 3)``."""
    q = _as_quat(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m) -> np.ndarray:
    """Unit quaternions (``w >= 0``) of rotation matrices of shape ``(..., 3, 3)``."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(m, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m: expected shape (..., 3, 3), got {m.shape}")
    lead = m.shape[:-2]
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return quat_normalize(q.reshape(lead + (4,)))


def quat_mirror_xz(q) -> np.ndarray:
    """Mirror a rotation in the body's x-z plane: ``R -> M R M`` with ``M = diag(1, -1, 1)``.

    For a quaternion ``(w, x, y, z)`` this is ``(w, -x, y, -z)``: reflecting the rotation axis
    ``n`` gives ``M n``, and the reflection's determinant -1 reverses the sense of rotation.
    """
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, 1.0, -1.0])


def _axis_quat(axis: int, angle: np.ndarray) -> np.ndarray:
    half = 0.5 * np.asarray(angle, dtype=float)
    out = np.zeros(half.shape + (4,))
    out[..., 0] = np.cos(half)
    out[..., 1 + axis] = np.sin(half)
    return out


# --------------------------------------------------------------------------------------------
# Wing angles <-> wing quaternions
# --------------------------------------------------------------------------------------------


def wing_angles_to_quat(phi, theta, alpha, side: Side, beta=BETA_DEFAULT, roll=0.0) -> np.ndarray:
    """Wing -> body quaternions from the (3-1-2) wing angles (module docstring convention).

    Parameters
    ----------
    phi, theta, alpha : array_like, shape (N,) (or any broadcastable shape)
        Stroke (positive forward), deviation (positive dorsal, out of the stroke plane) and
        rotation (chord angle above the stroke plane, positive leading edge dorsal), rad.
    side : {"left", "right"}
        Which wing; the right wing is the mirror image of the left (same signs, same motion).
    beta : float or array_like, shape (N,)
        Stroke-plane angle relative to the body axis, rad, positive nose-up like body pitch;
        default :data:`BETA_DEFAULT` (-47.5 deg).
    roll : float or array_like, shape (N,)
        Stroke-plane roll about the stroke plane's forward axis ``x_s``, rad; positive raises
        the plane's lateral (``phi = 0``) direction dorsally on either wing (dihedral).
        Default 0 (the plane contains the body's lateral axis).

    Returns
    -------
    q : ndarray, shape (N, 4)
        Scalar-first unit quaternions (``w >= 0``) mapping wing-frame vectors to the body frame:
        ``R = R_y(-beta) R_x(roll) R_z(-phi) R_x(theta) R_y(-alpha)`` (left) and its x-z mirror
        (right).

    References
    ----------
    Faruque et al. 2018, Sect 5.1.2 (the (3-1-2) sequence); facts.md (R_alpha R_theta R_phi
    R_beta, left and right wings mirrored).
    """
    side = _check_side(side)
    phi, theta, alpha, beta, roll = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (phi, theta, alpha, beta, roll))
    )
    frame = _axis_quat(1, -beta)
    if np.any(roll != 0):
        frame = quat_multiply(frame, _axis_quat(0, roll))
    q = quat_multiply(
        quat_multiply(frame, _axis_quat(2, -phi)),
        quat_multiply(_axis_quat(0, theta), _axis_quat(1, -alpha)),
    )
    if side == "right":
        q = quat_mirror_xz(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_wing_angles(
    q, side: Side, beta=BETA_DEFAULT, roll=0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decompose wing -> body quaternions into the (3-1-2) wing angles (inverse of
    :func:`wing_angles_to_quat`).

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Scalar-first wing -> body quaternions (normalised here; the sign is irrelevant).
    side : {"left", "right"}
    beta : float or array_like, shape (N,)
        Stroke-plane angle of the frame in which the angles are measured, rad (default -47.5 deg).
    roll : float or array_like, shape (N,)
        Stroke-plane roll of that frame, rad (default 0; see :func:`wing_angles_to_quat`).

    Returns
    -------
    phi, theta, alpha : ndarray, shape (N,)
        Stroke and rotation in ``(-pi, pi]``, deviation in ``[-pi/2, pi/2]``, rad. Near
        ``theta = +-pi/2`` (gimbal lock) ``phi`` and ``alpha`` are not separable; the
        decomposition then still reproduces ``q`` but the split between them is arbitrary.

    Notes
    -----
    With ``R_sw = R_x(-roll) R_y(beta) R_bw = R_z(a) R_x(b) R_y(c)`` (left wing, ``a = -phi``,
    ``b = theta``, ``c = -alpha``; the right wing is mirrored first), the matrix entries give
    ``b = asin(R21)``, ``a = atan2(-R01, R11)``, ``c = atan2(-R20, R22)``.
    """
    side = _check_side(side)
    return _wing_angles_unit(quat_normalize(q, "q"), side, beta, roll)


def _wing_angles_unit(q: np.ndarray, side: str, beta, roll=0.0) -> tuple[np.ndarray, ...]:
    """:func:`quat_to_wing_angles` for quaternions already known to be unit (no checks)."""
    w, x, y, z = (q[..., i] for i in range(4))
    # entries of R_bw that the decomposition needs
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r11 = 1 - 2 * (x * x + z * z)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    if side == "right":  # M R M with M = diag(1, -1, 1) flips the (0,1) and (2,1) entries
        r01 = -r01
        r21 = -r21
    # R_sw = R_y(beta) R_bw (row 1 is unchanged by the pitch)
    beta = np.asarray(beta, dtype=float)
    cb, sb = np.cos(beta), np.sin(beta)
    s01 = cb * r01 + sb * r21
    s21 = cb * r21 - sb * r01
    s20 = cb * r20 - sb * r00
    s22 = cb * r22 - sb * r02
    s11 = r11
    roll = np.asarray(roll, dtype=float)
    if np.any(roll != 0):
        # then R_x(-roll) mixes rows 1 and 2 (the mirror also flips the (1,0) and (1,2) entries)
        r10 = 2 * (x * y + w * z)
        r12 = 2 * (y * z - w * x)
        if side == "right":
            r10 = -r10
            r12 = -r12
        cr, sr = np.cos(roll), np.sin(roll)
        s11, s21 = cr * r11 + sr * s21, cr * s21 - sr * r11
        s20 = cr * s20 - sr * r10
        s22 = cr * s22 - sr * r12
    theta = np.arcsin(np.clip(s21, -1.0, 1.0))
    phi = -np.arctan2(-s01, s11)
    alpha = -np.arctan2(-s20, s22)
    # map -pi (from negating atan2's +pi) to +pi so the range is (-pi, pi]
    phi = np.where(phi <= -np.pi, phi + 2 * np.pi, phi)
    alpha = np.where(alpha <= -np.pi, alpha + 2 * np.pi, alpha)
    return phi, theta, alpha


def wing_span_body(q, side: Side) -> np.ndarray:
    """Unit span vector (root -> tip) of a wing in the body frame; shape ``(N, 3)``.

    ``R(q) (SPAN_SIGN[side] * e_y)``: ``+y_w`` for the left wing, ``-y_w`` for the right wing.
    At zero wing angles this is ``+y_b`` (left) / ``-y_b`` (right).
    """
    side = _check_side(side)
    return _span_unit(quat_normalize(q, "q"), side)


def _span_unit(q: np.ndarray, side: str) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    col_y = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1)
    return SPAN_SIGN[side] * col_y


def wing_tip_body(q, side: Side) -> np.ndarray:
    """Wing-tip unit vector in the body frame (the span direction; multiply by the wing length
    and add the hinge position for a point). Same as :func:`wing_span_body`; shape ``(N, 3)``."""
    return wing_span_body(q, side)


def wing_axes_body(q, side: Side) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body-frame unit vectors of a wing: ``(span, chord, normal)``, each shape ``(N, 3)``.

    ``span`` root -> tip; ``chord`` trailing -> leading edge (``x_w``); ``normal`` the dorsal
    surface normal (``z_w``). At zero angles: chord = ``x_s``, normal = ``z_s`` for both wings.
    """
    side = _check_side(side)
    m = quat_to_matrix(quat_normalize(q, "q"))
    return SPAN_SIGN[side] * m[..., :, 1], m[..., :, 0], m[..., :, 2]


def stroke_plane_normal(beta, roll=0.0, side: Side = "left") -> np.ndarray:
    """Stroke-plane normal ``z_s`` in the body frame; shape (..., 3).

    ``R_y(-beta) R_x(roll) e_z = (-sin beta cos roll, -sin roll, cos beta cos roll)`` for the
    left wing; the right wing's is its x-z mirror image (``y`` component negated). With
    ``roll = 0`` both are ``(-sin beta, 0, cos beta)``.
    """
    side = _check_side(side)
    beta, roll = np.broadcast_arrays(np.asarray(beta, dtype=float), np.asarray(roll, float))
    cr = np.cos(roll)
    ny = -SPAN_SIGN[side] * np.sin(roll)
    return np.stack([-np.sin(beta) * cr, ny, np.cos(beta) * cr], axis=-1)


def stroke_plane_angles(normal, side: Side) -> tuple[np.ndarray, np.ndarray]:
    """Stroke-plane angle and roll ``(beta, roll)`` of a plane normal (inverse of
    :func:`stroke_plane_normal`), rad, each of shape ``normal.shape[:-1]``.

    ``beta = atan2(-n_x, n_z)`` (the paper's arctangent of the fitted normal, Sect 4.2) and
    ``roll = -asin(n_y)`` for the left wing (``+asin(n_y)`` for the right). The normal is
    normalised here; it should point dorsally (``n_z > 0``).
    """
    side = _check_side(side)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    beta = np.arctan2(-n[..., 0], n[..., 2])
    roll = -SPAN_SIGN[side] * np.arcsin(np.clip(n[..., 1], -1.0, 1.0))
    return beta, roll


# --------------------------------------------------------------------------------------------
# Shared helpers: validity masks, gaps, runs
# --------------------------------------------------------------------------------------------


def _check_fs(fs) -> float:
    fs = float(fs)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs: expected a positive frame rate in Hz, got {fs}")
    return fs


def _valid_mask(valid, n: int, name: str = "valid") -> np.ndarray:
    if valid is None:
        return np.ones(n, dtype=bool)
    v = np.asarray(valid)
    if v.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {v.shape}")
    if v.dtype != bool:
        if not np.all(np.isin(v, (0, 1))):
            raise ValueError(f"{name}: expected booleans (or 0/1)")
        v = v.astype(bool)
    return v


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start (inclusive) and stop (exclusive) indices of the True runs of a 1-D mask."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def fillable_gaps(valid: np.ndarray, max_gap: int) -> np.ndarray:
    """Frames that are invalid but inside an interior gap of at most ``max_gap`` frames.

    Gaps touching the first or last frame are never fillable (no data on one side).
    """
    valid = np.asarray(valid, dtype=bool)
    out = np.zeros(valid.shape, dtype=bool)
    if max_gap <= 0:
        return out
    starts, stops = _runs(~valid)
    n = valid.size
    for a, b in zip(starts, stops, strict=True):
        if a > 0 and b < n and (b - a) <= max_gap:
            out[a:b] = True
    return out


def _interp_fill(x: np.ndarray, valid: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """Copy of ``x`` (N,) or (N, k) with ``fill`` frames linearly interpolated from ``valid``
    frames and every other invalid frame NaN."""
    x = np.array(x, dtype=float, copy=True)
    idx = np.arange(x.shape[0])
    bad = ~valid
    if np.any(fill):
        xs = x.reshape(x.shape[0], -1)
        for j in range(xs.shape[1]):
            xs[fill, j] = np.interp(idx[fill], idx[valid], xs[valid, j])
    x[bad & ~fill] = np.nan
    return x


def _odd_window(frames: float, minimum: int) -> int:
    w = max(int(round(frames)), minimum)
    return w if w % 2 == 1 else w + 1


def _savgol_runs(
    x: np.ndarray, usable: np.ndarray, window: int, polyorder: int, deriv: int, delta: float
) -> np.ndarray:
    """Savitzky-Golay smoothing/differentiation applied to each run of usable frames.

    Runs shorter than the window give NaN (reported by the callers as undefined)."""
    from scipy.signal import savgol_filter

    out = np.full(x.shape, np.nan)
    starts, stops = _runs(usable)
    for a, b in zip(starts, stops, strict=True):
        if b - a >= window:
            out[a:b] = savgol_filter(
                x[a:b], window, polyorder, deriv=deriv, delta=delta, axis=0, mode="interp"
            )
    return out


def _hemisphere_continuous(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so consecutive valid samples have a non-negative dot product
    (q and -q are the same rotation; smoothing needs a continuous representative)."""
    q = q.copy()
    iv = np.flatnonzero(valid)
    if iv.size > 1:
        qv = q[iv]
        flip = np.sum(qv[1:] * qv[:-1], axis=1) < 0
        sign = np.r_[1.0, np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)]
        q[iv] = qv * sign[:, None]
    return q


def _clean_quats(q, valid: np.ndarray, name: str) -> np.ndarray:
    """Normalised quaternions; invalid frames set to identity (masked later). Non-finite or
    zero-norm quaternions on frames marked valid raise."""
    q = _as_quat(q, name)
    if q.ndim != 2:
        raise ValueError(f"{name}: expected shape (N, 4), got {q.shape}")
    if not np.all(valid):
        q = np.where(valid[:, None], q, np.array([1.0, 0, 0, 0]))
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    bad = ~np.isfinite(n) | (n < 1e-12)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name}: frame {i} is marked valid but its quaternion is {q[i]} (zero or non-finite "
            "norm); mark it invalid"
        )
    return q / n[:, None]


# --------------------------------------------------------------------------------------------
# Body kinematics (longitudinal states in the stability axes)
# --------------------------------------------------------------------------------------------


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
    position,
    q_body,
    fs: float,
    valid=None,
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
        out most of the within-wingbeat body oscillation and the tracking noise (facts.md:
        ~4.4% of a body length in position, ~3 deg in orientation, RMS).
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
    starts, stops = _runs(defined)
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


# --------------------------------------------------------------------------------------------
# Wingbeat frequency
# --------------------------------------------------------------------------------------------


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
    x,
    fs: float,
    valid=None,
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
    if x.ndim != 2 or x.shape[0] < 8:
        raise ValueError(f"x: expected shape (N,) or (N, k) with N >= 8, got {x.shape}")
    n = x.shape[0]
    lo, hi = float(band[0]), float(band[1])
    if not (0 < lo < hi <= fs / 2):
        raise ValueError(f"band: expected 0 < lo < hi <= fs/2 = {fs / 2} Hz, got {band}")
    valid = _valid_mask(valid, n) & np.all(np.isfinite(x), axis=1)
    method = "hann-windowed zero-padded FFT peak, parabolic log-power refinement"
    if np.count_nonzero(valid) < 8:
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
# Stroke plane (moving-window least-squares plane through the wing hinge)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StrokePlaneFit:
    """Moving-window stroke-plane fit of one wing.

    Attributes
    ----------
    normal : ndarray, shape (N, 3)
        Unit normal of the fitted plane in the input frame, oriented towards ``n_ref``.
    beta : ndarray, shape (N,)
        Stroke-plane angle ``atan2(-n_x, n_z)``, rad (this module's convention).
    coverage : ndarray, shape (N,)
        Fraction of the window covered by valid frames.
    planarity : ndarray, shape (N,)
        RMS distance of the window's tip path from the plane (unit tip vectors: ~ the RMS
        out-of-plane angle, rad).
    sweep : ndarray, shape (N,)
        ``sqrt(2 lambda_mid)``: the in-plane spread of the tip path across the stroke (~ the
        sine of the stroke amplitude for a sinusoidal stroke). A wing that does not sweep
        defines no plane; windows with ``sweep < sin(min_amplitude)`` are NaN.
    window_frames : float
        Window length in (fractional) frames.
    """

    normal: np.ndarray = field(repr=False)
    beta: np.ndarray = field(repr=False)
    coverage: np.ndarray = field(repr=False)
    planarity: np.ndarray = field(repr=False)
    sweep: np.ndarray = field(repr=False)
    window_frames: float


_BLOCK = 16384
_THREADED_MIN_FRAMES = 50_000  # below this, thread start-up costs more than it saves


def _smallest_eigvec(s, inv, through_hinge, n_ref, iterations):
    """Smallest eigenvector (oriented towards ``n_ref``) and the two smallest eigenvalues of
    the window moment matrices in ``s`` (rows xx, xy, xz, yy, yz, zz[, x, y, z]) / weight."""
    cxx, cxy, cxz, cyy, cyz, czz = (s[j] * inv for j in range(6))
    if not through_hinge:
        mx, my, mz = (s[j] * inv for j in range(6, 9))
        cxx, cxy, cxz = cxx - mx * mx, cxy - mx * my, cxz - mx * mz
        cyy, cyz, czz = cyy - my * my, cyz - my * mz, czz - mz * mz

    # adjugate = det(C) C^-1: its dominant eigenvector is C's smallest (exact for rank 2).
    # Two plain inverse-iteration steps from n_ref, then Rayleigh-quotient-shifted steps with
    # adj(C - sigma I), which converge cubically (a plain step only gains lambda_min/lambda_mid,
    # slow for a small stroke amplitude with a large deviation).
    def adjugate(sig):
        dxx, dyy, dzz = cxx - sig, cyy - sig, czz - sig
        return (
            dyy * dzz - cyz * cyz,
            dxx * dzz - cxz * cxz,
            dxx * dyy - cxy * cxy,
            cxz * cyz - cxy * dzz,
            cxy * cyz - dyy * cxz,
            cxy * cxz - dxx * cyz,
        )

    def quad(axx, ayy, azz, axy, axz, ayz, vx, vy, vz):
        return (
            axx * vx * vx + ayy * vy * vy + azz * vz * vz
            + 2 * (axy * vx * vy + axz * vx * vz + ayz * vy * vz)
        )  # fmt: skip

    a0 = adjugate(0.0)
    vx, vy, vz = float(n_ref[0]), float(n_ref[1]), float(n_ref[2])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore", under="ignore"):
        for it in range(max(1, int(iterations))):
            if it >= 2:
                bxx, byy, bzz, bxy, bxz, byz = adjugate(
                    quad(cxx, cyy, czz, cxy, cxz, cyz, vx, vy, vz)
                )
            else:
                bxx, byy, bzz, bxy, bxz, byz = a0
            vx, vy, vz = (
                bxx * vx + bxy * vy + bxz * vz,
                bxy * vx + byy * vy + byz * vz,
                bxz * vx + byz * vy + bzz * vz,
            )
            nv = 1.0 / np.sqrt(vx * vx + vy * vy + vz * vz)
            vx, vy, vz = vx * nv, vy * nv, vz * nv
        flip = np.where(vx * n_ref[0] + vy * n_ref[1] + vz * n_ref[2] < 0, -1.0, 1.0)
        vx, vy, vz = vx * flip, vy * flip, vz * flip
        lam_min = quad(cxx, cyy, czz, cxy, cxz, cyz, vx, vy, vz)
        # the other two eigenvalues: sum = trace - lam_min, product = v' adj(C) v
        ssum = cxx + cyy + czz - lam_min
        prod = quad(*a0, vx, vy, vz)
        lam_mid = 0.5 * (ssum - np.sqrt(np.maximum(ssum * ssum - 4 * prod, 0.0)))
    return np.column_stack([vx, vy, vz]), (lam_min, lam_mid)


def fit_stroke_plane(
    tip,
    fs: float,
    f_wingbeat: float,
    valid=None,
    *,
    periods: float = 1.0,
    n_ref=None,
    through_hinge: bool = True,
    min_coverage: float = 0.75,
    min_amplitude: float = float(np.deg2rad(15.0)),
    iterations: int = 4,
) -> StrokePlaneFit:
    """Least-squares plane fitted to the wing-tip path over a centred moving window.

    Parameters
    ----------
    tip : array_like, shape (N, 3)
        Wing-tip (span) unit vectors relative to the hinge, e.g. :func:`wing_tip_body`.
    fs, f_wingbeat : float
        Frame rate and wingbeat frequency, Hz; the window is ``periods / f_wingbeat`` long
        (one wingstroke in the paper), fractional frames included exactly.
    valid : array_like of bool, shape (N,), optional
        Invalid frames get zero weight.
    n_ref : array_like, shape (3,), optional
        Reference normal that starts the iteration and orients the result; default
        ``stroke_plane_normal(BETA_DEFAULT)``.
    through_hinge : bool
        True (default): the plane passes through the hinge (the origin of ``tip``), i.e. the
        smallest eigenvector of the second-moment matrix. A plane through the path's centroid
        (False) can lock onto the arc's sagitta instead of the deviation when the stroke
        amplitude is small, so it is offered only for comparison.
    min_coverage : float
        Windows with less valid coverage are NaN.
    min_amplitude : float
        Windows whose tip path sweeps less than about this stroke amplitude (rad; see
        ``StrokePlaneFit.sweep``) are NaN: a (nearly) still wing, e.g. before take-off, has no
        stroke plane, and a plane fitted to its jitter would invent reversals downstream.
    iterations : int
        Eigenvector steps: two inverse-iteration steps via the adjugate (exact in one step for a
        noise-free planar path), the rest Rayleigh-quotient shifted (cubic convergence).

    Returns
    -------
    StrokePlaneFit

    Notes
    -----
    O(N): the window sums of ``w``, ``w p`` and ``w p p^T`` come from cumulative integrals
    (:func:`oidviz.filters.centred_window_integral_rows`), not a loop over windows, and the smallest
    eigenvector of every 3x3 matrix is found by a few vectorised inverse-iteration steps
    (``np.linalg.eigh`` on 459,303 stacked matrices alone takes ~0.5 s per wing here).

    References
    ----------
    Faruque et al. 2018, Sect 4.2 (least-squares planar fit over a moving one-wingstroke
    window; beta from the arctangent of the fitted normal).
    """
    from oidviz.filters import centred_window_integral_rows

    fs = _check_fs(fs)
    p = np.asarray(tip, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"tip: expected shape (N, 3), got {p.shape}")
    n = p.shape[0]
    if not (f_wingbeat > 0):
        raise ValueError(f"f_wingbeat: expected a positive frequency in Hz, got {f_wingbeat}")
    valid = _valid_mask(valid, n) & np.all(np.isfinite(p), axis=1)
    n_ref = stroke_plane_normal(BETA_DEFAULT) if n_ref is None else np.asarray(n_ref, float)
    n_ref = n_ref / np.linalg.norm(n_ref)
    all_valid = bool(np.all(valid))
    win = periods * fs / f_wingbeat
    half = win / 2
    m = int(np.ceil(half)) + 1
    pt = np.ascontiguousarray((np.where(valid[:, None], p, 0.0) if not all_valid else p).T)
    wt = valid.astype(float)
    n_ch = 6 + (0 if through_hinge else 3) + (0 if all_valid else 1)
    v = np.empty((n, 3))
    lam = np.empty((2, n))
    sw = np.empty(n)
    # Streamed in cache-sized blocks with a halo of one half window: the window sums of a block
    # only need the samples within +-half of it (differences of a local cumulative sum), and
    # the per-frame 3x3 eigen-work then runs on cache-resident data. Same result as whole-array
    # processing, at a fraction of the memory traffic.
    for c0 in range(0, n, _BLOCK):
        c1 = min(n, c0 + _BLOCK)
        h0, h1 = max(0, c0 - m), min(n, c1 + m)
        x, y, z = pt[0, h0:h1], pt[1, h0:h1], pt[2, h0:h1]
        chans = np.empty((n_ch, h1 - h0))
        np.multiply(x, x, out=chans[0])
        np.multiply(x, y, out=chans[1])
        np.multiply(x, z, out=chans[2])
        np.multiply(y, y, out=chans[3])
        np.multiply(y, z, out=chans[4])
        np.multiply(z, z, out=chans[5])
        if not through_hinge:
            chans[6:9] = pt[:, h0:h1]
        if not all_valid:
            chans[-1] = wt[h0:h1]
        s_blk = centred_window_integral_rows(chans, half)[:, c0 - h0 : c1 - h0]
        if all_valid:
            pos = np.arange(c0, c1, dtype=float)
            sw[c0:c1] = np.minimum(pos + half, n - 1) - np.maximum(pos - half, 0)
        else:
            sw[c0:c1] = s_blk[-1]
        ok_b = (sw[c0:c1] / win >= min_coverage) & (sw[c0:c1] > 1e-12)
        inv = 1.0 / np.where(ok_b, sw[c0:c1], np.inf)
        v[c0:c1], lam[:, c0:c1] = _smallest_eigvec(s_blk, inv, through_hinge, n_ref, iterations)
    coverage = sw / win
    ok = (coverage >= min_coverage) & np.isfinite(sw) & (sw > 1e-12)
    lam_min, lam_mid = lam
    sweep = np.sqrt(np.maximum(2 * lam_mid, 0.0))
    good = ok & np.all(np.isfinite(v), axis=1)
    good &= sweep >= np.sin(min_amplitude)
    v[~good] = np.nan
    sweep[~ok] = np.nan
    planarity = np.where(good, np.sqrt(np.maximum(lam_min, 0.0)), np.nan)
    beta = np.arctan2(-v[:, 0], v[:, 2])
    return StrokePlaneFit(
        normal=v,
        beta=beta,
        coverage=coverage,
        planarity=planarity,
        sweep=sweep,
        window_frames=float(win),
    )


def in_plane_angle(tip, normal, ref=None) -> np.ndarray:
    """Angle of the tip within a (fitted) plane, rad, shape (N,): convention-free stroke angle.

    ``atan2(tip . e2, tip . e1)`` with ``e1`` the unit projection of ``ref`` (default: the
    mean tip direction over the valid frames) onto each frame's plane and ``e2 = n x e1``. Its
    peak-to-peak is the stroke amplitude in that plane whatever the wing-frame convention.
    """
    p = np.asarray(tip, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    if ref is None:
        ref = np.nanmean(p, axis=0)
    ref = np.asarray(ref, dtype=float)
    e1 = ref - np.sum(ref * nrm, axis=-1, keepdims=True) * nrm
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(nrm, e1)
    return np.arctan2(np.sum(p * e2, axis=-1), np.sum(p * e1, axis=-1))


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
    gamma,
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
            starts, stops = _runs(ok_p)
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


# --------------------------------------------------------------------------------------------
# Wing kinematics -> control inputs
# --------------------------------------------------------------------------------------------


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
        Collective stroke-plane angle ``(beta_R + beta_L) / 2`` (relative to the body axis).
    phi_off : ndarray
        Collective stroke bias ``(phi_off_R + phi_off_L) / 2``.
    beta_d : ndarray
        Differential stroke-plane angle ``(beta_R - beta_L) / 2`` (lateral; not a model input).
    Phi_mean, beta_c_mean, phi_off_mean, beta_d_mean : float
        Trial means over the defined frames (the reference condition).
    dPhi, dbeta_c, dphi_off, dbeta_d : ndarray
        Perturbations from the trial means; ``[dPhi, dbeta_c, dphi_off]`` are the model inputs
        (Eq 26 input order), see :attr:`inputs`.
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
        """Model inputs ``[dPhi, dbeta_c, dphi_off]`` (Eq 26 order), shape (N, 3), rad."""
        return np.column_stack([self.dPhi, self.dbeta_c, self.dphi_off])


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
    q_body,
    q_left,
    q_right,
    valid=None,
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
