"""Per-trial insect OID (issue 4 item 5): statuses, routes, settings, population summary."""

import dataclasses
import json
import re

import numpy as np
import pytest

from oidviz.cli import main
from oidviz.control import lqr, simulate
from oidviz.insect import (
    AnalysisSettings,
    _direct_gain,
    analyze,
    analyze_trial,
    population_summary,
    prepare_trial,
)
from oidviz.io import save_dataset
from oidviz.plants import drosophila_hydei
from oidviz.synth import SynthConfig, generate_trial


@pytest.fixture(scope="module")
def clean_trial():
    # Straight segment guaranteed, no tracking noise, no dropouts: the pipeline's own
    # errors only (ground truth used only to score).
    cfg = SynthConfig(straight_fraction=1.0, tracking_noise_scale=0.0, dropout_rate_hz=0.0)
    return generate_trial(5, 0, config=cfg, straight=True)


@pytest.fixture(scope="module")
def prepared(clean_trial):
    return prepare_trial(clean_trial)


def test_direct_gain_exact_for_noise_free_feedback():
    # Analytic: u = −K x + c exactly ⇒ least squares returns K.
    rng = np.random.default_rng(0)
    K = rng.standard_normal((3, 4))
    x = rng.standard_normal((500, 4))
    u = -x @ K.T + np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(_direct_gain(x, u), K, atol=1e-10)


def test_clean_trial_accepts_generator_segment_and_scores_both_routes(clean_trial, prepared):
    res = analyze(prepared, AnalysisSettings(route="direct"))
    gt = clean_trial.ground_truth
    t0, t1 = gt.straight_segments[0]
    assert res.segment is not None
    # The accepted segment overlaps the generator's straight segment by most of its length.
    overlap = min(res.segment[1], t1) - max(res.segment[0], t0)
    assert overlap > 0.7 * (t1 - t0)
    assert res.route == "direct"
    assert res.K_hat.shape == (3, 4) and res.K_closed_loop.shape == (3, 4)
    # Both routes scored against the generator's gain: ‖K̂ − K_true‖_F / ‖K_true‖_F, and the
    # consistency distance ‖K_direct − K_cl‖_F / ‖K_direct‖_F, recomputed here.
    K_true = np.asarray(gt.K_true)
    np.testing.assert_array_equal(res.K_true, K_true)
    np.testing.assert_array_equal(res.K_hat, res.K_direct)

    def rel(K, ref):
        return np.linalg.norm(K - ref) / np.linalg.norm(ref)

    assert res.K_error == pytest.approx(rel(res.K_hat, K_true), rel=1e-12)
    assert res.K_error_direct == pytest.approx(res.K_error, rel=1e-12)
    assert res.K_error_closed_loop == pytest.approx(rel(res.K_closed_loop, K_true), rel=1e-12)
    assert res.K_distance == pytest.approx(rel(res.K_closed_loop, res.K_direct), rel=1e-12)
    # Direct route, u = −Kx + c by least squares on noise-free tracking: what is left is the
    # generator's unmeasured band-limited input noise (correlated with x through the loop, so
    # least squares is biased) and the wingbeat filter. Measured 0.332 on this 0.24 s segment
    # (rows 0.36, 0.22, 0.14); bound 0.5, 1.5x the measured error. Broken estimators measured
    # on this trial: a sign error gives 1.74, swapped input rows 1.53, K = 0 gives 1.
    assert res.K_error_direct < 0.5
    # The paper's route (equation error on the filtered states, then Eq 7) is biased by errors
    # in variables and known to be far worse than the direct one: measured 1.05.
    assert res.K_error_direct < res.K_error_closed_loop < 2.0
    # Status follows the Eq 9-11 necessary conditions: an LQR gain makes A − BK Hurwitz. With
    # B ~ 3e4 (Eq 26) a 33 % gain error already destabilises (measured max Re λ = +148), so the
    # inverse must answer "infeasible" and name that condition (not "approximate" weights).
    plant = drosophila_hydei()
    assert np.linalg.eigvals(plant.A - plant.B @ res.K_hat).real.max() > 0
    assert res.status == "infeasible" and res.inverse.status == "infeasible"
    assert "closed_loop_hurwitz" in res.reason
    assert res.Q_hat is None and res.R_hat is None
    assert res.filter["kind"] == "matched" and res.filter["period_s"] > 0
    d = res.to_dict()
    json.dumps(d)  # JSON-able
    for key in (
        "trial",
        "status",
        "reason",
        "segment",
        "u0",
        "fit_pct",
        "route",
        "K_hat",
        "Q_hat",
        "R_hat",
        "inverse_status",
        "K_true",
        "K_error",
    ):
        assert key in d


