"""``oidviz serve``: starts on loopback only, serves the GUI, stops on SIGTERM with a final .rrd."""

from __future__ import annotations

import signal
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")
psutil = pytest.importorskip("psutil")

from .app_rrd import ServeProcess, generate  # noqa: E402


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("ds") / "d.h5", trials=2, seed=2)


def _listening(pid: int) -> list[tuple[str, int, str]]:
    procs = [psutil.Process(pid), *psutil.Process(pid).children(recursive=True)]
    out = []
    for p in procs:
        for c in p.net_connections(kind="inet"):
            if c.status == psutil.CONN_LISTEN:
                out.append((c.laddr.ip, c.laddr.port, p.name()))
    return out


@pytest.mark.slow
def test_serve_loopback_and_sigterm_finalises_rrd(dataset, tmp_path):
    srv = ServeProcess(dataset, tmp_path / "sessions")
    try:
        listening = _listening(srv.proc.pid)
        ports = {port for _, port, _ in listening}
        # viser, rerun gRPC and the rerun web viewer: three listening sockets, all loopback.
        assert len(ports) >= 3, listening
        assert all(ip in ("127.0.0.1", "::1") for ip, _, _ in listening), listening
        assert srv.url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(srv.url, timeout=10) as r:
            assert r.status == 200
        with urllib.request.urlopen(srv.info["rerun"], timeout=10) as r:
            assert r.status == 200  # the bundled (offline) web viewer
        assert srv.info["project"].endswith("d.h5.oidviz.json")
    finally:
        code = srv.stop(signal.SIGTERM)
    assert code == 0, "".join(srv.lines)
    assert "stopped" in "".join(srv.lines)
    from rerun.chunk import RrdReader

    # .store() needs the footer/manifest (RrdReader docs: footer-less files are not
    # supported there), so this passing shows the SIGTERM path finalised the file.
    reader = RrdReader(str(srv.session_path))
    assert reader.recordings()
    reader.store()
    live = Path(srv.info["live"].split(" (")[0])
    assert live.name.endswith(".live.rrd") and live.parent == srv.session_path.parent
    assert not live.exists()  # finalised into the session file


def test_missing_dataset_is_a_clear_error(tmp_path):
    from oidviz.cli import main

    assert main(["serve", str(tmp_path / "nope.h5")]) == 2


