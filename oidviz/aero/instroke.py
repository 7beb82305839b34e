"""Within-wingbeat quasi-steady loads for simulators (the hook for the synthetic generator).

:func:`instroke_forces` evaluates the blade-element model (:mod:`oidviz.aero.blade`, Eq 23-25)
frame by frame for arbitrary body motion and wing angles, so a simulator can drive the body
with the wingbeat-frequency force and pitch-moment oscillation the linear model averages away
(paper Fig 13, Sect 5.2.2). :func:`longitudinal_body_state` converts the longitudinal states
used elsewhere in oidviz into the body-frame velocities it needs, and
:func:`longitudinal_loads` turns its output back into (X, Z, M) along horizontal heading axes.

Conventions as in :mod:`oidviz.kinematics` and :mod:`oidviz.aero.model`: body frame x forward,
y left, z dorsal; stroke-plane angle ``beta`` relative to the body, positive nose-up
(default -47.5 deg); stroke phi > 0 forward, deviation theta > 0 dorsal, rotation alpha the
chord angle above the stroke plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from oidviz.aero.blade import blade_element_forces
from oidviz.aero.model import QSModel
from oidviz.aero.morphology import wing_strips

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["InstrokeForces", "instroke_forces", "longitudinal_body_state", "longitudinal_loads"]


@dataclass(frozen=True)
class InstrokeForces:
    """Per-frame quasi-steady loads on the body (both wings).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time, s.
    force_body : ndarray, shape (n, 3)
        Total aerodynamic force, body frame, N.
    moment_body : ndarray, shape (n, 3)
        Total aerodynamic moment about the centre of mass, body frame, N m.
    pitch_moment : ndarray, shape (n,)
        Nose-up pitch moment, N m (``-moment_body[:, 1]``, y_b points left).
    force_left, force_right : ndarray, shape (n, 3)
        Per-wing force, body frame, N.
    """

    t: np.ndarray
    force_body: np.ndarray
    moment_body: np.ndarray
    pitch_moment: np.ndarray
    force_left: np.ndarray
    force_right: np.ndarray


def longitudinal_body_state(
    u: ArrayLike, w: ArrayLike, q: ArrayLike, pitch: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame air velocity and angular velocity from longitudinal states.

    Parameters
    ----------
    u, w : array_like, shape (n,)
        Air-relative centre-of-mass velocity along the horizontal heading axis x_s (forward) and
        the downward axis z_s, m/s (total values, e.g. ``u0 + u``).
    q : array_like, shape (n,)
        Pitch rate, rad/s, nose-up.
    pitch : array_like, shape (n,)
        Body pitch (elevation of x_b above the horizontal), rad, total (e.g. 47.5 deg + theta).

    Returns
    -------
    v_body : ndarray, shape (n, 3)
        Air-relative centre-of-mass velocity in the body frame (x_b forward, y_b left, z_b
        dorsal), m/s; the y component is 0 (longitudinal motion only).
    omega_body : ndarray, shape (n, 3)
        Body angular velocity in the body frame, rad/s: ``(0, -q, 0)`` (nose-up is a
        negative rotation about the left-pointing y_b).
    """
    u, w, q, pitch = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (u, w, q, pitch)))
    c, s = np.cos(pitch), np.sin(pitch)
    up = -w
    v_body = np.stack([u * c + up * s, np.zeros_like(u), -u * s + up * c], axis=-1)
    omega_body = np.stack([np.zeros_like(q), -q, np.zeros_like(q)], axis=-1)
    return np.atleast_2d(v_body), np.atleast_2d(omega_body)


