"""Blade-element quasi-steady forces on flapping wings (paper Eq 23-25).

Geometry (all vectors in the body frame b: x forward, y left, z dorsal, origin at the centre
of mass):

* Stroke-plane frame sp (as :mod:`oidviz.kinematics`): the body frame pitched about y_b by the
  stroke-plane angle ``beta``, measured like body pitch (positive nose-up), so
  ``x_sp = cos(beta) x_b + sin(beta) z_b`` and the stroke-plane normal
  ``z_sp = -sin(beta) x_b + cos(beta) z_b``. The *D. hydei* default ``beta = -47.5 deg``
  (from the Dickinson lab's D. hydei analysis code, unpublished) makes the stroke plane
  horizontal at the free-flight body pitch of 47.5 deg.
* Wing angles, left wing, (3-1-2) sequence (phi, theta_w, alpha) of Sect 5.1.2 in the
  stroke-plane frame: span ``s = (sin phi cos theta, cos phi cos theta, sin theta)``, so
  phi > 0 sweeps the wing forward and theta > 0 lifts it dorsally out of the stroke plane;
  ``e_phi = (cos phi, -sin phi, 0)`` (direction of forward stroke), ``e_theta = ds/dtheta``;
  the leading-edge direction of the chord is ``c = cos(alpha) e_phi + sin(alpha) e_theta`` and
  the wing normal ``n = -sin(alpha) e_phi + cos(alpha) e_theta``. So alpha = 90 deg is a
  vertical wing, alpha < 90 deg leads with the leading edge in the forward stroke and
  alpha > 90 deg in the backward stroke (as in steady-wingbeat.csv). The right wing is the
  mirror image (y -> -y) for equal angles. These are the span, chord (x_w) and normal (z_w)
  of :func:`oidviz.kinematics.wing_angles_to_quat` (``R_y(-beta) R_z(-phi) R_x(theta)
  R_y(-alpha)``); tests check the two agree. This module works with the angles only.

Aerodynamics per strip (still air):

* Eq 24: ``U_p = omega_w x R_p + v_b + omega_b x R_p``; ``R_p = hinge + r s``. The spanwise
  component of U_p is discarded (blade-element assumption).
* Eq 25: the angle of attack ``alpha_p = atan2(|U.n|, |U.c|)`` folded into [0, 90 deg], the range
  of the Dickinson et al. 1999 measurements.
* Eq 23 per strip: drag ``dD = 1/2 rho |U|^2 C_D dS`` against U; lift ``dL = 1/2 rho |U|^2 C_L dS``
  perpendicular to U and the span, on the side away from the impinging flow. Summed over strips
  this is exactly Eq 23's ``1/2 rho |U|^2 S r2^2 C_L`` for a revolving wing (strip radii preserve
  the second moment).
* The folded lift changes side where alpha_p passes 0 or 90 deg, and the 1999 fit is not zero
  there (C_L(0) = 0.027, C_L(90 deg) = 0.10), so the lift would jump. The side factor is blended
  to zero within ``blend`` rad of 0 and 90 deg (factor ``clip(sin 2psi / sin 2blend, -1, 1)``,
  default blend 3 deg), which makes the stroke average differentiable (needed by the
  linearisation) and leaves the force elsewhere exact. This regularisation is not free: across
  blend = 0.5-6 deg the derivatives move by up to ~10% (M_w), ~2% (M_u, M_q, M_Phi), < 0.5% for
  the force derivatives; weight support is unchanged to 4 digits.
* Optional rotational force (Sane & Dickinson 2002, J Exp Biol 205:1087; C_rot = 1.55):
  ``dF_rot = C_rot rho omega_s c^2 |U| dr``, with omega_s the spanwise angular velocity of the
  wing (wing rotation plus body pitch rate), applied perpendicular to the flow in the
  Kutta-Joukowski sense (positive when the wing pitches up, i.e. adds to lift when the angle of
  attack increases). Off by default: the paper neglects it (Sect 5.1.2).

References
----------
Faruque et al. 2018, Eq 23-25; Dickinson, Lehmann & Sane 1999; Sane & Dickinson 2002.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oidviz.aero.coefficients import DLS1999, AeroCoefficients
from oidviz.aero.morphology import Morphology, WingStrips, wing_strips

__all__ = [
    "wing_vectors",
    "blade_element_forces",
    "WingForces",
    "DEFAULT_BLEND",
]

DEFAULT_BLEND = np.deg2rad(3.0)


def wing_vectors(
    phi: np.ndarray, theta: np.ndarray, alpha: np.ndarray, beta: float | np.ndarray, side: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unit vectors of a wing in the body frame.

    Parameters
    ----------
    phi, theta, alpha : array_like, shape (n,)
        Stroke, deviation and rotation angles, rad (module docstring).
    beta : float or array_like, shape (n,)
        Stroke-plane angle relative to the body axis, rad, positive nose-up (oidviz.kinematics).
    side : {+1, -1}
        +1 left wing, -1 right wing (mirror image).

    Returns
    -------
    s, e_phi, e_theta, c, n : ndarray, shape (n, 3)
        Span, stroke direction, deviation direction, chord (leading edge), wing normal.
    """
    if side not in (1, -1):
        raise ValueError(f"side: must be +1 (left) or -1 (right), got {side}")
    phi, theta, alpha = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (phi, theta, alpha))
    sp, cp = np.sin(phi), np.cos(phi)
    st, ct = np.sin(theta), np.cos(theta)
    zero = np.zeros_like(phi)
    s = np.stack([sp * ct, cp * ct, st], axis=-1)
    e_phi = np.stack([cp, -sp, zero], axis=-1)
    e_theta = np.stack([-sp * st, -cp * st, ct], axis=-1)
    sa, ca = np.sin(alpha)[..., None], np.cos(alpha)[..., None]
    c = ca * e_phi + sa * e_theta
    n = -sa * e_phi + ca * e_theta
    # stroke-plane -> body: x_sp = (cb, 0, sb), y_sp = y_b, z_sp = (-sb, 0, cb)
    beta = np.asarray(beta, dtype=float)
    sb, cb = np.sin(beta), np.cos(beta)
    out = []
    for v in (s, e_phi, e_theta, c, n):
        x, y, z = v[..., 0], v[..., 1], v[..., 2]
        out.append(np.stack([cb * x - sb * z, side * y, sb * x + cb * z], axis=-1))
    return tuple(out)


