"""Camera model, calibration files and triangulation.

(oidviz.video.camera, oidviz.video.calibration, oidviz.video.triangulation)
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from oidviz.video.calibration import (
    camera_from_dlt,
    camera_to_dlt,
    read_dlt_csv,
    read_opencv_yaml,
    write_dlt_csv,
    write_opencv_yaml,
)
from oidviz.video.camera import CalibrationError, Camera, default_rig, look_at
from oidviz.video.triangulation import triangulate

CENTER = np.array([0.01, -0.02, 0.15])


def _points(n=200, seed=0):
    return CENTER + np.random.default_rng(seed).uniform(-0.01, 0.01, size=(n, 3))


def _skewed_camera(seed=1) -> Camera:
    rng = np.random.default_rng(seed)
    R, t = look_at(CENTER + rng.normal(size=3) * 0.3 + [0.4, 0.0, 0.0], CENTER, (0, 0, 1))
    K = np.array([[9000.0, 12.5, 500.3], [0.0, 9100.0, 490.7], [0.0, 0.0, 1.0]])
    return Camera("skewed", 1000, 980, K, np.zeros(0), R, t)


def _distorted_rig():
    rig = default_rig(CENTER, fov=0.03, distance=0.3, size=800)
    dists = ([-0.2, 0.05, 1e-3, -5e-4, 0.01], [0.1, -0.02, 0.0, 2e-3, 0.0], [-0.05, 0, 0, 0, 0])
    return [
        Camera(c.name, c.width, c.height, c.K, d, c.R, c.t) for c, d in zip(rig, dists, strict=True)
    ]


def test_projection_analytic_pinhole():
    # analytic: X_c = (dx, dy, D) projects to (cx + f dx / D, cy + f dy / D)
    cam = default_rig(CENTER, fov=0.04, distance=0.5, size=1024)[0]  # cam_x looks along -x
    f, c = cam.K[0, 0], cam.K[0, 2]
    assert f == pytest.approx(1024 * 0.5 / 0.04)
    np.testing.assert_allclose(cam.project(CENTER), [c, c], atol=1e-9)
    # cam_x (looking along -x, up = z): image right = lab +y, image down = lab -z
    uv = cam.project(CENTER + [0.0, 0.002, 0.001])
    np.testing.assert_allclose(uv, [c + f * 0.002 / 0.5, c - f * 0.001 / 0.5], atol=1e-9)
    np.testing.assert_allclose(cam.depth(CENTER), 0.5, atol=1e-12)
    np.testing.assert_allclose(cam.center, CENTER + [0.5, 0, 0], atol=1e-12)


def test_projection_agrees_with_cv2_project_points():
    X = _points()
    for cam in _distorted_rig():
        ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), cam.rvec, cam.t, cam.K, cam.dist)
        np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("views", [(0, 1), (0, 2), (1, 2), (0, 1, 2)])
def test_triangulate_project_round_trip(views):
    # round trip: triangulate(project(X)) = X, with lens distortion
    rig = [_distorted_rig()[i] for i in views]
    X = _points()
    uv = np.stack([c.project(X) for c in rig])
    tr = triangulate(rig, uv)
    np.testing.assert_allclose(tr.X, X, atol=1e-9, rtol=0)
    assert np.all(tr.n_views == len(views))
    assert np.nanmax(tr.reprojection_error) < 1e-6


def test_triangulate_agrees_with_cv2_triangulate_points():
    rig = default_rig(CENTER, fov=0.03, distance=0.4, size=640)[:2]
    X = _points(50)
    uv = np.stack([c.project(X) for c in rig])
    h = cv2.triangulatePoints(rig[0].P, rig[1].P, uv[0].T.copy(), uv[1].T.copy())
    ref = (h[:3] / h[3]).T
    tr = triangulate(rig, uv)
    np.testing.assert_allclose(tr.X, ref, atol=1e-9)
    # with pixel noise both are linear estimates of the same point: close, not identical
    noisy = uv + np.random.default_rng(3).normal(scale=0.5, size=uv.shape)
    h = cv2.triangulatePoints(rig[0].P, rig[1].P, noisy[0].T.copy(), noisy[1].T.copy())
    tr = triangulate(rig, noisy)
    assert np.abs(tr.X - (h[:3] / h[3]).T).max() < 1e-6  # 1e-6 m = 0.02 px here
    assert 0.2 < np.median(tr.reprojection_error) < 0.8  # 0.5 px noise per coordinate


def test_triangulate_missing_view_and_single_view():
    rig = default_rig(CENTER)
    X = _points(10)
    uv = np.stack([c.project(X) for c in rig])
    uv[2, :5] = np.nan  # third camera misses five points: two views remain
    uv[1:, 9] = np.nan  # one view only: cannot triangulate
    tr = triangulate(rig, uv)
    np.testing.assert_allclose(tr.X[:9], X[:9], atol=1e-9)
    assert np.all(np.isnan(tr.X[9])) and np.isnan(tr.reprojection_error[9])
    assert tr.n_views.tolist() == [2] * 5 + [3] * 4 + [1]


def test_dlt_round_trip_with_skew():
    cam = _skewed_camera()
    for origin in ("lower-left", "upper-left"):
        L = camera_to_dlt(cam, origin=origin)
        back = camera_from_dlt(L, cam.width, cam.height, origin=origin)
        # round trip coefficients -> camera -> coefficients, and camera -> DLT -> camera
        np.testing.assert_allclose(camera_to_dlt(back, origin=origin), L, rtol=1e-9, atol=0)
        np.testing.assert_allclose(back.K, cam.K, rtol=1e-9)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-9)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-12)


def test_dlt_projection_equals_camera_projection():
    # the DLT formula (Abdel-Aziz & Karara 1971) evaluated directly, lower-left origin
    cam = _skewed_camera(5)
    L = camera_to_dlt(cam)
    X = _points()
    den = X @ L[8:11] + 1
    u = (X @ L[0:3] + L[3]) / den
    v = (X @ L[4:7] + L[7]) / den
    np.testing.assert_allclose(cam.project(X), np.column_stack([u, cam.height - v]), atol=1e-7)


def test_read_dltdv_csv_in_mm(tmp_path):
    # A DLTdv/easyWand coefficient file: 11 rows, one column per camera, world unit mm.
    rig = default_rig(CENTER, size=512)
    L_m = np.column_stack([camera_to_dlt(c) for c in rig])
    L_mm = L_m.copy()
    L_mm[[0, 1, 2, 4, 5, 6, 8, 9, 10]] /= 1e3
    path = tmp_path / "rig_dltCoefs.csv"
    path.write_text("\n".join(",".join(f"{v:.17g}" for v in row) for row in L_mm) + "\n")
    cams = read_dlt_csv(path, [(512, 512)] * 3, names=["a", "b", "c"], units_m=1e-3)
    X = _points(30)
    for cam, ref in zip(cams, rig, strict=True):
        np.testing.assert_allclose(cam.project(X), ref.project(X), atol=1e-6)
    # written back by write_dlt_csv in mm, it reads the same
    out = tmp_path / "again.csv"
    write_dlt_csv(out, cams, units_m=1e-3)
    again = read_dlt_csv(out, [(512, 512)] * 3, units_m=1e-3)
    for a, b in zip(again, cams, strict=True):
        np.testing.assert_allclose(a.P, b.P, rtol=1e-12, atol=1e-12 * np.abs(b.P).max())


def test_read_dlt_csv_bad_input(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("\n".join(["1,2"] * 10))
    with pytest.raises(CalibrationError, match=r"short\.csv: expected 11 rows"):
        read_dlt_csv(path, [(10, 10)] * 2)
    path.write_text("\n".join(["1,2"] * 11))
    with pytest.raises(CalibrationError, match=r"short\.csv: 2 camera column\(s\) but 3"):
        read_dlt_csv(path, [(10, 10)] * 3)
    path.write_text("\n".join(["1,x"] * 11))
    with pytest.raises(CalibrationError, match=r"short\.csv: non-numeric"):
        read_dlt_csv(path, [(10, 10)] * 2)
    with pytest.raises(CalibrationError, match="expected 11, got 10"):
        camera_from_dlt(np.ones(10), 10, 10)


def test_opencv_yaml_round_trip(tmp_path):
    rig = _distorted_rig() + [_skewed_camera()]
    path = tmp_path / "rig.yaml"
    write_opencv_yaml(path, rig)
    back = read_opencv_yaml(path)
    assert [c.name for c in back] == [c.name for c in rig]
    for a, b in zip(back, rig, strict=True):
        assert (a.width, a.height) == (b.width, b.height)
        for attr in ("K", "dist", "R", "t"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))


def test_opencv_yaml_single_camera_calibration_layout(tmp_path):
    # the layout OpenCV's calibration sample writes: no extrinsics -> identity pose
    path = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[0.1, -0.05, 0.0, 0.0, 0.0]]))
    fs.release()
    (cam,) = read_opencv_yaml(path)
    np.testing.assert_array_equal(cam.R, np.eye(3))
    np.testing.assert_allclose(cam.project([0.0, 0.0, 1.0]), [320, 240])
    bad = tmp_path / "bad.yml"
    fs = cv2.FileStorage(str(bad), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.release()
    with pytest.raises(CalibrationError, match=r"bad\.yml: camera: missing camera_matrix"):
        read_opencv_yaml(bad)
