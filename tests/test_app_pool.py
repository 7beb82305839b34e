"""The Population tab's pooled controller: one controller for the curated trials, drawn in
Fig 15 and reported with each trial shrunk toward it (the app's half of structured OID's
pooling)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

pytest.importorskip("viser")

from oidviz.app import compute  # noqa: E402

from .app_rrd import free_port, read_chunks, rows  # noqa: E402


@pytest.mark.slow
def test_pool_the_curated_trials_draws_and_reports_one_controller(tmp_path):
    from oidviz.app.server import App
    from oidviz.io import default_dataset_path

    ds = tmp_path / "d.h5"
    shutil.copy(default_dataset_path(), ds)
    app = App(ds, port=free_port(), rerun_grpc_port=free_port(), rerun_web_port=None,
              sessions_dir=tmp_path / "s")  # fmt: skip
    try:
        with pytest.raises(ValueError, match="noise: expected one of"):
            app.pool_population("per_fly")
        assert app.pool_population("shared")["status"] == "no_segment"  # nothing curated
        curated = []
        for tid in ("dhydei-s2018-003", "dhydei-s2018-006"):
            data = app.store.get(tid)
            settings = compute.gui_default_settings(data)  # the ml_lqr route
            res = compute.analyze(data, settings)
            assert res.Q_hat is not None, res.reason
            app.remember_result(tid, res)
            app.project.update(
                tid, curated=True, settings=compute.settings_to_dict(settings),
                last=compute.result_summary(res, data, settings),
            )  # fmt: skip
            curated.append(res)
        pooled = app.pool_population("shared")
        assert pooled["status"] in ("ok", "flagged"), pooled.get("reason")
        assert pooled["n_segments"] == 2 and pooled["trials"] == [r.trial_id for r in curated]
        assert pooled["u0"] == pytest.approx(np.mean([r.u0 for r in curated]))
        hier = pooled["hierarchical"]
        assert [t["trial_id"] for t in hier["trials"]] == pooled["trials"]
        stopped = app.pool_population("shared", should_stop=lambda: True)
        assert stopped["status"] == "cancelled"
        # Every report logged, read from the live (footerless) stream: the finalised file
        # keeps a static entity's latest value only.
        app.session.rec.flush(timeout_sec=10.0)
        chunks = read_chunks(app.session.live_path)
    finally:
        app.close()
    final = [r[0] for r in rows(read_chunks(app.session.path), "/population/report",
                                "TextDocument:text")]  # fmt: skip
    assert len(final) == 1 and "| pooled |" in final[0]  # what the viewer shows
    reports = [r[0] for r in rows(chunks, "/population/report", "TextDocument:text")]
    assert any("## pooled controller: no_segment — 0 segment(s)" in r for r in reports)
    pooled_reports = [r for r in reports if "| pooled |" in r]
    assert len(pooled_reports) == 1  # the cancelled run draws nothing
    assert "2 segment(s)" in pooled_reports[0] and "noise levels shared" in pooled_reports[0]
    q = pooled["Q_rel"]
    assert f"| pooled | {q[0]:.3g} | {q[1]:.3g} |" in pooled_reports[0]