@pytest.mark.slow
def test_app_population_and_export_in_process(dataset, tmp_path):
    import csv
    import json
    import shutil

    from oidviz.app import compute
    from oidviz.app.server import App

    from .app_rrd import free_port, read_rrd

    ds = tmp_path / "d.h5"
    shutil.copy(dataset, ds)
    app = App(
        ds,
        port=free_port(),
        rerun_grpc_port=free_port(),
        rerun_web_port=None,
        sessions_dir=tmp_path / "s",
    )
    try:
        assert app.url.startswith("http://127.0.0.1:")
        import dataclasses

        tids = app.store.ids
        for tid in tids:
            data = app.store.get(tid)
            settings = compute.gui_default_settings(data)
            res = compute.analyze(data, settings)  # as the app
            app.remember_result(tid, res)
            summ = compute.result_summary(res, data, settings)
            app.project.update(tid, curated=True, segment=summ["segment"], last=summ)
        # The default route (ml_lqr) gives weights for every trial with a segment; trial 0
        # gets known ones (as an "ok" fit would) so a Fig 15 row is checked against an
        # analytic answer: relative diagonals diag(Q)/tr(Q) = [0.25, 0.5, 0.25, 0].
        r0 = dataclasses.replace(
            app.results[tids[0]],
            status="ok",
            u0=0.3,
            Q_hat=np.diag([1.0, 2.0, 1.0, 0.0]),
            R_hat=np.diag([1.0, 1.0, 2.0]),
        )
        app.remember_result(tids[0], r0)
        rows = app.update_population()
        # Fig 15 rows: exactly the curated trials whose estimate gave weights (insect docs).
        with_weights = [t for t in tids if app.results[t].relative_weights() is not None]
        with_segment = [t for t in tids if app.results[t].segment is not None]
        assert tids[0] in with_weights and with_weights == with_segment
        assert [r["trial_id"] for r in rows] == with_weights
        row0 = rows[with_weights.index(tids[0])]
        assert np.allclose(row0["Q"], [0.25, 0.5, 0.25, 0.0]) and row0["u0"] == 0.3
        # ... with each estimate's own intervals (ML-LQR: 90 % Cramér–Rao) for Fig 15's bars
        for r in rows:
            assert r["ci"] == app.results[r["trial_id"]].ci and r["ci"].get("Q_rel_lo")
        # A curated trial of an earlier session (no result in memory) enters from the
        # relative weights stored in the project file.
        with app._results_lock:
            app.results.pop(tids[0])
        s0 = compute.gui_default_settings(app.store.get(tids[0]))
        app.project.update(tids[0], last=compute.result_summary(r0, app.store.get(tids[0]), s0))
        again = app.update_population()
        assert sorted(r["trial_id"] for r in again) == sorted(with_weights)
        assert next(r for r in again if r["trial_id"] == tids[0])["Q"] == row0["Q"]
        app.remember_result(tids[0], r0)
        jpath, cpath, _, _ = app.export_results()
        doc = json.loads(jpath.read_text())
        assert sorted(doc["trials"]) == sorted(tids)
        table = list(csv.DictReader(cpath.open()))
        assert [r["trial_id"] for r in table] == sorted(tids)
        for r in table:
            assert r["status"] == app.results[r["trial_id"]].status
        # Every exported row carries the record's segment and every setting (criteria, crop,
        # filter, plant, route, objective, ...), in the keys of oidviz.summary.FIELDS; the
        # CSV is the `oidviz analyze --out` format: read back, it gives the JSON's rows.
        from oidviz.batch.table import read_rows
        from oidviz.insect import AnalysisSettings
        from oidviz.summary import FIELD_BY_NAME, settings_hash

        entries = app.project.trials()
        assert [r["trial_id"] for r in doc["rows"]] == sorted(tids)
        for row in doc["rows"]:
            e = entries[row["trial_id"]]
            assert row.keys() == FIELD_BY_NAME.keys()  # the JSON sorts its keys
            assert row["segment"] == e["segment"] and row["curated"] is True
            assert row["settings"] == e["last"]["settings"]
            assert row["settings"].keys() == AnalysisSettings().to_dict().keys()
            assert row["settings_hash"] == settings_hash(row["settings"])
            assert row["file"] == str(ds.resolve()) and len(row["file_sha256"]) == 64
            assert row["Q_rel"] == e["last"]["Q_rel"] and row["K_hat"] == e["last"]["K_hat"]
        assert read_rows(cpath) == doc["rows"]
        assert jpath.parent == ds.parent and cpath.name == "d.h5.oidviz-results.csv"
    finally:
        app.close()
    rrd = read_rrd(app.session.path)
    # Fig 15's report and bars, wherever oidviz.app.rr_log puts them under population/
    reports = [e for e in rrd if e.startswith("/population") and e.endswith("/report")]
    assert reports, sorted(rrd)
    text = " ".join(str(v) for e in reports for col in rrd[e].values() for v in col)
    bars = [e for e in rrd if e.startswith("/population") and "BarChart:values" in rrd[e]]
    assert bars, sorted(rrd)  # the bar charts of the one trial with weights
    # the report counts every curated trial and names those without weights, with why
    assert f"{len(tids)} curated trial(s), {len(with_weights)} with Q̂/R̂" in text
    for t in set(tids) - set(with_weights):
        assert f"{t}: no weights ({app.results[t].status})" in text


