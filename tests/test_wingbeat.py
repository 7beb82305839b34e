"""Tests of the reference wingbeat Fourier series (oidviz.wingbeat_reference)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from oidviz import wingbeat_reference as wb

CSV = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "steady-wingbeat.csv"
needs_csv = pytest.mark.skipif(not CSV.exists(), reason=f"reference data absent: {CSV}")


# --- analytic: pure sinusoids -------------------------------------------------------------


def test_fit_recovers_pure_sinusoid_exactly():
    # analytic: 0.3 + 1.2 cos(2 pi p) - 0.4 sin(6 pi p), sampled non-uniformly
    rng = np.random.default_rng(0)
    p = np.sort(rng.uniform(0, 1, 50))
    y = 0.3 + 1.2 * np.cos(2 * np.pi * p) - 0.4 * np.sin(2 * np.pi * 3 * p)
    a0, a, b = wb.fit_fourier(p, y, 4)
    np.testing.assert_allclose(a0, 0.3, atol=1e-12)
    np.testing.assert_allclose(a, [1.2, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(b, [0, 0, -0.4, 0], atol=1e-12)


def test_eval_and_derivatives_of_sinusoid():
    # analytic: y = 2 sin(2 pi 2 p); y' = 8 pi cos(4 pi p); y'' = -32 pi^2 sin(4 pi p)
    p = np.linspace(-1.3, 2.7, 101)
    a, b = np.zeros(3), np.array([0.0, 2.0, 0.0])
    np.testing.assert_allclose(wb.fourier_eval(p, 0.5, a, b), 0.5 + 2 * np.sin(4 * np.pi * p))
    np.testing.assert_allclose(
        wb.fourier_derivative(p, 0.5, a, b), 8 * np.pi * np.cos(4 * np.pi * p), atol=1e-10
    )
    np.testing.assert_allclose(
        wb.fourier_derivative(p, 0.5, a, b, order=2),
        -32 * np.pi**2 * np.sin(4 * np.pi * p),
        atol=1e-8,
    )


def test_fit_wingbeat_round_trip():
    # round trip: samples of the stored series refit to the stored coefficients
    p = np.arange(100) / 100
    c = wb.fit_wingbeat(p, *wb.reference_wingbeat(p))
    for name in ("phi", "theta", "alpha"):
        np.testing.assert_allclose(c[name]["a0"], wb.COEFFICIENTS[name]["a0"], atol=1e-12)
        np.testing.assert_allclose(c[name]["a"], wb.COEFFICIENTS[name]["a"], atol=1e-12)
        np.testing.assert_allclose(c[name]["b"], wb.COEFFICIENTS[name]["b"], atol=1e-12)
    with pytest.raises(ValueError, match="theta"):
        wb.fit_wingbeat(p, p, p[:-1], p)


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="values"):
        wb.fit_fourier(np.zeros(5), np.zeros(4), 1)
    with pytest.raises(ValueError, match="cannot determine"):
        wb.fit_fourier(np.arange(4) / 4, np.zeros(4), 2)
    with pytest.raises(ValueError, match="f_hz"):
        wb.reference_wingbeat_rates(0.1, -1.0)


@settings(max_examples=30, deadline=None)
@given(st.floats(-5, 5), st.integers(-3, 3))
def test_reference_is_periodic(p, n):
    # property: phase in cycles, period 1
    x = wb.reference_wingbeat(np.array([p]))
    y = wb.reference_wingbeat(np.array([p + n]))
    np.testing.assert_allclose(np.array(x), np.array(y), atol=1e-9)


def test_rates_match_finite_difference_of_angles():
    # round trip: central difference of reference_wingbeat vs reference_wingbeat_rates
    f = 188.7
    p = np.linspace(0, 1, 37, endpoint=False)
    h = 1e-6
    plus = np.array(wb.reference_wingbeat(p + h))
    minus = np.array(wb.reference_wingbeat(p - h))
    fd = (plus - minus) / (2 * h / f)
    np.testing.assert_allclose(
        np.array(wb.reference_wingbeat_rates(p, f)), fd, rtol=1e-5, atol=1e-3
    )


def test_stroke_scaling_puts_extremes_at_offset_plus_minus_amplitude():
    # Eq 1: extremes of phi are phi_off +- Phi after scaling
    p = np.arange(4096) / 4096
    Phi, off = np.deg2rad(55.0), np.deg2rad(5.0)
    phi, _, _ = wb.reference_wingbeat(p, Phi=Phi, phi_off=off)
    np.testing.assert_allclose([phi.min(), phi.max()], [off - Phi, off + Phi], atol=1e-12)
    dphi, _, _ = wb.reference_wingbeat_rates(p, 200.0, Phi=Phi)
    dphi0, _, _ = wb.reference_wingbeat_rates(p, 200.0)
    np.testing.assert_allclose(dphi, dphi0 * Phi / wb.STROKE_AMPLITUDE)


def test_stroke_summary_matches_readme_figures():
    # the measured mean wingbeat of the Dickinson-lab analysis code behind Muijres et al. 2014
    # (Science 344:172): stroke about -49 .. +79 deg, amplitude ~128 deg, mean ~ +15 deg
    assert np.rad2deg(wb.STROKE_PEAK_TO_PEAK) == pytest.approx(128.2, abs=0.5)
    assert np.rad2deg(wb.STROKE_OFFSET) == pytest.approx(14.75, abs=0.3)
    assert np.rad2deg(wb.STROKE_AMPLITUDE) == pytest.approx(64.1, abs=0.3)


# --- against the measured CSV ---------------------------------------------------------------


@needs_csv
def test_stored_coefficients_reproduce_csv_within_stated_rms():
    d = wb.load_steady_wingbeat_csv(CSV)
    phi, theta, alpha = wb.reference_wingbeat(d["phase"])
    for name, model in (("phi", phi), ("theta", theta), ("alpha", alpha)):
        rms = np.sqrt(np.mean(np.rad2deg(d[name] - model) ** 2))
        # the docstring / FIT_RMS_DEG states the RMS to 3 decimals
        assert rms <= wb.FIT_RMS_DEG[name] + 5e-4, name
        assert rms == pytest.approx(wb.FIT_RMS_DEG[name], abs=1e-3), name


@needs_csv
def test_refit_matches_stored_coefficients():
    d = wb.load_steady_wingbeat_csv(CSV)
    for name in ("phi", "theta", "alpha"):
        a0, a, b = wb.fit_fourier(d["phase"], d[name], wb.N_HARMONICS)
        c = wb.COEFFICIENTS[name]
        np.testing.assert_allclose(a0, c["a0"], atol=1e-9)
        np.testing.assert_allclose(a, c["a"], atol=1e-9)
        np.testing.assert_allclose(b, c["b"], atol=1e-9)


def test_load_csv_names_missing_column(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("phase,stroke_deg\n0.0,1.0\n0.5,2.0\n")
    with pytest.raises(ValueError, match="deviation_deg"):
        wb.load_steady_wingbeat_csv(f)


# --- the reference wingbeat in its own stroke plane (Sect 4.2 measures) ----------------------


def test_stroke_plane_of_reference_matches_the_moving_window_fit():
    # independent implementation: oidviz.kinematics' moving one-wingbeat plane fit of the
    # reference wingbeat composed in the default frame finds the same plane and amplitude
    from oidviz import kinematics as kin

    fs, f = 7500.0, 188.7
    ph = np.arange(3000) * f / fs
    phi, th, al = wb.reference_wingbeat(np.mod(ph, 1.0))
    ql, qr = (
        kin.wing_angles_to_quat(phi, th, al, s, beta=kin.BETA_DEFAULT) for s in ("left", "right")
    )
    wk = kin.wing_kinematics(fs, None, ql, qr, f_wingbeat=f)
    d = wk.defined
    # the window integrates the path sampled at ~40 frames a wingbeat: a ripple of a few 1e-5
    # rad about the exact plane, which averages out
    pitch, roll = wk.left.beta[d] - kin.BETA_DEFAULT, wk.left.roll[d]
    np.testing.assert_allclose(
        [pitch.mean(), roll.mean()], [wb.STROKE_PLANE_PITCH, wb.STROKE_PLANE_ROLL], atol=2e-6
    )
    np.testing.assert_allclose(pitch, wb.STROKE_PLANE_PITCH, atol=5e-5)
    np.testing.assert_allclose(roll, wb.STROKE_PLANE_ROLL, atol=5e-5)
    np.testing.assert_allclose(wk.beta_d[d], 0.0, atol=1e-9)  # the mirror image: same plane
    # peak picking: the order-4 Savitzky-Golay smoothing over a quarter wingbeat (half_strokes)
    # biases the extremes of this non-sinusoidal stroke by ~3e-4 of the amplitude (0.02 deg)
    tol = 5e-4 * wb.IN_PLANE_AMPLITUDE
    np.testing.assert_allclose(wk.Phi[d], wb.IN_PLANE_AMPLITUDE, atol=tol)
    np.testing.assert_allclose(wk.phi_off[d], wb.IN_PLANE_OFFSET, atol=tol)


def test_reference_in_stroke_plane_is_the_same_motion():
    # round trip: the re-expressed angles compose to the reference wingbeat's quaternions
    from oidviz import kinematics as kin

    p = np.linspace(0.0, 1.0, 257)
    b = kin.BETA_DEFAULT
    q_ref = kin.wing_angles_to_quat(*wb.reference_wingbeat(p), "left", beta=b)
    g, xi, al = wb.reference_wingbeat_in_stroke_plane(p)
    q = kin.wing_angles_to_quat(
        g, xi, al, "left", beta=b + wb.STROKE_PLANE_PITCH, roll=wb.STROKE_PLANE_ROLL
    )
    np.testing.assert_allclose(np.abs(np.sum(q * q_ref, axis=-1)), 1.0, atol=1e-12)
    # in its own plane the wingbeat has stroke-plane pitch 0 and the plane's roll (definition)
    pitch, roll, Phi, off = wb.sect42_measures(
        *wb.reference_wingbeat_in_stroke_plane(np.arange(2048) / 2048), roll=wb.STROKE_PLANE_ROLL
    )
    np.testing.assert_allclose([pitch, roll - wb.STROKE_PLANE_ROLL], 0.0, atol=1e-9)
    np.testing.assert_allclose([Phi, off], [wb.IN_PLANE_AMPLITUDE, wb.IN_PLANE_OFFSET], atol=1e-6)


def test_stroke_offset_alone_keeps_the_plane():
    # analytic: at the reference amplitude a shift of the in-plane stroke is a rotation about
    # the plane's own normal, which leaves the least-squares plane where it is
    offs = wb.IN_PLANE_OFFSET + np.deg2rad([-30.0, -5.0, 12.0, 40.0])
    Phi_c, off_c, pitch = wb.stroke_modulation(np.full(4, wb.IN_PLANE_AMPLITUDE), offs)
    np.testing.assert_allclose(Phi_c, wb.IN_PLANE_AMPLITUDE, atol=1e-6)
    np.testing.assert_allclose(off_c, offs, atol=1e-6)
    np.testing.assert_allclose(pitch, 0.0, atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    st.floats(-np.deg2rad(40.0), np.deg2rad(40.0)),
    st.floats(-np.deg2rad(40.0), np.deg2rad(40.0)),
)
@example(dPhi=0.625, doff=0.6875)  # drawn once from a fresh database: 6.0e-5 rad
@example(dPhi=np.deg2rad(37.5), doff=np.deg2rad(37.5))  # the grid's worst point, 2.4e-4 rad
def test_stroke_modulation_gives_the_prescribed_measures(dPhi, doff):
    # round trip: the composition parameters it returns give a steady wingbeat whose Sect 4.2
    # measures (plane pitch, in-plane amplitude and offset) are the prescribed ones.
    # Error budget, measured on a 33 x 33 grid of this domain: the only error is that of the
    # bicubic tables (5-deg grid of 512-phase cycles); it does not depend on the phases
    # sampled here (2048 and 16384 agree to 1e-8) nor on the inversion (4 and 16 iterations
    # agree). It is < 4e-7 rad while the forward stroke extreme Phi + phi_off stays below
    # 130 deg (the measured wingbeat reaches 80 deg). Beyond, the measures bend steeply as
    # the tip sweeps towards the head, and the spline error grows: 5e-6 at 140 deg, 7e-5 at
    # 150 deg, 2.4e-4 at 160 deg (dPhi = doff = +37.5 deg). Bounds: 1e-6, and 5e-4 beyond.
    Phi, off = wb.IN_PLANE_AMPLITUDE + dPhi, wb.IN_PLANE_OFFSET + doff
    Phi_c, off_c, pitch = wb.stroke_modulation(Phi, off)
    g, xi, al = wb.reference_wingbeat_in_stroke_plane(
        np.arange(2048) / 2048, Phi=Phi_c, phi_off=off_c
    )
    p2, _, Phi2, off2 = wb.sect42_measures(g, xi, al, roll=wb.STROKE_PLANE_ROLL)
    atol = 1e-6 if Phi + off <= np.deg2rad(130.0) else 5e-4
    np.testing.assert_allclose([Phi2, off2, p2], [Phi, off, pitch], atol=atol)
