"""Tests for oidviz.filters (matched wingbeat filter, zero-phase Butterworth, specs)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from oidviz import filters as flt

FS = 7500.0


def test_matched_filter_nulls_the_wingbeat_and_harmonics():
    # analytic: a moving average over exactly one period removes f and every harmonic, also
    # for a non-integer number of frames per period (7500 / 188.7 = 39.75 frames)
    f = 188.7
    t = np.arange(4000) / FS
    x = (
        0.3
        + np.cos(2 * np.pi * f * t + 0.4)
        + 0.5 * np.sin(4 * np.pi * f * t)
        + 0.2 * np.cos(6 * np.pi * f * t)
    )
    res = flt.matched_filter(x, FS, f)
    assert res.status == "ok" and res.spec.kind == "matched"
    d = res.defined
    # residue of linear interpolation between samples: ~(f / fs)^2 / sinc terms, < 1e-4
    np.testing.assert_allclose(res.y[d], 0.3, atol=1e-4)
    # a whole-frame (40-sample) box leaves a residue of order 0.25 / 40 of the amplitude
    box = np.convolve(x, np.ones(40) / 40, mode="same")[100:-100]
    assert np.max(np.abs(box - 0.3)) > 10 * np.max(np.abs(res.y[d] - 0.3))


@pytest.mark.parametrize("ratio", [0.3, 0.5, 1.7, 2.5])
def test_matched_filter_frequency_response_is_sinc(ratio):
    # analytic: the continuous moving average over T has gain sinc(f' T) at frequency f'
    f = 200.0
    fp = ratio * f
    t = np.arange(6000) / FS
    res = flt.matched_filter(np.sin(2 * np.pi * fp * t), FS, f)
    d = res.defined
    gain = np.sinc(fp / f)
    np.testing.assert_allclose(res.y[d], gain * np.sin(2 * np.pi * fp * t[d]), atol=2e-3)


def test_moving_average_keeps_linear_trends_and_marks_edges():
    # analytic: a centred average of a linear function is the function itself
    t = np.arange(1000) / FS
    x = np.c_[2.0 - 3.0 * t, 5.0 + 0 * t]
    res = flt.matched_filter(x, FS, 250.0)
    assert res.y.shape == x.shape
    d = res.defined
    np.testing.assert_allclose(res.y[d], x[d], atol=1e-12)
    half = 0.5 * FS / 250.0  # 15 frames
    assert not d[:15].any() and not d[-15:].any() and d[15:-15].all()
    assert half == 15.0
    shrink = flt.matched_filter(x, FS, 250.0, edges="shrink")
    assert shrink.defined.all()
    np.testing.assert_allclose(shrink.y[:, 1], 5.0, atol=1e-12)


def test_moving_average_nan_poisons_only_its_windows():
    x = np.ones(500)
    x[200] = np.nan
    res = flt.matched_filter(x, FS, 250.0)  # window 30 frames
    bad = np.flatnonzero(~res.defined)
    inner = bad[(bad > 20) & (bad < 480)]
    # frames whose window [i - 15, i + 15] touches the linear pieces next to sample 200
    assert inner.min() >= 200 - 16 and inner.max() <= 200 + 16
    np.testing.assert_allclose(res.y[res.defined], 1.0)


def test_butterworth_zero_phase_and_magnitude():
    # analytic: forward-backward filtering has zero phase and gain |H(f)|^2 of one pass
    f_sig, cutoff, order = 20.0, 90.0, 4
    t = np.arange(15000) / FS
    x = np.sin(2 * np.pi * f_sig * t) + np.sin(2 * np.pi * 400.0 * t)
    res = flt.butterworth_filter(x, FS, cutoff, order)
    assert res.spec.to_dict()["zero_phase"] is True
    sos = signal.butter(order, cutoff, fs=FS, output="sos")
    _, h = signal.sosfreqz(sos, worN=[f_sig, 400.0], fs=FS)
    mid = slice(3000, -3000)
    expected = np.abs(h[0]) ** 2 * np.sin(2 * np.pi * f_sig * t) + np.abs(h[1]) ** 2 * np.sin(
        2 * np.pi * 400.0 * t
    )
    np.testing.assert_allclose(res.y[mid], expected[mid], atol=1e-6)


def test_butterworth_runs_split_at_nans():
    x = np.ones(1000)
    x[500] = np.nan
    x[990:] = np.nan
    res = flt.butterworth_filter(x, FS, 50.0)
    assert not res.defined[500] and not res.defined[990:].any()
    np.testing.assert_allclose(res.y[res.defined], 1.0, atol=1e-9)
    short = np.r_[np.ones(10), np.nan, np.ones(10)]  # shorter than the edge padding
    assert flt.butterworth_filter(short, FS, 50.0).status == "empty"


def test_spec_round_trip_and_same_filter_on_inputs_and_outputs():
    spec = flt.FilterSpec.matched(FS, 188.7)
    d = spec.to_dict()
    json.dumps(d)  # serialisable
    assert flt.FilterSpec.from_dict(d) == spec
    assert d["period_s"] == pytest.approx(1 / 188.7)
    b = flt.FilterSpec.butterworth(FS, 94.0, 3)
    assert flt.FilterSpec.from_dict(b.to_dict()) == b
    assert flt.FilterSpec.from_dict(flt.FilterSpec.none(FS).to_dict()).kind == "none"
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(800, 4)), rng.normal(size=(800, 3))
    fx, fu = flt.filter_inputs_outputs(spec, x, u)
    assert fx.spec == fu.spec == spec
    np.testing.assert_array_equal(fx.defined, fu.defined)
    assert fx.to_dict()["spec"] == d


def test_bad_specs_raise_naming_the_field():
    with pytest.raises(ValueError, match="f_wingbeat"):
        flt.FilterSpec.matched(FS, 0.0)
    with pytest.raises(ValueError, match="cutoff_hz"):
        flt.FilterSpec.butterworth(FS, 5000.0)
    with pytest.raises(ValueError, match="order"):
        flt.FilterSpec("butterworth", FS, cutoff_hz=50.0, order=0)
    with pytest.raises(ValueError, match="kind"):
        flt.FilterSpec("median", FS)
    with pytest.raises(ValueError, match="fs"):
        flt.FilterSpec.none(-1.0)
    with pytest.raises(ValueError, match="edges"):
        flt.FilterSpec.matched(FS, 100.0, edges="wrap")
    with pytest.raises(ValueError, match="x, u"):
        flt.filter_inputs_outputs(flt.FilterSpec.none(FS), np.zeros((5, 2)), np.zeros((6, 1)))
    with pytest.raises(ValueError, match="x"):
        flt.apply_filter(flt.FilterSpec.none(FS), np.zeros((2, 2, 2)))


@settings(max_examples=60, deadline=None)
@given(
    st.floats(100.0, 400.0),
    st.floats(-5, 5),
    st.floats(0.1, 3),
    st.floats(0, 2 * np.pi),
    st.integers(300, 3000),
)
def test_matched_filter_property(f, c, a, phase, n):
    # property: constant + any wingbeat-periodic signal -> the constant
    t = np.arange(n) / FS
    x = c + a * np.cos(2 * np.pi * f * t + phase) + 0.3 * a * np.cos(4 * np.pi * f * t)
    res = flt.matched_filter(x, FS, f)
    assert res.defined.sum() >= n - FS / f - 2
    np.testing.assert_allclose(res.y[res.defined], c, atol=2e-4 * a)


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 400), st.floats(0.0, 60.0), st.integers(0, 10**6))
def test_centred_window_integral_matches_general(n, half, seed):
    # property: the sliced fast path equals the general interval integral
    x = np.random.default_rng(seed).normal(size=(n, 3))
    pos = np.arange(n, dtype=float)
    np.testing.assert_allclose(
        flt.centred_window_integral(x, half),
        flt.interval_integral(x, pos - half, pos + half),
        atol=1e-10,
    )
