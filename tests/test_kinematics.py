"""Tests for oidviz.kinematics (frame conventions, wing angles, body and wing kinematics)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from oidviz import kinematics as kin

DEG = np.pi / 180

# ----------------------------------------------------------------------------------------------
# Wing-angle convention
# ----------------------------------------------------------------------------------------------

angle = st.floats(-np.pi + 1e-6, np.pi, allow_nan=False)
# keep away from gimbal lock (theta = +-90 deg)
deviation = st.floats(-np.pi / 2 + 0.05, np.pi / 2 - 0.05, allow_nan=False)
beta_s = st.floats(-np.pi / 2, np.pi / 2, allow_nan=False)
sides = st.sampled_from(["left", "right"])


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(angle, deviation, angle), min_size=1, max_size=20),
    sides,
    beta_s,
)
def test_angles_quat_angles_round_trip(triples, side, beta):
    # round trip: angles -> quat -> angles reproduces the angles (away from gimbal lock)
    phi, theta, alpha = (np.array(c) for c in zip(*triples, strict=True))
    q = kin.wing_angles_to_quat(phi, theta, alpha, side, beta=beta)
    assert q.shape == (len(triples), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    p2, t2, a2 = kin.quat_to_wing_angles(q, side, beta=beta)
    np.testing.assert_allclose(_wrap(p2 - phi), 0, atol=1e-7)
    np.testing.assert_allclose(t2, theta, atol=1e-7)
    np.testing.assert_allclose(_wrap(a2 - alpha), 0, atol=1e-7)


@st.composite
def quats(draw):
    n = draw(st.integers(1, 20))
    seed = draw(st.integers(0, 2**32 - 1))
    return Rotation.random(n, rng=seed).as_quat(scalar_first=True)


@settings(max_examples=200, deadline=None)
@given(quats(), sides, beta_s)
def test_quat_angles_quat_round_trip(q, side, beta):
    # round trip: quat -> angles -> quat reproduces the rotation (up to the sign of q)
    phi, theta, alpha = kin.quat_to_wing_angles(q, side, beta=beta)
    keep = np.abs(theta) < np.pi / 2 - 1e-3
    q2 = kin.wing_angles_to_quat(phi, theta, alpha, side, beta=beta)
    dot = np.abs(np.sum(q2 * q, axis=-1))
    np.testing.assert_allclose(dot[keep], 1.0, atol=1e-9)
    assert np.all(q2[:, 0] >= 0)


roll_s = st.floats(-0.6, 0.6, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(angle, deviation, angle), min_size=1, max_size=20),
    sides,
    beta_s,
    roll_s,
)
def test_angles_quat_angles_round_trip_rolled_plane(triples, side, beta, roll):
    # round trip in a rolled stroke plane: angles -> quat -> angles
    phi, theta, alpha = (np.array(c) for c in zip(*triples, strict=True))
    q = kin.wing_angles_to_quat(phi, theta, alpha, side, beta=beta, roll=roll)
    p2, t2, a2 = kin.quat_to_wing_angles(q, side, beta=beta, roll=roll)
    np.testing.assert_allclose(_wrap(p2 - phi), 0, atol=1e-7)
    np.testing.assert_allclose(t2, theta, atol=1e-7)
    np.testing.assert_allclose(_wrap(a2 - alpha), 0, atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(sides, beta_s, roll_s)
def test_rolled_plane_normal_and_angles(side, beta, roll):
    # analytic: the plane frame is R_y(-beta) R_x(roll) (left; mirrored right), so its normal
    # is the wing frame's z axis at zero angles and stroke_plane_angles inverts it
    q0 = kin.wing_angles_to_quat(0.0, 0.0, 0.0, side, beta=beta, roll=roll)
    n = kin.stroke_plane_normal(beta, roll, side)
    np.testing.assert_allclose(kin.quat_to_matrix(q0)[..., :, 2], n, atol=1e-12)
    b2, r2 = kin.stroke_plane_angles(n, side)
    np.testing.assert_allclose([b2, r2], [beta, roll], atol=1e-12)
    # a positive roll raises the plane's lateral direction dorsally on either wing
    tip = kin.wing_tip_body(q0, side)
    np.testing.assert_allclose(tip[..., 1], kin.SPAN_SIGN[side] * np.cos(roll), atol=1e-12)
    rotated = Rotation.from_rotvec([0, beta, 0]).apply(tip)  # undo the pitch (R_y(-beta))
    np.testing.assert_allclose(rotated[..., 2], np.sin(roll), atol=1e-12)


def test_rolled_plane_matches_scipy_intrinsic_euler():
    # independent construction with scipy: intrinsic Y(-beta) X(roll) Z(-phi) X(theta) Y(-alpha)
    rng = np.random.default_rng(2)
    phi, theta, alpha, beta, roll = rng.uniform(-1, 1, (5, 50))
    ref = (
        Rotation.from_euler("YX", np.c_[-beta, roll])
        * Rotation.from_euler("ZXY", np.c_[-phi, theta, -alpha])
    ).as_quat(scalar_first=True)
    q = kin.wing_angles_to_quat(phi, theta, alpha, "left", beta=beta, roll=roll)
    np.testing.assert_allclose(np.abs(np.sum(ref * q, axis=-1)), 1.0, atol=1e-12)


def test_zero_angles_and_span_directions():
    # analytic: at zero angles the wing frame is the stroke-plane frame R_y(-beta)
    for side, span_b in (("left", [0, 1, 0]), ("right", [0, -1, 0])):
        q = kin.wing_angles_to_quat(0.0, 0.0, 0.0, side, beta=0.0)
        np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-15)
        np.testing.assert_allclose(kin.wing_tip_body(q, side), span_b, atol=1e-15)
    q = kin.wing_angles_to_quat(0.0, 0.0, 0.0, "left", beta=kin.BETA_DEFAULT)
    _, chord, normal = kin.wing_axes_body(q, "left")
    # chord along x_s, 47.5 deg below x_b; normal along z_s = (-sin b, 0, cos b)
    b = kin.BETA_DEFAULT
    np.testing.assert_allclose(chord, [np.cos(b), 0, np.sin(b)], atol=1e-15)
    np.testing.assert_allclose(normal, kin.stroke_plane_normal(b), atol=1e-15)
    # analytic: a body pitched up 47.5 deg makes the default stroke plane horizontal in the lab
    q_body = Rotation.from_rotvec([0, -47.5 * DEG, 0]).as_quat(scalar_first=True)
    np.testing.assert_allclose(kin.quat_rotate(q_body, normal), [0, 0, 1], atol=1e-12)


@pytest.mark.parametrize("side", ["left", "right"])
def test_sign_meaning_is_mirrored(side):
    # analytic, beta = 0 so the stroke-plane frame is the body frame
    s = kin.SPAN_SIGN[side]
    a = 30 * DEG
    tip = kin.wing_tip_body(kin.wing_angles_to_quat(a, 0.0, 0.0, side, beta=0.0), side)
    np.testing.assert_allclose(tip, [np.sin(a), s * np.cos(a), 0], atol=1e-12)  # forward
    tip = kin.wing_tip_body(kin.wing_angles_to_quat(0.0, a, 0.0, side, beta=0.0), side)
    np.testing.assert_allclose(tip, [0, s * np.cos(a), np.sin(a)], atol=1e-12)  # dorsal
    q = kin.wing_angles_to_quat(0.0, 0.0, a, side, beta=0.0)
    span, chord, normal = kin.wing_axes_body(q, side)
    np.testing.assert_allclose(chord, [np.cos(a), 0, np.sin(a)], atol=1e-12)  # leading edge up
    np.testing.assert_allclose(span, [0, s, 0], atol=1e-12)
    np.testing.assert_allclose(np.cross(chord, normal) @ [0, 1, 0], -1.0, atol=1e-12)


def test_left_matches_scipy_intrinsic_euler():
    # independent construction with scipy: intrinsic Y(-beta) Z(-phi) X(theta) Y(-alpha)
    rng = np.random.default_rng(1)
    phi, theta, alpha = rng.uniform(-1, 1, (3, 50))
    beta = rng.uniform(-1, 1, 50)
    ref = (
        Rotation.from_euler("Y", -beta[:, None])
        * Rotation.from_euler("ZXY", np.c_[-phi, theta, -alpha])
    ).as_quat(scalar_first=True)
    q = kin.wing_angles_to_quat(phi, theta, alpha, "left", beta=beta)
    np.testing.assert_allclose(np.abs(np.sum(ref * q, axis=-1)), 1.0, atol=1e-12)
    # right wing = x-z mirror of the left: R_right = M R_left M
    m = np.diag([1.0, -1.0, 1.0])
    r_left = kin.quat_to_matrix(q)
    r_right = kin.quat_to_matrix(kin.wing_angles_to_quat(phi, theta, alpha, "right", beta=beta))
    np.testing.assert_allclose(r_right, m @ r_left @ m, atol=1e-12)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="side"):
        kin.wing_angles_to_quat(0, 0, 0, "middle")
    with pytest.raises(ValueError, match="q"):
        kin.quat_to_wing_angles(np.zeros((3, 3)), "left")
    with pytest.raises(ValueError, match="norm"):
        kin.quat_to_wing_angles(np.zeros((3, 4)), "left")


# ----------------------------------------------------------------------------------------------
# Body kinematics: uniform motion fixtures (analytic answers)
# ----------------------------------------------------------------------------------------------

FS = 7500.0  # Hz, the synthetic D. hydei frame rate


def _body_pose(n, u0, w0, pitch, psi0, r0, fs=FS):
    """Exact pose of a body flying at forward speed u0 (m/s), sink rate w0 (m/s, down +),
    constant pitch and heading rate r0 (rad/s): a helix (analytic)."""
    t = np.arange(n) / fs
    psi = psi0 + r0 * t
    pitch = np.broadcast_to(pitch, (n,))
    rot = Rotation.from_euler("z", psi[:, None]) * Rotation.from_euler("y", -pitch[:, None])
    q = rot.as_quat(scalar_first=True)
    if r0 == 0:
        xy = np.c_[u0 * t * np.cos(psi0), u0 * t * np.sin(psi0)]
    else:
        xy = np.c_[u0 / r0 * (np.sin(psi) - np.sin(psi0)), -u0 / r0 * (np.cos(psi) - np.cos(psi0))]
    pos = np.c_[xy, -w0 * t]
    return t, pos, q


def test_body_uniform_motion_exact():
    # analytic: straight level flight at constant pitch -> u, w, theta constant; q = r = 0
    t, pos, q = _body_pose(1500, 0.37, -0.02, np.deg2rad(47.5), 0.4, 0.0)
    b = kin.body_kinematics(pos, q, FS)
    assert b.status == "ok" and b.defined.all()
    np.testing.assert_allclose(b.u, 0.37, atol=1e-9)
    np.testing.assert_allclose(b.w, -0.02, atol=1e-9)
    np.testing.assert_allclose(b.theta, np.deg2rad(47.5), atol=1e-12)
    np.testing.assert_allclose(b.q, 0.0, atol=1e-9)
    np.testing.assert_allclose(b.r, 0.0, atol=1e-9)
    np.testing.assert_allclose(b.v_lat, 0.0, atol=1e-9)
    np.testing.assert_allclose(b.states[:, 0], b.u)


def test_body_helix_yaw_rate_and_gaps():
    # analytic helix: heading rate r0 about the lab vertical; pitch constant so q = 0
    r0 = np.deg2rad(300.0)
    t, pos, q = _body_pose(3000, 0.25, 0.01, np.deg2rad(40.0), -1.0, r0)
    valid = np.ones(3000, bool)
    valid[1000:1010] = False  # 10 frames <= max gap (15 frames at 2 ms): bridged
    valid[2000:2100] = False  # long gap: NaN inside, runs either side differentiated apart
    b = kin.body_kinematics(pos, q, FS, valid)
    assert b.status == "partial"
    assert b.filled[1000:1010].all() and not b.filled[2000:2100].any()
    assert not b.defined[2000:2100].any() and b.defined[1000:1010].all()
    d = b.defined
    # the Savitzky-Golay slope of a sinusoid (the quaternion components turn at r0 / 2) is low
    # by ~(r0 T / 2)^2 / 10 over a window T = 10 ms: ~7e-5 here (analytic)
    np.testing.assert_allclose(b.r[d], r0, rtol=2e-4)
    np.testing.assert_allclose(b.q[d], 0.0, atol=1e-6)
    # same Savitzky-Golay slope bias for the position on the circle (turning at r0): ~2.7e-4
    np.testing.assert_allclose(b.u[d], 0.25, rtol=5e-4)
    np.testing.assert_allclose(b.w[d], 0.01, atol=1e-9)
    assert np.isnan(b.u[2050])


def test_body_pitch_oscillation_rate():
    # analytic: theta = theta0 + A sin(2 pi f t) about a fixed heading -> q = d theta / dt
    n, f, a = 4000, 5.0, np.deg2rad(10)
    t = np.arange(n) / FS
    th = np.deg2rad(47.5) + a * np.sin(2 * np.pi * f * t)
    q = Rotation.from_euler("z", np.full((n, 1), 0.3)) * Rotation.from_euler("y", -th[:, None])
    pos = np.c_[0.3 * t, np.zeros(n), np.zeros(n)]
    b = kin.body_kinematics(pos, q.as_quat(scalar_first=True), FS)
    qdot = a * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    # interior exact to 1e-6 rad; the first/last half window use the edge polynomial
    np.testing.assert_allclose(b.theta[40:-40], th[40:-40], atol=1e-6)
    np.testing.assert_allclose(b.theta, th, atol=1e-4)
    # a least-squares slope over +-h = 5 ms is low by (2 pi f h)^2 / 10 = 0.25% (analytic)
    np.testing.assert_allclose(b.q[40:-40], qdot[40:-40], atol=4e-3 * np.abs(qdot).max())


def test_body_noise_robustness():
    # tracking noise of Fontaine et al. 2009 (J Exp Biol 212:1307): position 4.4% of the 3.14 mm
    # D. hydei body length, orientation ~3 deg RMS (white here)
    rng = np.random.default_rng(4)
    t, pos, q = _body_pose(7500, 0.3, 0.0, np.deg2rad(47.5), 0.0, 0.0)
    pos_n = pos + rng.normal(0, 0.044 * 3.14e-3, pos.shape)
    rot = Rotation.from_quat(q, scalar_first=True) * Rotation.from_rotvec(
        rng.normal(0, np.deg2rad(3.2), (7500, 3))
    )
    b = kin.body_kinematics(pos_n, rot.as_quat(scalar_first=True), FS, window_s=0.02)
    # SG derivative noise for white noise sigma: sigma fs sqrt(12 / W^3) (W = 151 frames):
    # ~0.002 m/s per axis (analytic); allow 4x
    assert np.sqrt(np.nanmean((b.u - 0.3) ** 2)) < 0.008
    assert np.sqrt(np.nanmean((b.theta - np.deg2rad(47.5)) ** 2)) < np.deg2rad(1.0)


def test_body_bad_inputs():
    t, pos, q = _body_pose(100, 0.3, 0, 0.5, 0, 0)
    with pytest.raises(ValueError, match="position"):
        kin.body_kinematics(pos[:, :2], q, FS)
    with pytest.raises(ValueError, match="q_body"):
        kin.body_kinematics(pos, q[:50], FS)
    with pytest.raises(ValueError, match="fs"):
        kin.body_kinematics(pos, q, -1)
    pos[5] = np.nan
    with pytest.raises(ValueError, match="frame 5"):
        kin.body_kinematics(pos, q, FS)
    valid = np.ones(100, bool)
    valid[5] = False
    assert kin.body_kinematics(pos, q, FS, valid).filled[5]


# ----------------------------------------------------------------------------------------------
# Wing kinematics: pure sinusoids with known amplitude, bias, frequency and stroke plane
# ----------------------------------------------------------------------------------------------


def _wings(n=4000, f=188.7, Phi=(64.0, 58.0), off=(15.0, 12.0), dbeta=(5.0, -3.0), dev=0.0, fs=FS):
    """Left/right quaternions of Eq 1-2 strokes in planes tilted by dbeta (deg) from the default,
    with a figure-of-eight deviation of amplitude dev (deg) at twice the wingbeat frequency."""
    t = np.arange(n) / fs
    w = 2 * np.pi * f * t
    out = {}
    for i, side in enumerate(("left", "right")):
        phi = np.deg2rad(Phi[i]) * np.cos(w) + np.deg2rad(off[i])
        th = np.deg2rad(dev) * np.sin(2 * w)
        al = np.deg2rad(90 + 45 * np.sin(w))
        beta = kin.BETA_DEFAULT + np.deg2rad(dbeta[i])
        out[side] = kin.wing_angles_to_quat(phi, th, al, side, beta=beta)
    return t, out["left"], out["right"]


@pytest.mark.parametrize("in_plane, tol_deg", [("refit", 0.01), ("eq22", 0.1)])
def test_wing_sinusoid_exact(in_plane, tol_deg):
    # exact answers: Eq 1-2 with known Phi, phi_off, f and stroke planes
    t, ql, qr = _wings()
    wk = kin.wing_kinematics(FS, None, ql, qr, in_plane=in_plane)
    assert wk.status == "ok" and wk.frequency.status == "ok"  # only the ends are undefined
    assert abs(wk.f_wingbeat / 188.7 - 1) < 1e-5
    d = wk.defined
    # undefined: the partial lobe at each end and the half-stroke after it (< 1.75 wingbeats
    # per end: the first/last reversal is not trusted, Phi starts at the first mid-stroke)
    assert np.count_nonzero(~d) < 3.5 * FS / 188.7
    assert d[int(2 * FS / 188.7) : -int(2 * FS / 188.7)].all()
    for ws, Phi, off, db in ((wk.left, 64, 15, 5), (wk.right, 58, 12, -3)):
        np.testing.assert_allclose(np.rad2deg(ws.Phi[d]), Phi, atol=tol_deg)
        np.testing.assert_allclose(np.rad2deg(ws.phi_off[d]), off, atol=tol_deg)
        # fitted plane: exact (noise-free planar stroke through the hinge)
        np.testing.assert_allclose(np.rad2deg(ws.beta[d] - kin.BETA_DEFAULT), db, atol=1e-6)
        np.testing.assert_allclose(
            ws.half_strokes.Phi[ws.half_strokes.ok], np.deg2rad(Phi), atol=np.deg2rad(tol_deg)
        )
        # Eq 22 rotates angles, not vectors: for a plane tilted by d its out-of-plane residue is
        # xi ~ d (sin phi - phi) (analytic, small d), ~2 deg at phi = 79 deg, d = 5 deg
        phi_max = np.deg2rad(Phi + off)
        xi_max = abs(np.deg2rad(db)) * (phi_max - np.sin(phi_max))
        xi_bound = 1.1 * xi_max if in_plane == "eq22" else 1e-8
        assert np.nanmax(np.abs(ws.xi)) < xi_bound
    np.testing.assert_allclose(np.rad2deg(wk.Phi[d]), 61, atol=tol_deg)
    np.testing.assert_allclose(np.rad2deg(wk.phi_off[d]), 13.5, atol=tol_deg)
    np.testing.assert_allclose(np.rad2deg(wk.beta_c[d] - kin.BETA_DEFAULT), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.rad2deg(wk.beta_d[d]), -4.0, atol=1e-6)
    np.testing.assert_allclose(wk.inputs[d], 0.0, atol=np.deg2rad(tol_deg))
    assert wk.inputs.shape == (t.size, 3)


@pytest.mark.parametrize("roll_deg", [-9.4, 6.0])
def test_wing_rolled_plane_exact(roll_deg):
    # exact answers: Eq 1-2 strokes in planes pitched by dbeta AND rolled about their forward
    # axis (a conical, anhedral or dihedral stroke through the hinge): the fitted plane has
    # that pitch and roll, and "refit" reads the amplitude and offset within it
    n, f = 4000, 188.7
    t = np.arange(n) / FS
    w = 2 * np.pi * f * t
    q = {}
    for side, Phi, off, db in (("left", 64.0, 15.0, 5.0), ("right", 58.0, 12.0, -3.0)):
        phi = np.deg2rad(Phi) * np.cos(w) + np.deg2rad(off)
        beta = kin.BETA_DEFAULT + np.deg2rad(db)
        al = np.deg2rad(90 + 45 * np.sin(w))
        q[side] = kin.wing_angles_to_quat(phi, 0 * t, al, side, beta=beta, roll=roll_deg * DEG)
    wk = kin.wing_kinematics(FS, None, q["left"], q["right"])
    d = wk.defined
    for ws, Phi, off, db in ((wk.left, 64, 15, 5), (wk.right, 58, 12, -3)):
        np.testing.assert_allclose(np.rad2deg(ws.beta[d] - kin.BETA_DEFAULT), db, atol=1e-6)
        np.testing.assert_allclose(np.rad2deg(ws.roll[d]), roll_deg, atol=1e-6)
        np.testing.assert_allclose(np.rad2deg(ws.Phi[d]), Phi, atol=0.01)
        np.testing.assert_allclose(np.rad2deg(ws.phi_off[d]), off, atol=0.01)
        assert np.nanmax(np.abs(ws.xi)) < 1e-8
    # the paper's Eq 22 ignores the roll: in the unpitched plane (d = 0) it reads the stroke
    # projected on the unrolled plane, tan(gamma) = tan(phi) / cos(roll) (analytic), whose
    # reversals lie further out
    phi = np.deg2rad(64.0) * np.cos(w) + np.deg2rad(15.0)
    al = np.deg2rad(90 + 45 * np.sin(w))
    ql, qr = (kin.wing_angles_to_quat(phi, 0 * t, al, s, roll=roll_deg * DEG) for s in SIDES)
    wk22 = kin.wing_kinematics(FS, None, ql, qr, in_plane="eq22")
    lo, hi = np.deg2rad([15.0 - 64.0, 15.0 + 64.0])
    c = np.cos(roll_deg * DEG)
    Phi22 = 0.5 * (np.arctan(np.tan(hi) / c) - np.arctan(np.tan(lo) / c))
    np.testing.assert_allclose(wk22.Phi[wk22.defined], Phi22, atol=np.deg2rad(0.01))
    assert abs(np.rad2deg(Phi22) - 64.0) > 0.1


def test_eq22_amplitude_depends_on_the_stroke_plane():
    # Eq 22 rotates the (phi, theta) pair as if it were a vector: for a stroke with deviation
    # at the reversals, tilting the plane changes the Eq 22 amplitude to first order (the exact
    # rotation changes the stroke angle by ~ d tan(theta) cos(phi), Eq 22 by d theta), while
    # "refit" reads the same amplitude in every plane (exact)
    n, f = 4000, 188.7
    t = np.arange(n) / FS
    w = 2 * np.pi * f * t
    phi = np.deg2rad(64.0) * np.cos(w) + np.deg2rad(15.0)
    th = np.deg2rad(14.0) * np.cos(w)  # tip high at the front reversal, low at the back
    al = np.deg2rad(90 + 45 * np.sin(w))
    amp = {}
    for ip in ("refit", "eq22"):
        for db in (-3.0, 3.0):
            beta = kin.BETA_DEFAULT + np.deg2rad(db)
            ql, qr = (kin.wing_angles_to_quat(phi, th, al, s, beta=beta) for s in SIDES)
            wk = kin.wing_kinematics(FS, None, ql, qr, f_wingbeat=f, in_plane=ip)
            amp[ip, db] = np.mean(wk.Phi[wk.defined])
    slope = {ip: (amp[ip, 3.0] - amp[ip, -3.0]) / np.deg2rad(6.0) for ip in ("refit", "eq22")}
    assert abs(slope["refit"]) < 1e-4
    assert abs(slope["eq22"]) > 0.02


def test_wing_figure_of_eight_plane_unbiased():
    # a symmetric figure-of-eight deviation (sin 2wt against cos wt) has no net tilt over one
    # wingbeat, so the plane through the hinge stays the stroke plane (analytic symmetry)
    t, ql, qr = _wings(dev=16.0, dbeta=(4.0, 4.0))
    wk = kin.wing_kinematics(FS, None, ql, qr, f_wingbeat=188.7, in_plane="refit")
    d = wk.defined
    np.testing.assert_allclose(np.rad2deg(wk.beta_c[d] - kin.BETA_DEFAULT), 4.0, atol=0.02)
    np.testing.assert_allclose(np.rad2deg(wk.left.Phi[d]), 64.0, atol=0.05)


def test_wing_modulated_amplitude_tracks_input():
    # Phi(t) = Phi0 + dPhi sin(2 pi 10 t): the per-half-stroke amplitude follows it (sampled
    # at the half-stroke mid times, linearly interpolated; analytic reference)
    n, f = 7500, 188.7
    t = np.arange(n) / FS
    Phi_t = np.deg2rad(60 + 5 * np.sin(2 * np.pi * 10 * t))
    phi = Phi_t * np.cos(2 * np.pi * f * t) + np.deg2rad(10)
    q = {s: kin.wing_angles_to_quat(phi, 0 * t, np.deg2rad(90.0) + 0 * t, s) for s in SIDES}
    wk = kin.wing_kinematics(FS, None, q["left"], q["right"])
    d = wk.defined
    err = np.rad2deg(wk.Phi[d] - Phi_t[d])
    assert np.max(np.abs(err)) < 0.25  # a 10 Hz modulation sampled every half-stroke
    assert abs(np.rad2deg(wk.Phi_mean) - 60) < 0.1
    np.testing.assert_allclose(np.rad2deg(wk.dPhi[d]), np.rad2deg(Phi_t[d]) - 60, atol=0.3)


SIDES = ("left", "right")


def test_wing_gaps():
    t, ql, qr = _wings(n=6000)
    valid = np.ones(6000, bool)
    valid[1000:1008] = False  # short gap: bridged
    valid[3000:3400] = False  # long gap: undefined inside
    ql[valid == 0] = np.nan
    qr[valid == 0] = np.nan
    wk = kin.wing_kinematics(FS, None, ql, qr, valid, in_plane="refit")
    assert wk.status == "partial" and "inside are undefined" in wk.reason
    assert wk.defined[1000:1008].all()
    assert not wk.defined[3000:3400].any()
    d = wk.defined
    # the bridged gap is linearly interpolated in gamma: it may clip a reversal slightly
    np.testing.assert_allclose(np.rad2deg(wk.left.Phi[d]), 64, atol=0.1)
    with pytest.raises(ValueError, match="q_left: frame"):
        kin.wing_kinematics(FS, None, ql, qr)  # NaN quaternions on frames marked valid


def test_wing_no_flapping_fails_cleanly():
    n = 500
    q = kin.wing_angles_to_quat(np.zeros(n), np.zeros(n), np.zeros(n), "left")
    wk = kin.wing_kinematics(FS, None, q, kin.quat_mirror_xz(q))
    assert wk.status == "failed" and "frequency" in wk.reason


@settings(max_examples=30, deadline=None)
@given(
    st.floats(120, 300),
    st.floats(20, 80),
    st.floats(-30, 30),
    st.floats(-20, 20),
    st.floats(0, 2 * np.pi),
)
def test_frequency_and_amplitude_property(f, Phi, off, dbeta, phase):
    # property: any Eq-1 stroke in any tilted plane gives back f, Phi and phi_off
    n = int(FS / f * 12)
    t = np.arange(n) / FS
    phi = np.deg2rad(Phi) * np.cos(2 * np.pi * f * t + phase) + np.deg2rad(off)
    beta = kin.BETA_DEFAULT + np.deg2rad(dbeta)
    q = {s: kin.wing_angles_to_quat(phi, 0 * t, 0.5 + 0 * t, s, beta=beta) for s in SIDES}
    wk = kin.wing_kinematics(FS, None, q["left"], q["right"], in_plane="refit")
    assert abs(wk.f_wingbeat / f - 1) < 1e-3
    d = wk.defined
    assert d.sum() > n / 2
    np.testing.assert_allclose(np.rad2deg(wk.Phi[d]), Phi, atol=0.05)
    np.testing.assert_allclose(np.rad2deg(wk.phi_off[d]), off, atol=0.05)
    np.testing.assert_allclose(np.rad2deg(wk.beta_c[d] - kin.BETA_DEFAULT), dbeta, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(20, 80), st.floats(0, 0.5))
def test_plane_fit_any_orientation(seed, amp, dev_frac):
    # property: the fitted normal of a stroke in a random plane through the hinge is that
    # plane's normal, and the in-plane peak-to-peak angle is frame-independent. The deviation
    # is kept below half the stroke amplitude: as it approaches the amplitude the two smallest
    # second moments meet and no plane is defined.
    dev = dev_frac * amp
    rot = Rotation.random(rng=seed)
    f, n = 200.0, 600
    t = np.arange(n) / FS
    ph = np.deg2rad(amp) * np.cos(2 * np.pi * f * t)
    th = np.deg2rad(dev) * np.sin(4 * np.pi * f * t)
    tip0 = np.c_[np.sin(ph) * np.cos(th), np.cos(ph) * np.cos(th), np.sin(th)]
    tip = rot.apply(tip0)
    n_true = rot.apply([0, 0, 1.0])
    fit = kin.fit_stroke_plane(tip, FS, f, n_ref=n_true + 0.3 * rot.apply([1.0, 0, 0]))
    good = np.isfinite(fit.normal[:, 0])
    assert good.sum() > n - FS / f
    # full windows hold whole periods, over which the figure-of-eight has no net tilt
    full = good & (fit.coverage > 1 - 1e-9)
    np.testing.assert_allclose(np.abs(fit.normal[full] @ n_true), 1.0, atol=1e-6)
    g = kin.in_plane_angle(tip, fit.normal)
    hs = kin.half_strokes(g, FS, f)
    np.testing.assert_allclose(hs.Phi[hs.ok], np.deg2rad(amp), atol=np.deg2rad(0.05))


def test_wing_bad_inputs():
    t, ql, qr = _wings(n=400)
    with pytest.raises(ValueError, match="q_left, q_right"):
        kin.wing_kinematics(FS, None, ql, qr[:10])
    with pytest.raises(ValueError, match="in_plane"):
        kin.wing_kinematics(FS, None, ql, qr, in_plane="nope")
    with pytest.raises(ValueError, match="f_wingbeat"):
        kin.wing_kinematics(FS, None, ql, qr, f_wingbeat=-3)
    with pytest.raises(ValueError, match="band"):
        kin.wingbeat_frequency(np.zeros(100), FS, band=(10, 9000))


# ----------------------------------------------------------------------------------------------
# Real tracked sequences (Fontaine et al. 2009): skip when the shared data are absent
# ----------------------------------------------------------------------------------------------

TRACKS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "fontaine-tracks"
TRACK_FILES = sorted(TRACKS.glob("*.npz")) if TRACKS.is_dir() else []


def _track_tip(path, side):
    """Frame rate, wing +y (span) unit vectors from the quaternions (scalar-LAST, tracker model
    frame) and the tracker's own stroke and deviation angles."""
    d = np.load(path)
    q = d[f"quat_{side}"][:, [3, 0, 1, 2]]  # scalar-last -> scalar-first
    tip = kin.quat_rotate(kin.quat_normalize(q), np.array([0.0, 1.0, 0.0]))  # wing +y axis
    phi_t = d[f"tracker_phi_{side}"].astype(float)
    theta_t = d[f"tracker_theta_{side}"].astype(float)
    return float(d["fps"]), tip, phi_t, theta_t