def longitudinal_loads(
    forces: InstrokeForces, pitch: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X, Z, M): force along x_s (forward) and z_s (down), N, and nose-up moment, N m.

    The body-frame force is rotated by the body pitch into the stability axes of Fig 4 of
    Faruque et al. 2018 (x_s horizontal along the heading, z_s down), the inverse of the
    rotation in :func:`longitudinal_body_state`.

    Parameters
    ----------
    forces : InstrokeForces
        Output of :func:`instroke_forces` (n frames).
    pitch : float or array_like, shape (n,)
        Total body pitch per frame (elevation of x_b above the horizontal), rad, nose-up
        positive, as passed to :func:`longitudinal_body_state`.

    Returns
    -------
    X : ndarray, shape (n,)
        Aerodynamic force along x_s (forward), N.
    Z : ndarray, shape (n,)
        Aerodynamic force along z_s (positive down; the weight support is negative), N.
    M : ndarray, shape (n,)
        Nose-up pitch moment about the centre of mass, N m (``forces.pitch_moment``).
    """
    pitch = np.asarray(pitch, dtype=float)
    c, s = np.cos(pitch), np.sin(pitch)
    F = forces.force_body
    X = F[:, 0] * c - F[:, 2] * s
    Z = -(F[:, 0] * s + F[:, 2] * c)
    return X, Z, forces.pitch_moment


def _angles_per_wing(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == (3, n):
        arr = np.stack([arr, arr])
    if arr.shape != (2, 3, n):
        raise ValueError(
            f"{name}: expected shape (3, {n}) for both wings or (2, 3, {n}) for (left, right) "
            f"wings of (phi, theta, alpha), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or Inf")
    return arr


def instroke_forces(
    t: np.ndarray,
    body_state: tuple[np.ndarray, np.ndarray],
    wing_angles: ArrayLike,
    *,
    wing_rates: ArrayLike | None = None,
    beta: ArrayLike | None = None,
    model: QSModel | None = None,
) -> InstrokeForces:
    """Quasi-steady aerodynamic force and moment on the body at every frame.

    Parameters
    ----------
    t : array_like, shape (n,)
        Time, s, strictly increasing (used to differentiate ``wing_angles`` when
        ``wing_rates`` is not given).
    body_state : (v_body, omega_body), each array_like shape (n, 3) or (3,)
        Air-relative centre-of-mass velocity (m/s) and body angular velocity (rad/s), body frame
        (see :func:`longitudinal_body_state`).
    wing_angles : array_like, shape (3, n) or (2, 3, n)
        (phi, theta, alpha) in rad for both wings (symmetric) or for (left, right).
    wing_rates : array_like, same shape as ``wing_angles``, optional
        Time derivatives, rad/s; default: second-order finite differences of ``wing_angles``
        in ``t`` (``numpy.gradient``), so sample at several tens of frames per wingbeat.
    beta : float or array_like shape (n,) or (2, n), optional
        Stroke-plane angle relative to the body, rad, positive nose-up (per wing for (2, n));
        default ``model.beta0`` (-47.5 deg).
    model : QSModel, optional
        Morphology, coefficients and options (default D. hydei).

    Returns
    -------
    InstrokeForces
        Per-frame total force (N) and moment about the centre of mass (N m) in the body
        frame, the nose-up pitch moment, and each wing's force.

    Raises
    ------
    ValueError
        Shapes that do not match ``t``, non-finite values, or non-increasing ``t``.
    """
    model = model or QSModel()
    t = np.asarray(t, dtype=float).ravel()
    n = t.size
    if n < 1 or not np.all(np.isfinite(t)):
        raise ValueError("t: must be a non-empty finite array")
    ang = _angles_per_wing("wing_angles", wing_angles, n)
    if wing_rates is None:
        if n < 3 or np.any(np.diff(t) <= 0):
            raise ValueError("t: need >= 3 strictly increasing times to differentiate angles")
        rat = np.gradient(ang, t, axis=-1, edge_order=2)
    else:
        rat = _angles_per_wing("wing_rates", wing_rates, n)
    v_body, omega_body = (np.asarray(a, dtype=float) for a in body_state)
    for name, a in (("body_state[0] (v_body)", v_body), ("body_state[1] (omega_body)", omega_body)):
        if a.shape not in ((3,), (n, 3)):
            raise ValueError(f"{name}: expected shape (3,) or ({n}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or Inf")
    beta = model.beta0 if beta is None else beta
    beta = np.asarray(beta, dtype=float)
    if beta.ndim == 2:
        if beta.shape != (2, n):
            raise ValueError(f"beta: expected shape ({n},) or (2, {n}), got {beta.shape}")
        betas = (beta[0], beta[1])
    else:
        if beta.ndim == 1 and beta.shape != (n,):
            raise ValueError(f"beta: expected shape ({n},) or (2, {n}), got {beta.shape}")
        betas = (beta, beta)
    strips = wing_strips(model.morphology, model.n_strips)
    out = []
    for k, side in enumerate((1, -1)):
        out.append(
            blade_element_forces(
                tuple(ang[k]),
                tuple(rat[k]),
                v_body,
                omega_body,
                side=side,
                beta=betas[k],
                morph=model.morphology,
                strips=strips,
                coeffs=model.coefficients,
                rho=model.rho,
                rotational=model.rotational,
                blend=model.blend,
            )
        )
    F = out[0].force + out[1].force
    M = out[0].moment + out[1].moment
    return InstrokeForces(
        t=t, force_body=F, moment_body=M, pitch_moment=-M[:, 1],
        force_left=out[0].force, force_right=out[1].force,
    )  # fmt: skip