@dataclass(frozen=True)
class WingForces:
    """Quasi-steady force on one or more wings, per sample.

    Attributes
    ----------
    force : ndarray, shape (n, 3)
        Aerodynamic force in the body frame, N.
    moment : ndarray, shape (n, 3)
        Moment about the centre of mass in the body frame, N m.
    alpha_p : ndarray, shape (n, N_strips)
        Angle of attack of each strip (Eq 25, folded into [0, pi/2]), rad. For several wings,
        that of the last one.
    """

    force: np.ndarray
    moment: np.ndarray
    alpha_p: np.ndarray


def blade_element_forces(
    angles: tuple[np.ndarray, np.ndarray, np.ndarray],
    rates: tuple[np.ndarray, np.ndarray, np.ndarray],
    v_body: np.ndarray,
    omega_body: np.ndarray,
    *,
    side: int,
    beta: float | np.ndarray,
    morph: Morphology,
    strips: WingStrips | None = None,
    coeffs: AeroCoefficients = DLS1999,
    rho: float = 1.204,
    rotational: bool = False,
    blend: float = DEFAULT_BLEND,
) -> WingForces:
    """Quasi-steady force and moment of one wing, vectorised over samples and strips.

    Parameters
    ----------
    angles : (phi, theta, alpha), each array_like shape (n,)
        Wing angles, rad.
    rates : (dphi, dtheta, dalpha), each array_like shape (n,)
        Their time derivatives, rad/s.
    v_body : array_like, shape (n, 3) or (3,)
        Centre-of-mass velocity relative to the air, body frame, m/s.
    omega_body : array_like, shape (n, 3) or (3,)
        Body angular velocity, body frame, rad/s (nose-up pitch is *negative* about y_b = left).
    side : {+1, -1}
        Left (+1) or right (-1) wing.
    beta : float or array_like (n,)
        Stroke-plane angle relative to the body axis, rad, positive nose-up (oidviz.kinematics).
    morph : Morphology
        Body and wing morphology.
    strips : WingStrips, optional
        Blade elements (default: 20 strips of ``morph``).
    coeffs : AeroCoefficients
        Lift, drag and rotational coefficients (default Dickinson et al. 1999).
    rho : float
        Air density, kg/m^3.
    rotational : bool
        Add the rotational force.
    blend : float
        Half-width, rad, of the lift-side blend at alpha_p = 0 and 90 deg (0: hard switch).

    Returns
    -------
    WingForces
        Per-sample force (n, 3) in N and moment about the centre of mass (n, 3) in N m, both
        in the body frame (x_b forward, y_b left, z_b dorsal), and each strip's angle of
        attack (n, N_strips), rad.
    """
    if strips is None:
        strips = wing_strips(morph)
    phi, theta, alpha = (np.atleast_1d(np.asarray(a, dtype=float)) for a in angles)
    dphi, dtheta, dalpha = (np.atleast_1d(np.asarray(a, dtype=float)) for a in rates)
    s, e_phi, e_theta, c, n = wing_vectors(phi, theta, alpha, beta, side)
    v_body = np.asarray(v_body, dtype=float)
    omega_body = np.asarray(omega_body, dtype=float)
    hinge = morph.hinge_position(side)
    r = strips.r  # (N,)
    # Eq 24. Wing motion moves a span point at r with r ds/dt = r (dphi cos(theta) e_phi +
    # dtheta e_theta); wing rotation about the span moves no span point.
    v_wing = (dphi * np.cos(theta))[:, None] * e_phi + dtheta[:, None] * e_theta  # (n, 3)
    R_p = hinge + r[None, :, None] * s[:, None, :]  # (n, N, 3)
    U = (
        r[None, :, None] * v_wing[:, None, :]
        + np.broadcast_to(v_body, (phi.size, 3))[:, None, :]
        + np.cross(np.broadcast_to(omega_body, (phi.size, 3))[:, None, :], R_p)
    )
    u_c = np.einsum("nkj,nj->nk", U, c)
    u_n = np.einsum("nkj,nj->nk", U, n)
    U2 = u_c**2 + u_n**2
    Umag = np.sqrt(U2)
    # Eq 25, folded into [0, 90 deg]
    alpha_p = np.arctan2(np.abs(u_n), np.abs(u_c))
    q_dyn = 0.5 * rho * strips.area[None, :]  # (1, N)
    # drag along -U_perp (U_perp = u_c c + u_n n)
    kd = -q_dyn * coeffs.C_D(alpha_p) * Umag  # (n, N)
    # lift: +-|U| (u_n c - u_c n) is perpendicular to U and the span; the side factor
    # sign(sin 2 psi) = sign(u_c u_n) puts it away from the impinging flow.
    sin2psi = np.where(U2 > 0, 2 * u_c * u_n / np.where(U2 > 0, U2, 1.0), 0.0)
    if blend > 0:
        side_factor = np.clip(sin2psi / np.sin(2 * blend), -1.0, 1.0)
    else:
        side_factor = np.sign(sin2psi)
    kl = q_dyn * coeffs.C_L(alpha_p) * Umag * side_factor  # (n, N)
    a_c = kd * u_c + kl * u_n  # coefficient of c
    a_n = kd * u_n - kl * u_c  # coefficient of n
    if rotational:
        # spanwise angular velocity in the left-wing-handed sense (see module docstring):
        # wing part -(dalpha + dphi sin theta), body part side * omega_b . s
        omega_s = -(dalpha + dphi * np.sin(theta)) + side * np.einsum(
            "nj,nj->n", np.broadcast_to(omega_body, (phi.size, 3)), s
        )
        kr = coeffs.C_rot * rho * (strips.chord**2 * strips.width)[None, :] * omega_s[:, None]
        a_c = a_c + kr * u_n
        a_n = a_n - kr * u_c
    dF = a_c[..., None] * c[:, None, :] + a_n[..., None] * n[:, None, :]  # (n, N, 3)
    force = dF.sum(axis=1)
    moment = np.cross(R_p, dF).sum(axis=1)
    return WingForces(force=force, moment=moment, alpha_p=alpha_p)