def _track_angles(path, side, fit_out=None):
    """In-plane stroke angle from the quaternions in the moving one-wingbeat fitted plane and
    the tracker's own stroke angle, NaN where our stroke plane is undefined (same frames)."""
    fs, tip, tracker, _ = _track_tip(path, side)
    n0 = np.linalg.eigh(tip.T @ tip)[1][:, 0]  # whole-sequence plane: starts the moving fit
    f0 = kin.wingbeat_frequency(tracker, fs).f
    fit = kin.fit_stroke_plane(tip, fs, f0, n_ref=n0, min_coverage=0.5)
    if fit_out is not None:
        fit_out.append(fit)
    gamma = kin.in_plane_angle(tip, fit.normal)
    return fs, gamma, np.where(np.isfinite(gamma), tracker, np.nan)


def _tracker_plane_normal(tip, theta_t):
    """The tracker's own (body-fixed) stroke-plane normal, recovered from its deviation angle:
    least squares of ``tip . n = sin(theta_tracker)`` (3 unknowns). Returns (unit n, |n| of the
    unconstrained solution, RMS of asin(tip . n_unit) - theta_tracker in rad)."""
    ok = np.isfinite(theta_t) & np.all(np.isfinite(tip), axis=1)
    n = np.linalg.lstsq(tip[ok], np.sin(theta_t[ok]), rcond=None)[0]
    nu = n / np.linalg.norm(n)
    el = np.arcsin(np.clip(tip[ok] @ nu, -1, 1))
    return nu, float(np.linalg.norm(n)), float(np.sqrt(np.mean((el - theta_t[ok]) ** 2)))


