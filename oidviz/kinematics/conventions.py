"""Frame and wing-angle conventions: quaternions, wing angles and stroke planes.

This module owns the project's frame and wing-angle conventions. Every other module composes
or decomposes wing quaternions only through :func:`wing_angles_to_quat` and
:func:`quat_to_wing_angles` (both re-exported by :mod:`oidviz.kinematics`).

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
    ``z_s = (-sin beta, 0, cos beta)``. The default ``beta = -47.5 deg`` (the *D. hydei* body
    model of the Dickinson-lab flight-analysis code behind the free-flight data of Muijres et
    al. 2014, Science 344:172; unpublished, so always a parameter) makes the stroke plane
    horizontal when the body is pitched up by the free-flight 47.5 deg, so stroke-plane pitch
    in the lab = body pitch + beta.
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

    The transpose (body -> wing) is ``R_alpha . R_theta . R_phi . R_beta``, the order of the
    Dickinson-lab flight-analysis code behind Muijres et al. 2014 (Science 344:172):
    stroke-plane tilt first, then stroke about the stroke-plane normal, then deviation, then
    rotation about the span. With this mirroring the same signs mean the same motion on both
    wings:

    * ``phi`` > 0: the wing is swept forward (towards the head) within the stroke plane;
    * ``theta`` > 0: the tip is raised out of the stroke plane, dorsally (towards ``z_s``);
    * ``alpha``: angle of the chord (trailing -> leading edge) above the stroke plane, measured
      from ``x_s`` towards ``z_s``: 0 = wing flat with the leading edge forward, 90 deg = wing
      perpendicular to the stroke plane, ~45 deg on the downstroke and ~135 deg on the upstroke
      of the measured steady wingbeat (:mod:`oidviz.wingbeat_reference`).

    Ranges returned: ``phi, alpha`` in ``(-pi, pi]``, ``theta`` in ``[-pi/2, pi/2]``; the
    decomposition is singular (gimbal lock) at ``theta = +-pi/2`` (span along the stroke-plane
    normal).
Units
    Time in s, angles in rad, lengths in m, frame rate in Hz. Degrees only at the edges.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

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
]

Side = Literal["left", "right"]

#: Default stroke-plane angle relative to the body axis, rad: about -47.5 deg in the *D. hydei*
#: body model of the Dickinson-lab flight-analysis code behind Muijres et al. 2014 (Science
#: 344:172; unpublished, so always a parameter).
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


def quat_normalize(q: ArrayLike, name: str = "q") -> np.ndarray:
    """Unit quaternions with ``w >= 0``; shape ``(..., 4)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar-first ``(w, x, y, z)`` quaternions of any non-zero norm and either sign.
    name : str
        Name of the argument as the caller knows it, used only in error messages.

    Returns
    -------
    ndarray, shape (..., 4)
        ``q`` divided by its norm and negated where ``w < 0``, so the same rotation always has
        the same representative (``w >= 0``).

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


