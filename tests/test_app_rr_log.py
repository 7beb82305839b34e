"""rerun logging of the app, written to a FileSink and read back with rerun's RrdReader."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rerun")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from oidviz.app import compute  # noqa: E402
from oidviz.app.blueprint import INPUT_LABELS, STATE_LABELS  # noqa: E402
from oidviz.app.compute import criteria_signals  # noqa: E402
from oidviz.app.rr_figures import log_microquad, log_population  # noqa: E402
from oidviz.app.rr_log import (  # noqa: E402
    log_trial_failure,
    log_trial_kinematics,
    log_trial_result,
    weight_bars,
)
from oidviz.app.rr_session import RerunSession  # noqa: E402
from oidviz.app.rr_text import values_markdown  # noqa: E402

from .app_rrd import (  # noqa: E402
    active_tab,
    blueprint_tabs,
    generate,
    latest_static,
    read_blueprint,
    read_chunks,
    read_rrd,
    rows,
    settings_versions,
    tab_views,
    view_entities,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("ds") / "d.h5", trials=1, seed=4)


def _settings(data, crop):
    return compute.gui_default_settings(data, crop)


# ---------------------------------------------------------------------------------------------
# A trial and results built by hand (no dataset): what the logging does with each field


def _fake_data(trial_id="T", n=200, fs=1000.0):
    t = np.arange(n) / fs
    body = SimpleNamespace(
        t=t, u=0.3 + 0.01 * np.sin(40 * t), w=0.01 * np.cos(40 * t), q=0.1 * np.sin(20 * t),
        theta=0.8 + 0.01 * np.sin(10 * t), r=0.05 * np.sin(5 * t), defined=np.ones(n, bool),
    )  # fmt: skip
    return SimpleNamespace(trial=SimpleNamespace(trial_id=trial_id), body=body)


def _fake_result(data, k=1.0, qr=True, crop=(0.05, 0.15)):
    t = data.body.t
    inside = (t >= crop[0]) & (t <= crop[1])
    ts = t[inside]
    x = np.column_stack([k * np.sin(ts * (i + 1)) for i in range(4)])
    K = k * np.arange(12.0).reshape(3, 4)
    return SimpleNamespace(
        segmentation=None, segment=crop, t_seg=ts, x_seg=x, x_sim=0.9 * x,
        u_seg=x[:, :3], K_hat=K, Q_hat=np.diag([1.0, 2.0, 3.0, 4.0]) if qr else None,
        R_hat=np.diag([0.5, 1.0, 1.5]) if qr else None, ci={},
    )  # fmt: skip


REL = {"Q": [0.1, 0.2, 0.3, 0.4], "R": [0.2, 0.3, 0.5]}
CI = {  # bootstrap-style intervals (insect._bootstrap keys)
    "level": 0.95, "route": "direct", "n_resamples": 50,
    "Q_rel_lo": [0.05, 0.15, 0.25, 0.35], "Q_rel_hi": [0.15, 0.25, 0.35, 0.45],
    "R_rel_lo": [0.1, 0.2, 0.4], "R_rel_hi": [0.3, 0.4, 0.6],
    "K_lo": (np.arange(12.0).reshape(3, 4) - 0.5).tolist(),
    "K_hi": (np.arange(12.0).reshape(3, 4) + 0.5).tolist(),
}  # fmt: skip


def _summary(result, rel=REL, ci=None, status="ok"):
    """A summary in the keys of oidviz.summary.FIELDS (what compute.result_summary gives)."""
    s = {
        "status": status, "Q_rel": None if rel is None else rel["Q"],
        "R_rel": None if rel is None else rel["R"], "K_hat": result.K_hat.tolist(),
        "Q_hat": None if result.Q_hat is None else result.Q_hat.tolist(),
        "R_hat": None if result.R_hat is None else result.R_hat.tolist(),
        "inverse_status": "optimal" if rel else "infeasible", "segment": list(result.segment),
    }  # fmt: skip
    if ci is not None:
        s.update({k: v for k, v in ci.items() if k.endswith(("_lo", "_hi"))})
        s["interval_level"] = ci.get("level")
        s["interval_notes"] = {k: v for k, v in ci.items() if not k.endswith(("_lo", "_hi"))}
    return s


def _bars(chunks, parent, which=None):
    """The bar chart of each entity under ``parent`` as a latest-at view shows it (or its
    row ``which``, in logging order): ``{name: (values, abscissa)}``, None when hidden."""
    out = {}
    for ent in {c["entity"] for c in chunks if "BarChart:values" in c["columns"]}:
        if not ent.startswith(parent + "/"):
            continue
        if which is None:
            vals = latest_static(chunks, ent, "BarChart:values")
            absc = latest_static(chunks, ent, "BarChart:abscissa")
        else:
            vals = rows(chunks, ent, "BarChart:values")[which]
            absc = rows(chunks, ent, "BarChart:abscissa")[which]
        out[ent[len(parent) + 1 :]] = (
            None if vals is None else (vals[0]["buffer"], absc[0]["buffer"])
        )
    return out


def test_weight_bars_one_entity_per_name_and_interval_either_side():
    bars = weight_bars(REL["Q"], CI["Q_rel_lo"], CI["Q_rel_hi"])
    assert list(bars) == list(STATE_LABELS) + ["ci_lo", "ci_hi"]
    for i, name in enumerate(STATE_LABELS):
        assert bars[name].values.as_arrow_array().to_pylist()[0]["buffer"] == [REL["Q"][i]]
    lo = bars["ci_lo"].abscissa.as_arrow_array().to_pylist()[0]["buffer"]
    np.testing.assert_allclose(lo, np.arange(4) - 0.33)  # left of each bar
    assert list(weight_bars(REL["R"], labels=INPUT_LABELS, colors=[[0, 0, 0]] * 3)) == list(
        INPUT_LABELS
    )  # no interval: no interval series
    with pytest.raises(ValueError, match="expected 4 values"):
        weight_bars([0.5, 0.5])


def test_bars_named_by_state_and_input_with_interval_then_cleared(tmp_path):
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    data = _fake_data()
    r1 = _fake_result(data)
    log_trial_result(session, data, r1, _summary(r1, ci=CI), {"crop": [0.05, 0.15]}, 1)
    r2 = _fake_result(data, k=2.0)
    log_trial_result(session, data, r2, _summary(r2), {"crop": [0.05, 0.15]}, 2)
    # What was logged, read from the live (footerless) stream before close compacts it.
    session.rec.flush(timeout_sec=10.0)
    chunks = read_chunks(session.live_path)
    session.close()
    # The finalised file keeps a static entity's latest value only: what the viewer shows.
    final = [
        v[0] for v in rows(read_chunks(session.path), "/trial/T/oid/values", "TextDocument:text")
    ]
    assert len(final) == 1 and "analysis v2" in final[0]
    # The last analysis has no interval: the bars are its own, the interval series are empty.
    q = _bars(chunks, "/trial/T/oid/Q_diag")
    assert {n: v[0] for n, v in q.items() if v} == {
        name: [REL["Q"][i]] for i, name in enumerate(STATE_LABELS)
    }
    assert q["ci_lo"] is None and q["ci_hi"] is None
    r = _bars(chunks, "/trial/T/oid/R_diag")
    assert sorted(n for n, v in r.items() if v) == sorted(INPUT_LABELS)
    # The first analysis carried them: thin bars at i - 0.33 and i + 0.33.
    q1 = _bars(chunks, "/trial/T/oid/Q_diag", which=0)
    np.testing.assert_allclose(q1["ci_hi"][0], CI["Q_rel_hi"])
    np.testing.assert_allclose(q1["ci_lo"][1], np.arange(4) - 0.33)
    texts = [v[0] for v in rows(chunks, "/trial/T/oid/values", "TextDocument:text")]
    assert "95 % interval low" in texts[0] and "0.35" in texts[0]  # Q_rel_lo[3]
    assert all(n in texts[0] for n in ("θ", "β_c", "φ_off", "Φ"))
    assert "interval" not in texts[-1] and "analysis v2" in texts[-1]


def test_values_markdown_reads_intervals_defensively():
    result = _fake_result(_fake_data())
    s = _summary(result)
    # an ML route's intervals: other level, no route or resample count, no K interval
    ci = {"level": 0.9, "Q_rel_lo": [0.0] * 4, "Q_rel_hi": [1.0] * 4}
    text = values_markdown("T", 3, s, ci, running=False)
    assert "90 % interval low" in text and "diag R̂" in text
    assert text.count("interval low") == 1  # Q only: R has no interval keys
    assert "[" not in text.split("**K̂**")[1].split("**Q̂**")[0]  # K̂ without brackets
    assert "Q̂ and R̂ follow" in values_markdown("T", 3, s, {}, running=True)
    none = values_markdown("T", 3, _summary(result, rel=None), {}, running=False)
    assert "no Q̂/R̂: infeasible" in none


def _microquad_summary(**fields):
    """A ``MicroquadCase.to_dict()``-shaped summary of a run that succeeded (no reasons)."""
    design = [0.5, 0.5, 0.25, 0.05, 0.05]  # diag(10, 10, 5, 1, 1) / 20 (Eq 19)
    s = dict(noise=0.0, seed=0, K_true=[1.0, 2.0, 3.0, 4.0, 5.0], K_hat=[1.0, 2.0, 3.0, 4.0, 5.0],
             K_max_deviation_pct=0.0, QR_design=design, QR_hat=design, QR_mean_error_pct=0.0,
             inverse_status="ok", inverse_reason="", status="ok", reason="")  # fmt: skip
    return {**s, **fields}


def test_microquad_report_leaves_empty_reasons_out(tmp_path):
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    log_microquad(session, _microquad_summary(), session.next_version("microquad"))
    failed = _microquad_summary(
        QR_hat=None, inverse_status="failed", inverse_reason="gain not stabilising"
    )
    log_microquad(session, failed, session.next_version("microquad"))
    session.close()
    texts = [
        v[0] for v in rows(read_chunks(session.path), "/microquad/report", "TextDocument:text")
    ]
    assert len(texts) == 2
    ok, bad = texts
    for text in texts:
        assert not [line for line in text.splitlines() if line.rstrip().endswith(":")], text
        assert "* **status**: ok" in text
    assert "reason" not in ok  # neither inverse_reason nor reason: both empty
    assert "* **inverse_reason**: gain not stabilising" in bad and "* **reason**" not in bad
    assert "* **QR_hat**: —" in bad


def test_recompute_keeps_blueprint_and_shows_only_the_latest(tmp_path):
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    data = _fake_data()
    assert session.blueprints_sent == 1  # the layout before any trial
    for v in (1, 2, 3):
        res = _fake_result(data, k=float(v), crop=(0.01 * v, 0.1 + 0.01 * v))
        log_trial_result(session, data, res, _summary(res), {"crop": list(res.segment)}, v)
    assert session.blueprints_sent == 2  # one for the trial, none per recompute
    log_trial_failure(session, "T", 4, "kaboom")
    other = _fake_data("U")
    res = _fake_result(other)
    log_trial_result(session, other, res, _summary(res), {"crop": None}, 1)
    assert session.blueprints_sent == 3 and session.focused == "U"
    session.close()
    chunks = read_chunks(session.path)
    bp = read_blueprint(session.path)  # the last one sent: trial U
    assert [n for n, _ in blueprint_tabs(bp)][:4] == [
        "body states + criteria", "wing kinematics", "identified model", "K̂ Q̂ R̂"
    ]  # fmt: skip
    assert active_tab(bp) == "body states + criteria" and bp["timeline"] == "time"
    # Trial T after the failure: no analysis series left, K̂/Q̂/R̂ cleared, the report says why.
    for ent, what in view_entities(
        chunks, {"cls": "TimeSeries", "query": ["/trial/T/model/**"], "origin": "/"}, "time"
    ).items():
        assert what == "retired", ent
    tensors = view_entities(
        chunks, {"cls": "Tensor", "query": ["/trial/T/oid/**"], "origin": "/"}, "time"
    )
    assert {e: s for e, s in tensors.items() if not e.endswith("colour_scale")} == {
        "/trial/T/oid/K_hat": "retired", "/trial/T/oid/Q_hat": "retired",
        "/trial/T/oid/R_hat": "retired",
    }  # fmt: skip
    assert "FAILED" in rows(chunks, "/trial/T/report", "TextDocument:text")[-1][0]
    # Trial U: every view of its tabs shows data on `time`; time series only of v1.
    for name, tab in blueprint_tabs(bp)[:4]:
        for view in tab_views(bp, tab):
            ents = view_entities(chunks, view, bp["timeline"])
            if name in ("body states + criteria", "wing kinematics"):
                continue  # no kinematics logged for the hand-made trial
            assert "data" in ents.values(), (name, view["name"], ents)
    # Non-temporal results carry no timeline at all (static): shown on whichever is active.
    for ch in chunks:
        if ch["entity"].startswith(
            ("/trial/U/oid", "/trial/U/report", "/microquad", "/population")
        ):
            assert ch["static"], ch["entity"]


def test_population_bars_at_u0_with_interval_when_rows_have_one(tmp_path):
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    rows = [
        {"trial_id": "b", "u0": 0.5, "Q": [0.4, 0.3, 0.2, 0.1], "R": [0.6, 0.3, 0.1]},
        {"trial_id": "a", "u0": 0.3, "Q": [0.1, 0.2, 0.3, 0.4], "R": [0.2, 0.3, 0.5],
         "ci": {"Q_rel_lo": [0.0] * 4, "Q_rel_hi": [0.9] * 4}},
    ]  # fmt: skip
    log_population(session, rows, 1)
    log_population(session, rows[:1], 2)  # a trial un-curated: its bar disappears
    session.close()
    chunks = read_chunks(session.path)
    first = _bars(chunks, "/population", which=0)
    assert first["Q_u"] == ([0.1, 0.4], [300.0, 500.0])  # sorted by u0, mm/s
    assert first["Q_u/ci_lo"][0] == [0.0]  # only trial a has an interval
    last = _bars(chunks, "/population")
    assert last["Q_u"] == ([0.4], [500.0]) and last["Q_u/ci_lo"] is None
    assert last["R_phi_off"] == ([0.1], [500.0])


def test_pooled_controller_drawn_beside_the_trials_and_reported(tmp_path):
    # Fig 15 with a pooled estimate: a black bar at the segments' mean u0 (mm/s) with its
    # 90 % interval either side, the report's pooled table and hierarchical rows; the next
    # figure without one hides the pooled bars (nothing stale).
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    trial_rows = [{"trial_id": "a", "u0": 0.3, "Q": [0.1, 0.2, 0.3, 0.4], "R": [0.2, 0.3, 0.5]}]
    pooled = {
        "status": "ok", "n_segments": 2, "duration_s": 0.61, "noise_mode": "per_segment",
        "u0": 0.32, "Q_rel": [0.25, 0.7, 0.0, 0.05], "R_rel": [0.1, 0.4, 0.5], "K_rel_sd": 0.2,
        "ci": {"Q_rel_lo": [0.2, 0.6, 0.0, 0.01], "Q_rel_hi": [0.3, 0.8, 0.001, 0.1],
               "R_rel_lo": [0.05, 0.3, 0.4], "R_rel_hi": [0.2, 0.5, 0.6]},
        "hierarchical": {"tau": 0.05, "trials": [
            {"trial_id": "a", "status": "ok", "Q_rel": [0.24, 0.71, 0.0, 0.05],
             "R_rel": [0.1, 0.4, 0.5]}]},
    }  # fmt: skip
    log_population(session, trial_rows, 1, pooled=pooled)
    log_population(session, trial_rows, 2)
    session.close()
    chunks = read_chunks(session.path)
    first = _bars(chunks, "/population", which=0)
    assert first["Q_w/pooled"] == ([0.7], [320.0])
    lo, hi = first["Q_w/pooled/ci_lo"], first["Q_w/pooled/ci_hi"]
    assert lo[0] == [0.6] and hi[0] == [0.8] and lo[1][0] < 320.0 < hi[1][0]
    assert first["R_phi_off/pooled"] == ([0.5], [320.0])
    report = rows(chunks, "/population/report", "TextDocument:text")[0][0]
    assert "pooled controller: ok — 2 segment(s), 0.61 s of flight" in report
    assert "| pooled | 0.25 | 0.7 | 0 | 0.05 | 0.1 | 0.4 | 0.5 |" in report
    assert "| 90 % low | 0.2 | 0.6 |" in report and "τ = 0.05" in report
    assert "| a | 0.24 | 0.71 |" in report
    last = _bars(chunks, "/population")
    assert last["Q_w/pooled"] is None and last["Q_w/pooled/ci_lo"] is None
    assert "pooled" not in rows(chunks, "/population/report", "TextDocument:text")[-1][0]


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(
    pitch=st.floats(3.0, 20.0),
    speed=st.floats(0.03, 0.2),
    smooth=st.sampled_from([0.0, 1.0, 2.5]),
    reference=st.sampled_from(["trial", "segment"]),
)
def test_accepted_segments_stay_inside_their_bands(dataset, pitch, speed, smooth, reference):
    """What the criteria test is what is plotted: on the signals :func:`criteria_signals`
    returns, every accepted segment lies inside its own bands (Sect 4.2 criteria)."""
    from oidviz.segments import SegmentCriteria, straight_segments_from_body

    data = compute.TrialStore(dataset).get(compute.TrialStore(dataset).ids[0])
    crit = SegmentCriteria.from_degrees(
        pitch, speed, reference=reference, min_wingbeats=5.0, smooth_wingbeats=smooth
    )
    seg = straight_segments_from_body(data.body, data.f_wingbeat, crit)
    sig = criteria_signals(data.body, seg.f_wingbeat, crit)
    assert seg.accepted  # the synthetic trial is straight flight: never vacuous
    for c in seg.accepted:
        u = sig["u"][c.start : c.stop]
        th = sig["theta"][c.start : c.stop]
        assert np.all(np.abs(u - c.u0) <= speed * c.u0 + 1e-12), (c, np.abs(u - c.u0).max())
        assert np.all(np.abs(th - c.theta_mean) < math.radians(pitch)), c
        r = sig["r"][c.start : c.stop]
        assert np.all(~(np.abs(r) > crit.yaw_rate_max)), c
        if reference == "trial":
            assert c.u0 == seg.u0 and c.theta_mean == seg.theta_mean


@pytest.mark.slow
def test_versions_kinematics_and_values_round_trip(dataset, tmp_path):
    store = compute.TrialStore(dataset)
    tid = store.ids[0]
    data = store.get(tid)
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    log_trial_kinematics(session, data)
    crops = [None, (0.1, 0.35), (0.2, 0.6)]
    expected = {}
    for crop in crops:
        s = _settings(data, crop)
        r = compute.analyze(data, s)
        summ = compute.result_summary(r, data, s)
        v = session.next_version(tid)
        log_trial_result(session, data, r, summ, compute.settings_to_dict(s), v)
        expected[v] = (crop, summ)
    _, mq = compute.run_microquad_case([10, 10, 5, 1, 1], 20.0, 0.0)
    log_microquad(session, mq, session.next_version("microquad"))
    log_population(
        session,
        [{"trial_id": "a", "u0": 0.3, "Q": [0.1, 0.2, 0.3, 0.4], "R": [0.2, 0.3, 0.5]}],
        session.next_version("population"),
    )
    session.close()
    assert session.blueprints_sent == 2  # before any trial, then the trial: not per recompute

    rrd = read_rrd(session.path)
    # Kinematics: one value per defined frame, in degrees (round trip of send_columns).
    phi = rrd[f"/trial/{tid}/wing/left/phi"]["Scalars:scalars"]
    ref = np.degrees(data.wings.left.phi)
    ref = ref[np.isfinite(ref)]
    assert len(phi) == ref.size
    np.testing.assert_allclose([p[0] for p in phi], ref)
    # One settings record per version, each with its own crop and its own K̂ (no overwrite).
    got = settings_versions(rrd, tid)
    assert sorted(got) == [1, 2, 3]
    for v, (crop, summ) in expected.items():
        if crop is None:
            assert all(math.isnan(c) for c in got[v]["crop"])
        else:
            assert got[v]["crop"] == pytest.approx(list(crop))
        assert got[v]["status"] == summ["status"]
        np.testing.assert_allclose(got[v]["K_hat"], summ["K_hat"])
        assert got[v]["Q_rel"] == summ["Q_rel"] and got[v]["R_rel"] == summ["R_rel"]
        assert got[v]["segment"] == pytest.approx(summ["segment"])
    assert not np.allclose(got[2]["K_hat"], got[3]["K_hat"])  # other crop, other K̂
    # The model fit of v3 is what the views show; v1 and v2 are retired (static shadow).
    chunks = read_chunks(session.path)
    fit = view_entities(
        chunks, {"cls": "TimeSeries", "query": [f"/trial/{tid}/model/**"], "origin": "/"}, "time"
    )
    assert {e.rsplit("/", 1)[1] for e, s in fit.items() if s == "data"} == {"v3"}
    assert {e.rsplit("/", 1)[1] for e, s in fit.items() if s == "retired"} == {"v1", "v2"}
    # The criteria did not change: their series were drawn once (v1) and stay.
    crit = view_entities(
        chunks, {"cls": "TimeSeries", "query": [f"/trial/{tid}/criteria/**"], "origin": "/"},
        "time",
    )  # fmt: skip
    assert crit and set(crit.values()) == {"data"}
    assert {e.rsplit("/", 1)[1] for e in crit} == {"v1"}
    # Fig 14 bars: the design Q/R of Eq 19 (analytic: diag(10,10,5,1,1)/20) and Q̂/R̂ per state.
    design = _bars(chunks, "/microquad/QR")["design"][0]
    np.testing.assert_allclose(design, np.array([10, 10, 5, 1, 1]) / 20.0)
    # Each state's Q̂/R̂ bar reads back as the value logged (float64, bit for bit), beside its
    # design bar; the noise-free inverse of the exact Eq 20 gain recovers the design ratio.
    hats = _bars(chunks, "/microquad/QR/hat")
    states = ["x_i", "x", "u", "q", "theta"]  # Eq 18 state order
    assert sorted(hats) == sorted(states)
    for i, name in enumerate(states):
        values, abscissa = hats[name]
        assert values == [mq["QR_hat"][i]], name
        assert abscissa == pytest.approx([i + 0.2]), name
    np.testing.assert_allclose(mq["QR_hat"], np.array([10, 10, 5, 1, 1]) / 20.0, rtol=1e-6)
    # The record of the run: the design and Q̂/R̂ as logged, decoded from its JSON.
    rec = rrd["/microquad/v1/QR_design"]
    assert json.loads(rec["QR_design_json"][-1][0]) == list(mq["QR_design"])
    assert json.loads(rec["QR_hat_json"][-1][0]) == list(mq["QR_hat"])
    # Fig 15: one bar per relative weight at the row's u0 (0.3 m/s drawn at 300 mm/s), each the
    # value logged for it.
    pop = _bars(chunks, "/population")
    weights = dict(Q_u=0.1, Q_w=0.2, Q_q=0.3, Q_theta=0.4, R_Phi=0.2, R_beta_c=0.3, R_phi_off=0.5)
    assert set(pop) == set(weights)
    for name, w in weights.items():
        values, abscissa = pop[name]
        assert values == [w], name
        assert abscissa == pytest.approx([300.0]), name
    report = rrd["/population/report"]["TextDocument:text"][-1][0]
    assert "| a | 300 | 0.1 | 0.2 | 0.3 | 0.4 | 0.2 | 0.3 | 0.5 |" in report


@pytest.mark.slow
def test_fast_preview_matches_full_analysis(dataset, tmp_path, monkeypatch):
    """The fast stages logged first (segment, filter, K̂) are the full analysis' own: the
    slow stage completes them (one computation per crop) and is logged to the same version.

    Direct route: the inverse adds Q̂/R̂. Default route (ml_lqr): the preview shows the direct
    K̂ while the fit runs; the fit's K̂ and model fit are logged again in that version
    (leaves ``.../fit/v<k>``), which retire the preview's; the segment's leaves stay."""
    from oidviz.app import pipeline
    from oidviz.app.pipeline import run_analysis

    monkeypatch.setattr(pipeline, "PREVIEW_DELAY_S", 0.0)  # every preview reaches rerun
    store = compute.TrialStore(dataset)
    data = store.get(store.ids[0])
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    seen, finals = [], []
    cases = [("direct", None), ("direct", (0.1, 0.35)), ("ml_lqr", (0.2, 0.6))]
    assert compute.GUI_DEFAULTS["route"] == "ml_lqr"
    for route, crop in cases:
        s = _settings(data, crop).replace(route=route)
        stages = compute.fast_stages(data, s)
        preview = stages.result
        assert preview.status == "preview" and preview.Q_hat is None
        done = compute.analyze(data, s, stages=stages)
        fresh = compute.analyze(data, s)  # the whole analysis in one go
        # the completed result carries the preview's fast stages, not a recomputation
        assert done.x_seg is preview.x_seg and done.K_direct is preview.K_direct
        assert tuple(done.segment) == tuple(preview.segment)
        assert (done.K_hat is preview.K_hat) == (route == "direct")
        # ... and is what the whole analysis gives
        assert done.status == fresh.status and done.route == fresh.route
        np.testing.assert_array_equal(done.K_hat, fresh.K_hat)
        np.testing.assert_array_equal(done.Q_hat, fresh.Q_hat)
        np.testing.assert_array_equal(done.R_hat, fresh.R_hat)
        version, result, summary, times = run_analysis(
            session, data, s, on_preview=lambda *a: seen.append(a[2])
        )
        assert result.status == fresh.status
        finals.append(version)
        assert seen[-1] == version  # preview and slow stage logged to the same version
        live = session.live_leaves(store.ids[0], "fit")
        tag = "fit/" if route == "ml_lqr" else ""
        assert live and all(p.endswith(f"/{tag}v{version}") for p in live), live
        # the segment's leaves are the preview's: the fit does not log them again
        live = session.live_leaves(store.ids[0], "segment")
        assert live and all(p.endswith(f"/v{version}") and "/fit/" not in p for p in live)
    session.close()
    # one version per crop, each with its settings record
    got = settings_versions(read_rrd(session.path), store.ids[0])
    assert sorted(got) == finals == list(range(1, len(cases) + 1))


@pytest.mark.slow
def test_a_quick_slow_stage_reaches_rerun_whole(dataset, tmp_path, monkeypatch):
    """The preview goes to rerun only when the slow stage outlasts PREVIEW_DELAY_S: a quicker
    one is logged as one whole version (no ``fit/`` leaves, no retired preview leaves), the
    GUI still gets the preview; a slower one logs the preview, then its completion."""
    from oidviz.app import pipeline

    store = compute.TrialStore(dataset)
    data = store.get(store.ids[0])
    s = _settings(data, (0.2, 0.6)).replace(route="ml_lqr")
    for delay, tag in ((1e9, ""), (0.0, "fit/")):
        monkeypatch.setattr(pipeline, "PREVIEW_DELAY_S", delay)
        session = RerunSession(tmp_path / tag.strip("/") / "run", grpc_port=0, web_port=None)
        seen = []
        version, result, _, times = pipeline.run_analysis(
            session, data, s, on_preview=lambda *a, seen=seen: seen.append(a[2])
        )
        assert times["preview"] and seen == [version] and result.K_hat is not None
        live = session.live_leaves(store.ids[0], "fit")
        assert live and all(p.endswith(f"/{tag}v{version}") for p in live), live
        session.close()
        paths = set(read_rrd(session.path))
        fit_paths = {p for p in paths if "/fit/" in p}
        assert bool(fit_paths) == (tag == "fit/"), sorted(fit_paths)