@pytest.mark.slow
def test_ml_lqr_route_gives_weights_with_intervals(prepared):
    # Structured OID (default route): the estimate is an LQR gain by construction, so
    # lqr(A, B, Q̂, R̂) reproduces K̂ (round trip), A − BK̂ is stable, the weights are
    # positive, and each 90 % interval contains its point estimate.
    res = analyze(prepared, AnalysisSettings(noise_budget=False))
    assert res.route == "ml_lqr" and res.status in ("ok", "flagged")
    plant = drosophila_hydei()
    K, _ = lqr(plant.A, plant.B, res.Q_hat, res.R_hat)
    np.testing.assert_allclose(K, res.K_hat, rtol=1e-8, atol=1e-10)
    assert np.all(np.linalg.eigvals(plant.A - plant.B @ res.K_hat).real < 0)
    q, r = res.relative_weights()
    assert np.all(q > 0) and np.all(r > 0) and np.trace(res.R_hat) == pytest.approx(3.0)
    ci = res.ci
    assert ci["level"] == 0.90
    assert np.all(np.asarray(ci["Q_rel_lo"]) <= q) and np.all(q <= np.asarray(ci["Q_rel_hi"]))
    assert np.all(np.asarray(ci["R_rel_lo"]) <= r) and np.all(r <= np.asarray(ci["R_rel_hi"]))
    assert set(res.route_checks) == {"direct", "closed_loop"}
    assert "determines K to ±" in res.reason
    d = res.to_dict()
    json.dumps(d)
    assert d["ml_lqr"]["noise_sd"] and d["methods"]["ml_lqr"]


def test_route_choice_is_recorded(prepared):
    res = analyze(prepared, AnalysisSettings(route="closed_loop"))
    assert res.route == "closed_loop"
    np.testing.assert_array_equal(res.K_hat, res.K_closed_loop)


def test_crop_outside_accepted_region_warns(prepared):
    t = prepared.t
    res = analyze(prepared, AnalysisSettings(crop=(float(t[-800]), float(t[-10])), route="direct"))
    assert "leaves the accepted region" in res.crop_warning or "no segment" in res.crop_warning
    assert res.crop_warning in res.reason


def test_short_segment_gets_status(prepared):
    t = prepared.t
    res = analyze(prepared, AnalysisSettings(crop=(float(t[1000]), float(t[1000 + 40]))))
    assert res.status == "too_short" and "wingbeats" in res.reason


