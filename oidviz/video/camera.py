"""Pinhole cameras in OpenCV conventions, flight-lab calibration files, triangulation.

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

References
----------
Abdel-Aziz, Y. I. and Karara, H. M. (1971) Direct linear transformation from comparator
coordinates into object space coordinates in close-range photogrammetry. Proc. ASP Symposium
on Close-Range Photogrammetry, 1-18 (the 11-coefficient DLT).
Hedrick, T. L. (2008) Software techniques for two- and three-dimensional kinematic
measurements of biological and biomimetic systems. Bioinspir. Biomim. 3:034001 (DLTdv; its
coefficient files, one column of 11 per camera, image origin at the lower left).
Theriault, D. H. et al. (2014) A protocol and calibration method for accurate multi-camera
field videography. J. Exp. Biol. 217:1843-1848 (easyWand, same coefficient file).
Hartley, R. and Zisserman, A. (2003) Multiple View Geometry in Computer Vision, 2nd ed.,
Sect 6.2.4 (decomposition of P = K [R | t] by RQ) and Sect 12.2 (linear triangulation).
Muijres, F. T., Elzinga, M. J., Melis, J. M. and Dickinson, M. H. (2014) Flies evade
looming targets by executing rapid visually directed banked turns. Science 344:172-177 (three
orthogonal backlit high-speed cameras at 7500 frames/s, the rig :func:`default_rig` mimics).
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import scipy.linalg

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from numpy.typing import ArrayLike

__all__ = [
    "CalibrationError",
    "Camera",
    "Triangulation",
    "look_at",
    "default_rig",
    "camera_from_dlt",
    "camera_to_dlt",
    "read_dlt_csv",
    "write_dlt_csv",
    "read_opencv_yaml",
    "write_opencv_yaml",
    "triangulate",
]

DLT_N_COEFFS = 11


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


# ---------------------------------------------------------------------------------- DLT
def camera_from_dlt(
    coeffs: ArrayLike, width: int, height: int, *, name: str = "cam", origin: str = "lower-left"
) -> Camera:
    """The camera of an 11-coefficient DLT (Abdel-Aziz & Karara 1971).

    ``u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)``,
    ``v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)``: the projection matrix
    ``[[L1..L4], [L5..L8], [L9, L10, L11, 1]]`` up to scale, decomposed into ``K [R | t]``
    by RQ (Hartley & Zisserman 2003, Sect 6.2.4). The 11 coefficients fix the 5 intrinsics
    (with skew) and the 6 extrinsics, so the round trip is exact. No lens distortion.

    Parameters
    ----------
    coeffs : array_like, shape (11,)
        DLT coefficients ``L1 .. L11`` (any shape with 11 elements; flattened), mapping world
        points in m (scale file units first, see :func:`read_dlt_csv`) to pixels.
    width, height : int
        Image size, pixels.
    name : str
        Name of the returned camera (also used in error messages).
    origin : {"lower-left", "upper-left"}
        Image origin of the coefficients' ``v``: DLTdv and easyWand measure ``v`` from the
        bottom of the image (Hedrick 2008); ``"upper-left"`` for coefficients fitted in
        OpenCV image coordinates. Lower-left ``v`` is converted with ``v_cv = height - v``
        (as argus does, Jackson et al. 2016).

    Returns
    -------
    Camera
        The camera ``K [R | t]`` (skew kept in ``K[0, 1]``, no distortion) whose projection
        reproduces the DLT in OpenCV image coordinates.

    Raises
    ------
    CalibrationError
        Not 11 finite coefficients, or a degenerate (rank-deficient) projection.
    """
    L = np.asarray(coeffs, dtype=float).ravel()
    if L.size != DLT_N_COEFFS:
        raise CalibrationError(f"DLT coefficients of {name}: expected {DLT_N_COEFFS}, got {L.size}")
    if not np.all(np.isfinite(L)):
        raise CalibrationError(f"DLT coefficients of {name}: contain NaN or Inf")
    if origin not in ("lower-left", "upper-left"):
        raise CalibrationError(f"origin: expected 'lower-left' or 'upper-left', got {origin!r}")
    P = np.array([L[0:4], L[4:8], np.append(L[8:11], 1.0)])
    if origin == "lower-left":
        P[1] = height * P[2] - P[1]
    M = P[:, :3]
    if abs(np.linalg.det(M)) < 1e-12 * np.linalg.norm(M) ** 3:
        raise CalibrationError(f"DLT coefficients of {name}: degenerate projection (det M = 0)")
    # Fix the overall scale so that the third row of M is a unit vector (then K[2, 2] = 1) and
    # det M > 0 (then R is proper and K has a positive diagonal).
    P = P / np.linalg.norm(M[2]) * np.sign(np.linalg.det(M))
    K, R = scipy.linalg.rq(P[:, :3])
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    return Camera(name, width, height, K, np.zeros(0), R, t)


def camera_to_dlt(camera: Camera, *, origin: str = "lower-left") -> np.ndarray:
    """The 11 DLT coefficients of a camera (inverse of :func:`camera_from_dlt`).

    Parameters
    ----------
    camera : Camera
        A camera without lens distortion; world points in m.
    origin : {"lower-left", "upper-left"}
        Image origin of the coefficients' ``v`` (see :func:`camera_from_dlt`): lower-left
        for DLTdv / easyWand files (Hedrick 2008), upper-left for OpenCV coordinates.

    Returns
    -------
    ndarray, shape (11,)
        ``L1 .. L11`` of ``P / P[2, 3]`` for world points in m.

    Raises
    ------
    CalibrationError
        The camera has lens distortion (a DLT cannot hold it), or the world origin lies in
        the camera's principal plane (``P[2, 3] = 0``, no normalisation to ``L12 = 1``).
    """
    if camera.has_distortion:
        raise CalibrationError(
            f"camera {camera.name}: has lens distortion, which an 11-coefficient DLT cannot hold"
        )
    if origin not in ("lower-left", "upper-left"):
        raise CalibrationError(f"origin: expected 'lower-left' or 'upper-left', got {origin!r}")
    P = camera.P.copy()
    if origin == "lower-left":
        P[1] = camera.height * P[2] - P[1]
    if abs(P[2, 3]) < 1e-12 * np.abs(P[2]).max():
        raise CalibrationError(
            f"camera {camera.name}: the world origin lies in the camera's principal plane; "
            "the DLT normalisation L12 = 1 is impossible"
        )
    P = P / P[2, 3]
    return np.concatenate([P[0], P[1], P[2, :3]])


def read_dlt_csv(
    path: str | os.PathLike[str],
    sizes: Iterable[tuple[int, int]],
    *,
    names: Iterable[str] | None = None,
    origin: str = "lower-left",
    units_m: float = 1.0,
) -> list[Camera]:
    """Cameras from a DLTdv / easyWand coefficient file (``*_dltCoefs.csv``).

    The file holds 11 rows and one column per camera (Hedrick 2008; Theriault et al. 2014),
    comma separated, no header.

    Parameters
    ----------
    path : path-like
        The coefficient file.
    sizes : sequence of (int, int)
        Image ``(width, height)`` in pixels, one per camera column (the file does not store
        them).
    names : sequence of str, optional
        Camera names (default ``cam1``, ``cam2``, ...).
    origin : {"lower-left", "upper-left"}
        Image origin of the coefficients' ``v`` (see :func:`camera_from_dlt`; DLTdv and
        easyWand files are lower-left).
    units_m : float
        Length of the file's world unit in metres (1e-3 for a calibration in mm), so the
        cameras work in oidviz's metres.

    Returns
    -------
    list of Camera
        One camera per column, in file order, without distortion, world in m.

    Raises
    ------
    CalibrationError
        Naming the file: unreadable, not 11 rows, non-numeric entries, a column count that
        differs from ``sizes``, or a degenerate camera.
    """
    path = Path(path)
    try:
        with open(path, newline="") as fh:
            rows = [r for r in csv.reader(fh) if any(c.strip() for c in r)]
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from exc
    if len(rows) != DLT_N_COEFFS:
        raise CalibrationError(
            f"{path}: expected {DLT_N_COEFFS} rows of DLT coefficients (one column per camera), "
            f"got {len(rows)}"
        )
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise CalibrationError(f"{path}: rows have different numbers of columns {sorted(widths)}")
    try:
        L = np.array([[float(c) for c in r] for r in rows])
    except ValueError as exc:
        raise CalibrationError(f"{path}: non-numeric entry ({exc})") from exc
    n = L.shape[1]
    sizes = list(sizes)
    if len(sizes) != n:
        raise CalibrationError(f"{path}: {n} camera column(s) but {len(sizes)} image size(s)")
    names = [f"cam{i + 1}" for i in range(n)] if names is None else list(names)
    if len(names) != n:
        raise CalibrationError(f"{path}: {n} camera column(s) but {len(names)} name(s)")
    if not (np.isfinite(units_m) and units_m > 0):
        raise CalibrationError(f"units_m: must be positive, got {units_m}")
    cams = []
    for i in range(n):
        # World X in file units = X_m / units_m: scale the columns multiplying X, Y, Z.
        c = L[:, i].copy()
        c[[0, 1, 2, 4, 5, 6, 8, 9, 10]] /= units_m
        try:
            w, h = sizes[i]
            cams.append(camera_from_dlt(c, w, h, name=names[i], origin=origin))
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: column {i + 1}: {exc}") from exc
    return cams


def write_dlt_csv(
    path: str | os.PathLike[str],
    cameras: Iterable[Camera],
    *,
    origin: str = "lower-left",
    units_m: float = 1.0,
) -> None:
    """Write the cameras' DLT coefficients in the DLTdv / easyWand layout (11 rows).

    One column per camera, comma separated, no header, full ``repr`` precision; the inverse
    of :func:`read_dlt_csv`.

    Parameters
    ----------
    path : path-like
        File to create or overwrite.
    cameras : iterable of Camera
        Cameras without lens distortion, world in m.
    origin : {"lower-left", "upper-left"}
        Image origin of the written ``v`` (see :func:`camera_from_dlt`); lower-left for DLTdv.
    units_m : float
        Length of the file's world unit in metres (1e-3 writes a calibration in mm).

    Raises
    ------
    CalibrationError
        If a camera has lens distortion or the world origin lies in its principal plane
        (:func:`camera_to_dlt`).
    """
    cols = []
    for cam in cameras:
        c = camera_to_dlt(cam, origin=origin)
        c[[0, 1, 2, 4, 5, 6, 8, 9, 10]] *= units_m
        cols.append(c)
    L = np.column_stack(cols)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        for row in L:
            w.writerow([repr(float(v)) for v in row])


# ---------------------------------------------------------------------------------- YAML
def write_opencv_yaml(path: str | os.PathLike[str], cameras: Iterable[Camera]) -> None:
    """Write a rig as an OpenCV YAML file (``cv2.FileStorage``).

    Layout: a sequence ``cameras`` of maps with ``name``, ``image_width``, ``image_height``,
    ``camera_matrix``, ``distortion_coefficients`` (1 × k; omitted when k = 0),
    ``rotation_matrix`` (world -> camera) and ``translation_vector`` (m).

    Parameters
    ----------
    path : path-like
        File to create or overwrite; OpenCV picks YAML or XML from the extension.
    cameras : iterable of Camera
        The rig, written in order (distortion included).

    Raises
    ------
    CalibrationError
        If ``path`` cannot be opened for writing.
    """
    path = os.fspath(path)
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open for writing")
    try:
        fs.startWriteStruct("cameras", cv2.FileNode_SEQ)
        for cam in cameras:
            fs.startWriteStruct("", cv2.FileNode_MAP)
            fs.write("name", cam.name)
            fs.write("image_width", cam.width)
            fs.write("image_height", cam.height)
            fs.write("camera_matrix", np.ascontiguousarray(cam.K))
            if cam.dist.size:
                fs.write("distortion_coefficients", cam.dist.reshape(1, -1).copy())
            fs.write("rotation_matrix", np.ascontiguousarray(cam.R))
            fs.write("translation_vector", cam.t.reshape(3, 1).copy())
            fs.endWriteStruct()
        fs.endWriteStruct()
    finally:
        fs.release()


def _node_mat(path, node, key: str, where: str, required: bool = True):
    sub = node.getNode(key)
    if sub.empty() or sub.isNone():
        if required:
            raise CalibrationError(f"{path}: {where}: missing {key}")
        return None
    m = sub.mat()
    if m is None:
        raise CalibrationError(f"{path}: {where}: {key} is not a matrix")
    return np.asarray(m, dtype=float)


def _node_int(path, node, key: str, where: str) -> int:
    sub = node.getNode(key)
    if sub.empty() or sub.isNone() or not sub.isInt():
        raise CalibrationError(f"{path}: {where}: missing integer {key}")
    return int(sub.real())


def read_opencv_yaml(path: str | os.PathLike[str]) -> list[Camera]:
    """Cameras from an OpenCV YAML (or XML) file.

    Reads the layout of :func:`write_opencv_yaml`; a file without ``cameras`` is read as one
    camera in the layout OpenCV's calibration sample writes (``camera_matrix``,
    ``distortion_coefficients``, ``image_width``, ``image_height``), with optional
    ``rotation_matrix`` or ``rvec`` and ``translation_vector`` or ``tvec`` (identity pose
    otherwise).

    Parameters
    ----------
    path : path-like
        An existing OpenCV ``FileStorage`` file (YAML or XML).

    Returns
    -------
    list of Camera
        The cameras in file order; unnamed ones are called ``cam1``, ``cam2``, ...

    Raises
    ------
    CalibrationError
        Naming the file and the camera: unreadable, missing keys, wrong shapes.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: does not exist")
    try:
        fs = cv2.FileStorage(os.fspath(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(f"{path}: not a readable OpenCV YAML/XML file ({exc})") from exc
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not a readable OpenCV YAML/XML file")
    try:
        seq = fs.getNode("cameras")
        if seq.empty() or seq.isNone():
            nodes = [("camera", fs.root())]
        else:
            if not seq.isSeq():
                raise CalibrationError(f"{path}: cameras: expected a sequence of maps")
            nodes = [(f"cameras[{i}]", seq.at(i)) for i in range(seq.size())]
        if not nodes:
            raise CalibrationError(f"{path}: cameras: empty")
        cams = []
        for where, node in nodes:
            name_node = node.getNode("name")
            name = name_node.string() if not name_node.empty() else f"cam{len(cams) + 1}"
            K = _node_mat(path, node, "camera_matrix", where)
            dist = _node_mat(path, node, "distortion_coefficients", where, required=False)
            R = _node_mat(path, node, "rotation_matrix", where, required=False)
            if R is None:
                rvec = _node_mat(path, node, "rvec", where, required=False)
                R = np.eye(3) if rvec is None else cv2.Rodrigues(rvec.reshape(3, 1))[0]
            t = _node_mat(path, node, "translation_vector", where, required=False)
            if t is None:
                t = _node_mat(path, node, "tvec", where, required=False)
            t = np.zeros(3) if t is None else t.ravel()
            try:
                cams.append(
                    Camera(
                        name or f"cam{len(cams) + 1}",
                        _node_int(path, node, "image_width", where),
                        _node_int(path, node, "image_height", where),
                        K,
                        np.zeros(0) if dist is None else dist.ravel(),
                        R,
                        t,
                    )
                )
            except CalibrationError as exc:
                raise CalibrationError(f"{path}: {where}: {exc}") from exc
        return cams
    finally:
        fs.release()


# ---------------------------------------------------------------------------------- triangulation
@dataclass(frozen=True)
class Triangulation:
    """Points triangulated from several views.

    Attributes
    ----------
    X : ndarray, shape (N, 3)
        World points, m (NaN where fewer than 2 views saw the point).
    residual : ndarray, shape (V, N)
        Reprojection distance per view, pixels (NaN where the view did not see the point).
    reprojection_error : ndarray, shape (N,)
        RMS of ``residual`` over the views used, pixels.
    n_views : ndarray of int, shape (N,)
        Number of views used.
    """

    X: np.ndarray
    residual: np.ndarray
    reprojection_error: np.ndarray
    n_views: np.ndarray


def triangulate(cameras: Sequence[Camera], uv: ArrayLike) -> Triangulation:
    """Linear (homogeneous DLT) triangulation from 2 or more views, vectorised over points.

    Each view's pixels are undistorted to normalised coordinates ``(x, y)``; the point ``X``
    satisfies ``x (r3 . X~) - r1 . X~ = 0`` and ``y (r3 . X~) - r2 . X~ = 0`` with
    ``[r1; r2; r3] = [R | t]``; the rows, scaled to unit norm, are stacked over the views and
    ``X~`` is the right singular vector of the smallest singular value (Hartley & Zisserman
    2003, Sect 12.2). Exact for noise-free projections.

    Parameters
    ----------
    cameras : sequence of Camera
        The V >= 2 views, in the order of the first axis of ``uv``.
    uv : array_like, shape (V, N, 2)
        Pixel coordinates per view (OpenCV image convention); NaN for a view that did not see
        a point.

    Returns
    -------
    Triangulation
        World points ``X`` (N, 3) in m (NaN where fewer than 2 views saw the point), the
        per-view reprojection distance (V, N) and its RMS (N,) in pixels, and the number of
        views used per point.

    Raises
    ------
    ValueError
        If fewer than 2 cameras are given or ``uv`` is not of shape (V, N, 2).
    """
    cams = list(cameras)
    uv = np.asarray(uv, dtype=float)
    V = len(cams)
    if V < 2:
        raise ValueError(f"cameras: need at least 2, got {V}")
    if uv.ndim != 3 or uv.shape[0] != V or uv.shape[2] != 2:
        raise ValueError(f"uv: expected shape ({V}, N, 2), got {uv.shape}")
    N = uv.shape[1]
    seen = np.all(np.isfinite(uv), axis=2)  # (V, N)
    A = np.zeros((N, 2 * V, 4))
    for i, cam in enumerate(cams):
        xy = cam.normalize(np.where(seen[i, :, None], uv[i], 0.0))
        Rt = np.column_stack([cam.R, cam.t])
        rows = np.stack(
            [xy[:, :1] * Rt[2] - Rt[0], xy[:, 1:2] * Rt[2] - Rt[1]], axis=1
        )  # (N, 2, 4)
        rows /= np.linalg.norm(rows, axis=2, keepdims=True)
        rows[~seen[i]] = 0.0
        A[:, 2 * i : 2 * i + 2] = rows
    n_views = seen.sum(axis=0)
    X = np.full((N, 3), np.nan)
    ok = n_views >= 2
    if np.any(ok):
        _, _, vt = np.linalg.svd(A[ok])
        h = vt[:, -1, :]
        X[ok] = h[:, :3] / h[:, 3:4]
    residual = np.full((V, N), np.nan)
    for i, cam in enumerate(cams):
        m = ok & seen[i]
        if np.any(m):
            residual[i, m] = np.linalg.norm(cam.project(X[m]) - uv[i, m], axis=1)
    sq = np.where(np.isfinite(residual), residual**2, 0.0).sum(axis=0)
    cnt = np.isfinite(residual).sum(axis=0)
    rms = np.full(N, np.nan)
    rms[cnt > 0] = np.sqrt(sq[cnt > 0] / cnt[cnt > 0])
    return Triangulation(X=X, residual=residual, reprojection_error=rms, n_views=n_views)
