"""Tests of the quasi-steady aerodynamics and the open-loop model built from it (oidviz.aero).

Reference values: analytic blade-element answers (Eq 23 closed form), symmetry, and the paper's
Eq 26 for signs and eigen-structure (via oidviz.plants.drosophila_hydei).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oidviz import aero, kinematics
from oidviz import wingbeat_reference as wb
from oidviz.plants import LinearPlant, drosophila_hydei, from_quasi_steady, load_plant, save_plant

MORPH = aero.Morphology()
RHO = 1.204


@pytest.fixture(scope="module")
def built():
    return aero.build_qs_plant(aero.QSModel(), 0.368)


# --- geometry ------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-1.5, 1.5),
    st.floats(-0.6, 0.6),
    st.floats(-3.0, 3.0),
    st.floats(-1.2, 1.2),
    st.sampled_from(["left", "right"]),
)
def test_wing_vectors_match_kinematics_quaternions(phi, theta, alpha, beta, side):
    # round trip against the project's owner of the convention (kinematics.wing_angles_to_quat)
    s, _, _, c, n = aero.wing_vectors([phi], [theta], [alpha], beta, 1 if side == "left" else -1)
    q = kinematics.wing_angles_to_quat([phi], [theta], [alpha], side, beta=beta)
    span, chord, normal = kinematics.wing_axes_body(q, side)
    np.testing.assert_allclose(s, span, atol=1e-12)
    np.testing.assert_allclose(c, chord, atol=1e-12)
    np.testing.assert_allclose(n, normal, atol=1e-12)


def test_strips_reproduce_area_and_second_moment():
    # analytic: strips sum to S and preserve S R^2 r2^2 exactly (second-moment radii)
    for n in (1, 7, 20, 50):
        s = aero.wing_strips(MORPH, n)
        assert s.area.sum() == pytest.approx(MORPH.wing_area, rel=1e-12)
        r2 = np.sqrt((s.area * s.r**2).sum() / MORPH.wing_area) / MORPH.wing_length
        assert r2 == pytest.approx(MORPH.r2_hat, rel=1e-12)
    # D. hydei wing from the Dickinson lab's body-model analysis code (unpublished):
    # R = 2.99 mm, aspect ratio 3.158, so mean chord ~0.947 mm and area ~2.83 mm^2
    assert MORPH.mean_chord == pytest.approx(0.947e-3, rel=1e-3)
    assert MORPH.wing_area == pytest.approx(2.83e-6, rel=2e-3)


# --- analytic force checks -------------------------------------------------------------------


@pytest.mark.parametrize("alpha_deg", [10.0, 30.0, 45.0, 60.0, 80.0])
def test_translating_wing_constant_angle_of_attack(alpha_deg):
    # analytic (Eq 23 with uniform flow): L = 1/2 rho V^2 S C_L(alpha), D = 1/2 rho V^2 S C_D(alpha)
    a = np.deg2rad(alpha_deg)
    V = 0.8
    r = aero.blade_element_forces(
        ([0.0], [0.0], [a]),
        ([0.0], [0.0], [0.0]),
        np.array([V, 0, 0]),
        np.zeros(3),
        side=1,
        beta=0.0,
        morph=MORPH,
        rho=RHO,
        blend=0.0,
    )
    q = 0.5 * RHO * V**2 * MORPH.wing_area
    # wing at phi = 0 moves along +x_b with the leading edge tilted up: lift +z, drag -x
    np.testing.assert_allclose(
        r.force[0], [-q * aero.DLS1999.C_D(a), 0, q * aero.DLS1999.C_L(a)], rtol=1e-12, atol=1e-18
    )
    np.testing.assert_allclose(r.alpha_p, a, atol=1e-12)


@pytest.mark.parametrize("alpha_deg", [20.0, 45.0, 70.0])
def test_revolving_wing_matches_eq23_closed_form(alpha_deg):
    # Eq 23: L = 1/2 rho (dphi R)^2 S r2^2 C_L at mid-stroke of a revolving wing (body at rest)
    a = np.deg2rad(alpha_deg)
    dphi = 900.0
    r = aero.blade_element_forces(
        ([0.0], [0.0], [a]),
        ([dphi], [0.0], [0.0]),
        np.zeros(3),
        np.zeros(3),
        side=1,
        beta=0.0,
        morph=MORPH,
        rho=RHO,
    )
    q = 0.5 * RHO * (dphi * MORPH.wing_length) ** 2 * MORPH.wing_area * MORPH.r2_hat**2
    np.testing.assert_allclose(r.force[0, 2], q * aero.DLS1999.C_L(a), rtol=1e-12)
    np.testing.assert_allclose(r.force[0, 0], -q * aero.DLS1999.C_D(a), rtol=1e-12)


def test_dls1999_coefficients_published_values():
    # Published fits of Dickinson, Lehmann & Sane 1999 (Science 284:1954; Faruque et al. 2018
    # Eq 23 uses them), alpha in degrees, typed here as independent literals (not read from
    # aero.DLS1999): C_L = 0.225 + 1.58 sin(2.13 alpha - 7.20), C_D = 1.92 - 1.55 cos(2.04 alpha
    # - 9.82). Evaluated at several angles over the measured range 0-90 deg.
    alpha_deg = np.array([0.0, 5.0, 10.0, 20.0, 30.0, 45.0, 45.6, 60.0, 75.0, 90.0])

    def sind(x):
        return np.sin(np.deg2rad(x))

    def cosd(x):
        return np.cos(np.deg2rad(x))

    C_L = 0.225 + 1.58 * sind(2.13 * alpha_deg - 7.20)
    C_D = 1.92 - 1.55 * cosd(2.04 * alpha_deg - 9.82)
    a = np.deg2rad(alpha_deg)
    np.testing.assert_allclose(aero.DLS1999.C_L(a), C_L, rtol=0, atol=1e-12)
    np.testing.assert_allclose(aero.DLS1999.C_D(a), C_D, rtol=0, atol=1e-12)
    # Landmarks of the published curves (analytic from the fits): C_L peaks at 1.805 where
    # 2.13 alpha - 7.2 = 90 (alpha = 45.6 deg); C_D(0) = 0.393; C_D(90 deg) = 3.461.
    assert float(aero.DLS1999.C_L(np.deg2rad(97.2 / 2.13))) == pytest.approx(1.805, abs=1e-12)
    assert float(aero.DLS1999.C_D(0.0)) == pytest.approx(0.393, abs=1e-3)
    assert float(aero.DLS1999.C_D(np.pi / 2)) == pytest.approx(3.461, abs=1e-3)


def test_rotational_force_adds_lift_when_angle_of_attack_increases():
    # analytic: F_rot = C_rot rho |dalpha| V sum(c^2 dr), perpendicular to the flow
    a, V, da = np.deg2rad(40.0), 0.8, 300.0
    args = dict(side=1, beta=0.0, morph=MORPH, rho=RHO)
    base = aero.blade_element_forces(
        ([0.0], [0.0], [a]), ([0.0], [0.0], [da]), np.array([V, 0, 0]), np.zeros(3), **args
    )
    rot = aero.blade_element_forces(
        ([0.0], [0.0], [a]),
        ([0.0], [0.0], [da]),
        np.array([V, 0, 0]),
        np.zeros(3),
        rotational=True,
        **args,
    )
    s = aero.wing_strips(MORPH)
    expect = aero.DLS1999.C_rot * RHO * da * V * np.sum(s.chord**2 * s.width)
    np.testing.assert_allclose((rot.force - base.force)[0], [0, 0, expect], rtol=1e-12, atol=1e-20)


def test_mirror_symmetry_cancels_lateral_loads():
    p = np.arange(64) / 64
    ang = wb.reference_wingbeat(p)
    rat = wb.reference_wingbeat_rates(p, 188.7)
    v = np.array([0.3, 0.0, -0.2])
    om = np.array([0.0, -5.0, 0.0])
    L = aero.blade_element_forces(ang, rat, v, om, side=1, beta=-0.8, morph=MORPH)
    R = aero.blade_element_forces(ang, rat, v, om, side=-1, beta=-0.8, morph=MORPH)
    mirror = np.array([1.0, -1.0, 1.0])
    np.testing.assert_allclose(R.force, L.force * mirror, rtol=1e-12, atol=1e-18)
    # moment is a pseudo-vector: mirror flips x and z, keeps y
    np.testing.assert_allclose(R.moment, L.moment * -mirror, rtol=1e-12, atol=1e-24)


def _symmetric_model(Phi, A):
    zeros = (0.0,) * 4
    wingbeat = {
        "phi": {"a0": 0.0, "a": (Phi, 0.0, 0.0, 0.0), "b": zeros},
        "theta": {"a0": 0.0, "a": zeros, "b": zeros},
        "alpha": {"a0": np.pi / 2, "a": zeros, "b": (A, 0.0, 0.0, 0.0)},
    }
    return aero.QSModel(wingbeat=wingbeat, n_phases=120)


@settings(max_examples=15, deadline=None)
@given(st.floats(0.5, 1.3), st.floats(0.3, 1.0), st.floats(-1.2, 0.2))
def test_symmetric_zero_bias_stroke_has_zero_mean_hinge_moment(Phi, A, beta):
    # symmetry: phi = Phi cos(2 pi p), alpha = 90 deg + A sin(2 pi p), hovering: the two
    # half-strokes are fore-aft mirror images in the stroke plane -> zero mean pitch moment
    # about the line through both hinges, for any stroke-plane angle
    model = _symmetric_model(Phi, A)
    hinge_line = MORPH.hinge_position(1) * np.array([1.0, 0.0, 1.0])
    res = aero.stroke_averaged(
        model, 0.0, 0.0, 0.0, aero.WingbeatParams(Phi, beta, 0.0), about=hinge_line
    )
    scale = res.weight * MORPH.wing_length
    assert abs(res.M) < 1e-12 * scale
    assert res.vertical_over_weight != 0.0
    # a stroke bias breaks the symmetry (sanity: the test can fail)
    biased = aero.stroke_averaged(
        model, 0.0, 0.0, 0.0, aero.WingbeatParams(Phi, beta, 0.2), about=hinge_line
    )
    assert abs(biased.M) > 1e-3 * scale


# --- the "Must show" -------------------------------------------------------------------


@pytest.mark.parametrize("mass_mg", [1.8, 2.05, 2.3])
def test_weight_support_within_25_percent(mass_mg):
    # issue 5: mean vertical force within 25% of body weight at the reference kinematics
    model = aero.QSModel(morphology=aero.Morphology(mass=mass_mg * 1e-6))
    ratio = aero.weight_support_ratio(model, 0.368)
    assert 0.75 <= ratio <= 1.25, ratio


def test_trim_balances_forces_and_moment(built):
    tr = built.trim
    assert tr.status == "ok", tr.reason
    assert np.max(np.abs(tr.residual)) < 1e-9
    s = aero.stroke_averaged(aero.QSModel(), 0.368, params=tr.params)
    assert abs(s.X) < 1e-9 * s.weight and abs(s.Z + s.weight) < 1e-9 * s.weight
    assert set(tr.solved) == {"Phi", "beta", "phi_off"}


def test_linearisation_step_insensitive(built):
    # issue 5: every entry changes < 1% over a decade of step sizes
    lin = built.linearisation
    assert lin.steps.max() / lin.steps.min() == pytest.approx(10.0)
    assert lin.max_rel_change < 0.01, (lin.rel_change_A, lin.rel_change_B)


def test_eq3_structure_fixed_entries(built):
    # Eq 3: theta enters through gravity only; theta' = q
    A = built.A
    assert A[0, 3] == -9.81 and A[1, 3] == 0 and A[2, 3] == 0
    np.testing.assert_array_equal(A[3], [0, 0, 1, 0])
    np.testing.assert_array_equal(built.B[3], [0, 0, 0])


# Why three signs differ at the default (full, moment-balanced) trim: measured by
# benchmarks/qs_sign_study.py (hinge height, beta_c / phi_off / w sign conventions, Phi as
# amplitude or peak-to-peak, mirrored wingbeat data, body pitch and u0). No sign convention
# explains them; the linearisation point does. The tests after this one pin those findings.
_KNOWN_SIGN_DIFFERENCES = {
    "Z_u": "speed-dependent, not a convention: our Z_u is +0.15 at hover and changes sign at "
    "u0 ~ 0.05 m/s (forward speed raises the dynamic pressure of the forward stroke more than "
    "the inflow through the forward-tilted stroke plane removes lift); -0.89 at u0 = 0.368 vs "
    "Eq 26's +0.119 (3% of |Z_w|). Only a w-up convention flips it, and that breaks Z_Phi "
    "and M_w",
    "X_phioff": "near zero at a moment-balanced trim (-0.004 vs +0.377): the trim puts the "
    "stroke at phi_off ~ 0, where the offset derivative of X is close to symmetric; it is "
    "+0.61 at the measured phi_off (trim_mode='forces')",
    "M_Phi": "set by the pitch moment left at the linearisation point: -1844 at M = 0 (centre "
    "of pressure shift only) vs Eq 26's +31066; positive once phi_off is about 4 deg or more "
    "ahead of the moment trim, +5212 at the measured offset (trim_mode='forces'). Eq 26's "
    "M_Phi/M_phioff = 0.53 rad implies a point ~17 deg ahead of moment trim; the measured "
    "wingbeat is 14.6 deg ahead",
}


@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=_KNOWN_SIGN_DIFFERENCES[n]))
        if n in _KNOWN_SIGN_DIFFERENCES
        else n
        for n in [*aero.EQ3_FREE_A, *aero.EQ3_FREE_B]
    ],
)
def test_free_entry_sign_matches_eq26(built, name):
    # Eq 26 (paper): sign of each free parameter of the Eq 3 structure
    eq26 = drosophila_hydei()
    if name in aero.EQ3_FREE_A:
        i, j = aero.EQ3_FREE_A[name]
        assert np.sign(built.A[i, j]) == np.sign(eq26.A[i, j])
    else:
        i, j = aero.EQ3_FREE_B[name]
        assert np.sign(built.B[i, j]) == np.sign(eq26.B[i, j])


def _free(res, name):
    if name in aero.EQ3_FREE_A:
        return res.A[aero.EQ3_FREE_A[name]]
    return res.B[aero.EQ3_FREE_B[name]]


@pytest.fixture(scope="module")
def built_forces():
    return aero.build_qs_plant(aero.QSModel(), 0.368, trim_mode="forces")


def test_phioff_and_Phi_signs_follow_the_linearisation_point(built, built_forces):
    # Eq 26 signs of X_phioff (+) and M_Phi (+) vs the pitch moment at the linearisation point
    # (benchmarks/qs_sign_study.py [2]). At the moment-balanced trim both are small residues
    # (X_phioff << X_beta ~ g, |M_Phi| << M_phioff), so their sign carries no information ...
    assert abs(_free(built, "X_phioff")) < 0.01 * abs(built.B[0, 1])
    assert abs(_free(built, "M_Phi")) < 0.15 * abs(_free(built, "M_phioff"))
    # ... at the measured stroke offset (nose-up moment left) both have Eq 26's sign
    eq26 = drosophila_hydei()
    assert built_forces.trim.residual[2] > 0  # nose-up moment left unbalanced
    for name in ("X_phioff", "M_Phi"):
        i, j = aero.EQ3_FREE_B[name]
        assert np.sign(_free(built_forces, name)) == np.sign(eq26.B[i, j]), name


def test_Zu_sign_depends_on_forward_speed():
    # Eq 26: Z_u = +0.119. Our Z_u has that sign near hover only and falls with u0
    # (benchmarks/qs_sign_study.py [1]); a speed effect, not a sign convention.
    zu = [
        aero.build_qs_plant(aero.QSModel(n_phases=100), u0, trim_mode="forces").A[1, 0]
        for u0 in (0.0, 0.1, 0.368)
    ]
    assert zu[0] > 0
    assert zu[0] > zu[1] > zu[2]
    assert zu[2] < 0


def test_hinge_above_centre_of_mass_gives_eq26_M_u_sign():
    # Eq 26: M_u = +6281 (nose-up with speed): the extra backward force of a speed increase
    # (X_u < 0) acts above the centre of mass. At fixed kinematics (measured phi_off, forces
    # trimmed) the sign follows the hinge height: dorsal (+0.1477 L, our z_b dorsal, i.e. the
    # lab's -0.1477 in its z-down body-model frame) matches, ventral does not.
    def M_u(z):
        model = aero.QSModel(morphology=aero.Morphology(hinge=(0.2021, 0.1055, z)), n_phases=100)
        return aero.build_qs_plant(model, 0.368, trim_mode="forces").A[2, 0]

    assert M_u(0.1477) > 0 > M_u(-0.1477)
    assert np.sign(M_u(0.1477)) == np.sign(drosophila_hydei().A[2, 0])


def _eigen_structure(ev):
    ev = np.asarray(ev)
    cplx = ev[np.abs(ev.imag) > 1e-9]
    real = ev[np.abs(ev.imag) <= 1e-9].real
    return len(cplx), bool(np.all(cplx.real > 0)), len(real), bool(np.all(real < 0))


def test_eigen_structure_like_eq26(built):
    # Eq 26: one unstable complex pair and two stable real modes
    assert _eigen_structure(np.linalg.eigvals(drosophila_hydei().A)) == (2, True, 2, True)
    assert _eigen_structure(built.eigenvalues) == (2, True, 2, True)


def test_forces_trim_mode_holds_measured_offset():
    res = aero.build_qs_plant(aero.QSModel(), 0.368, trim_mode="forces")
    assert res.status == "ok"
    assert res.trim.params.phi_off == pytest.approx(aero.reference_params(aero.QSModel()).phi_off)
    assert np.max(np.abs(res.trim.residual[:2])) < 1e-9
    assert _eigen_structure(res.eigenvalues) == (2, True, 2, True)
    with pytest.raises(ValueError, match="mode"):
        aero.trim(aero.QSModel(), 0.368, mode="bogus")


def test_beta_c_column_is_forward_tilt_positive(built):
    # Eq 26 sense: X_beta ~ +g (the weight-supporting force tilts forward with beta_c)
    assert built.B[0, 1] == pytest.approx(9.81, rel=0.1)


# --- plants / CLI -----------------------------------------------------------------------------


def test_from_quasi_steady_plant_records_parameters(tmp_path):
    p = from_quasi_steady(0.368)
    assert isinstance(p, LinearPlant)
    assert p.state_names == ("u", "w", "q", "theta")
    assert p.input_names == ("Phi", "beta_c", "phi_off")
    src = p.source
    for key in (
        "morphology",
        "coefficients",
        "rho",
        "f_hz",
        "body_pitch_deg",
        "beta0_deg",
        "n_strips",
        "n_phases",
        "trim",
        "linearisation",
        "u0",
        "weight_support_ratio",
    ):
        assert key in src, key
    assert src["morphology"]["mass"] == MORPH.mass
    assert "sources" in src["morphology"]
    for ext in (".json", ".toml"):
        back = load_plant(save_plant(p, tmp_path / f"qs{ext}"))
        np.testing.assert_allclose(back.A, p.A)
        np.testing.assert_allclose(back.B, p.B)
    with pytest.raises(ValueError, match="unknown parameter"):
        from_quasi_steady(0.368, mass=1.0)


def test_from_quasi_steady_passes_model_options():
    p = from_quasi_steady(0.3, rotational=True, n_phases=100)
    assert p.source["rotational"] is True and p.source["n_phases"] == 100
    assert p.source["u0"] == 0.3


def test_cli_json(capsys):
    from oidviz.cli import main

    assert main(["qs-model", "--u0", "0.368", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("A", "B", "eigenvalues", "weight_support_ratio", "u0", "parameters"):
        assert key in d
    assert np.array(d["A"]).shape == (4, 4) and np.array(d["B"]).shape == (4, 3)
    assert np.array(d["eigenvalues"]).shape == (4, 2)
    assert main(["qs-model", "--u0", "-1"]) == 2


def test_cli_text(capsys):
    from oidviz.cli import main

    assert main(["qs-model"]) == 0
    out = capsys.readouterr().out
    assert "Eq 26" in out and "eigenvalues" in out and "weight" in out


# --- in-stroke loads ------------------------------------------------------------------------------


def test_instroke_mean_equals_stroke_average():
    # round trip: per-frame loads averaged over whole wingbeats = stroke_averaged
    model = aero.QSModel(n_phases=200)
    f = model.f_hz
    t = np.arange(400) / (200 * f)  # exactly 2 wingbeats, 200 frames each
    ph = f * t
    ang = np.array(wb.reference_wingbeat(ph))
    rat = np.array(wb.reference_wingbeat_rates(ph, f))
    pitch = model.body_pitch
    vb, om = aero.longitudinal_body_state(0.368, 0.02, 3.0, pitch)
    out = aero.instroke_forces(t, (vb[0], om[0]), ang, wing_rates=rat, model=model)
    X, Z, M = aero.longitudinal_loads(out, pitch)
    avg = aero.stroke_averaged(model, 0.368, 0.02, 3.0)
    np.testing.assert_allclose([X.mean(), Z.mean(), M.mean()], [avg.X, avg.Z, avg.M], rtol=1e-10)
    # the in-stroke pitch moment oscillates at wingbeat frequency with an amplitude well above
    # its mean (the Fig 13 oscillation the linear model cannot carry)
    assert M.std() > abs(M.mean())
    # default rates by finite differences agree with the analytic ones to < 1%
    out2 = aero.instroke_forces(t, (vb[0], om[0]), ang, model=model)
    assert abs(out2.pitch_moment.mean() - M.mean()) < 0.01 * M.std()


def test_instroke_rejects_bad_shapes():
    t = np.linspace(0, 0.01, 10)
    with pytest.raises(ValueError, match="wing_angles"):
        aero.instroke_forces(t, (np.zeros(3), np.zeros(3)), np.zeros((3, 9)))
    with pytest.raises(ValueError, match="v_body"):
        aero.instroke_forces(t, (np.zeros((9, 3)), np.zeros(3)), np.zeros((3, 10)))
    with pytest.raises(ValueError, match="beta"):
        aero.instroke_forces(t, (np.zeros(3), np.zeros(3)), np.zeros((3, 10)), beta=np.zeros(4))


def test_bad_parameters_raise_named_errors():
    with pytest.raises(ValueError, match="Morphology.mass"):
        aero.Morphology(mass=-1)
    with pytest.raises(ValueError, match="r2_hat"):
        aero.Morphology(r2_hat=1.5)
    with pytest.raises(ValueError, match="QSModel.n_phases"):
        aero.QSModel(n_phases=2)
    with pytest.raises(ValueError, match="u0"):
        aero.trim(aero.QSModel(), -0.1)
    with pytest.raises(ValueError, match="wingbeat"):
        aero.QSModel(wingbeat={"phi": {}})


def test_dataset_ensemble_wingbeat_round_trip():
    # round trip: a wingbeat given as samples (a dataset's ensemble average) -> Fourier fit ->
    # the same stroke average as the built-in reference
    p = np.arange(160) / 160
    model = aero.QSModel(wingbeat=wb.fit_wingbeat(p, *wb.reference_wingbeat(p)))
    a = aero.stroke_averaged(model, 0.368)
    b = aero.stroke_averaged(aero.QSModel(), 0.368)
    np.testing.assert_allclose([a.X, a.Z, a.M], [b.X, b.Z, b.M], rtol=1e-9)