def _matched_half_strokes(hs_a, hs_b, f, tol=0.15):
    """Pairs (i, j) of good half-strokes whose two reversals both agree within tol periods."""
    ia, ib = np.flatnonzero(hs_a.ok), np.flatnonzero(hs_b.ok)
    pairs = []
    for i in ia:
        da = np.abs(hs_b.t_peak[ib] - hs_a.t_peak[i])
        db = np.abs(hs_b.t_peak[ib + 1] - hs_a.t_peak[i + 1])
        hit = np.flatnonzero((da < tol / f) & (db < tol / f))
        if hit.size:
            pairs.append((i, ib[hit[0]]))
    return pairs


def _wingbeat_p2p(gamma, tracker, fs, f):
    """Per-wingbeat peak-to-peak of ours and the tracker's, rad, for the matched wingbeats.

    A wingbeat = two consecutive half-strokes matched by their reversal times (not by index, so a
    half-stroke missing at an edge in one signal cannot shift the pairing); its peak-to-peak is
    the mean of the two half-strokes' 2*Phi = Phi_a + Phi_b. Returns (ours, tracker's, the
    reversal-time span of each wingbeat in s as (M, 2), number of good tracker half-strokes,
    number of matched half-strokes)."""
    hq = kin.half_strokes(gamma, fs, f)
    ht = kin.half_strokes(tracker, fs, f)
    pairs = _matched_half_strokes(ht, hq, f)
    wb = [
        (p0, p1)
        for p0, p1 in zip(pairs[:-1], pairs[1:], strict=True)
        if p1[0] == p0[0] + 1 and p1[1] == p0[1] + 1
    ]
    ours = np.array([hq.Phi[p0[1]] + hq.Phi[p1[1]] for p0, p1 in wb])
    theirs = np.array([ht.Phi[p0[0]] + ht.Phi[p1[0]] for p0, p1 in wb])
    span = np.array([(ht.t_peak[p0[0]], ht.t_peak[p1[0] + 1]) for p0, p1 in wb]).reshape(-1, 2)
    return ours, theirs, span, int(np.count_nonzero(ht.ok)), len(pairs)


