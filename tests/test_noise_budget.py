"""Noise budget (oidviz.noise_budget): the tracking-noise share of filtered states/inputs."""

from __future__ import annotations

import numpy as np
import pytest

from oidviz.filters import apply_filter
from oidviz.insect import AnalysisSettings, analyze, prepare_trial, trial_noise_sd
from oidviz.noise_budget import TrackingNoise, noise_sd, reliability
from oidviz.synth import SynthConfig, generate_trial


@pytest.fixture(scope="module")
def long_trials():
    """Three synthetic trials (seed 3) with 57–70-wingbeat straight windows, no dropouts."""
    cfg = SynthConfig(straight_fraction=1.0, straight_wingbeats=(57, 70), dropout_rate_hz=0.0)
    trials = [generate_trial(3, i, cfg, straight=True) for i in range(3)]
    return [(tr, prepare_trial(tr)) for tr in trials]


def test_reliability_is_the_signal_share_of_variance():
    rng = np.random.default_rng(0)
    s = rng.standard_normal((200_000, 2)) * [2.0, 1.0]
    n = rng.standard_normal((200_000, 2)) * [1.0, 3.0]
    # var(signal) / var(signal + noise) = 4/5 and 1/10
    r = reliability(s + n, [1.0, 3.0])
    assert r == pytest.approx([0.8, 0.1], abs=0.01)
    assert reliability(n, [5.0, 5.0]).tolist() == [0.0, 0.0]  # clipped


def test_zero_noise_model_gives_zero_noise():
    spec = AnalysisSettings().filter_spec(7500.0, 190.0)
    quiet = TrackingNoise(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), source="none")
    nx, nu = noise_sd(7500.0, 3000, 190.0, 0.4, 0.83, spec, quiet, n_real=1)
    assert np.all(nx < 1e-9) and np.all(nu < 1e-9)


@pytest.mark.slow
def test_predicted_noise_matches_the_generators_actual_errors(long_trials):
    """The generator applies the same model to its poses; propagated through the pipeline,
    the predicted noise SD of every filtered state and input matches the actual error
    (measured − true, same filter) pooled over three trials' segments (a noisy statistic:
    the body error is correlated over 25 ms, so a 0.3 s segment holds ~12 samples)."""
    ratios_x, ratios_u = [], []
    for tr, prep in long_trials:
        res = analyze(prep, inverse=False)
        spec = AnalysisSettings().filter_spec(prep.fs, prep.f_wingbeat)
        a, b = res.segment
        sl = slice(int(np.searchsorted(prep.t, a)), int(np.searchsorted(prep.t, b, "right")))
        gt = tr.ground_truth
        ex = apply_filter(spec, prep.x).y[sl] - apply_filter(spec, gt.x_true).y[sl]
        eu = apply_filter(spec, prep.u).y[sl] - apply_filter(spec, gt.u_true).y[sl]
        ok = np.all(np.isfinite(ex), 1) & np.all(np.isfinite(eu), 1)
        nb = res.noise_budget
        # x_true is the perturbation from trim and the analysis removes each segment's mean,
        # so compare variances (the error's mean is the trim, not noise)
        ratios_x.append(np.var(ex[ok], 0) / np.square(nb["state_noise_sd"]))
        ratios_u.append(np.var(eu[ok], 0) / np.square(nb["input_noise_sd"]))
    rx = np.sqrt(np.mean(ratios_x, 0))  # actual / predicted RMS, pooled
    ru = np.sqrt(np.mean(ratios_u, 0))
    print("actual/predicted RMS: states", rx.round(2), "inputs", ru.round(2))
    assert np.all((rx > 0.7) & (rx < 1.4)), rx
    assert np.all((ru > 0.7) & (ru < 1.4)), ru


def test_analysis_reports_the_budget_and_can_skip_it():
    tr = generate_trial(3, 0, SynthConfig(straight_fraction=1.0), straight=True)
    prep = prepare_trial(tr)
    res = analyze(prep, inverse=False)
    nb = res.noise_budget
    assert nb["status"] == "ok" and len(nb["state_reliability"]) == 4
    assert "Fontaine" in nb["model"]
    # at the default noise most of u is tracking noise (README): the reason says so
    assert nb["state_reliability"][0] < 0.5 and "noise budget" in res.reason
    off = analyze(prep, AnalysisSettings(noise_budget=False), inverse=False)
    assert off.noise_budget == {} and "noise budget" not in off.reason


@pytest.mark.slow
def test_short_segments_account_for_the_removed_segment_mean(long_trials):
    """The analysis removes each segment's mean, which also removes the slow part of the
    25 ms-correlated body error: on 20-wingbeat crops θ's predicted noise is smaller than
    over the whole trial, and still matches the actual error (pooled over 3 trials × 3
    crops)."""
    ratios, shrink = [], []
    for tr, prep in long_trials:
        base = analyze(prep, inverse=False)
        spec = AnalysisSettings().filter_spec(prep.fs, prep.f_wingbeat)
        gt = tr.ground_truth
        ex_all = apply_filter(spec, prep.x).y - apply_filter(spec, gt.x_true).y
        L = 20 / prep.f_wingbeat
        for k in range(3):
            a = base.segment[0] + k * L
            res = analyze(prep, AnalysisSettings(crop=(a, a + L)), inverse=False)
            c0, c1 = res.segment
            sl = slice(int(np.searchsorted(prep.t, c0)), int(np.searchsorted(prep.t, c1, "right")))
            ex = ex_all[sl]
            ex = ex[np.all(np.isfinite(ex), axis=1)]
            ratios.append(np.var(ex, 0) / np.square(res.noise_budget["state_noise_sd"]))
            whole, _ = trial_noise_sd(prep, spec)  # about the whole trial's mean
            shrink.append(res.noise_budget["state_noise_sd"][3] / whole[3])
    r = np.sqrt(np.mean(ratios, 0))
    print(
        "short crops: actual/predicted RMS", r.round(2), "θ short/whole", np.mean(shrink).round(2)
    )
    assert np.mean(shrink) < 0.85  # θ: demeaning a 0.1 s window removes part of its noise
    assert np.all((r > 0.6) & (r < 1.5)), r
