"""Closed-loop identification (Sect 3.3, 5.2) on the micro-quadrotor loop (Eq 21)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oidviz.control import (
    closed_loop,
    lqr,
    position_tracking_E,
    simulate,
    simulate_closed_loop,
    square_wave_reference,
    time_vector,
)
from oidviz.identify import (
    Structure,
    eq3_structure,
    fit_percent,
    identify,
    microquad_closed_loop_structure,
    validate,
)
from oidviz.plants import microquad_position


@pytest.fixture(scope="module")
def loop():
    p = microquad_position()
    K, _ = lqr(p.A, p.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    t = time_vector(40.0, 100.0)
    r = square_wave_reference(t)
    x = simulate_closed_loop(p.A, p.B, K, t, r).x
    return {"A_cl": closed_loop(p.A, p.B, K), "t": t, "r": r, "x": x}


def test_discrete_fit_is_exact_for_zoh_data(loop):
    # Analytic: zero-order-hold data obey x[k+1] = expm(A_cl dt) x[k] + Γ r[k] exactly, so the
    # discrete LS fit and its matrix-log conversion recover A_cl to rounding.
    res = identify(loop["t"], loop["x"], loop["r"], method="discrete")
    np.testing.assert_allclose(res.A_cl, loop["A_cl"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(res.E, position_tracking_E(), atol=1e-8)
    assert res.method == "discrete" and res.derivative == "none"
    assert res.structure_imposed == "projected"


@pytest.mark.slow
def test_output_error_noise_free_recovers_truth(loop):
    s = microquad_closed_loop_structure()
    res = identify(loop["t"], loop["x"], loop["r"], structure=s)
    assert res.status == "ok" and res.method == "output_error"
    np.testing.assert_allclose(res.A_cl, loop["A_cl"], rtol=1e-7, atol=1e-8)
    assert res.param_names == ("X_u", "X_q", "M_xi", "M_x", "M_u", "M_q", "M_theta")
    assert np.all(res.r2 > 0.999999)


def test_equation_error_with_exact_derivatives_is_exact(loop):
    s = microquad_closed_loop_structure()
    xdot = loop["x"] @ loop["A_cl"].T + np.outer(loop["r"], position_tracking_E()[:, 0])
    res = identify(
        loop["t"],
        loop["x"],
        loop["r"],
        structure=s,
        method="equation_error",
        derivative="exact",
        xdot=xdot,
    )
    np.testing.assert_allclose(res.A_cl, loop["A_cl"], rtol=1e-9, atol=1e-9)
    assert np.all(res.std_errors < 1e-6)


@pytest.mark.parametrize("derivative", ["central", "savgol"])
def test_equation_error_numeric_derivatives_close(loop, derivative):
    s = microquad_closed_loop_structure()
    res = identify(
        loop["t"], loop["x"], loop["r"], structure=s, method="equation_error", derivative=derivative
    )
    assert res.derivative == derivative
    np.testing.assert_allclose(res.A_cl[3], loop["A_cl"][3], rtol=0.02)


@pytest.mark.slow
def test_segments_are_not_differenced_across_joins(loop):
    # Two disjoint pieces: stacked as segments the fit stays exact; glued into one
    # array the jump at the join corrupts the one-step pairs.
    t, x, r = loop["t"], loop["x"], loop["r"]
    a, b = slice(0, 1500), slice(2500, 4001)
    tb = t[b] - t[b][0]
    res = identify([t[a], tb], [x[a], x[b]], [r[a], r[b]], method="discrete")
    np.testing.assert_allclose(res.A_cl, loop["A_cl"], rtol=1e-6, atol=1e-6)
    assert res.n_segments == 2 and res.n_samples == 1500 + 1501
    glued = identify(
        t[: 1500 + 1501], np.vstack([x[a], x[b]]), np.concatenate([r[a], r[b]]), method="discrete"
    )
    assert np.abs(glued.A_cl - loop["A_cl"]).max() > 1e-3
    oe = identify(
        [t[a], tb], [x[a], x[b]], [r[a], r[b]], structure=microquad_closed_loop_structure()
    )
    np.testing.assert_allclose(oe.A_cl, loop["A_cl"], rtol=1e-6, atol=1e-6)
    assert oe.x0.shape == (2, 5)


def test_standard_errors_cover_truth_with_noise(loop):
    # With white equation noise and exact regressors, the (coloured-corrected) standard
    # errors should be of the size of the actual estimation error.
    rng = np.random.default_rng(0)
    s = microquad_closed_loop_structure()
    xdot = loop["x"] @ loop["A_cl"].T + np.outer(loop["r"], position_tracking_E()[:, 0])
    xdot_noisy = xdot + 0.05 * xdot.std(0) * rng.standard_normal(xdot.shape)
    res = identify(
        loop["t"],
        loop["x"],
        loop["r"],
        structure=s,
        method="equation_error",
        derivative="exact",
        xdot=xdot_noisy,
    )
    truth = loop["A_cl"][s.free[:, :5]]
    z = (res.theta - truth) / res.std_errors
    assert np.all(np.abs(z) < 5)
    assert np.all(res.std_errors > 0)


def test_validation_fit_percent(loop):
    v = validate(loop["A_cl"], position_tracking_E(), loop["t"], loop["x"], loop["r"])
    np.testing.assert_allclose(v.fit_pct, 100.0, atol=1e-6)
    # NRMSE definition: predicting the mean gives 0 %.
    x = loop["x"]
    np.testing.assert_allclose(fit_percent(x, np.broadcast_to(x.mean(0), x.shape)), 0.0, atol=1e-9)


def test_eq3_structure_has_13_free_parameters():
    s = eq3_structure()
    assert s.n_free == 13 and s.n == 4 and s.m == 3
    assert s.value[0, 3] == pytest.approx(-9.81) and s.value[3, 2] == 1.0
    assert "M_q" in s.param_names and "X_u" in s.param_names


@pytest.mark.parametrize(
    "mutate, word",
    [
        (lambda t, x, r: (t, x[:, :3].ravel(), r), "x"),
        (lambda t, x, r: (t, np.where(np.arange(x.size).reshape(x.shape) == 7, np.nan, x), r), "x"),
        (lambda t, x, r: (t, x, np.full(r.shape, np.inf)), "r"),
        (lambda t, x, r: (t[::-1], x, r), "t"),
        (lambda t, x, r: (np.r_[t[:10], t[9:-1]], x, r), "t"),
        (lambda t, x, r: (t[:6], x[:6], r[:6]), "x"),
        (lambda t, x, r: (t, x, np.zeros_like(r)), "rank"),
        (lambda t, x, r: (t, x[:-1], r), "x"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(loop, mutate, word):
    t, x, r = mutate(loop["t"], loop["x"], loop["r"])
    with pytest.raises(ValueError, match=word):
        identify(t, x, r, structure=Structure.full(5, 1), method="equation_error")


def test_unknown_method_and_structure_mismatch(loop):
    with pytest.raises(ValueError, match="method"):
        identify(loop["t"], loop["x"], loop["r"], method="magic")
    with pytest.raises(ValueError, match="structure"):
        identify(loop["t"], loop["x"], loop["r"], structure=eq3_structure())
    with pytest.raises(ValueError, match="xdot"):
        identify(loop["t"], loop["x"], loop["r"], method="equation_error", derivative="exact")


def _coloured_cov_direct(Z, v, max_lag=None):
    # Klein & Morelli 2006 Eq 5.65 summed lag by lag: the reference for the FFT form.
    N = v.size
    L = min(N - 1, max_lag if max_lag is not None else max(10, min(N // 4, 400)))
    vc = v - v.mean()
    R = np.array([vc[: N - k] @ vc[k:] / N for k in range(L + 1)])
    middle = R[0] * (Z.T @ Z)
    for k in range(1, L + 1):
        if abs(R[k]) < 1e-12 * abs(R[0]):
            continue
        C = Z[:-k].T @ Z[k:]
        middle += R[k] * (C + C.T)
    G = np.linalg.pinv(Z.T @ Z)
    d = np.diag(G @ middle @ G)
    white = (v @ v) / max(N - Z.shape[1], 1) * G
    return np.where(d > 0, d, np.diag(white))


@pytest.mark.parametrize("N, p, lag", [(3750, 5, None), (400, 3, None), (37, 2, 5), (12, 1, None)])
def test_coloured_cov_fft_equals_direct_sum(N, p, lag):
    from oidviz.identify import _coloured_cov

    rng = np.random.default_rng(N + p)
    Z = rng.standard_normal((N, p)).cumsum(0)  # correlated regressors
    v = np.convolve(rng.standard_normal(N), np.ones(7), "same")  # coloured residual
    assert np.allclose(_coloured_cov(Z, v, lag), _coloured_cov_direct(Z, v, lag), rtol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 6),
    m=st.integers(1, 3),
    lengths=st.lists(st.integers(2, 40), min_size=1, max_size=6),
)
def test_segments_simulated_together_equal_simulate_per_segment(seed, n, m, lengths):
    """The output-error residual simulates every chunk under one model at once; each chunk
    must be exactly what :func:`oidviz.control.simulate` gives it alone (random stable and
    unstable models, chunks of equal and unequal lengths)."""
    from oidviz.identify import _simulate_segments

    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, n + m))
    dt = 0.01
    segs, x0s = [], []
    for L in lengths:
        t0 = rng.uniform(0, 5)
        ts = t0 + dt * np.arange(L)
        segs.append((ts, None, rng.standard_normal((L, m))))
        x0s.append(rng.standard_normal(n))
    got = _simulate_segments(M, n, segs, x0s)
    for (ts, _, rs), x0, x in zip(segs, x0s, got, strict=True):
        ref = simulate(M[:, :n], M[:, n:], ts, rs, x0).x
        np.testing.assert_allclose(x, ref, rtol=1e-10, atol=1e-12 * (1 + np.abs(ref).max()))
