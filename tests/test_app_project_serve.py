"""The app with a damaged or unwritable project file: it starts, says so, and the rest works."""

from __future__ import annotations

import json
import shutil

import pytest

pytest.importorskip("viser")

from .app_rrd import free_port, generate  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("ds") / "d.h5", trials=2, seed=2)


def _app(dataset, tmp_path):
    from oidviz.app.server import App

    return App(dataset, port=free_port(), rerun_grpc_port=free_port(), rerun_web_port=None,
               sessions_dir=tmp_path / "s", cache_size=1)  # fmt: skip


def test_bad_project_entry_reported_rest_loads(dataset, tmp_path, capsys):
    from oidviz.app.project import project_path_for
    from oidviz.app.status import trial_label
    from oidviz.io import read_summary

    ds = tmp_path / dataset.name
    shutil.copy(dataset, ds)
    t0, t1 = (s["trial_id"] for s in read_summary(ds))
    good = {"curated": True, "segment": [0.1, 0.2], "saved": 1.0,
            "last": {"status": "ok", "n_accepted": 2, "u0": 0.3}}  # fmt: skip
    doc = {"schema": "oidviz-project", "version": 2,
           "trials": {t0: good, t1: {**good, "last": "oops"}}}  # fmt: skip
    project_path_for(ds).write_text(json.dumps(doc))
    app = _app(ds, tmp_path)
    try:
        assert list(app.project.trials()) == [t0]
        assert len(app.project_notes) == 1
        assert f"trials.{t1}.last: expected an object" in app.project_notes[0]
        assert "oidviz serve: project: " in capsys.readouterr().out  # said in the log
        info = {s["trial_id"]: s for s in app.store.summary}
        assert "ok" in trial_label(info[t0], app.project.trial(t0))
        assert "not run" in trial_label(info[t1], app.project.trial(t1))
    finally:
        app.close()
    # the bad entry is still in the file, as it was
    assert json.loads(project_path_for(ds).read_text())["trials"][t1]["last"] == "oops"


def test_unwritable_project_folder_said_once_analysis_state_kept(dataset, tmp_path, monkeypatch):
    import oidviz.app.server as server

    blocker = tmp_path / "blocker"
    blocker.write_text("")
    blocked = blocker / "p.oidviz.json"  # its folder is a file: nothing can be written there
    monkeypatch.setattr(server, "project_path_for", lambda _ds: blocked)
    app = _app(dataset, tmp_path)
    try:
        assert len(app.project_notes) == 1
        note = app.project_notes[0]
        assert note.startswith(f"{blocked}: cannot write the project file (")
        assert "analysis works" in note
        # what every analysis does: record a draft (no error, kept in memory)
        assert app.project.set_draft("x", settings={"crop": None})
        assert app.project.draft("x") is not None
    finally:
        app.close()


def test_old_shape_curated_record_reaches_fig15_and_the_exports(dataset, tmp_path):
    """A curated record saved by the app before it used oidviz.summary.TrialSummary
    (``QR_diag_rel`` and ``ci``) is not lost: Fig 15 draws its weights and intervals and
    both exports carry them, with its settings and segment, under the keys of FIELDS (the
    numbers are the record's own)."""
    from oidviz.app import compute
    from oidviz.app.project import project_path_for
    from oidviz.batch.table import read_rows
    from oidviz.io import read_summary
    from oidviz.summary import file_sha256, settings_hash

    ds = tmp_path / dataset.name
    shutil.copy(dataset, ds)
    t0 = read_summary(ds)[0]["trial_id"]
    settings = compute.settings_to_dict(compute.default_settings().replace(crop=(0.1, 0.3)))
    ci = {
        "level": 0.9,
        "Q_rel_lo": [0.05, 0.15, 0.25, 0.35],
        "Q_rel_hi": [0.15, 0.25, 0.35, 0.45],
        "R_rel_lo": [0.2] * 3,
        "R_rel_hi": [0.4] * 3,
    }
    old = {
        "status": "ok",
        "reason": "",
        "segment": [0.1, 0.3],
        "u0": 0.3,
        "route": "ml_lqr",
        "K_hat": [[1.0, 2.0, 3.0, 4.0]] * 3,
        "warm_started": False,
        "n_accepted": 1,
        "QR_diag_rel": {"Q": [0.1, 0.2, 0.3, 0.4], "R": [0.3, 0.3, 0.4]},
        "ci": ci,
    }
    rec = {"curated": True, "segment": [0.1, 0.3], "settings": settings, "saved": 1.0,
           "last": old}  # fmt: skip
    doc = {"schema": "oidviz-project", "version": 2, "trials": {t0: rec}}
    project_path_for(ds).write_text(json.dumps(doc))
    app = _app(ds, tmp_path)
    try:
        assert app.project_notes == []
        (row,) = app.update_population()
        assert row["Q"] == old["QR_diag_rel"]["Q"] and row["R"] == old["QR_diag_rel"]["R"]
        assert row["ci"]["Q_rel_hi"] == ci["Q_rel_hi"] and row["ci"]["level"] == 0.9
        jpath, cpath, _, _ = app.export_results()
    finally:
        app.close()
    (exported,) = json.loads(jpath.read_text())["rows"]
    assert read_rows(cpath) == [exported]  # the CSV and the JSON give the same row
    assert exported["trial_id"] == t0 and exported["segment"] == [0.1, 0.3]
    assert exported["settings"] == settings and exported["settings"]["crop"] == [0.1, 0.3]
    assert exported["settings_hash"] == settings_hash(settings)
    assert exported["file_sha256"] == file_sha256(ds) and exported["curated"] is True
    assert exported["Q_rel"] == old["QR_diag_rel"]["Q"]
    assert exported["R_rel"] == old["QR_diag_rel"]["R"]
    assert exported["Q_rel_lo"] == ci["Q_rel_lo"] and exported["R_rel_hi"] == ci["R_rel_hi"]
    assert exported["interval_level"] == 0.9 and exported["interval_kind"] == "cramer_rao"
    assert exported["K_hat"] == old["K_hat"] and exported["K_lo"] is None
