"""rerun logging of the app, written to a FileSink and read back with rerun's RrdReader."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rerun")

from oidviz.app import compute  # noqa: E402
from oidviz.app.rr_log import (  # noqa: E402
    RerunSession,
    log_microquad,
    log_population,
    log_trial_kinematics,
    log_trial_result,
)

from .app_rrd import generate, read_rrd, settings_versions  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("ds") / "d.h5", trials=1, seed=4)


def _settings(data, crop):
    return compute.gui_default_settings(data, crop)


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
        summ = compute.result_summary(r)
        v = session.next_version(tid)
        log_trial_result(session, data, r, summ, compute.settings_to_dict(s), v)
        expected[v] = (crop, summ)
    mq_case, mq = compute.run_microquad_case([10, 10, 5, 1, 1], 20.0, 0.0)
    log_microquad(session, mq, session.next_version("microquad"))
    log_population(
        session,
        [{"trial_id": "a", "u0": 0.3, "Q": [0.1, 0.2, 0.3, 0.4], "R": [0.2, 0.3, 0.5]}],
        session.next_version("population"),
    )
    session.close()

    rrd = read_rrd(session.path)
    # Kinematics: one value per defined frame, in degrees (round trip of send_columns).
    phi = rrd[f"/trial/{tid}/wing/left/phi"]["Scalars:scalars"]
    ref = np.degrees(data.wings.left.phi)
    ref = ref[np.isfinite(ref)]
    assert len(phi) == ref.size
    np.testing.assert_allclose([p[0] for p in phi], ref)
    # One settings entity per version, each with its own crop and its own K̂ (no overwrite).
    got = settings_versions(rrd, tid)
    assert sorted(got) == [1, 2, 3]
    for v, (crop, summ) in expected.items():
        if crop is None:
            assert all(math.isnan(c) for c in got[v]["crop"])
        else:
            assert got[v]["crop"] == pytest.approx(list(crop))
        assert got[v]["status"] == summ["status"]
        np.testing.assert_allclose(got[v]["K_hat"], summ["K_hat"])
        assert got[v]["QR"] == summ["QR_diag_rel"]
        assert got[v]["segment"] == pytest.approx(summ["segment"])
    assert not np.allclose(got[2]["K_hat"], got[3]["K_hat"])  # other crop, other K̂
    # Fig 14 bars: the design Q/R of Eq 19 (analytic: diag(10,10,5,1,1)/20) and Q̂/R̂.
    design = rrd["/microquad/v1/QR_design"]["BarChart:values"]
    assert design, "design bar chart logged"
    assert "/microquad/v1/QR_hat" in rrd
    assert "/population/v1/Q_u" in rrd and "/population/v1/report" in rrd
    # Versioned paths only: every settings-dependent entity lives under v<k>.
    assert not [e for e in rrd if e.startswith(f"/trial/{tid}/oid")]
    # A blueprint store was written too.
    from rerun.chunk import RrdReader

    assert RrdReader(str(session.path)).blueprints()


@pytest.mark.slow
def test_fast_preview_matches_full_analysis(dataset, tmp_path):
    """The fast stages logged first (segment, filter, K̂) are the full analysis' own."""
    from oidviz.app.server import run_analysis

    store = compute.TrialStore(dataset)
    data = store.get(store.ids[0])
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    seen = []
    for crop in [None, (0.1, 0.35), (0.2, 0.6)]:
        s = _settings(data, crop)
        preview = compute.analyze_fast(data, s)
        full = compute.analyze(data, s)
        if preview is not None:
            assert compute.same_fast_stages(preview, full)
            assert (preview.x_sim is None) == (full.x_sim is None)
        version, result, summary, times = run_analysis(
            session, data, s, on_preview=lambda *a: seen.append(a[2])
        )
        assert result.status == full.status
        if preview is not None:
            assert seen[-1] == version  # preview and inverse logged to the same version
    session.close()
    got = settings_versions(read_rrd(session.path), store.ids[0])
    assert sorted(got) == list(range(1, 4))