def quat_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``); shape ``(..., 4)``.

    Parameters
    ----------
    a : array_like, shape (..., 4)
        Scalar-first quaternion applied second (the outer rotation, e.g. body -> lab).
    b : array_like, shape (..., 4)
        Scalar-first quaternion applied first (the inner rotation, e.g. wing -> body).
        Leading axes of ``a`` and ``b`` broadcast.

    Returns
    -------
    ndarray, shape (..., 4)
        The product, scalar-first; not renormalised and not sign-canonicalised (``w`` may be
        negative). For ``a`` of G in H and ``b`` of F in G it is the quaternion of F in H.
    """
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


def quat_conjugate(q: ArrayLike) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion); shape ``(..., 4)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar-first quaternions.

    Returns
    -------
    ndarray, shape (..., 4)
        ``(w, -x, -y, -z)``: for a unit quaternion of frame F in G, the quaternion of G in F.
    """
    q = _as_quat(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_rotate(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Rotate vectors: ``R(q) v``; ``q`` shape ``(..., 4)`` (unit), ``v`` shape ``(..., 3)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar-first unit quaternions of frame F in frame G (not normalised here: a non-unit
        ``q`` also scales ``v``).
    v : array_like, shape (..., 3)
        Vectors in frame F, any unit (m, m/s, unitless directions); leading axes broadcast
        with those of ``q``.

    Returns
    -------
    ndarray, shape (..., 3)
        The same vectors in frame G, in the units of ``v``.
    """
    q = _as_quat(q)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrices of unit quaternions; shape ``(..., 3, 3)``.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar-first unit quaternions of frame F in frame G (assumed unit; not normalised).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``R(q)`` with ``v_G = R v_F``; its columns are F's axes expressed in G.
    """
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


def matrix_to_quat(m: ArrayLike) -> np.ndarray:
    """Unit quaternions (``w >= 0``) of rotation matrices of shape ``(..., 3, 3)``.

    Parameters
    ----------
    m : array_like, shape (..., 3, 3)
        Rotation matrices (``v_G = m v_F``); slightly non-orthogonal matrices are projected
        to the nearest rotation by :class:`scipy.spatial.transform.Rotation`.

    Returns
    -------
    ndarray, shape (..., 4)
        Scalar-first unit quaternions with ``w >= 0`` (inverse of :func:`quat_to_matrix`).

    Raises
    ------
    ValueError
        If the last two axes of ``m`` are not ``(3, 3)``.
    """
    from scipy.spatial.transform import Rotation

    m = np.asarray(m, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"m: expected shape (..., 3, 3), got {m.shape}")
    lead = m.shape[:-2]
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return quat_normalize(q.reshape(lead + (4,)))


def quat_mirror_xz(q: ArrayLike) -> np.ndarray:
    """Mirror a rotation in the body's x-z plane: ``R -> M R M`` with ``M = diag(1, -1, 1)``.

    For a quaternion ``(w, x, y, z)`` this is ``(w, -x, y, -z)``: reflecting the rotation axis
    ``n`` gives ``M n``, and the reflection's determinant -1 reverses the sense of rotation.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar-first quaternions, e.g. a left-wing wing -> body rotation.

    Returns
    -------
    ndarray, shape (..., 4)
        The mirrored quaternions (same norm and same ``w``): the left-right mirror image of
        the motion, e.g. the right wing's quaternion for the same wing angles.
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


def wing_angles_to_quat(
    phi: ArrayLike,
    theta: ArrayLike,
    alpha: ArrayLike,
    side: Side,
    beta: ArrayLike = BETA_DEFAULT,
    roll: ArrayLike = 0.0,
) -> np.ndarray:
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
    Faruque et al. 2018 (Biol Cybern 112:165), Sect 5.1.2 (the (3-1-2) sequence); the rotation
    order ``R_alpha R_theta R_phi R_beta`` and the left/right mirroring of the Dickinson-lab
    flight-analysis code behind Muijres et al. 2014 (Science 344:172).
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
    q: ArrayLike, side: Side, beta: ArrayLike = BETA_DEFAULT, roll: ArrayLike = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decompose wing -> body quaternions into the (3-1-2) wing angles (inverse of
    :func:`wing_angles_to_quat`).

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Scalar-first wing -> body quaternions (normalised here; the sign is irrelevant).
    side : {"left", "right"}
        Which wing ``q`` belongs to; the right wing is mirrored before decomposing, so the
        same angles mean the same motion on both wings.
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


def wing_span_body(q: ArrayLike, side: Side) -> np.ndarray:
    """Unit span vector (root -> tip) of a wing in the body frame; shape ``(N, 3)``.

    ``R(q) (SPAN_SIGN[side] * e_y)``: ``+y_w`` for the left wing, ``-y_w`` for the right wing.
    At zero wing angles this is ``+y_b`` (left) / ``-y_b`` (right).

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Scalar-first wing -> body quaternions (normalised here).
    side : {"left", "right"}
        Which wing; selects the sign of ``y_w`` along the span (:data:`SPAN_SIGN`).

    Returns
    -------
    ndarray, shape (N, 3)
        Unit span vectors in the body frame (``x_b`` forward, ``y_b`` left, ``z_b`` dorsal).

    Raises
    ------
    ValueError
        If ``side`` is not ``"left"`` or ``"right"``, or a quaternion has zero norm.
    """
    side = _check_side(side)
    return _span_unit(quat_normalize(q, "q"), side)


def _span_unit(q: np.ndarray, side: str) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    col_y = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1)
    return SPAN_SIGN[side] * col_y


def wing_tip_body(q: ArrayLike, side: Side) -> np.ndarray:
    """Wing-tip unit vector in the body frame (the span direction; multiply by the wing length
    and add the hinge position for a point). Same as :func:`wing_span_body`; shape ``(N, 3)``.

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Scalar-first wing -> body quaternions (normalised here).
    side : {"left", "right"}
        Which wing.

    Returns
    -------
    ndarray, shape (N, 3)
        Unit vectors from the wing hinge towards the tip, body frame (unitless).
    """
    return wing_span_body(q, side)


def wing_axes_body(q: ArrayLike, side: Side) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body-frame unit vectors of a wing: ``(span, chord, normal)``, each shape ``(N, 3)``.

    ``span`` root -> tip; ``chord`` trailing -> leading edge (``x_w``); ``normal`` the dorsal
    surface normal (``z_w``). At zero angles: chord = ``x_s``, normal = ``z_s`` for both wings.

    Parameters
    ----------
    q : array_like, shape (N, 4)
        Scalar-first wing -> body quaternions (normalised here).
    side : {"left", "right"}
        Which wing; only the span's sign depends on it (:data:`SPAN_SIGN`).

    Returns
    -------
    span, chord, normal : ndarray, shape (N, 3)
        Orthonormal unit vectors in the body frame. For the left wing they form a
        right-handed triad (``chord x span = normal``); for the right wing the span is
        ``-y_w``, so the triad is left-handed.
    """
    side = _check_side(side)
    m = quat_to_matrix(quat_normalize(q, "q"))
    return SPAN_SIGN[side] * m[..., :, 1], m[..., :, 0], m[..., :, 2]


def stroke_plane_normal(beta: ArrayLike, roll: ArrayLike = 0.0, side: Side = "left") -> np.ndarray:
    """Stroke-plane normal ``z_s`` in the body frame; shape (..., 3).

    ``R_y(-beta) R_x(roll) e_z = (-sin beta cos roll, -sin roll, cos beta cos roll)`` for the
    left wing; the right wing's is its x-z mirror image (``y`` component negated). With
    ``roll = 0`` both are ``(-sin beta, 0, cos beta)``.

    Parameters
    ----------
    beta : float or array_like, shape (...)
        Stroke-plane angle relative to the body axis, rad, positive nose-up like body pitch
        (e.g. :data:`BETA_DEFAULT`, -47.5 deg).
    roll : float or array_like, shape (...)
        Stroke-plane roll about ``x_s``, rad; positive raises the plane's lateral direction
        dorsally on either wing. Broadcasts with ``beta``.
    side : {"left", "right"}
        Which wing's plane; only the sign of the ``y`` component depends on it.

    Returns
    -------
    ndarray, shape (..., 3)
        Unit normal in the body frame, pointing dorsally for ``|beta| < pi/2``.
    """
    side = _check_side(side)
    beta, roll = np.broadcast_arrays(np.asarray(beta, dtype=float), np.asarray(roll, float))
    cr = np.cos(roll)
    ny = -SPAN_SIGN[side] * np.sin(roll)
    return np.stack([-np.sin(beta) * cr, ny, np.cos(beta) * cr], axis=-1)


def stroke_plane_angles(normal: ArrayLike, side: Side) -> tuple[np.ndarray, np.ndarray]:
    """Stroke-plane angle and roll ``(beta, roll)`` of a plane normal (inverse of
    :func:`stroke_plane_normal`), rad, each of shape ``normal.shape[:-1]``.

    ``beta = atan2(-n_x, n_z)`` (the paper's arctangent of the fitted normal, Sect 4.2) and
    ``roll = -asin(n_y)`` for the left wing (``+asin(n_y)`` for the right). The normal is
    normalised here; it should point dorsally (``n_z > 0``).

    Parameters
    ----------
    normal : array_like, shape (..., 3)
        Stroke-plane normals in the body frame, any non-zero length.
    side : {"left", "right"}
        Which wing's plane (the sign of the roll depends on it).

    Returns
    -------
    beta : ndarray, shape (...)
        Stroke-plane angle in ``(-pi, pi]``, rad, positive nose-up.
    roll : ndarray, shape (...)
        Stroke-plane roll in ``[-pi/2, pi/2]``, rad.
    """
    side = _check_side(side)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    beta = np.arctan2(-n[..., 0], n[..., 2])
    roll = -SPAN_SIGN[side] * np.arcsin(np.clip(n[..., 1], -1.0, 1.0))
    return beta, roll
