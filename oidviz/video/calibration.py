"""Flight-lab calibration files: 11-coefficient DLT coefficients and OpenCV YAML.

The DLT files are the DLTdv / easyWand ``*_dltCoefs.csv`` layout (one column of 11
coefficients per camera, image origin at the lower left), converted to and from the OpenCV
cameras of :mod:`oidviz.video.camera` (:func:`camera_from_dlt`, :func:`camera_to_dlt`,
:func:`read_dlt_csv`, :func:`write_dlt_csv`); the OpenCV YAML files are ``cv2.FileStorage``
rigs (:func:`read_opencv_yaml`, :func:`write_opencv_yaml`). Malformed files raise
:class:`~oidviz.video.camera.CalibrationError` naming the file.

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
Sect 6.2.4 (decomposition of P = K [R | t] by RQ).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import scipy.linalg

from oidviz.video.camera import CalibrationError, Camera

if TYPE_CHECKING:
    from collections.abc import Iterable

    from numpy.typing import ArrayLike

__all__ = [
    "CalibrationError",
    "camera_from_dlt",
    "camera_to_dlt",
    "read_dlt_csv",
    "write_dlt_csv",
    "read_opencv_yaml",
    "write_opencv_yaml",
]

DLT_N_COEFFS = 11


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