@pytest.mark.slow
def test_viewer_dies_with_a_killed_server(dataset, tmp_path):
    import time

    from rerun.chunk import RrdReader

    from tests.app_rrd import read_chunks

    def logged(path):
        return {c["entity"] for c in read_chunks(path)} if path.exists() else set()

    srv = ServeProcess(dataset, tmp_path / "sessions")
    kids = psutil.Process(srv.proc.pid).children(recursive=True)
    assert kids, "the rerun web viewer runs as a child process"
    live = Path(srv.info["live"].split(" (")[0])
    deadline = time.time() + 10
    while time.time() < deadline and "/welcome" not in logged(live):
        time.sleep(0.1)  # the file sink writes in the background
    srv.stop(signal.SIGKILL)
    deadline = time.time() + 10
    while time.time() < deadline and any(k.is_running() and k.status() != "zombie" for k in kids):
        time.sleep(0.1)
    assert not [k for k in kids if k.is_running() and k.status() != "zombie"]
    # What was logged survives the kill as a stream the viewer reads; the next server in the
    # same sessions folder finalises it (with its footer) under the session file's name.
    assert "/welcome" in logged(live) and not srv.session_path.exists()
    nxt = ServeProcess(dataset, tmp_path / "sessions", viewer=False)
    deadline = time.time() + 60
    while time.time() < deadline and live.exists():
        time.sleep(0.1)
    assert nxt.stop() == 0, "".join(nxt.lines)
    assert not live.exists() and "/welcome" in logged(srv.session_path)
    RrdReader(str(srv.session_path)).store()
    assert f"finalised {live.name}" in "".join(nxt.lines)


def test_taken_rerun_port_is_a_clear_error(dataset, tmp_path, capsys):
    import socket

    from oidviz.cli import main

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code = main(
            ["serve", str(dataset), "--rerun-port", str(port), "--sessions", str(tmp_path / "s")]
        )
    assert code == 2
    assert f"--rerun-port: cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err


@pytest.mark.slow
def test_sigterm_during_startup_still_shuts_down_cleanly(dataset, tmp_path):
    """A SIGTERM that arrives while the servers start (imports and start-up take 1–2 s) is
    held until the app exists, then stops it: exit 0, no surviving child, final .rrd."""
    import os
    import subprocess
    import time

    from oidviz.app.launch import serve_command

    cmd = serve_command(dataset, tmp_path / "s")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)  # fmt: skip
    first = proc.stdout.readline()
    assert "starting" in first, first
    os.kill(proc.pid, signal.SIGTERM)  # before the App exists
    t0 = time.time()
    kids = []
    while proc.poll() is None and time.time() - t0 < 60:
        try:
            kids = psutil.Process(proc.pid).children(recursive=True) or kids
        except psutil.NoSuchProcess:
            break
        time.sleep(0.05)
    out = first + proc.stdout.read()
    assert proc.wait(60) == 0, out
    assert "ready" not in out and "stopped" in out, out
    assert not [k for k in kids if k.is_running() and k.status() != "zombie"]
    from rerun.chunk import RrdReader

    (rrd,) = (tmp_path / "s").glob("*.rrd")
    RrdReader(str(rrd)).store()  # footer written: the recording was finalised


