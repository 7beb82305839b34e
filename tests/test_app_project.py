"""The curation project file: atomic writes, validation, threads, and kill -9 at any moment."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from oidviz.app.project import Project, ProjectError, project_path_for


def test_path_beside_dataset(tmp_path):
    assert project_path_for(tmp_path / "d.h5") == tmp_path / "d.h5.oidviz.json"


def test_round_trip(tmp_path):
    path = tmp_path / "p.json"
    pr = Project(path, dataset="d.h5")
    pr.update("t1", curated=True, segment=[0.1, 0.4], settings={"crop": [0.1, 0.4]})
    again = Project(path)
    e = again.trial("t1")
    assert e["curated"] is True and e["segment"] == [0.1, 0.4]
    assert e["settings"] == {"crop": [0.1, 0.4]}
    assert again.curated_ids() == ["t1"]


@pytest.mark.parametrize(
    "text, field",
    [
        ("{not json", "not valid JSON"),
        ('{"schema": "other", "version": 1, "trials": {}}', "schema"),
        ('{"schema": "oidviz-project", "version": 1, "trials": []}', "trials"),
    ],
)
def test_malformed_file_named(tmp_path, text, field):
    path = tmp_path / "p.json"
    path.write_text(text)
    with pytest.raises(ProjectError, match=field) as exc:
        Project(path)
    assert str(path) in str(exc.value)
    assert path.read_text() == text  # left untouched


def test_bad_edit_rejected_state_unchanged(tmp_path):
    pr = Project(tmp_path / "p.json")
    pr.update("t", segment=[0.1, 0.2])
    with pytest.raises(ProjectError, match="segment"):
        pr.update("t", segment=[0.3, 0.3])  # zero-length
    with pytest.raises(ValueError):
        pr.update("t", last={"x": float("nan")})  # not JSON
    assert Project(tmp_path / "p.json").trial("t")["segment"] == [0.1, 0.2]


def test_threads_editing_different_trials(tmp_path):
    path = tmp_path / "p.json"
    pr = Project(path)

    def edit(tid):
        for i in range(40):
            pr.update(tid, segment=[0.0, 0.1 + i], curated=i % 2 == 0)

    ts = [threading.Thread(target=edit, args=(f"t{k}",)) for k in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    doc = json.loads(path.read_text())
    # Every thread's last edit survives, none overwrote another's trial.
    assert {k: v["segment"] for k, v in doc["trials"].items()} == {
        f"t{k}": [0.0, 39.1] for k in range(4)
    }


HAMMER = r"""
import sys
from oidviz.app.project import Project
pr = Project(sys.argv[1])
i = 0
print("go", flush=True)
while True:
    i += 1
    pr.update("t", segment=[0.0, float(i)], last={"i": i, "pad": "x" * (i % 5000)})
