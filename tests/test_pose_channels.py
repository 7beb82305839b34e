"""Pose channels with tracking dropouts (:mod:`oidviz.kinematics.pose_channels`).

Source of the expectations: on a straight constant-velocity track the arc length is exactly
``speed · (t − t_first)`` and the height ``climb · (t − t_first)`` from the first valid frame,
whatever frames are missing; the increment that bridges a dropout is the position change
across it. Both model-based estimators (the Kalman smoother and the ML-LQR measurements) take
their pose channels from the one function, so they see the same arrays.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import oidviz.kinematics.smoother as smoother_module
from oidviz.kinematics.pose_channels import pose_channels
from oidviz.kinematics.smoother import smooth_body_states
from oidviz.ml_lqr import segment_measurements
from oidviz.plants import drosophila_hydei

FS = 7500.0
F_WB = 187.5  # 40 frames per wingbeat exactly
DEC = 40
VEL = np.array([0.3, 0.2, 0.05])  # m/s, z up: horizontal speed √0.13, climbing
N = 30 * DEC + 7
I0, I1 = 2 * DEC, 2 * DEC + 24 * DEC + 3  # i0 on the sample grid


def _track(seed=0):
    """A straight constant-velocity track, pitch 0.6 rad plus a small oscillation."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) / FS
    pos = np.array([0.01, -0.02, 0.1]) + t[:, None] * VEL
    pitch = 0.6 + 0.05 * np.sin(2 * np.pi * 7.0 * t)
    q = Rotation.from_euler("ZYX", np.column_stack([np.zeros(N), -pitch, np.zeros(N)]))
    return dict(
        fs=FS,
        position=pos,
        q_body=q.as_quat(scalar_first=True),
        valid=np.ones(N, bool),
        velocity=np.tile(VEL, (N, 1)),
        inputs=rng.normal(0.0, 0.01, (N, 3)),
        f_wingbeat=F_WB,
    ), pitch


def _drop(args, frames):
    """The track with ``frames`` invalid (poses NaN, as a tracker leaves them)."""
    valid = args["valid"].copy()
    valid[frames] = False
    pos = args["position"].copy()
    pos[~valid] = np.nan
    qb = args["q_body"].copy()
    qb[~valid] = np.nan
    return {**args, "valid": valid, "position": pos, "q_body": qb}


def _pose(args, **kw):
    keys = ("fs", "position", "q_body", "valid", "velocity", "f_wingbeat")
    return pose_channels(*(args[k] for k in keys), I0, I1, **kw)


def test_one_dropout_mid_segment_leaves_later_arc_length_finite_and_exact():
    args, pitch = _track()
    gap = [I0 + 12 * DEC, I0 + 12 * DEC + 17]  # one frame on a sample, one between samples
    dropped = _drop(args, gap)
    meas_full = segment_measurements(**args, i0=I0, i1=I1)
    meas = segment_measurements(**dropped, i0=I0, i1=I1)
    frames = I0 + np.round(meas.t * FS).astype(int)
    on_gap = np.isin(frames, gap)
    assert on_gap.sum() == 1
    s, h = meas.y[:, 0], meas.y[:, 1]
    assert np.all(np.isfinite(meas.y[~on_gap]))
    assert np.all(np.isnan(meas.y[on_gap, :3]))
    speed = np.hypot(VEL[0], VEL[1])
    np.testing.assert_allclose(s[~on_gap], speed * meas.t[~on_gap], rtol=0, atol=1e-12)
    np.testing.assert_allclose(h[~on_gap], VEL[2] * meas.t[~on_gap], rtol=0, atol=1e-12)
    # the same as with the frames valid: the bridging increment is the sum of the two
    np.testing.assert_allclose(meas.y[~on_gap], meas_full.y[~on_gap], rtol=0, atol=1e-12)
    np.testing.assert_allclose(meas.y[~on_gap, 2], pitch[frames[~on_gap]], atol=1e-12)
    # every frame: NaN at the dropouts only
    pose = _pose(dropped)
    bad = np.isin(np.arange(I0, I1), gap)
    assert np.all(np.isnan(pose[bad])) and np.all(np.isfinite(pose[~bad]))
    np.testing.assert_allclose(pose[~bad], _pose(args)[~bad], rtol=0, atol=1e-12)


