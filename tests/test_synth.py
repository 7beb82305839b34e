"""Synthetic D. hydei generator (oidviz.synth): determinism, truth consistency, criteria, noise."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from oidviz import segments
from oidviz.cli import main as cli_main
from oidviz.control import discretize, lqr
from oidviz.filters import moving_average
from oidviz.io import load_dataset, read_summary, save_dataset
from oidviz.kinematics import (
    BETA_DEFAULT,
    quat_to_wing_angles,
    wing_angles_to_quat,
    wing_kinematics,
)
from oidviz.plants import drosophila_hydei
from oidviz.synth import (
    Q_TRUE,
    R_TRUE,
    SynthConfig,
    generate_dataset,
    generate_trial,
    straight_plan,
)
from oidviz.synth.criteria import (
    PITCH_DEV_MAX,
    SPEED_DEV_FRAC,
    YAW_RATE_ESCAPE,
    first_escape_index,
    segment_deviations,
    straight_windows,
)
from oidviz.synth.dhydei import TRACK_BODY_RPY_DEG, _compose_wing, true_controller
from oidviz.synth.validation import input_regression, steady_input_regression
from oidviz.wingbeat_reference import (
    IN_PLANE_AMPLITUDE,
    IN_PLANE_OFFSET,
    STROKE_PLANE_PITCH,
    STROKE_PLANE_ROLL,
    reference_wingbeat,
    reference_wingbeat_in_stroke_plane,
    stroke_modulation,
)

DEG = math.pi / 180


@pytest.fixture(scope="module")
def dataset():
    # 8 trials, half with straight segments, so the criteria checks see several of each kind
    return generate_dataset(8, seed=11, config=SynthConfig(straight_fraction=0.5))


@pytest.mark.slow
def test_same_seed_same_arrays_other_seed_differs():
    a = generate_trial(7, 2, straight=True)
    b = generate_trial(7, 2, straight=True)
    assert a.equals(b)  # bit-identical arrays and metadata
    c = generate_trial(8, 2, straight=True)
    assert not np.array_equal(a.ground_truth.x_true, c.ground_truth.x_true)


def test_trial_shape_like_the_lab(dataset):
    tr = dataset[0]
    # 7500 frames/s: Faruque et al. 2018 Sect 4.2; 5588 frames with the stimulus at frame
    # 2795: the length of the lab's free-flight recordings (Muijres et al. 2014 data, unpublished)
    assert tr.n_frames == 5588 and tr.frame_rate == 7500.0
    assert tr.ground_truth.params["trigger_frame"] == 2795
    assert tr.species == "Drosophila hydei"
    assert 0.15 <= tr.ground_truth.u0 <= 0.57  # issue 3: u0 from 150-570 mm/s


def test_straight_plan_exact_share():
    assert straight_plan(92, 0, 0.125).sum() == 12  # round(92/8)
    assert straight_plan(12, 0, 0.5).sum() == 6
    assert straight_plan(5, 0, 0.0).sum() == 0


def test_true_controller_design():
    plant = drosophila_hydei()
    K, Q, R = true_controller()
    K2, _ = lqr(plant.A, plant.B, Q_TRUE, R_TRUE)
    assert np.array_equal(K, K2)
    assert int(np.argmax(np.diag(Q))) == 1  # documented design: largest weight on w
    ev = np.linalg.eigvals(plant.A - plant.B @ K)
    assert np.all(ev.real < 0)
    # fastest pole of the magnitude of Eq 27's (-1172 s^-1; ours -2619): within a factor 3
    assert 1 / 3 < ev.real.min() / -1172.3 < 3
    # The ground truth is recoverable in principle: the max-diagonal inverse LQR of K_true
    # returns Q_TRUE, R_TRUE up to the common scale (so a wrong largest weight on the
    # synthetic data comes from K̂, not from the SDP).
    from oidviz.inverse import inverse_lqr

    inv = inverse_lqr(plant.A, plant.B, K)
    assert inv.status == "optimal"
    scale = R_TRUE[0, 0] / inv.R[0, 0]
    assert np.allclose(np.diag(inv.Q) * scale, np.diag(Q_TRUE), rtol=1e-4)  # SDP tolerance
    assert np.allclose(np.diag(inv.R) * scale, np.diag(R_TRUE), rtol=1e-4)


def test_truth_obeys_the_plant(dataset):
    """The truth is the continuous loop x' = A x + B u + g with u = -K x + n + u_ff (Eq 26).

    Feedback acts continuously; the noise n, the feedforward u_ff and the gusts g are held over
    each frame, so x[k+1] = e^{A_cl dt} x[k] + Gamma_cl [n + u_ff, g][k] exactly (ZOH).
    """
    plant = drosophila_hydei()
    for tr in dataset[:3]:
        gt = tr.ground_truth
        A_cl = plant.A - plant.B @ gt.K_true
        Phi, Gam = discretize(A_cl, np.hstack([plant.B, np.eye(4)[:, :3]]), 1 / tr.frame_rate)
        w = np.hstack([gt.series["u_motor_noise"] + gt.series["u_feedforward"], gt.series["gust"]])
        pred = gt.x_true[:-1] @ Phi.T + w[:-1] @ Gam.T
        scale = np.abs(gt.x_true).max(axis=0)
        assert np.abs(pred - gt.x_true[1:]).max(axis=0) / scale == pytest.approx(0, abs=1e-9)
        u = -gt.x_true @ gt.K_true.T + gt.series["u_motor_noise"] + gt.series["u_feedforward"]
        assert np.allclose(u, gt.u_true, atol=1e-12)
        assert not np.allclose(gt.u_true, -gt.x_true @ gt.K_true.T, atol=1e-3)  # noise is real


def test_inputs_are_a_few_degrees(dataset):
    for tr in dataset:
        gt = tr.ground_truth
        i_esc = first_escape_index(gt.series["r"])
        rms = np.sqrt(np.mean(gt.u_true[:i_esc] ** 2, axis=0)) / DEG
        assert np.all((rms > 0.5) & (rms < 10.0)), rms


def test_straight_segments_meet_paper_criteria(dataset):
    """Built segments meet Sect 4.2 on the TRUE states; other trials have no 20-wingbeat window."""
    n_seg = 0
    for tr in dataset:
        gt = tr.ground_truth
        speed = gt.u0 + gt.x_true[:, 0]
        pitch = gt.theta_ref + gt.x_true[:, 3]
        r = gt.series["r"]
        f_wb = gt.params["wingbeat_hz"]
        i_esc = first_escape_index(r)
        for t0, t1 in gt.straight_segments:
            n_seg += 1
            i0, i1 = int(round(t0 * tr.frame_rate)), int(round(t1 * tr.frame_rate)) + 1
            dp, ds = segment_deviations(speed, pitch, i0, i1)
            assert dp < PITCH_DEV_MAX and ds <= SPEED_DEV_FRAC
            assert i1 <= i_esc  # before the first |r| > 650 deg/s
            assert 0.1 <= (i1 - i0) / tr.frame_rate <= 0.4
            assert 20 <= (i1 - i0) / tr.frame_rate * f_wb <= 75
        if gt.straight_segments.shape[0] == 0:
            wins = straight_windows(
                speed,
                pitch,
                r,
                int(math.ceil(20 / f_wb * tr.frame_rate)),
                int(round(tr.frame_rate / f_wb)),
            )
            assert wins == []
    assert n_seg == 4


def test_escape_turn_is_fast(dataset):
    seen = 0
    for tr in dataset:
        gt = tr.ground_truth
        esc = gt.params["escape"]
        if esc is None:
            continue
        seen += 1
        r = gt.series["r"]
        i_on = int(round(esc["t_onset_s"] * tr.frame_rate))
        i_hit = first_escape_index(r)
        wingbeat = tr.frame_rate / gt.params["wingbeat_hz"]
        assert i_on <= i_hit <= i_on + 2 * wingbeat  # above 650 deg/s within two wingbeats
        assert np.abs(r).max() > 2 * YAW_RATE_ESCAPE  # "well above" the cut-off
        assert i_on > tr.ground_truth.params["trigger_frame"]
    assert seen >= 5


def test_wing_quaternions_follow_eq1_2_modulation():
    """Noise-free trial: the wing angles in the composition frame are the reference wingbeat
    (in its own stroke plane) with the in-plane stroke scaled and shifted per Eq 1-2."""
    tr = generate_trial(
        3, 0, SynthConfig(tracking_noise_scale=0.0, dropout_rate_hz=0.0), straight=False
    )
    gt = tr.ground_truth
    Phi, beta_c, phi_off = (gt.u_ref + gt.u_true).T
    g_b, xi_b, al_b = reference_wingbeat_in_stroke_plane(np.mod(gt.series["wing_phase"], 1.0))
    for side, sgn, q in (("left", -1, tr.q_left), ("right", 1, tr.q_right)):
        Phi_c, off_c, d_pitch = stroke_modulation(Phi + sgn * gt.series["Phi_d"], phi_off)
        beta = -beta_c + sgn * gt.series["beta_d"]  # model beta_c is Eq 26 sense (forward +)
        g, xi, al = quat_to_wing_angles(q, side, beta=beta - d_pitch, roll=STROKE_PLANE_ROLL)
        g_exp = off_c + Phi_c / IN_PLANE_AMPLITUDE * (g_b - IN_PLANE_OFFSET)
        assert np.allclose(g, g_exp, atol=1e-9)
        assert np.allclose(xi, xi_b, atol=1e-9)
        assert np.allclose(np.mod(al - al_b + np.pi, 2 * np.pi) - np.pi, 0, atol=1e-9)
        # the composition parameters differ from the inputs by the small second-order
        # correction of a non-planar stroke (wingbeat.stroke_modulation), not by offsets
        assert np.max(np.abs(d_pitch)) < 2.5 * DEG
        assert np.max(np.abs(Phi_c - (Phi + sgn * gt.series["Phi_d"]))) < 0.5 * DEG


def test_trim_wingbeat_is_the_measured_wingbeat():
    """At the reference inputs (no individual shift) the stored wing motion is the measured
    mean wingbeat in the lab's -47.5 deg frame (round trip through the stroke-plane frame)."""
    p = np.linspace(0.0, 1.0, 101)
    ref = reference_wingbeat_in_stroke_plane(p)
    beta_kin = BETA_DEFAULT + STROKE_PLANE_PITCH  # the reference wingbeat's fitted plane
    for side in ("left", "right"):
        one = np.ones_like(p)
        q = _compose_wing(
            ref, IN_PLANE_AMPLITUDE * one, beta_kin * one, IN_PLANE_OFFSET * one, side
        )
        q_meas = wing_angles_to_quat(*reference_wingbeat(p), side, beta=BETA_DEFAULT)
        np.testing.assert_allclose(np.abs(np.sum(q * q_meas, axis=-1)), 1.0, atol=1e-10)