@pytest.mark.slow
def test_dropouts_inside_segment_are_reported(clean_trial):
    gt = clean_trial.ground_truth
    t0, t1 = gt.straight_segments[0]
    t = clean_trial.t
    inside = np.flatnonzero((t >= t0) & (t <= t1))

    def with_dropouts(frames):
        valid = clean_trial.valid.copy()
        valid[frames] = False
        nan = np.where(valid[:, None], 1.0, np.nan)
        return dataclasses.replace(
            clean_trial,
            valid=valid,
            position=clean_trial.position * nan,
            q_body=clean_trial.q_body * nan,
        )

    # Knock out 10 of every 12 frames: no clean run of two wingbeats survives.
    holes = np.concatenate([inside[k : k + 10] for k in range(0, inside.size, 12)])
    res = analyze_trial(with_dropouts(holes), AnalysisSettings(crop=(float(t0), float(t1))))
    assert res.status == "too_short"
    assert "undefined frames" in res.reason and "two wingbeats" in res.reason
    # One 20-frame dropout mid-segment: the longest clean run is analysed, and the reason
    # says so (the analysed span is shorter than the crop).
    mid = inside[inside.size // 2]
    one = with_dropouts(np.arange(mid, mid + 20))
    res = analyze_trial(one, AnalysisSettings(crop=(float(t0), float(t1))))
    assert res.K_hat is not None and res.segment[1] - res.segment[0] < t1 - t0
    assert "longest clean run" in res.reason


@pytest.mark.slow
def test_no_segment_trial_and_rest_of_dataset(tmp_path, clean_trial, capsys):
    cfg = SynthConfig(straight_fraction=0.0)
    curvy = generate_trial(5, 1, config=cfg, straight=False)
    res = analyze_trial(curvy)
    assert res.status == "no_segment" and "no straight-flight segment" in res.reason
    assert res.route is None and res.K_hat is None  # no K̂, so no route to name
    path = tmp_path / "two.h5"
    save_dataset(path, [clean_trial, curvy])
    capsys.readouterr()
    assert main(["analyze", str(path), "--json"]) == 0

    def no_constants(c):  # strict JSON (RFC 8259) has no NaN / Infinity
        raise AssertionError(f"non-standard JSON constant {c}")

    rows = json.loads(capsys.readouterr().out, parse_constant=no_constants)
    by_id = {r["trial"]: r for r in rows}
    assert by_id[curvy.trial_id]["u0"] is None and by_id[curvy.trial_id]["route"] is None
    ok = by_id[clean_trial.trial_id]
    assert ok["route"] == "ml_lqr" and set(ok["methods"]) == {"ml_lqr", "direct", "closed_loop"}
    assert ok["Q_rel"] is not None and ok["ci"]["Q_rel_lo"] is not None

    # --pool: {trials, pooled}; one segment here, so the pooled controller is fitted to the
    # same data and likelihood as the trial's (started from the trial's estimate).
    assert main(["analyze", str(path), "--json", "--pool"]) == 0
    doc = json.loads(capsys.readouterr().out, parse_constant=no_constants)
    assert [r["trial"] for r in doc["trials"]] == [r["trial"] for r in rows]
    pooled = doc["pooled"]
    assert pooled["n_segments"] == 1 and pooled["trials"] == [clean_trial.trial_id]
    seg = ok["segment"]
    assert pooled["duration_s"] == pytest.approx(seg[1] - seg[0], rel=0.02)
    for key in ("K_hat", "Q_rel", "R_rel", "K_true", "K_error"):
        assert pooled[key] is not None
    assert np.all(np.asarray(pooled["ci"]["Q_rel_lo"]) <= np.asarray(pooled["Q_rel"]))
    assert np.asarray(pooled["K_true"]) == pytest.approx(np.asarray(ok["K_true"]))
    assert np.isfinite(pooled["K_error"]) and pooled["status"] in ("ok", "flagged")


def test_population_summary_counts_statuses(prepared):
    res = analyze(prepared, AnalysisSettings(route="direct"))
    # Known weights (Fig 15's relative diagonals are diag/Σdiag): w largest, then u.
    Q, R = np.diag([2.0, 5.0, 1.0, 2.0]), np.diag([1.0, 3.0, 4.0])
    ok = dataclasses.replace(res, trial_id="a", status="ok", Q_hat=Q, R_hat=R, u0=0.3)
    slow = dataclasses.replace(ok, trial_id="b", u0=0.2, Q_hat=np.diag([9.0, 1.0, 0.0, 0.0]))
    failed = dataclasses.replace(res, trial_id="x", status="no_segment", Q_hat=None, R_hat=None)
    pop = population_summary([ok, failed, slow])
    assert pop["n_trials"] == 3 and pop["status_counts"] == {"ok": 2, "no_segment": 1}
    assert [r["trial"] for r in pop["rows"]] == ["b", "a"]  # sorted by u0, failed left out
    row = pop["rows"][1]
    assert np.allclose(row["Q_rel"], [0.2, 0.5, 0.1, 0.2]) and np.allclose(
        row["R_rel"], [0.125, 0.375, 0.5]
    )
    assert row["largest_state"] == "w" and pop["rows"][0]["largest_state"] == "u"
    assert pop["largest_state_counts"] == {"u": 1, "w": 1, "q": 0, "theta": 0}


def test_settings_round_trip_and_errors():
    s = AnalysisSettings(crop=(0.1, 0.3), route="closed_loop", filter_kind="butterworth")
    assert AnalysisSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(ValueError, match="crop"):
        AnalysisSettings(crop=(0.3, 0.1))
    with pytest.raises(ValueError, match="route"):
        AnalysisSettings(route="sideways")
    with pytest.raises(ValueError, match="unknown field"):
        AnalysisSettings.from_dict({"colour": 1})
    # a criteria key that is not a SegmentCriteria field is named, not dropped
    with pytest.raises(ValueError, match="criteria: unknown key 'pitch_tol_deg'"):
        AnalysisSettings.from_dict({"criteria": {"pitch_tol_deg": 12.0}})
    # a bootstrap that would tie a worker up for hours is refused, the bound allowed
    from oidviz.insect.settings import MAX_BOOTSTRAP

    assert AnalysisSettings(bootstrap=MAX_BOOTSTRAP).bootstrap == MAX_BOOTSTRAP
    with pytest.raises(ValueError, match=f"bootstrap: at most {MAX_BOOTSTRAP}"):
        AnalysisSettings.from_dict({"bootstrap": 10**9})


def test_failed_stage_is_a_status_not_an_exception(prepared):
    res = analyze(prepared, AnalysisSettings(plant="/nonexistent/plant.json"))
    assert res.status == "failed" and "plant" in res.reason.lower()


@pytest.mark.slow
def test_bootstrap_interval_on_simulated_loop():
    # Bootstrap machinery on a simulated loop where the direct route is well posed.
    plant = drosophila_hydei()
    K, _ = lqr(plant.A, plant.B, np.diag([1e4, 1e4, 1.0, 100.0]), np.eye(3) * 100)
    from oidviz.insect import _bootstrap_direct

    rng = np.random.default_rng(1)
    fs, N = 7500.0, 2250
    t = np.arange(N) / fs
    g = rng.standard_normal((N, 4)) * [1.0, 1.0, 500.0, 0.0]
    x = simulate(plant.A - plant.B @ K, np.eye(4), t, g).x
    u = -x @ K.T
    ci = _bootstrap_direct(plant, x - x.mean(0), u - u.mean(0), fs, 188.7, 20, 0, "max_diagonal")
    assert ci["n_optimal"] == 20
    # u = −K x exactly: every resample gives K, so the intervals collapse onto K and onto
    # the design's relative weights (the max-diagonal inverse of an LQR gain of diagonal
    # weights returns them; tests/test_inverse.py).
    assert np.allclose(ci["K_lo"], K, rtol=1e-6, atol=1e-9)
    assert np.allclose(ci["K_hi"], K, rtol=1e-6, atol=1e-9)
    q_design = np.array([1e4, 1e4, 1.0, 100.0])
    assert np.allclose(ci["Q_rel_lo"], q_design / q_design.sum(), rtol=1e-3)
    assert np.allclose(ci["Q_rel_hi"], q_design / q_design.sum(), rtol=1e-3)
    # White input noise independent of x (no feedback into x): the K interval widens in
    # proportion to the noise (OLS standard error ∝ σ) — a 4× noise gives ≈ 4× the width.
    n = rng.standard_normal(u.shape)
    widths = []
    for sigma in (0.005, 0.02):
        un = u + sigma * n
        c = _bootstrap_direct(
            plant, x - x.mean(0), un - un.mean(0), fs, 188.7, 20, 0, "max_diagonal"
        )
        widths.append(np.median(np.asarray(c["K_hi"]) - np.asarray(c["K_lo"])))
    assert 3.0 < widths[1] / widths[0] < 5.0


@pytest.mark.parametrize(
    ("frames", "why"),
    [
        (6, r"\(6 frames, 0\.8 ms at 7500 frames/s\): too few frames for a wingbeat frequency"),
        (12, r"\(12 frames, 1\.6 ms at 7500 frames/s\): wingbeat frequency not detected: .*"
             r"the trial is shorter than two wingbeats"),
    ],
)  # fmt: skip
def test_a_trial_too_short_for_a_wingbeat_frequency_says_so(frames, why):
    # A few frames cannot give a wingbeat frequency; the reason names the trial, its length
    # and why, instead of a downstream "f_wingbeat ... got nan" or an array-shape error.
    from oidviz.io import default_dataset_path, load_trial
    from oidviz.video.render import slice_trial

    trial = slice_trial(load_trial(default_dataset_path(), "dhydei-s2018-000"), 0, frames)
    res = analyze_trial(trial)
    assert res.status == "failed"
    assert re.search("kinematics failed: ValueError: trial 'dhydei-s2018-000' " + why, res.reason)
    assert "nan" not in res.reason and "expected shape" not in res.reason