@pytest.mark.slow
def test_export_re_solves_warm_results_cold(tmp_path):
    """A warm-started result left in the project (e.g. the tab switched trial before its
    at-rest re-solve) is re-solved cold from its stored settings before exporting, so the
    export equals a fresh analysis (what `oidviz analyze` gives). Shipped trial 003."""
    import json
    import shutil

    from oidviz.app import compute
    from oidviz.app.server import App
    from oidviz.io import default_dataset_path

    from .app_rrd import free_port

    ds = tmp_path / "d.h5"
    shutil.copy(default_dataset_path(), ds)
    app = App(ds, port=free_port(), rerun_grpc_port=free_port(), rerun_web_port=None,
              sessions_dir=tmp_path / "s")  # fmt: skip
    try:
        tid = "dhydei-s2018-003"
        data = app.store.get(tid)
        # the direct route's approximate inverse (AnalysisSettings' default route is ml_lqr)
        base = compute.gui_default_settings(data).replace(route="direct")
        s1, s2 = (base.replace(crop=(a, a + 0.5)) for a in (0.24, 0.241))
        cache = compute.WarmStartCache()
        compute.analyze(data, s1, warm_cache=cache)
        warm = compute.analyze(data, s2, warm_cache=cache)
        assert compute.warm_started(warm)
        app.remember_result(tid, warm)
        app.project.update(
            tid, curated=True, settings=compute.settings_to_dict(s2),
            last=compute.result_summary(warm, data, s2),
        )  # fmt: skip
        jpath, _, _, _ = app.export_results()
        exported = json.loads(jpath.read_text())["trials"][tid]["last"]
        cold = compute.result_summary(compute.analyze(data, s2), data, s2)
        assert exported["warm_started"] is False
        assert exported["Q_rel"] == cold["Q_rel"] and exported["R_rel"] == cold["R_rel"]
        assert not compute.warm_started(app.results[tid])
    finally:
        app.close()


# --- Ports: a taken default moves to a free one, a taken asked port is an error -------------


@pytest.fixture
def held_ports():
    """Three loopback ports held (listening) by this test."""
    import socket

    socks = []
    for _ in range(3):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        s.listen()
        socks.append(s)
    yield [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()


def test_choose_port_moves_a_taken_default_and_refuses_a_taken_asked_port(held_ports):
    from oidviz.app.launch import PortTaken, choose_port, port_free

    held = held_ports[0]
    assert not port_free("127.0.0.1", held)
    moved = choose_port("127.0.0.1", held, "--port", explicit=False)
    assert moved != held and port_free("127.0.0.1", moved)
    # ports chosen for the other servers of the same start-up are skipped too
    other = choose_port("127.0.0.1", held, "--rerun-port", explicit=False, taken={moved})
    assert other not in (held, moved)
    with pytest.raises(PortTaken, match=rf"--port: cannot listen on 127.0.0.1:{held}"):
        choose_port("127.0.0.1", held, "--port", explicit=True)
    assert choose_port("127.0.0.1", moved, "--port", explicit=True) == moved


def test_resolve_ports_prints_the_ports_used(held_ports, monkeypatch, capsys):
    from oidviz.cli import build_parser
    from oidviz.commands import serve

    monkeypatch.setattr(
        serve, "DEFAULT_PORTS", dict(zip(serve.DEFAULT_PORTS, held_ports, strict=True))
    )
    args = build_parser().parse_args(["serve", "d.h5"])
    ports = serve.resolve_ports(args)
    out = capsys.readouterr().out
    assert len(set(ports.values())) == 3 and not set(ports.values()) & set(held_ports)
    for name, held in zip(("port", "grpc-port", "rerun-port"), held_ports, strict=True):
        assert f"oidviz serve: {name:<9} {held} is taken; using " in out, out
    assert "(--rerun-web-port to choose)" in out
    with pytest.raises(ValueError, match="--port: expected a port 1-65535, got 0"):
        serve.resolve_ports(build_parser().parse_args(["serve", "d.h5", "--port", "0"]))


def test_taken_asked_app_port_is_a_clear_error(dataset, tmp_path, held_ports, capsys):
    from oidviz.cli import main

    held = held_ports[0]
    code = main(["serve", str(dataset), "--port", str(held), "--sessions", str(tmp_path / "s")])
    assert code == 2
    assert f"--port: cannot listen on 127.0.0.1:{held}" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()  # refused before anything started


SERVE_WITH_DEFAULTS = r"""
import json, sys
from oidviz.commands import serve
serve.DEFAULT_PORTS.update(json.loads(sys.argv[1]))
from oidviz.cli import main
sys.exit(main(["serve", *sys.argv[2:]]))
"""


@pytest.mark.slow
def test_serve_starts_when_its_default_ports_are_taken(dataset, tmp_path, held_ports):
    """With every default port taken, `oidviz serve` (no port options) starts on free ones,
    prints them, and serves the app there."""
    import json
    import os
    import subprocess
    import sys
    import time

    defaults = dict(zip(("port", "rerun_port", "rerun_web_port"), held_ports, strict=True))
    cmd = [sys.executable, "-c", SERVE_WITH_DEFAULTS, json.dumps(defaults), str(dataset),
           "--sessions", str(tmp_path / "s")]  # fmt: skip
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)  # fmt: skip
    lines = []
    try:
        deadline = time.time() + 90
        while time.time() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "ready" in line:
                break
        out = "".join(lines)
        assert "ready" in out, out
        app_url = next(ln.split()[-1] for ln in lines if ln.startswith("oidviz serve: app "))
        port = int(app_url.rsplit(":", 1)[1])
        assert port not in held_ports
        assert f"{held_ports[0]} is taken; using {port} (--port to choose)" in out, out
        with urllib.request.urlopen(app_url, timeout=10) as r:
            assert r.status == 200
        listening = {p for _, p, _ in _listening(proc.pid)}
        assert port in listening and not listening & set(held_ports)
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, "".join(lines) + proc.stdout.read()