TRACK_CASES = [(p, s) for p in TRACK_FILES for s in SIDES]


@pytest.mark.skipif(not TRACK_FILES, reason="../shared/data/fontaine-tracks not present")
@pytest.mark.parametrize("path, side", TRACK_CASES, ids=[f"{p.stem}-{s}" for p, s in TRACK_CASES])
def test_fontaine_wingbeat_frequency(path, side):
    # issue 4: frequency from the quaternions within 2% of the tracker's stroke angle's
    fs, gamma, tracker = _track_angles(path, side)
    f_q = kin.wingbeat_frequency(gamma, fs)
    f_t = kin.wingbeat_frequency(tracker, fs)
    assert f_q.status == "ok" and f_t.status == "ok"
    assert abs(f_q.f / f_t.f - 1) < 0.02, (f_q.f, f_t.f)


# exp083c left wing (a take-off) is a strict xfail, measured (see
# test_fontaine_takeoff_xfail_is_the_stroke_plane for the asserted part):
# * the tracker's stroke angle is the azimuth of the wing's +y axis about ONE body-fixed plane
#   (normal recovered from tracker_theta by least squares: |n| = 0.998, RMS elevation residual
#   1.0 deg; the same plane, ~62 deg from the model x axis, on all 16 wings). Measured in that
#   plane, our quaternion path gives the tracker's per-wingbeat peak-to-peak within 1.45 deg on
#   the wingbeats compared here (3.05 on the first one out of rest, frames 55-72, which the
#   fitted-plane comparison does not pair; 1.95 worst on the other 15 wings): the tracker and
#   the quaternions agree;
# * our fitted one-wingbeat plane on this wing is tilted from that body-fixed plane by a median
#   15-25 deg per wingbeat (per-wing medians 3-11 deg on the other 15 wings), and is the better
#   plane: per wingbeat the RMS out-of-plane angle is 4.7-7.6 deg about it against 10.2-18.3 deg
#   about the tracker's. Peak-to-peak amplitude depends on
#   the plane for such a non-planar path: per wingbeat ours - tracker's = +6.26, +6.62, +7.05,
#   +4.91, +1.99, +2.47, +5.40 deg (frames 62-147; the worst is mid-sequence, not an edge);
# * not the method's knobs: a 0.5/0.75/1.5/2 wingbeat window (max 16.8/10.1/5.9/13.1 deg), one
#   plane over all flapping frames (6.45), or no peak smoothing (7.05) do not bring it under 5;
#   peaks match the raw extrema within 0.84 deg and the wingbeats are matched by time.
# So the two amplitudes are measured in planes 15-25 deg apart; the 5 deg bound cannot hold here.
_TAKEOFF = {("exp083c", "left")}