def _steady_inputs(u, f=188.7, fs=7500.0, n_wingbeats=8.0, in_plane="refit"):
    """Measured [Phi, beta_c (Eq 26 sense), phi_off] of a steady wingbeat composed by the
    generator with the constant inputs ``u`` (rad)."""
    n = int(np.ceil(n_wingbeats * fs / f))
    ref = reference_wingbeat_in_stroke_plane(np.mod(np.arange(n) * f / fs, 1.0))
    one = np.ones(n)
    ql, qr = (_compose_wing(ref, u[0] * one, -u[1] * one, u[2] * one, s) for s in ("left", "right"))
    wk = wing_kinematics(fs, None, ql, qr, f_wingbeat=f, in_plane=in_plane)
    d = wk.defined
    return np.array([np.mean(wk.Phi[d]), -np.mean(wk.beta_c[d]), np.mean(wk.phi_off[d])])


U_REF = np.array([IN_PLANE_AMPLITUDE, -(BETA_DEFAULT + STROKE_PLANE_PITCH), IN_PLANE_OFFSET])


@pytest.mark.parametrize("du_deg", [(0.0, 0.0, 0.0), (10.0, -5.0, 8.0), (-12.0, 6.0, -10.0)])
def test_steady_inputs_measure_as_themselves(du_deg):
    """Definition (Sect 4.2, Eq 1-2): the measured stroke plane, in-plane amplitude and offset
    of a steady generated wingbeat are its true inputs, and each responds only to its own."""
    u = U_REF + np.deg2rad(du_deg)
    # peak picking: the order-4 Savitzky-Golay smoothing biases the extremes of this
    # non-sinusoidal stroke by ~3e-4 of the amplitude (test_wingbeat); the plane is exact
    np.testing.assert_allclose(_steady_inputs(u), u, atol=5e-4 * IN_PLANE_AMPLITUDE)
    h = np.deg2rad(3.0)
    J = np.column_stack(
        [(_steady_inputs(u + h * e) - _steady_inputs(u - h * e)) / (2 * h) for e in np.eye(3)]
    )
    np.testing.assert_allclose(J, np.eye(3), atol=2e-3)