# --- What the Status panel and the picker say (no browser) ----------------------------------


@pytest.fixture(scope="module")
def shipped_003():
    """Shipped trial 003 and its analysis with the app's settings and a manual crop, on the
    direct route (whose rows include the inverse LQR's; the default ml_lqr route's rows
    are checked from a summary below)."""
    from oidviz.app import compute
    from oidviz.io import default_dataset_path

    data = compute.TrialStore(default_dataset_path()).get("dhydei-s2018-003")
    settings = compute.gui_default_settings(data, crop=(0.02, 0.2)).replace(route="direct")
    return data, settings, compute.analyze(data, settings)


def _rows(s, settings, data, result):
    from oidviz.app.status import status_rows

    return dict(status_rows(s, 3, 0.01, 0.002, settings, data, result))


def test_status_names_plant_filter_route_objective(shipped_003):
    from oidviz.app import compute

    data, settings, result = shipped_003
    s = compute.result_summary(result, data, settings)
    rows = _rows(s, settings, data, result)
    assert rows["settings used"] == (
        "plant Eq 26 (paper) · filter matched (1-wingbeat window) · K̂ route direct · "
        "objective max_diagonal"
    )
    assert rows["crop"] == "manual 0.020–0.200 s"
    assert rows["inverse LQR"].startswith(f"{s['inverse_status']} (objective max_diagonal)")
    # Another plant, filter, route and objective are named as they are set.
    other = settings.replace(
        plant="quasi_steady", filter_kind="butterworth", cutoff_hz=None, filter_order=2,
        route="closed_loop", objective="condition",
    )  # fmt: skip
    line = _rows({**s, "route": "direct"}, other, data, result)["settings used"]
    assert line == (
        "plant quasi-steady (Eq 23–25) · filter Butterworth (order 2, cutoff "
        f"{data.f_wingbeat / 2:.0f} Hz = f_wb/2) · K̂ route direct (asked closed_loop; it "
        "gave no K̂) · objective condition"
    )
    # The ml_lqr route estimates the weights itself (no inverse LQR) and gives intervals.
    ml = {**s, "route": "ml_lqr", "inverse_status": None, "inverse_reason": None,
          "interval_level": 0.9, "Q_rel_lo": [0.1, 0.2, 0.0, 0.0],
          "Q_rel_hi": [0.3, 0.5, 0.1, 0.2], "R_rel_lo": [0.2, 0.1, 0.3],
          "R_rel_hi": [0.4, 0.3, 0.6]}  # fmt: skip
    ml_rows = _rows(ml, settings.replace(route="ml_lqr"), data, result)
    assert ml_rows["inverse LQR"] == "not used: the ml_lqr route estimates Q̂ and R̂ directly"
    # a fit warm-started from the previous crop (a drag) is marked provisional
    warm = _rows({**ml, "warm_started": True}, settings.replace(route="ml_lqr"), data, result)
    assert "provisional" in warm["inverse LQR"]
    assert ml_rows["Q̂/R̂ rel diag interval"] == (
        "90% [0.1–0.3, 0.2–0.5, 0–0.1, 0–0.2, 0.2–0.4, 0.1–0.3, 0.3–0.6]"
    )
    assert "K̂ route ml_lqr" in ml_rows["settings used"]
    assert "Q̂/R̂ rel diag interval" not in rows  # none without intervals
    for text in rows.values():  # no dangling dashes, no bare placeholders
        assert not text.rstrip().endswith("—") and text.strip() not in ("", "—", "None")