@pytest.mark.skipif(not TRACK_FILES, reason="../shared/data/fontaine-tracks not present")
@pytest.mark.parametrize("path, side", TRACK_CASES, ids=[f"{p.stem}-{s}" for p, s in TRACK_CASES])
def test_fontaine_peak_to_peak_amplitude(path, side, request):
    # issue 4: per-wingbeat peak-to-peak in-plane amplitude within 5 deg of the tracker's
    if (path.stem, side) in _TAKEOFF:
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                reason="take-off: fitted stroke plane 15-25 deg from the tracker's body-fixed "
                "plane; differences up to 7.05 deg (see note)",
            )
        )
    fs, gamma, tracker = _track_angles(path, side)
    f = kin.wingbeat_frequency(tracker, fs).f
    ours, theirs, _, n_good, n_pairs = _wingbeat_p2p(gamma, tracker, fs, f)
    assert n_pairs >= 0.6 * n_good
    assert ours.size >= 2
    assert np.max(np.abs(np.rad2deg(ours - theirs))) < 5.0


@pytest.mark.skipif(not TRACK_FILES, reason="../shared/data/fontaine-tracks not present")
@pytest.mark.parametrize("path, side", TRACK_CASES, ids=[f"{p.stem}-{s}" for p, s in TRACK_CASES])
def test_fontaine_amplitude_in_tracker_plane(path, side):
    # Cross-check of the data and of the peak picking / wingbeat matching, independent of our
    # plane fit: the tracker's stroke angle is the azimuth about a body-fixed plane whose normal
    # follows from its deviation angle (sin(theta_tracker) = tip . n, least squares). In that
    # plane the quaternion path must reproduce the tracker's per-wingbeat peak-to-peak (measured
    # worst 3.05 deg: exp083c left, its first wingbeat out of rest, where the tracker's deviation
    # reaches -38 deg; 1.95 deg worst on the other 15 wings; bound 3.5 deg).
    fs, tip, tracker, theta_t = _track_tip(path, side)
    n_t, norm, rms_el = _tracker_plane_normal(tip, theta_t)
    assert abs(norm - 1) < 0.05 and np.rad2deg(rms_el) < 2.5, (norm, np.rad2deg(rms_el))
    fs, gamma_fit, tracker_m = _track_angles(path, side)  # same frames as the main test
    gamma_t = np.where(
        np.isfinite(gamma_fit), kin.in_plane_angle(tip, np.tile(n_t, (len(tip), 1))), np.nan
    )
    f = kin.wingbeat_frequency(tracker, fs).f
    ours, theirs, _, n_good, n_pairs = _wingbeat_p2p(gamma_t, tracker_m, fs, f)
    assert n_pairs >= 0.6 * n_good and ours.size >= 2
    assert np.max(np.abs(np.rad2deg(ours - theirs))) < 3.5