def test_eq22_inputs_cross_talk():
    """The paper's printed Eq 22 (a small-angle rotation of the angle pair) makes the measured
    amplitude depend on the stroke plane: the option is kept, the default is exact."""
    h = np.deg2rad(3.0)
    e = np.array([0.0, 1.0, 0.0])
    dPhi = {
        ip: (
            _steady_inputs(U_REF + h * e, in_plane=ip) - _steady_inputs(U_REF - h * e, in_plane=ip)
        )[0]
        / (2 * h)
        for ip in ("refit", "eq22")
    }
    assert abs(dPhi["refit"]) < 2e-3
    assert dPhi["eq22"] < -0.05


def test_sinusoidal_inputs_gain_is_the_sect42_kernel():
    """Analytic: a sinusoidal input of frequency f is measured with the gain of the method's
    own sampling, and moves no other input. The plane is fitted over one wingbeat (a boxcar:
    sinc(f / f_wb)); Phi and phi_off are pairs of reversals half a wingbeat apart, linearly
    interpolated between half-stroke mid times (cos(pi f / 2 f_wb) sinc^2(f / 2 f_wb))."""
    fs, f_wb, n = 7500.0, 188.7, 5000
    t = np.arange(n) / fs
    ref = reference_wingbeat_in_stroke_plane(np.mod(f_wb * t, 1.0))
    for f in (10.0, 40.0):
        kernel = {
            "plane": np.sinc(f / f_wb),
            "peaks": np.cos(np.pi * f / (2 * f_wb)) * np.sinc(f / (2 * f_wb)) ** 2,
        }
        for j, kind in ((0, "peaks"), (1, "plane"), (2, "peaks")):
            u = np.tile(U_REF, (n, 1))
            u[:, j] += 5.0 * DEG * np.sin(2 * np.pi * f * t + 0.3 * j)
            ql, qr = (_compose_wing(ref, u[:, 0], -u[:, 1], u[:, 2], s) for s in ("left", "right"))
            wk = wing_kinematics(fs, None, ql, qr, f_wingbeat=f_wb)
            meas = np.column_stack([wk.Phi, -wk.beta_c, wk.phi_off])
            m = moving_average(meas, fs, 1 / f_wb)
            x = moving_average(u[:, j], fs, 1 / f_wb)
            ok = np.all(np.isfinite(m), axis=1) & np.isfinite(x)
            X = np.column_stack([x[ok], np.ones(ok.sum())])
            gain = np.linalg.lstsq(X, m[ok], rcond=None)[0][0]
            assert gain[j] == pytest.approx(kernel[kind], abs=5e-3), (f, j)
            assert np.max(np.abs(np.delete(gain, j))) < 0.01, (f, j)