def test_status_while_the_inverse_runs_and_when_a_stage_gives_nothing(shipped_003):
    import dataclasses

    from oidviz.app import compute
    from oidviz.plants import drosophila_hydei

    data, settings, result = shipped_003
    preview = compute.analyze_fast(data, settings)
    rows = _rows(compute.result_summary(preview, data, settings), settings, data, preview)
    assert rows["inverse LQR"] == "⏳ running (objective max_diagonal)"
    assert "None" not in rows["inverse LQR"] and rows["analysis"].endswith("inverse LQR running")
    # No model: with K̂ = 0 the closed loop is the open-loop plant, unstable (Eq 26).
    no_model = dataclasses.replace(result, K_hat=np.zeros((3, 4)), x_sim=None, fit_pct=None)
    s = compute.result_summary(no_model, data, settings)
    top = float(np.max(drosophila_hydei().eigenvalues().real))  # Eq 26: open loop unstable
    assert top > 0
    fit = _rows(s, settings, data, no_model)["fit % (u w q θ)"]
    assert fit.startswith("no model simulation: A − BK̂ is unstable") and f"{top:+.3g}" in fit
    # No segment: every row says so, in words.
    none = dataclasses.replace(
        result, status="no_segment", reason="no straight-flight segment: too fast",
        segment=None, K_hat=None, x_sim=None, fit_pct=None, inverse=None, Q_hat=None,
        R_hat=None, u0=float("nan"),
    )  # fmt: skip
    rows = _rows(compute.result_summary(none, data, settings), settings, data, none)
    assert rows["analysis"] == "⚠ no segment — no straight-flight segment: too fast"
    assert rows["segment"] == rows["u0"] == "none (no segment)"
    assert rows["inverse LQR"] == "not run: no K̂ (no segment)"
    assert rows["fit % (u w q θ)"] == "no model: no K̂ (no segment)"


def test_gui_numbers_named_in_the_gui_words():
    from oidviz.app.status import gui_numbers

    ok = gui_numbers(speed_tol_frac=0.1, order=4.0, min_wingbeats=0)
    assert ok == {"speed_tol_frac": 0.1, "order": 4, "min_wingbeats": 0.0}
    for kw, msg in [
        ({"speed_tol_frac": 0}, "speed tolerance (fraction) must be > 0, got 0"),
        ({"pitch_tol_deg": -1}, "pitch tolerance (deg) must be > 0, got -1"),
        ({"min_wingbeats": -2}, "minimum wingbeats must be ≥ 0, got -2"),
        ({"order": 2.5}, "filter order must be a whole number ≥ 1, got 2.5"),
        ({"filter_periods": float("nan")}, "filter window (wingbeats) must be a finite number"),
        ({"cutoff_hz": None}, "cutoff (Hz) must be a number, got None"),
    ]:
        with pytest.raises(ValueError) as exc:
            gui_numbers(**kw)
        assert str(exc.value).startswith(msg), exc.value