@pytest.mark.skipif(not TRACK_FILES, reason="../shared/data/fontaine-tracks not present")
@pytest.mark.parametrize("stem, side", sorted(_TAKEOFF))
def test_fontaine_takeoff_xfail_is_the_stroke_plane(stem, side):
    # The measured reason of the xfail above: every wingbeat of that wing that misses the 5 deg
    # bound has our fitted plane tilted > 12 deg from the tracker's body-fixed plane (median over
    # the wingbeat's frames; 3-11 deg typical on the passing wings), and on those wingbeats the
    # tip path lies closer to our plane than to the tracker's (RMS out-of-plane angle).
    path = TRACKS / f"{stem}.npz"
    fs, tip, tracker, theta_t = _track_tip(path, side)
    n_t, _, _ = _tracker_plane_normal(tip, theta_t)
    fits = []
    fs, gamma, tracker_m = _track_angles(path, side, fit_out=fits)
    normal = fits[0].normal
    f = kin.wingbeat_frequency(tracker, fs).f
    ours, theirs, span, _, _ = _wingbeat_p2p(gamma, tracker_m, fs, f)
    bad = np.flatnonzero(np.abs(np.rad2deg(ours - theirs)) >= 5.0)
    assert bad.size >= 1  # else the xfail above would XPASS (strict) and this note is moot
    for k in bad:
        a, b = int(np.floor(span[k, 0] * fs)), int(np.ceil(span[k, 1] * fs)) + 1
        tilt = np.rad2deg(np.arccos(np.clip(np.abs(normal[a:b] @ n_t), 0, 1)))
        assert np.nanmedian(tilt) > 12.0, (k, np.nanmedian(tilt))
        seg = tip[a:b]
        rms_fit = np.sqrt(np.nanmean(np.sum(seg * normal[a:b], axis=1) ** 2))
        rms_trk = np.sqrt(np.mean((seg @ n_t) ** 2))
        assert rms_trk > 1.25 * rms_fit, (k, rms_trk, rms_fit)