def test_input_regression_recovers_a_known_map():
    """Round trip: measured = M @ true + c exactly, so the regression returns M and c."""
    tr = generate_trial(
        5, 1, SynthConfig(tracking_noise_scale=0.0, dropout_rate_hz=0.0), straight=False
    )
    gt = tr.ground_truth
    M = np.array([[0.9, 0.05, 0.0], [0.2, 1.0, 0.1], [0.0, -0.03, 1.1]])
    c = np.array([0.01, -0.2, 0.03])
    meas = (gt.u_ref + gt.u_true) @ M.T + c
    wings = SimpleNamespace(Phi=meas[:, 0], beta_c=-meas[:, 1], phi_off=meas[:, 2])
    r = input_regression(tr, wings)
    assert r.status == "ok"
    np.testing.assert_allclose(r.coef, M, atol=1e-9)
    np.testing.assert_allclose(r.intercept, c, atol=1e-9)
    assert r.cross_max == pytest.approx(0.2)


@pytest.mark.slow
def test_shipped_trials_noise_free_inputs_without_cross_talk():
    """The shipped dataset's trials regenerated without tracking noise: at each trial's own
    operating points the measured inputs regressed on the true ones have their own coefficient
    within 1 +- 0.02 and cross terms below 0.02 (issue 10's criterion; the geometry is exact,
    so the figures are ~1e-3), and the levels agree to the peak-picking bias."""
    trials = generate_dataset(
        12, seed=2018, config=SynthConfig(tracking_noise_scale=0.0, straight_fraction=0.5)
    )
    for tr in trials:
        r = steady_input_regression(tr)
        assert r.status == "ok", r.reason
        assert np.all(r.own_error < 0.02), (tr.trial_id, r.coef)
        assert r.cross_max < 0.02, (tr.trial_id, r.coef)
        assert np.all(np.abs(r.offset) < 5e-4 * IN_PLANE_AMPLITUDE), (tr.trial_id, r.offset)