"""


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.05, 0.13, 0.31, 0.52])
def test_kill_9_never_corrupts(tmp_path, delay):
    path = tmp_path / "p.json"
    proc = subprocess.Popen(
        [sys.executable, "-c", HAMMER, str(path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "go"
    deadline = time.time() + 10
    while not path.exists() and time.time() < deadline:
        time.sleep(0.005)
    time.sleep(delay)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    pr = Project(path)  # parses and validates: never half-written
    e = pr.trial("t")
    i = e["last"]["i"]
    assert i >= 1 and e["segment"] == [0.0, float(i)]  # one consistent edit
    assert e["last"]["pad"] == "x" * (i % 5000)


def test_stale_temporaries_of_interrupted_writes_are_removed(tmp_path):
    """A kill -9 between write and rename leaves ``.<name>.<rand>.tmp`` (oidviz.atomic); the
    next Project removes those older than STALE_TEMP_S and leaves fresh ones (a write in
    progress elsewhere) and other files alone."""
    from oidviz.app.project import STALE_TEMP_S

    path = tmp_path / "p.json"
    Project(path).update("t", curated=True)
    old = tmp_path / ".p.json.abc123.tmp"
    fresh = tmp_path / ".p.json.def456.tmp"
    other = tmp_path / ".q.json.abc123.tmp"
    for f in (old, fresh, other):
        f.write_text("{half")
    t_old = time.time() - STALE_TEMP_S - 5
    os.utime(old, (t_old, t_old))
    os.utime(other, (t_old, t_old))
    pr = Project(path)
    assert pr.removed_temporaries == [old]
    assert not old.exists() and fresh.exists() and other.exists()
    assert pr.trial("t")["curated"] is True


# --- curated records and drafts (saved means saved) -----------------------------------------


def _settings(crop):
    return {"crop": list(crop), "plant": "eq26"}


def test_unsaved_draft_never_overwrites_the_curated_record(tmp_path):
    """Save a crop, analyse other crops without saving, reopen: the curated crop is what the
    file holds; the latest unsaved crop is there as a draft, apart from it."""
    path = tmp_path / "p.json"
    pr = Project(path)
    pr.save_curated(
        "t", curated=True, segment=[0.1, 0.4], settings=_settings((0.1, 0.4)), last={"u0": 0.5}
    )
    for hi in (0.45, 0.5, 0.55):  # a drag: one analysis per step, none saved
        assert pr.set_draft("t", settings=_settings((0.1, hi)), last={"u0": hi})
    again = Project(path)
    saved = again.saved("t")
    assert saved["settings"]["crop"] == [0.1, 0.4] and saved["segment"] == [0.1, 0.4]
    assert saved["curated"] is True and saved["last"] == {"u0": 0.5}
    draft = again.draft("t")
    assert draft["settings"]["crop"] == [0.1, 0.55] and draft["last"] == {"u0": 0.55}
    assert again.curated_ids() == ["t"]
    # Saving the draft makes it the curated record and leaves no draft behind.
    again.save_curated("t", curated=False, segment=[0.1, 0.55],
                       settings=_settings((0.1, 0.55)), last=None)  # fmt: skip
    third = Project(path)
    assert third.draft("t") is None
    assert third.saved("t")["settings"]["crop"] == [0.1, 0.55]
    assert "last" not in third.saved("t")  # nothing of the earlier save survives
    assert third.curated_ids() == []


def test_draft_equal_to_the_curated_settings_is_no_draft(tmp_path):
    pr = Project(tmp_path / "p.json")
    assert pr.set_draft("t", settings=_settings((0.1, 0.2)))  # never saved: a draft
    assert pr.saved("t") is None and pr.saved_ids() == []
    pr.save_curated("t", curated=True, segment=None, settings=_settings((0.1, 0.2)), last=None)
    assert pr.set_draft("t", settings=_settings((0.1, 0.3)))
    n = pr.n_writes
    # The curated settings again (a reopen, or a drag back): nothing unsaved, nothing
    # written, and the draft the reopen offers is kept.
    assert not pr.set_draft("t", settings=_settings((0.1, 0.2)))
    assert pr.n_writes == n and pr.draft("t")["settings"]["crop"] == [0.1, 0.3]
    pr.discard_draft("t")
    assert Project(tmp_path / "p.json").draft("t") is None


def test_version_1_file_is_read_as_records_and_drafts(tmp_path):
    """A version 1 file: entries ever saved (curated/segment present) become curated records
    marked as migrated; entries only analysed become drafts."""
    path = tmp_path / "p.json"
    doc = {
        "schema": "oidviz-project",
        "version": 1,
        "trials": {
            "a": {"curated": True, "segment": [0.1, 0.4], "settings": _settings((0.1, 0.4)),
                  "last": {"u0": 0.5}, "modified": 10.0},
            "b": {"settings": _settings((0.2, 0.3)), "last": {"u0": 0.4}, "modified": 11.0},
        },
    }  # fmt: skip
    path.write_text(json.dumps(doc))
    pr = Project(path)
    assert (
        pr.saved("a")["settings"]["crop"] == [0.1, 0.4] and "version 1" in pr.saved("a")["migrated"]
    )
    assert pr.saved("b") is None and pr.draft("b")["settings"]["crop"] == [0.2, 0.3]
    pr.set_draft("b", settings=_settings((0.2, 0.35)))  # any write stores version 2
    assert json.loads(path.read_text())["version"] == 2
    assert Project(path).draft("b")["settings"]["crop"] == [0.2, 0.35]


def test_same_settings_ignores_round_off_only():
    import math

    from oidviz.app.project import same_settings

    a = {"criteria": {"pitch_tol": math.radians(12.0)}, "crop": [0.1, 0.4], "bootstrap": 0}
    b = {"criteria": {"pitch_tol": math.radians(math.degrees(math.radians(12.0)))},
         "crop": [0.1, 0.4], "bootstrap": 0}  # fmt: skip
    assert same_settings(a, b)
    assert not same_settings(a, {**b, "crop": [0.1, 0.401]})
    assert not same_settings(a, {**b, "crop": None})
    assert not same_settings({"x": True}, {"x": 1})


# -- field-by-field validation: a bad entry is set aside, the rest loads ------------------------


def _doc(trials: dict) -> str:
    return json.dumps({"schema": "oidviz-project", "version": 2, "trials": trials})


GOOD = {"curated": True, "segment": [0.1, 0.3], "settings": {"crop": None}, "saved": 1.0}


@pytest.mark.parametrize(
    "bad, field",
    [
        ({**GOOD, "last": "oops"}, "trials.b.last"),  # issue 12's probe
        ({**GOOD, "last": {"u0": "fast"}}, "trials.b.last.u0"),
        ({**GOOD, "last": {"QR_diag_rel": {"Q": "x"}}}, "trials.b.last.QR_diag_rel"),
        ({**GOOD, "last": {"Q_rel": "x"}}, "trials.b.last.Q_rel"),
        ({**GOOD, "last": {"trial_id": 3}}, "trials.b.last.trial_id"),
        # an old-shape interval end that is not numbers fails once converted to the new key
        ({**GOOD, "last": {"ci": {"Q_rel_lo": "x"}}}, "trials.b.last.Q_rel_lo"),
        ({**GOOD, "last": {"n_accepted": -1}}, "trials.b.last.n_accepted"),
        ({**GOOD, "segment": [2, 1]}, "trials.b.segment"),
        ({**GOOD, "segment": [0, float("inf")]}, "trials.b.segment"),
        ({**GOOD, "curated": "yes"}, "trials.b.curated"),
        ({**GOOD, "settings": []}, "trials.b.settings"),
        ({**GOOD, "saved": "yesterday"}, "trials.b.saved"),
        ({**GOOD, "colour": "red"}, "trials.b.colour"),
        ({**GOOD, "draft": {"last": {}}}, "trials.b.draft"),
        ({**GOOD, "draft": {"settings": {}, "last": {"status": 3}}}, "trials.b.draft.last.status"),
        ("entry", "trials.b"),
    ],
)
def test_invalid_entry_set_aside_rest_loads(tmp_path, bad, field):
    path = tmp_path / "p.json"
    text = _doc({"a": GOOD, "b": bad}).replace("Infinity", "1e999")
    path.write_text(text)
    pr = Project(path)
    assert pr.trials().keys() == {"a"}  # the valid entry loads
    assert pr.saved("a")["segment"] == [0.1, 0.3]
    assert pr.trial("b") == {} and pr.saved("b") is None  # the bad one is not seen
    assert len(pr.problems) == 1 and pr.problems[0].startswith(f"{path}: {field}")
    assert "set aside" in pr.problems[0]
    # an edit of another trial keeps the set-aside entry in the file as it was
    pr.set_draft("a", settings={"crop": [0.0, 1.0]})
    assert json.loads(path.read_text())["trials"]["b"] == json.loads(text)["trials"]["b"]
    # saving the bad trial anew first copies its old entry to <project>.bad.json
    pr.save_curated("b", curated=False, segment=None, settings={"crop": None}, last=None)
    assert json.loads(pr.bad_path.read_text())["b"] == [json.loads(text)["trials"]["b"]]
    again = Project(path)
    assert again.problems == [] and again.saved("b")["curated"] is False


def test_unknown_field_and_trial_names_are_quoted_on_one_line(tmp_path):
    """A field or trial name with a newline (the reader fuzz found ``{'': {'\\n': None}}``)
    is shown quoted, so every problem stays one line."""
    path = tmp_path / "p.json"
    path.write_text(
        _doc({"a": GOOD, "": {"\n": None}, "b\nc": {**GOOD, "segment": [2, 1]},
              "d": {**GOOD, "draft": {"settings": {}, "x\ty": 1}}})
    )  # fmt: skip
    pr = Project(path)
    assert pr.trials().keys() == {"a"}
    assert len(pr.problems) == 3
    assert all("\n" not in p and "\t" not in p for p in pr.problems), pr.problems
    joined = " | ".join(pr.problems)
    assert "trials.''.'\\n': unknown field" in joined
    assert "trials.'b\\nc'.segment" in joined
    assert "trials.d.draft.'x\\ty': unknown field" in joined


def test_settings_validator_sets_aside_entry(tmp_path):
    path = tmp_path / "p.json"
    path.write_text(_doc({"a": GOOD, "b": {**GOOD, "settings": {"u0": "fast"}}}))

    def validate(d):
        if set(d) - {"crop"}:
            raise ValueError(f"settings: unknown field(s) {sorted(set(d) - {'crop'})}")

    pr = Project(path, validate_settings=validate)
    assert pr.trials().keys() == {"a"}
    assert pr.problems[0].startswith(f"{path}: trials.b.settings: settings: unknown field(s)")


def test_unwritable_project_folder_detected_drafts_kept_saves_fail_clearly(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    path = blocker / "sub" / "p.json"  # its folder cannot be created (a file is in the way)
    pr = Project(path)
    assert pr.write_problem is not None and pr.write_problem.startswith(f"{path}: cannot write")
    # analysis records drafts: no error, kept in memory
    assert pr.set_draft("t", settings={"crop": [0.0, 1.0]})
    assert pr.draft("t")["settings"] == {"crop": [0.0, 1.0]}
    with pytest.raises(ProjectError) as exc:
        pr.save_curated("t", curated=True, segment=[0.0, 1.0], settings={"crop": None}, last=None)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: cannot write the project file (") and "not saved" in msg
    assert ".tmp" not in msg  # names the real file, not the atomic write's temporary


def test_writable_folder_has_no_write_problem(tmp_path):
    pr = Project(tmp_path / "p.json")
    assert pr.write_problem is None
    assert list(tmp_path.iterdir()) == []  # the probe leaves nothing behind


def test_set_aside_entry_of_a_version_1_file_moves_to_the_bad_file(tmp_path):
    # found by the fuzz suite: {"last": {}} in version 1 becomes a draft without settings
    # (invalid, set aside); written back into the version 2 file it would load as valid
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"schema": "oidviz-project", "version": 1,
                                "trials": {"a": {"last": {}}}}))  # fmt: skip
    pr = Project(path)
    assert pr.trials() == {} and len(pr.problems) == 1
    pr.save()
    assert Project(path).trials() == {}
    assert json.loads(pr.bad_path.read_text()) == {"a": [{"last": {}}]}


# -- summaries of the old app shape (QR_diag_rel, ci) load in the new one -------------------

OLD_LAST = {  # a ``last`` as the app wrote it before it used oidviz.summary.TrialSummary
    "status": "ok", "reason": "", "segment": [0.1, 0.3], "crop_warning": "", "u0": 0.31,
    "fit_pct": [90.0, 80.0, 70.0, 60.0], "route": "ml_lqr",
    "K_hat": [[1.0, 2.0, 3.0, 4.0]] * 3, "K_distance": None,
    "Q_hat": [[1.0, 0, 0, 0], [0, 2.0, 0, 0], [0, 0, 3.0, 0], [0, 0, 0, 4.0]],
    "R_hat": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
    "QR_diag_rel": {"Q": [0.1, 0.2, 0.3, 0.4], "R": [1 / 3, 1 / 3, 1 / 3]},
    "inverse_status": None, "inverse_reason": None,
    "ci": {"level": 0.9, "method": "Cramér–Rao", "K_lo": [[0.5, 1.5, 2.5, 3.5]] * 3,
           "K_hi": [[1.5, 2.5, 3.5, 4.5]] * 3, "Q_rel_lo": [0.05, 0.15, 0.25, 0.35],
           "Q_rel_hi": [0.15, 0.25, 0.35, 0.45], "R_rel_lo": [0.3] * 3, "R_rel_hi": [0.4] * 3},
    "route_checks": {}, "K_rel_sd": 0.1, "inverse_gain_error": None,
    "gain_relative_residual": None, "K_error": None, "n_accepted": 2, "warm_started": False,
    "noise_budget": {}, "timings": {"total_s": 1.5},
}  # fmt: skip


def test_old_shape_summaries_load_in_the_new_shape(tmp_path):
    """Curated results written with ``QR_diag_rel``/``ci`` load, with the same numbers under
    the keys of oidviz.summary.FIELDS (the source: the old record itself), in the curated
    record and in a draft alike; the next write stores the new shape, and a set-aside entry
    beside them does not stop them loading."""
    from oidviz.summary import FIELD_BY_NAME

    path = tmp_path / "p.json"
    draft = {"settings": {"crop": [0.1, 0.2]}, "last": OLD_LAST, "modified": 2.0}
    path.write_text(_doc({"a": {**GOOD, "last": OLD_LAST, "draft": draft}, "b": "entry"}))
    pr = Project(path)
    assert pr.trials().keys() == {"a"} and len(pr.problems) == 1  # b set aside, a loads
    for last in (pr.saved("a")["last"], pr.draft("a")["last"]):
        assert "QR_diag_rel" not in last and "ci" not in last
        assert last["trial_id"] == "a"
        assert last["Q_rel"] == OLD_LAST["QR_diag_rel"]["Q"]
        assert last["R_rel"] == OLD_LAST["QR_diag_rel"]["R"]
        for k in ("K_lo", "K_hi", "Q_rel_lo", "Q_rel_hi", "R_rel_lo", "R_rel_hi"):
            assert last[k] == OLD_LAST["ci"][k], k
        assert last["interval_level"] == 0.9 and last["interval_kind"] == "cramer_rao"
        assert last["interval_notes"] == {"level": 0.9, "method": "Cramér–Rao"}
        assert last["u0"] == 0.31 and last["K_hat"] == OLD_LAST["K_hat"]  # the rest kept
        assert set(last) - set(FIELD_BY_NAME) <= {"route_checks", "noise_budget",
                                                  "interval_notes", "timings"}  # fmt: skip
    pr.update("a", curated=False)  # any write stores the new shape
    stored = json.loads(path.read_text())["trials"]
    assert "QR_diag_rel" not in stored["a"]["last"] and stored["a"]["last"]["Q_rel"]
    assert stored["b"] == "entry"  # the set-aside entry is written back as it was read
    assert Project(path).saved("a")["last"] == pr.saved("a")["last"]


def test_old_shape_without_weights_or_intervals(tmp_path):
    path = tmp_path / "p.json"
    last = {**OLD_LAST, "QR_diag_rel": None, "ci": {}}
    path.write_text(_doc({"a": {**GOOD, "last": last}}))
    got = Project(path).saved("a")["last"]
    assert got["Q_rel"] is None and got["R_rel"] is None and got["K_lo"] is None
    assert got["interval_level"] is None and got["interval_kind"] is None