def test_invalid_first_frame_leaves_height_finite_from_the_first_valid_frame():
    args, _ = _track(seed=1)
    dropped = _drop(args, [I0, I0 + 1])
    meas = segment_measurements(**dropped, i0=I0, i1=I1)
    assert np.all(np.isnan(meas.y[0, :3]))  # the sample at the invalid first frame
    assert np.all(np.isfinite(meas.y[1:]))
    t_first = 2 / FS  # the first valid frame, I0 + 2: arc length and height 0 there
    speed = np.hypot(VEL[0], VEL[1])
    np.testing.assert_allclose(meas.y[1:, 1], VEL[2] * (meas.t[1:] - t_first), atol=1e-12)
    np.testing.assert_allclose(meas.y[1:, 0], speed * (meas.t[1:] - t_first), atol=1e-12)
    pose = _pose(dropped)
    assert np.all(np.isnan(pose[:2])) and np.all(np.isfinite(pose[2:]))
    assert pose[2, 0] == 0.0 and pose[2, 1] == 0.0


def test_smoothed_pose_keeps_dropouts_local():
    args, _ = _track(seed=2)
    gap = np.arange(I0 + 300, I0 + 305)
    pose = _pose(_drop(args, gap), smooth=True)
    bad = np.isin(np.arange(I0, I1), gap)
    assert np.all(np.isnan(pose[bad])) and np.all(np.isfinite(pose[~bad]))
    # away from the gap and the ends (more than half a wingbeat), the one-wingbeat average
    # of the valid frames is the average of the fully tracked pose
    far = np.abs(np.arange(I0, I1)[:, None] - np.r_[gap, I0, I1 - 1][None, :]).min(1) > DEC
    ref = _pose(args, smooth=True)
    np.testing.assert_allclose(pose[far], ref[far], rtol=0, atol=1e-12)
    # the linear channels are their own centred average there
    np.testing.assert_allclose(pose[far, :2], _pose(args)[far, :2], rtol=0, atol=1e-12)


def test_smoother_and_ml_measurements_see_the_same_pose(monkeypatch):
    args, _ = _track(seed=3)
    rng = np.random.default_rng(3)
    args = {**args, "position": args["position"] + rng.normal(0, 3e-5, (N, 3))}
    dropped = _drop(args, [I0, I0 + 5 * DEC, I0 + 5 * DEC + 1, I0 + 9 * DEC + 11])
    seen = []

    def spy(*a, **kw):
        out = pose_channels(*a, **kw)
        seen.append(out)
        return out

    monkeypatch.setattr(smoother_module, "pose_channels", spy)
    P = drosophila_hydei()
    sm = smooth_body_states(
        **dropped, A=P.A, B=P.B, i0=I0, i1=I1,
        process_noise=[0.2, 1.5, 1000.0, 1e-3], tracking_scale=1.0,
    )  # fmt: skip
    assert len(seen) == 1 and sm.frames_per_sample == DEC
    meas = segment_measurements(**dropped, i0=I0, i1=I1)
    assert np.array_equal(I0 + np.round(meas.t * FS).astype(int), sm.frames)
    sample_pose = seen[0][sm.frames - I0]
    assert np.array_equal(meas.y[:, :3], sample_pose, equal_nan=True)
    assert np.isnan(meas.y[[0, 5], :3]).all() and np.isfinite(meas.y[np.r_[1:5, 6:25]]).all()


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"q_body": np.ones((N, 3))}, "q_body"),
        ({"valid": np.ones(N - 1, bool)}, "valid"),
        ({"velocity": np.zeros((N, 3))}, "velocity"),
    ],
)
def test_bad_input_raises_value_error_naming_it(change, name):
    args, _ = _track()
    with pytest.raises(ValueError, match=name):
        _pose({**args, **change})
    with pytest.raises(ValueError, match="i0, i1"):
        pose_channels(FS, args["position"], args["q_body"], args["valid"], args["velocity"],
                      F_WB, 5, 5)  # fmt: skip