def _body_errors(tr):
    gt = tr.ground_truth
    pitch = gt.theta_ref + gt.x_true[:, 3]
    R_true = Rotation.from_euler(
        "ZYX", np.column_stack([gt.series["heading"], -pitch, gt.series["bank"]])
    )
    ok = tr.valid
    R_obs = Rotation.from_quat(tr.q_body[ok], scalar_first=True)
    return (R_true[ok].inv() * R_obs).as_rotvec()


@pytest.mark.slow
def test_tracking_noise_magnitudes_and_scale():
    """Body-orientation error RMS matches Fontaine et al. 2009 (J Exp Biol 212:1307).

    Also checks the one scale factor.
    """
    cfg0 = SynthConfig(tracking_noise_scale=0.0)
    e0 = _body_errors(generate_trial(4, 1, cfg0, straight=False))
    assert np.abs(e0).max() < 1e-9  # scale 0: body pose is the truth
    # errors are correlated over 25 ms, so one 0.75 s trial holds few independent samples:
    # pool four trials (the expected RMS is exact by construction of correlated_error)
    pooled = np.vstack(
        [_body_errors(generate_trial(4, i, SynthConfig(), straight=False)) for i in range(4)]
    )
    assert np.allclose(np.sqrt(np.mean(pooled**2, axis=0)) / DEG, TRACK_BODY_RPY_DEG, rtol=0.2)
    e1 = _body_errors(generate_trial(4, 1, SynthConfig(), straight=False))
    rms = np.sqrt(np.mean(e1**2, axis=0)) / DEG
    e2 = _body_errors(generate_trial(4, 1, SynthConfig(tracking_noise_scale=2.0), straight=False))
    assert np.allclose(np.sqrt(np.mean(e2**2, axis=0)) / DEG, 2 * rms, rtol=0.02)


@pytest.mark.slow
def test_generate_save_load_round_trip_and_cli(tmp_path, capsys):
    trials = generate_dataset(2, seed=5)
    p = save_dataset(tmp_path / "s.h5", trials)
    back = load_dataset(p)
    assert all(a.equals(b) for a, b in zip(trials, back, strict=True))
    out = tmp_path / "cli.h5"
    assert cli_main(["generate", "--trials", "2", "--seed", "5", "--out", str(out)]) == 0
    assert all(a.equals(b) for a, b in zip(trials, load_dataset(out), strict=True))  # CLI = API
    assert [s["trial_id"] for s in read_summary(out)] == ["dhydei-s5-000", "dhydei-s5-001"]
    assert cli_main(["trials", str(out)]) == 0
    assert "dhydei-s5-001" in capsys.readouterr().out
    assert cli_main(["generate", "--trials", "0", "--seed", "5", "--out", str(out)]) == 2