def test_trial_label_and_crop_marks():
    from oidviz.app.status import crop_marks, trial_label

    info = {"trial_id": "dhydei-s2018-003", "mean_speed_m_s": 0.55}
    assert trial_label(info, {}) == "dhydei-s2018-003 · … seg · not run"  # scan not there yet
    assert trial_label(info, {}, {"n_accepted": 1}) == "dhydei-s2018-003 · 1 seg · not run"
    saved = {"curated": True, "saved": 1.0, "last": {"n_accepted": 2, "status": "ok"}}
    draft = {"settings": {}, "last": {"n_accepted": 0, "status": "no_segment"}}
    assert trial_label(info, saved, {"n_accepted": 1}) == "✔ dhydei-s2018-003 · 2 seg · ok"
    # the curated record's figures, and a mark that a draft exists
    line = trial_label(info, {**saved, "draft": draft})
    assert line == "✔ ● dhydei-s2018-003 · 2 seg · ok"
    assert trial_label(info, {"draft": draft}) == "● dhydei-s2018-003 · 0 seg · no segment"
    assert len("✔ ● dhydei-s2018-003 · 12 seg · approximate") <= 45  # fits the picker
    # Marks: accepted [start and stop], ends rounded to 1 ms; labels never crowd.
    marks = crop_marks(0.0, 0.7449333, [(0.0589, 0.2104)])
    assert marks == ((0.0, None), (0.0589, "[0.059"), (0.2104, "0.21]"), (0.744933, "0.745"))
    assert crop_marks(0.0, 1.0, []) == ((0.0, "0"), (1.0, "1"))


@pytest.mark.slow
def test_scan_counts_accepted_segments_before_any_trial_is_visited(dataset, tmp_path):
    """At start the app counts each trial's accepted segments with the paper's criteria in
    the background (the picker shows them before a visit): the same count a fresh
    preparation of the trial gives, measured, not the generator's ground truth."""
    from oidviz import insect
    from oidviz.app.server import App
    from oidviz.app.status import trial_label
    from oidviz.io import load_trial

    from .app_rrd import free_port

    app = App(dataset, port=free_port(), rerun_grpc_port=free_port(), rerun_web_port=None,
              sessions_dir=tmp_path / "s", cache_size=1)  # fmt: skip
    try:
        assert app.scan_done.wait(120)
        assert sorted(app.scan) == sorted(app.store.ids)
        for info in app.store.summary:
            tid = info["trial_id"]
            seg = insect.prepare_trial(load_trial(dataset, tid)).default_segmentation
            assert app.scan[tid]["n_accepted"] == len(seg.accepted)
            assert f" · {len(seg.accepted)} seg · not run" in trial_label(info, {}, app.scan[tid])
        assert len(app.store.cached_ids()) <= 1  # the scan never grows the trial cache
    finally:
        app.close()


def test_dataset_hashed_once_per_dataset_not_per_analysis(dataset, tmp_path):
    """The summary's file identity (oidviz.summary: file, file_sha256) is the dataset's
    SHA-256, read once per dataset (datasets reach hundreds of MB), not per recompute; a
    changed file is hashed again."""
    import os
    import shutil

    from oidviz.app import compute
    from oidviz.summary import file_sha256

    ds = tmp_path / "d.h5"
    shutil.copy(dataset, ds)
    store = compute.TrialStore(ds)
    data = [store.get(t) for t in store.ids]
    assert store.n_hashed == 1
    assert {d.file_sha256 for d in data} == {file_sha256(ds)} and data[0].file == str(ds.resolve())
    settings = compute.gui_default_settings(data[0]).replace(route="direct")
    res = compute.analyze(data[0], settings)
    for _ in range(3):
        s = compute.result_summary(res, data[0], settings)
    assert store.n_hashed == 1 and s["file_sha256"] == file_sha256(ds)
    assert s["trial_id"] == data[0].trial.trial_id and s["settings_source"] == "app"
    st = ds.stat()
    with open(ds, "ab") as fh:  # another file: new size and modification time
        fh.write(b"\0")
    os.utime(ds, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert store.file_sha256() == file_sha256(ds) and store.n_hashed == 2
