"""Synthetic video rendering (oidviz.video.draw, oidviz.video.render)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from oidviz.aero.morphology import Morphology
from oidviz.kinematics import quat_to_matrix, wing_angles_to_quat
from oidviz.video.camera import default_rig
from oidviz.video.draw import (
    Poses,
    RenderConfig,
    backlight,
    body_outline,
    fly_model,
    render_frame,
)
from oidviz.video.render import slice_trial, true_poses, write_render

CENTER = np.array([0.0, 0.0, 0.05])


def _level_poses(n=3):
    """Body level along +x (identity orientation), wings at zero angles except rotation."""
    q_id = np.tile([1.0, 0, 0, 0], (n, 1))
    ql = wing_angles_to_quat(np.zeros(n), np.zeros(n), np.full(n, np.pi / 2), "left")
    qr = wing_angles_to_quat(np.zeros(n), np.zeros(n), np.full(n, np.pi / 2), "right")
    return Poses(
        t=np.arange(n) / 7500.0,
        frame_rate=7500.0,
        position=np.tile(CENTER, (n, 1)),
        q_body=q_id,
        q_left=ql,
        q_right=qr,
    )


def test_wing_outline_area_matches_morphology():
    # analytic: the beta-distributed chord integrates to the wing area S (Ellington 1984)
    m = Morphology()
    model = fly_model(m, n_stations=200)
    x, y = model.wing_outline[:, 0], model.wing_outline[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert area == pytest.approx(m.wing_area, rel=2e-3)
    assert model.wing_outline[:, 1].max() == pytest.approx(m.wing_length)


def test_body_outline_is_the_contour_generator():
    # analytic: contour points lie on the ellipsoid and the line of sight is tangent there
    rng = np.random.default_rng(0)
    R = quat_to_matrix((q := rng.normal(size=(5, 4))) / np.linalg.norm(q, axis=1, keepdims=True))
    c = rng.normal(size=(5, 3)) * 0.01
    axes = np.array([1.5e-3, 0.5e-3, 0.5e-3])
    eye = np.array([0.3, 0.1, 0.2])
    X = body_outline(c, R, axes, eye, n=40)
    s = np.einsum("fji,fnj->fni", R, X - c[:, None]) / axes  # unit-sphere coordinates
    np.testing.assert_allclose(np.linalg.norm(s, axis=2), 1.0, atol=1e-12)
    normal = np.einsum("fij,fnj->fni", R, s / axes)  # gradient of the quadric, lab frame
    cosang = np.einsum("fni,fni->fn", normal, X - eye) / (
        np.linalg.norm(normal, axis=2) * np.linalg.norm(X - eye, axis=2)
    )
    np.testing.assert_allclose(cosang, 0.0, atol=1e-12)


def test_rendered_body_area_matches_projected_ellipse():
    # analytic: a body seen from the side (cam_y, along -y) is an ellipse of semi-axes
    # a f / D and b f / D (wings made fully transparent: both project onto one strip here)
    rig = default_rig(CENTER, fov=0.008, distance=0.5, size=256)
    cfg = RenderConfig(
        noise_sd=0.0, blur_sigma_px=0.0, n_sub=1, vignette=0.0, wing_transmission=1.0
    )
    model = fly_model()
    poses = _level_poses()
    bgs = [backlight(c, cfg) for c in rig]
    imgs = render_frame(rig, poses, 1, model, cfg, bgs)
    cam = rig[1]
    f = cam.K[0, 0]
    a, b = model.body_axes[0] * f / 0.5, model.body_axes[2] * f / 0.5
    dark = imgs[1] < cfg.background * (1 + cfg.body_transmission) / 2
    assert dark.sum() == pytest.approx(np.pi * a * b, rel=0.03)
    # background level away from the fly, no noise: exactly the backlight
    assert imgs[1][0, 0] == round(cfg.background)


def test_noise_and_blur_statistics():
    rig = default_rig(CENTER, size=64)[:1]
    cfg = RenderConfig(noise_sd=3.0, vignette=0.0)
    poses = _level_poses()
    far = Poses(poses.t, poses.frame_rate, poses.position + 1.0, poses.q_body, poses.q_left,
                poses.q_right)  # fmt: skip
    cv2.setRNGSeed(1)
    (img,) = render_frame(rig, far, 0, fly_model(), cfg, [backlight(rig[0], cfg)])
    # the fly is out of view: background plus Gaussian noise of SD 3 (rounding adds 1/12)
    assert img.mean() == pytest.approx(cfg.background, abs=0.15)
    assert img.std() == pytest.approx(np.sqrt(9 + 1 / 12), rel=0.05)


@pytest.fixture(scope="module")
def synthetic_trial():
    from oidviz.synth import SynthConfig, generate_trial

    cfg = SynthConfig(n_frames=1500, trigger_frame=1400, escape_fraction=0.0)
    return generate_trial(7, 0, cfg, straight=False)


def test_true_poses_regenerates_truth(synthetic_trial):
    clean, source = true_poses(synthetic_trial)
    assert source == "regenerated without tracking noise"
    assert clean.valid.all()
    np.testing.assert_array_equal(clean.ground_truth.x_true, synthetic_trial.ground_truth.x_true)
    # the stored trial is the truth plus tracking error (Fontaine et al. 2009 magnitudes)
    d = synthetic_trial.position - clean.position
    rms = np.sqrt(np.nanmean(np.sum(d**2, axis=1)))
    assert 1e-5 < rms < 1e-3


def test_write_render_folder_is_lossless(tmp_path, synthetic_trial):
    clean, _ = true_poses(synthetic_trial)
    out = tmp_path / "video"
    cfg = RenderConfig(noise_sd=1.0)
    info = write_render(out, clean, frames=(100, 106), size=96, fov=0.012, config=cfg, seed=3)
    meta = json.loads((out / "render.json").read_text())
    assert meta["n_frames"] == 6 and meta["frames"] == [100, 106]
    assert meta["truth"] == "truth.h5" and (out / "rig.yaml").is_file()
    assert info["frames_per_s"] > 0
    # round trip: decode the FFV1 video and compare with frames rendered again, same seeds
    from oidviz.video.calibration import read_opencv_yaml
    from oidviz.video.render import poses_of

    rig = read_opencv_yaml(out / "rig.yaml")
    poses = poses_of(slice_trial(clean, 100, 106))
    bgs = [backlight(c, cfg) for c in rig]
    cv2.setRNGSeed(int(np.random.default_rng(3).integers(0, 2**31 - 1)))
    for _ in rig:  # the 16 background frames per camera come first
        for _ in range(16):
            cv2.randn(np.empty((96, 96), np.float32), 0.0, cfg.noise_sd)
    expected = [render_frame(rig, poses, i, fly_model(), cfg, bgs) for i in range(6)]
    for j, cam in enumerate(rig):
        cap = cv2.VideoCapture(str(out / f"{cam.name}.mkv"))
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        for i in range(6):
            ok, img = cap.read()
            assert ok
            np.testing.assert_array_equal(img, expected[i][j])
        assert not cap.read()[0]
        cap.release()
    with pytest.raises(ValueError, match="frames: need 0 <= start < stop"):
        write_render(out, clean, frames=(10, 5))
