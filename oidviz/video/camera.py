"""Pinhole cameras in OpenCV conventions and the default three-camera rig.

Conventions
-----------
* World (lab) frame: the oidviz lab frame, right-handed, ``z`` up, metres.
* Camera frame (OpenCV): ``x`` right, ``y`` down, ``z`` along the optical axis (into the
  scene). A world point ``X`` has camera coordinates ``X_c = R X + t``.
* Image coordinates (OpenCV): pixels, origin at the top-left corner, ``u`` right, ``v`` down;
  the centre of the top-left pixel is ``(0, 0)``.
* Intrinsics ``K`` (3 × 3, upper triangular, ``K[2, 2] = 1``) may carry a skew ``K[0, 1]``
  (an 11-coefficient DLT has one); distortion is OpenCV's ``(k1, k2, p1, p2[, k3, ...])``
  model applied to normalised coordinates before ``K``.

Projection uses ``cv2.projectPoints`` for the distortion model (with unit intrinsics, then
``K`` with its skew), so it agrees with OpenCV wherever OpenCV's model is defined.

The flight-lab calibration files (DLT coefficients, OpenCV YAML) are read and written by
:mod:`oidviz.video.calibration`, and points are triangulated from several views by
:mod:`oidviz.video.triangulation`.

References
----------
Muijres, F. T., Elzinga, M. J., Melis, J. M. and Dickinson, M. H. (2014) Flies evade
looming targets by executing rapid visually directed banked turns. Science 344:172-177 (three
orthogonal backlit high-speed cameras at 7500 frames/s, the rig :func:`default_rig` mimics).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "CalibrationError",
    "Camera",
    "look_at",
    "default_rig",
]


class CalibrationError(ValueError):
    """A calibration file or camera description is malformed; the message names the file
    (or argument) and what is wrong."""


def _mat(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise CalibrationError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{name}: contains NaN or Inf")
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
        Camera name (used in file names of rendered videos).
    width, height : int
        Image size, pixels.
    K : ndarray, shape (3, 3)
        Intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
    dist : ndarray, shape (k,)
        OpenCV distortion coefficients (k = 0, 4, 5, 8, 12 or 14); empty = none.
    R : ndarray, shape (3, 3)
        World -> camera rotation (proper, ``det = +1``).
    t : ndarray, shape (3,)
        World -> camera translation, m (``X_c = R X + t``).
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise CalibrationError(f"Camera.name: expected a non-empty string, got {self.name!r}")
        for attr in ("width", "height"):
            v = getattr(self, attr)
            if int(v) != v or int(v) < 1:
                raise CalibrationError(f"Camera {self.name}: {attr} must be a positive integer")
            object.__setattr__(self, attr, int(v))
        K = _mat(f"Camera {self.name}: K", self.K, (3, 3))
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise CalibrationError(
                f"Camera {self.name}: K must be upper triangular with K[2, 2] = 1, got {K.tolist()}"
            )
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CalibrationError(f"Camera {self.name}: K focal lengths must be positive")
        dist = np.asarray(self.dist, dtype=float).ravel()
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise CalibrationError(
                f"Camera {self.name}: dist must hold 0, 4, 5, 8, 12 or 14 finite OpenCV "
                f"coefficients, got {dist.size}"
            )
        R = _mat(f"Camera {self.name}: R", self.R, (3, 3))
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-9 or np.linalg.det(R) < 0:
            raise CalibrationError(f"Camera {self.name}: R is not a proper rotation matrix")
        t = _mat(f"Camera {self.name}: t", self.t, (3,))
        for name, arr in (("K", K), ("dist", dist), ("R", R), ("t", t)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ derived
    @property
    def rvec(self) -> np.ndarray:
        """Rodrigues vector of ``R``, shape (3,)."""
        return cv2.Rodrigues(np.ascontiguousarray(self.R))[0].ravel()

    @property
    def center(self) -> np.ndarray:
        """Camera centre in the world frame, m, shape (3,)."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """Projection matrix ``K [R | t]`` (distortion not included), shape (3, 4)."""
        return self.K @ np.column_stack([self.R, self.t])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def depth(self, X: ArrayLike) -> np.ndarray:
        """Depth ``z_c`` of world points along the optical axis, m; shape ``X.shape[:-1]``.

        Parameters
        ----------
        X : array_like, shape (..., 3)
            World (lab) points, m.

        Returns
        -------
        ndarray, shape (...)
            Camera-frame ``z_c = R[2] . X + t[2]``, m: positive in front of the camera,
            negative behind it (where :meth:`project` still returns pixels).
        """
        X = np.asarray(X, dtype=float)
        return X @ self.R[2] + self.t[2]

    # ------------------------------------------------------------------ projection
    def project(self, X: ArrayLike) -> np.ndarray:
        """Pixel coordinates of world points.

        Parameters
        ----------
        X : array_like, shape (..., 3)
            World points, m.

        Returns
        -------
        uv : ndarray, shape (..., 2)
            Pixel coordinates (OpenCV image convention). Points behind the camera are
            projected too (check :meth:`depth`).

        Raises
        ------
        ValueError
            If the last axis of ``X`` is not of length 3.
        """
        X = np.asarray(X, dtype=float)
        if X.shape[-1:] != (3,):
            raise ValueError(f"X: expected shape (..., 3), got {X.shape}")
        lead = X.shape[:-1]
        pts = np.ascontiguousarray(X.reshape(-1, 1, 3))
        if pts.shape[0] == 0:
            return np.zeros(lead + (2,))
        # cv2.projectPoints with unit intrinsics gives the distorted normalised coordinates;
        # K (with its skew, which projectPoints ignores) is applied here.
        xn, _ = cv2.projectPoints(
            pts, self.rvec, np.ascontiguousarray(self.t), np.eye(3), self.dist
        )
        xn = xn.reshape(-1, 2)
        K = self.K
        u = K[0, 0] * xn[:, 0] + K[0, 1] * xn[:, 1] + K[0, 2]
        v = K[1, 1] * xn[:, 1] + K[1, 2]
        return np.stack([u, v], axis=-1).reshape(lead + (2,))

    def normalize(self, uv: ArrayLike) -> np.ndarray:
        """Undistorted normalised image coordinates ``(x_c / z_c, y_c / z_c)`` of pixels.

        Inverts ``K`` and the distortion (iteratively: ``cv2.undistortPoints`` with a 1e-15
        stopping tolerance).

        Parameters
        ----------
        uv : array_like, shape (..., 2)
            Pixel coordinates ``(u, v)`` in the OpenCV image convention (origin at the centre
            of the top-left pixel, ``u`` right, ``v`` down); NaN pixels give NaN.

        Returns
        -------
        ndarray, shape (..., 2)
            Normalised camera coordinates ``(x_c / z_c, y_c / z_c)`` (unitless: the tangent of
            the ray's angle from the optical axis, ``x`` right and ``y`` down).

        Raises
        ------
        ValueError
            If the last axis of ``uv`` is not of length 2.
        """
        uv = np.asarray(uv, dtype=float)
        if uv.shape[-1:] != (2,):
            raise ValueError(f"uv: expected shape (..., 2), got {uv.shape}")
        lead = uv.shape[:-1]
        p = uv.reshape(-1, 2)
        K = self.K
        y = (p[:, 1] - K[1, 2]) / K[1, 1]
        x = (p[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        xy = np.stack([x, y], axis=-1)
        if self.has_distortion and xy.shape[0]:
            ok = np.all(np.isfinite(xy), axis=1)
            out = np.full_like(xy, np.nan)
            if np.any(ok):
                crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
                und = cv2.undistortPoints(
                    np.ascontiguousarray(xy[ok].reshape(-1, 1, 2)),
                    np.eye(3),
                    self.dist,
                    criteria=crit,
                )
                out[ok] = und.reshape(-1, 2)
            xy = out
        return xy.reshape(lead + (2,))

    def with_name(self, name: str) -> Camera:
        """A copy of this camera under another name (same intrinsics, distortion and pose).

        Parameters
        ----------
        name : str
            The new, non-empty camera name (used in the file names of rendered videos).

        Returns
        -------
        Camera
            A new camera; this one is unchanged (cameras are frozen).
        """
        return Camera(name, self.width, self.height, self.K, self.dist, self.R, self.t)


# ---------------------------------------------------------------------------------- rigs
def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """World -> camera ``(R, t)`` of a camera at ``eye`` looking at ``target``.

    The image's up direction (``-y_c``) is ``up`` projected onto the image plane.

    Parameters
    ----------
    eye : array_like, shape (3,)
        Camera centre in the world (lab) frame, m.
    target : array_like, shape (3,)
        World point on the optical axis (it projects to the principal point), m.
    up : array_like, shape (3,)
        World direction that should appear up in the image (any length, not parallel to
        ``target - eye``).

    Returns
    -------
    R : ndarray, shape (3, 3)
        World -> camera rotation, OpenCV camera axes (``x`` right, ``y`` down, ``z`` from
        ``eye`` towards ``target``), rows ``x_c, y_c, z_c`` in world coordinates.
    t : ndarray, shape (3,)
        World -> camera translation ``-R eye``, m (``X_c = R X + t``).

    Raises
    ------
    ValueError
        ``up`` parallel to the viewing direction, or ``eye == target``.
    """
    eye, target, up = (np.asarray(a, dtype=float) for a in (eye, target, up))
    f = target - eye
    nf = np.linalg.norm(f)
    if nf == 0:
        raise ValueError("look_at: eye and target coincide")
    z = f / nf
    y = -(up - (up @ z) * z)
    ny = np.linalg.norm(y)
    if ny < 1e-12:
        raise ValueError("look_at: up is parallel to the viewing direction")
    y /= ny
    x = np.cross(y, z)
    R = np.stack([x, y, z])
    return R, -R @ eye


def default_rig(
    center: ArrayLike = (0.0, 0.0, 0.0),
    *,
    fov: float = 0.04,
    distance: float = 0.5,
    size: int = 1024,
) -> list[Camera]:
    """Three orthogonal cameras like the paper's rig (Muijres et al. 2014).

    Cameras ``cam_x`` and ``cam_y`` look horizontally along ``-x`` and ``-y`` from
    ``center + distance * e_x`` and ``center + distance * e_y`` (image up = lab ``z``);
    ``cam_z`` looks down from above (image up = lab ``+y``). Square sensors of ``size`` ×
    ``size`` pixels (the Photron SA1 of that rig is 1024 × 1024), no distortion, principal
    point at the image centre; the focal length makes the field of view ``fov`` (m) wide at
    ``center``.

    Parameters
    ----------
    center : array_like, shape (3,)
        Point the three optical axes meet at, m.
    fov : float
        Width of the field of view at ``center``, m (default 40 mm).
    distance : float
        Camera-to-centre distance, m (default 0.5; longer = closer to orthographic).
    size : int
        Sensor width and height, pixels (an integer >= 8; default 1024).

    Returns
    -------
    list of Camera
        ``[cam_x, cam_y, cam_z]``, each ``size`` x ``size`` pixels, focal length
        ``size * distance / fov`` pixels, five zero distortion coefficients.

    Raises
    ------
    ValueError
        If ``center`` is not 3 finite numbers, ``fov`` or ``distance`` is not positive, or
        ``size`` is not an integer >= 8.
    """
    c = np.asarray(center, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center: expected 3 finite numbers, got {center!r}")
    for name, v in (("fov", fov), ("distance", distance)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be positive, got {v}")
    if int(size) != size or size < 8:
        raise ValueError(f"size: must be an integer >= 8, got {size}")
    f = size * distance / fov
    K = np.array([[f, 0.0, (size - 1) / 2], [0.0, f, (size - 1) / 2], [0.0, 0.0, 1.0]])
    views = (
        ("cam_x", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
        ("cam_y", (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        ("cam_z", (0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    )
    rig = []
    for name, axis, up in views:
        R, t = look_at(c + distance * np.asarray(axis), c, up)
        rig.append(Camera(name, int(size), int(size), K, np.zeros(5), R, t))
    return rig