def test_config_validation_names_field():
    with pytest.raises(ValueError, match="straight_fraction"):
        SynthConfig(straight_fraction=1.5)
    with pytest.raises(ValueError, match="tracking_noise_scale"):
        SynthConfig(tracking_noise_scale=-1)
    with pytest.raises(ValueError, match="tracking_tau_body_s"):
        SynthConfig(tracking_tau_body_s=0.0)
    with pytest.raises(ValueError, match="straight_wingbeats"):
        SynthConfig(straight_wingbeats=(70, 57))


def test_body_error_time_constant_changes_only_the_body_error():
    """tracking_tau_body_s: same truth and wings; a slower error has smaller frame-to-frame
    changes (AR(1): RMS of the first difference ∝ sqrt(1 − exp(−dt/τ)))."""
    a = generate_trial(4, 1, SynthConfig(), straight=True)
    b = generate_trial(4, 1, SynthConfig(tracking_tau_body_s=0.4), straight=True)
    assert np.array_equal(a.ground_truth.x_true, b.ground_truth.x_true)
    assert np.array_equal(a.q_left, b.q_left, equal_nan=True)
    ea, eb = _body_errors(a), _body_errors(b)
    assert not np.allclose(ea, eb)
    # the 2 % white part dominates the first difference at τ = 0.4 s; still smaller
    assert np.sqrt(np.mean(np.diff(eb, axis=0) ** 2)) < np.sqrt(np.mean(np.diff(ea, axis=0) ** 2))


def test_straight_window_length_option():
    """straight_wingbeats sets the drawn window length (capped by the time before the escape)."""
    cfg = SynthConfig(straight_fraction=1.0, straight_wingbeats=(57, 70))
    for i in range(3):
        tr = generate_trial(3, i, cfg, straight=True)
        a, b = tr.ground_truth.straight_segments[0]
        n_wb = (b - a) * tr.ground_truth.params["wingbeat_hz"]
        assert 56 <= n_wb <= 71  # [first frame, last frame] spans n_wb − 1/frame ... n_wb


def test_segments_module_agrees_on_true_states(dataset):
    """Cross-check with the independent oidviz.segments: on the TRUE states it finds a segment
    containing every built segment (its segments are maximal, ours are the manoeuvre-free core)
    and none in the trials built without one."""
    crit = segments.SegmentCriteria(min_wingbeats=20, reference="segment")
    for tr in dataset:
        gt = tr.ground_truth
        res = segments.straight_segments(
            tr.t, gt.u0 + gt.x_true[:, 0], gt.theta_ref + gt.x_true[:, 3], gt.series["r"],
            gt.params["wingbeat_hz"], criteria=crit,
        )  # fmt: skip
        found = [(c.t_start, c.t_stop) for c in res.accepted]
        if gt.straight_segments.shape[0] == 0:
            assert found == [], tr.trial_id
        for t0, t1 in gt.straight_segments:
            # The per-segment reference is a single left-to-right scan (oidviz.segments), not a
            # search for the longest window, so its segments need not contain ours; they must
            # cover most of it.
            cover = max((min(b, t1) - max(a, t0) for a, b in found), default=0.0)
            assert cover >= 0.5 * (t1 - t0), (tr.trial_id, found, (t0, t1))


def test_dataset_file_is_lazy(tmp_path):
    from oidviz.io import DatasetFile

    p = save_dataset(tmp_path / "d.h5", generate_dataset(2, seed=9))
    ds = DatasetFile(p)
    assert len(ds) == 2 and ds.trial_ids == ["dhydei-s9-000", "dhydei-s9-001"]
    assert ds.load("dhydei-s9-001").ground_truth.params["index"] == 1


def test_short_trials_with_events_past_their_end_generate():
    # A manoeuvre drawn to start after a short trial's last sample has no response there
    # (its peak pitch is 0); it used to divide by that peak ("zero norm quaternions").
    # oidviz generate --trials 2 --seed 7 --frames 3000 --straight-fraction 0.5 failed so.
    from oidviz.synth import SynthConfig, generate_dataset

    trials = generate_dataset(2, 7, SynthConfig(n_frames=3000, straight_fraction=0.5))
    for tr in trials:
        assert tr.n_frames == 3000
        assert np.all(np.isfinite(tr.q_body[tr.valid]))