def test_streamed_plane_fit_equals_direct_eigh():
    # reference implementation: window moments from the general interval integral and one
    # np.linalg.eigh per frame; the streamed blocks (16,384 frames + halo) must agree,
    # including across block boundaries, gaps and the ends
    from oidviz.filters import interval_integral

    rng = np.random.default_rng(5)
    n, f = 40_000, 188.7
    t = np.arange(n) / FS
    ph = np.deg2rad(60) * np.cos(2 * np.pi * f * t) + 0.2
    th = np.deg2rad(10) * np.sin(4 * np.pi * f * t) + 0.02 * rng.standard_normal(n)
    tip = np.c_[np.sin(ph) * np.cos(th), np.cos(ph) * np.cos(th), np.sin(th)]
    valid = np.ones(n, bool)
    valid[16_380:16_395] = False  # a gap straddling the first block boundary
    valid[30_000:30_200] = False
    fit = kin.fit_stroke_plane(tip, FS, f, valid, n_ref=[0, 0, 1.0])
    p = np.where(valid[:, None], tip, 0.0)
    ch = np.column_stack(
        [valid, *(p[:, i] * p[:, j] for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))]
    )
    half = FS / f / 2
    pos = np.arange(n, dtype=float)
    s = interval_integral(ch, pos - half, pos + half)
    c = np.empty((n, 3, 3))
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        c[:, i, j] = c[:, j, i] = s[:, k + 1] / np.maximum(s[:, 0], 1e-12)
    ref = np.linalg.eigh(c)[1][:, :, 0]
    np.testing.assert_allclose(fit.coverage, s[:, 0] / (2 * half), atol=1e-12)
    good = np.isfinite(fit.normal[:, 0])
    assert good.sum() > 0.98 * n
    assert not good[fit.coverage < 0.75].any() and not good[16_387]  # 15 of 40 frames missing
    np.testing.assert_allclose(np.abs(np.sum(fit.normal[good] * ref[good], axis=1)), 1, atol=1e-9)
