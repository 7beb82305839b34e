"""Each convention of :mod:`oidviz.conventions` pinned to Faruque et al. 2018 (Biol Cybern 112:165).

One test per convention: the β_c sign (Eq 26's input column against a synthetic stroke-plane
tilt), the state and input order (Eq 26's printed A and B entries in the named positions), SI
units inside, and the straight-flight criteria of Sect 4.2. A last test checks that the modules
that name these things use the one definition.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from oidviz import conventions as cv
from oidviz import kinematics as kin
from oidviz.plants import G, drosophila_hydei
from oidviz.segments import SegmentCriteria

FS = 7500.0  # frame rate of the free-flight recordings (Sect 4.2), Hz
F_WB = 188.7  # a D. hydei wingbeat frequency, Hz


def _flapping_wings(beta_kin: np.ndarray, n: int, Phi_deg=64.0, off_deg=15.0):
    """Left/right wing quaternions of an Eq 1-2 stroke in a plane at kinematic angle(s) beta."""
    t = np.arange(n) / FS
    w = 2 * np.pi * F_WB * t
    phi = np.deg2rad(Phi_deg) * np.cos(w) + np.deg2rad(off_deg)
    th = np.zeros(n)
    al = np.deg2rad(90 + 45 * np.sin(w))
    return {s: kin.wing_angles_to_quat(phi, th, al, s, beta=beta_kin) for s in ("left", "right")}


def _tip_plane_normal(q: np.ndarray, side: str) -> np.ndarray:
    """Least-squares plane through the hinge of the wing-tip path, unit normal, dorsal (z > 0)."""
    tip = kin.wing_span_body(q, side)
    _, vec = np.linalg.eigh(tip.T @ tip)
    nrm = vec[:, 0]
    return nrm * np.sign(nrm[2])


def test_beta_c_sign_is_eq26s_forward_tilt():
    # Paper: Eq 26's β_c column is X_β = +10.01 ≈ +g and M_β = -14399 < 0, i.e. a positive β_c
    # tilts the wingbeat-mean force (≈ the weight, along the stroke-plane normal) forward, which
    # accelerates the body forward by ~g per rad and, acting at the hinges above the centre of
    # mass, pitches it nose-down.
    P = drosophila_hydei()
    j = cv.INPUT_NAMES.index("beta_c")
    assert P.B[cv.STATE_NAMES.index("u"), j] == pytest.approx(G, rel=0.03)
    assert P.B[cv.STATE_NAMES.index("q"), j] < 0
    # A synthetic wing motion whose stroke plane tilts forward by 4 deg half-way (the normal of
    # the tip path's plane turns towards the head, +x_b) must give β_c rising by +4 deg.
    n, d = 6000, np.deg2rad(4.0)
    tilt = np.where(np.arange(n) < n // 2, 0.0, d)
    beta_kin = kin.BETA_DEFAULT - tilt  # kinematic angle, nose-up +: a forward tilt lowers it
    wings = _flapping_wings(beta_kin, n)
    first, second = slice(500, n // 2 - 500), slice(n // 2 + 500, n - 500)
    n1, n2 = (_tip_plane_normal(wings["left"][s], "left") for s in (first, second))
    # physically forward, independently of any sign convention: the plane's normal turns by d
    # from the dorsal axis towards the head (+x_b), about the lateral axis
    forward_tilt = math.atan2(n2[0], n2[2]) - math.atan2(n1[0], n1[2])
    assert forward_tilt == pytest.approx(d, abs=1e-9)
    wk = kin.wing_kinematics(FS, None, wings["left"], wings["right"])
    beta_c = wk.inputs[:, j]
    step = np.nanmean(beta_c[second]) - np.nanmean(beta_c[first])
    assert step == pytest.approx(d, abs=np.deg2rad(0.01))
    # the kinematic stroke-plane angle itself moved the other way (nose-up positive)
    assert np.nanmean(wk.dbeta_c[second]) < np.nanmean(wk.dbeta_c[first])
    assert cv.beta_c_from_stroke_plane(cv.beta_c_from_stroke_plane(0.3)) == 0.3  # involution


def test_state_and_input_order_is_eq26s():
    # Sect 5.1.2: x = [u w q θ]^T, u = [Φ β_c φ_off]^T; Eq 26's printed entries in those places
    assert cv.STATE_NAMES == ("u", "w", "q", "theta")
    assert cv.INPUT_NAMES == ("Phi", "beta_c", "phi_off")
    P = drosophila_hydei()
    x = {n: i for i, n in enumerate(cv.STATE_NAMES)}
    u = {n: i for i, n in enumerate(cv.INPUT_NAMES)}
    assert P.state_names == cv.STATE_NAMES and P.input_names == cv.INPUT_NAMES
    A, B = P.A, P.B
    assert A[x["u"], x["theta"]] == -9.81  # u' = -g θ
    assert A[x["theta"], x["q"]] == 1.0  # θ' = q
    assert A[x["w"], x["w"]] == -4.14  # Z_w
    assert A[x["q"], x["u"]] == 6281.0 and A[x["q"], x["w"]] == 7161.0  # M_u, M_w
    assert A[x["q"], x["q"]] == -29.8  # M_q
    assert B[x["u"], u["beta_c"]] == 10.01
    assert B[x["w"], u["Phi"]] == -16.83
    assert B[x["q"], u["Phi"]] == 31066.0
    assert B[x["q"], u["beta_c"]] == -14399.0
    assert B[x["q"], u["phi_off"]] == 59088.0
    assert not B[x["theta"]].any()  # no input drives θ directly
    assert cv.STATE_LABELS == ("u", "w", "q", "θ") and cv.INPUT_LABELS == ("Φ", "β_c", "φ_off")


def test_units_are_si_inside():
    # Eq 26's u' = -9.81 θ holds with u in m/s and θ in rad (g = 9.81 m/s^2), so the model's
    # states are SI and its angles radians; the pipeline delivers exactly those units.
    assert cv.STATE_UNITS == ("m/s", "m/s", "rad/s", "rad")
    assert cv.INPUT_UNITS == ("rad", "rad", "rad")
    P = drosophila_hydei()
    assert P.state_units == cv.STATE_UNITS and P.input_units == cv.INPUT_UNITS
    assert -P.A[0, 3] == pytest.approx(G) and G == pytest.approx(9.81)
    # body: level flight at 0.37 m/s, pitched up 47.5 deg -> u = 0.37 (m/s), θ = 0.829 (rad)
    n = 1500
    t = np.arange(n) / FS
    pos = np.c_[0.37 * t, np.zeros(n), np.zeros(n)]
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("y", -np.deg2rad(47.5) * np.ones((n, 1))).as_quat(scalar_first=True)
    body = kin.body_kinematics(pos, q, FS)
    np.testing.assert_allclose(body.states[:, 0], 0.37, atol=1e-9)
    np.testing.assert_allclose(body.states[:, 3], 0.8290313946973066, atol=1e-12)
    # wings: a 64 deg stroke amplitude comes out as 1.117 rad
    wk = kin.wing_kinematics(FS, None, *_flapping_wings(kin.BETA_DEFAULT, 4000).values())
    np.testing.assert_allclose(wk.Phi[wk.defined], 1.1170107212763709, atol=2e-4)
    # criteria: held in rad and rad/s
    c = SegmentCriteria()
    assert c.pitch_tol == pytest.approx(0.20943951023931953)
    assert c.yaw_rate_max == pytest.approx(11.344640137963141)


def test_criteria_defaults_are_sect42s():
    # Sect 4.2: "deviations in pitch angle were required to be less than 12° and deviations
    # from mean forward flight speed to not exceed 10% of the mean flight speed u0 ... The trial
    # was terminated when an escape maneuver involving a yaw rate greater than 650°/s was
    # detected." The paper states no minimum length: 20 wingbeats is this project's default.
    assert (cv.PITCH_TOL_DEG, cv.SPEED_TOL_FRAC, cv.YAW_RATE_MAX_DEG_S) == (12.0, 0.10, 650.0)
    assert cv.MIN_WINGBEATS == 20.0
    c = SegmentCriteria()
    assert math.degrees(c.pitch_tol) == pytest.approx(12.0)
    assert c.speed_tol_frac == 0.10
    assert math.degrees(c.yaw_rate_max) == pytest.approx(650.0)
    assert c.min_wingbeats == cv.MIN_WINGBEATS
    assert SegmentCriteria.from_degrees() == c


def test_one_definition_everywhere():
    # the modules that name states, inputs, routes and filter kinds use these very objects
    from oidviz import insect, plants, population, summary
    from oidviz.synth import criteria, validation

    assert insect.STATE_NAMES is cv.STATE_NAMES and insect.INPUT_NAMES is cv.INPUT_NAMES
    assert insect.ROUTES is cv.ROUTES
    assert summary.STATE_NAMES is cv.STATE_NAMES and summary.INPUT_NAMES is cv.INPUT_NAMES
    assert population.STATE_NAMES is cv.STATE_NAMES
    assert validation.INPUT_NAMES is cv.INPUT_NAMES
    assert plants.drosophila_hydei().state_names == cv.STATE_NAMES
    assert criteria.SPEED_DEV_FRAC == cv.SPEED_TOL_FRAC
    assert criteria.PITCH_DEV_MAX == pytest.approx(math.radians(cv.PITCH_TOL_DEG))
    assert insect.AnalysisSettings().route == cv.ROUTES[0]
    assert insect.AnalysisSettings().filter_kind == cv.FILTER_KINDS[0] == "matched"
    with pytest.raises(ValueError, match="filter_kind"):
        insect.AnalysisSettings(filter_kind="median")


def test_criteria_band_labels_follow_the_settings():
    # the rerun bands name the thresholds in force, not the paper's defaults
    from oidviz.app import rr_log

    lab = rr_log.criteria_labels(SegmentCriteria())
    assert (lab["u_hi"], lab["theta_lo"]) == ("u0 + 10 %", "θ̄ − 12°")
    assert lab["r_hi"] == "+650 deg/s cut-off"
    lab = rr_log.criteria_labels(SegmentCriteria.from_degrees(7.5, 0.125, 1234.5))
    assert (lab["u_hi"], lab["u_lo"]) == ("u0 + 12.5 %", "u0 − 12.5 %")
    assert (lab["theta_hi"], lab["r_lo"]) == ("θ̄ + 7.5°", "−1234.5 deg/s cut-off")
    assert rr_log.criteria_labels(SegmentCriteria(speed_tol_frac=0.005))["u_hi"] == "u0 + 0.5 %"


def test_tracking_noise_model_is_declared_once():
    # Fontaine et al. 2009 (J Exp Biol 212:1307): position 4.4 % of the body length, body
    # roll/pitch/yaw 6.5/3.2/3.4 deg, wing stroke/deviation/rotation 3.3/2.1/8.8 deg RMS; the
    # simulator and the noise budget both read oidviz.noise_model
    from oidviz import noise_model as nm
    from oidviz.noise_budget import TrackingNoise
    from oidviz.synth import dhydei, noise

    assert nm.TRACK_POS_RMS_BODY_LENGTHS == 0.044
    assert nm.TRACK_POS_RMS_M == pytest.approx(0.044 * 3.14e-3)
    assert nm.TRACK_BODY_RPY_DEG == (6.5, 3.2, 3.4) and nm.TRACK_WING_DEG == (3.3, 2.1, 8.8)
    tn = TrackingNoise()
    assert (tn.position_rms_m, tn.body_rpy_deg, tn.wing_deg) == (
        nm.TRACK_POS_RMS_M,
        nm.TRACK_BODY_RPY_DEG,
        nm.TRACK_WING_DEG,
    )
    assert (tn.tau_body_s, tn.tau_wing_s, tn.white_fraction) == (
        nm.TRACK_TAU_BODY_S,
        nm.TRACK_TAU_WING_S,
        nm.TRACK_WHITE_FRACTION,
    )
    assert dhydei.TRACK_WING_DEG is nm.TRACK_WING_DEG
    assert noise.correlated_error is nm.correlated_error
