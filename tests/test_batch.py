"""`oidviz analyze PATH...` as a batch (issue 15, issue 11 item 8): inputs, project and crop
settings, the summary record, Parquet/CSV/JSON tables, error rows, resume after kill -9."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from oidviz.batch.table import PartStore, read_rows
from oidviz.cli import main
from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.io import load_trial, save_dataset
from oidviz.summary import FIELDS, TrialSummary, file_sha256, row_key, summarize
from oidviz.synth import SynthConfig, generate_trial

# Noise-free, dropout-free, short trials with a straight segment: the direct route gives
# an optimal inverse on them in well under a second each.
CLEAN = SynthConfig(
    straight_fraction=1.0, tracking_noise_scale=0.0, dropout_rate_hz=0.0, n_frames=3000
)
DIRECT = ["--route", "direct", "--bootstrap", "0", "--quiet"]
TIMING_KEYS = {"timings", "time_prepare_s", "time_analyze_s"}


@pytest.fixture(scope="module")
def trials():
    return [generate_trial(4, i, config=CLEAN, straight=True) for i in range(2)]


@pytest.fixture()
def dataset(tmp_path, trials):
    path = tmp_path / "set.h5"
    save_dataset(path, trials)
    return path


def _same_rows(a, b, tol=1e-9):
    """Rows equal up to timings (wall clock), floats to ``tol`` relative."""
    assert [row_key(r) for r in a] == [row_key(r) for r in b]
    for x, y in zip(a, b, strict=True):
        for k in x:
            if k in TIMING_KEYS:
                continue
            vx, vy = x[k], y[k]
            if isinstance(vx, (list, float)):
                np.testing.assert_allclose(
                    np.array(vx, dtype=float), np.array(vy, dtype=float), rtol=tol, atol=0,
                    err_msg=k,
                )  # fmt: skip
            else:
                assert vx == vy, k


def test_summary_fields_are_the_record_and_round_trip(dataset, trials):
    assert [f.name for f in FIELDS] == list(TrialSummary.__dataclass_fields__)
    s = AnalysisSettings(route="direct")
    res = analyze(prepare_trial(trials[0]), s)
    summ = summarize(
        res, file=dataset, file_hash=file_sha256(dataset), settings=s.to_dict(), curated=None
    )
    # values from the result they summarise (the same numbers, no recomputation)
    np.testing.assert_array_equal(np.array(summ.K_hat), res.K_hat)
    q, r = res.relative_weights()
    np.testing.assert_array_equal(np.array(summ.Q_rel), q)
    np.testing.assert_array_equal(np.array(summ.R_rel), r)
    assert summ.inverse_status == res.inverse_status == "optimal" and summ.status == "ok"
    # round trip through strict JSON
    d = json.loads(json.dumps(summ.to_dict(), allow_nan=False))
    assert TrialSummary.from_dict(d) == summ
    assert list(d) == [f.name for f in FIELDS]


def test_tables_read_back_without_oidviz(tmp_path, dataset, trials):
    """Parquet, CSV and JSON hold the same rows; pandas and pyarrow read them with no oidviz
    code, and the K̂ read back is the one insect.analyze computes (independent run)."""
    import pandas as pd
    import pyarrow.parquet as pq

    outs = {ext: tmp_path / f"res{ext}" for ext in (".parquet", ".csv", ".json")}
    for out in outs.values():
        assert main(["analyze", str(dataset), *DIRECT, "--out", str(out)]) == 0
    rows = {ext: read_rows(p) for ext, p in outs.items()}
    _same_rows(rows[".parquet"], rows[".csv"], tol=0)  # repr floats: exact
    _same_rows(rows[".parquet"], rows[".json"], tol=0)
    ref = {t.trial_id: analyze(prepare_trial(t), AnalysisSettings(route="direct")) for t in trials}

    table = pq.read_table(outs[".parquet"])
    meta = json.loads(table.schema.metadata[b"oidviz"])
    assert meta["states"] == ["u", "w", "q", "theta"]
    assert meta["inputs"] == ["Phi", "beta_c", "phi_off"]
    assert str(table.schema.field("K_hat").type).startswith("fixed_size_list")
    df = pd.read_parquet(outs[".parquet"])
    assert len(df) == 2 and set(df["trial_id"]) == set(ref)
    for _, row in df.iterrows():
        np.testing.assert_array_equal(np.stack(row["K_hat"]), ref[row["trial_id"]].K_hat)
        assert row["settings.route"] == "direct" and row["status"] == "ok"
    csv = pd.read_csv(outs[".csv"])
    for _, row in csv.iterrows():
        K = ref[row["trial_id"]].K_hat
        assert row["K_hat.beta_c.w"] == K[1, 1] and row["K_hat.Phi.theta"] == K[0, 3]
    js = pd.read_json(outs[".json"])
    assert list(js["trial_id"]) == list(df["trial_id"])


def test_many_inputs_unique_ids_and_filters(tmp_path, dataset, capsys):
    sub = tmp_path / "archive" / "day2"
    sub.mkdir(parents=True)
    copy = sub / "set.h5"
    shutil.copy(dataset, copy)
    out = tmp_path / "r.json"
    # the file, its directory (recursive), and a glob naming both again: two files, once each
    args = [str(dataset), str(tmp_path / "archive"), str(tmp_path / "**" / "*.h5")]
    assert main(["analyze", *args, *DIRECT, "--trials", "*-000", "--out", str(out)]) == 0
    rows = read_rows(out)
    # identical copies keep their own rows: (file, trial id) is the identity
    assert sorted((Path(r["file"]), r["trial_id"]) for r in rows) == sorted(
        [(dataset.resolve(), "dhydei-s4-000"), (copy.resolve(), "dhydei-s4-000")]
    )
    assert rows[0]["file_sha256"] == rows[1]["file_sha256"] == file_sha256(dataset)
    capsys.readouterr()
    assert main(["analyze", str(dataset), *DIRECT, "--trials", "nope*"]) == 2
    assert "--trials: ['nope*'] match no trial id" in capsys.readouterr().err
    # a missing file and a corrupt file among good ones: named, the good work kept
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file")
    missing = tmp_path / "missing.h5"
    assert main(["analyze", str(missing), str(bad), str(dataset), *DIRECT, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{missing}: no such file or directory" in err and f"{bad.resolve()}: skipped" in err
    assert len(read_rows(out)) == 2


def test_trial_that_raises_is_an_error_row(tmp_path, dataset, capsys):
    # trial 001 loses its position array: loading it raises (DatasetError), trial 000 runs
    with h5py.File(dataset, "r+") as f:
        del f["trials/dhydei-s4-001/position"]
    out = tmp_path / "r.csv"
    assert main(["analyze", str(dataset), *DIRECT, "--out", str(out)]) == 1
    by_id = {r["trial_id"]: r for r in read_rows(out)}
    assert by_id["dhydei-s4-000"]["status"] == "ok"
    err = by_id["dhydei-s4-001"]
    assert err["status"] == "error" and "DatasetError" in err["reason"]
    assert "position" in err["reason"] and err["K_hat"] is None


def test_project_and_crop_reproduce_the_app(tmp_path, dataset, capsys):
    """A crop curated in the app (oidviz.app.compute with the GUI's settings, saved with
    Project.save_curated) is reproduced by `oidviz analyze`: the dataset's own project file
    by default, --project FILE, and --crop; K̂, Q̂, R̂ as the app computed them."""
    from oidviz.app import compute
    from oidviz.app.project import Project, project_path_for

    store = compute.TrialStore(dataset)
    tid = "dhydei-s4-001"
    data = store.get(tid)
    # the GUI's settings on the direct route (ml_lqr would take seconds per analysis here)
    base = compute.gui_default_settings(data).replace(route="direct")
    seg = compute.analyze(data, base).segment
    crop = (seg[0] + 0.02, seg[1] - 0.03)  # a curated sub-span of the accepted segment
    settings = base.replace(crop=crop)
    app = compute.analyze(data, settings)
    assert app.status == "ok"
    Project(project_path_for(dataset), dataset=dataset).save_curated(
        tid, curated=True, segment=list(app.segment), settings=settings.to_dict(),
        last=compute.result_summary(app, data, settings),
    )  # fmt: skip

    def check(row):
        assert row["settings"]["crop"] == list(crop) and row["status"] == "ok"
        np.testing.assert_array_equal(np.array(row["K_hat"]), app.K_hat)
        np.testing.assert_array_equal(np.array(row["Q_hat"]), app.Q_hat)
        np.testing.assert_array_equal(np.array(row["R_hat"]), app.R_hat)
        summ = compute.result_summary(app, data, settings)  # the app's summary of its result
        assert row["Q_rel"] == summ["Q_rel"] and row["R_rel"] == summ["R_rel"]
        assert row["settings_hash"] == summ["settings_hash"]  # one settings record, one hash
        assert row["file_sha256"] == summ["file_sha256"]

    out = tmp_path / "r.json"
    # the CLI's own defaults are the ml_lqr route: the project's saved settings win
    assert main(["analyze", str(dataset), "--quiet", "--out", str(out), "--trials", tid]) == 0
    (row,) = read_rows(out)
    assert row["settings_source"] == "project" and row["curated"] is True
    check(row)
    moved = tmp_path / "elsewhere.json"
    project_path_for(dataset).rename(moved)
    assert main(["analyze", str(dataset), "--quiet", "--out", str(out), "--project",
                 str(moved), "--trials", tid]) == 0  # fmt: skip
    (row,) = read_rows(out)
    check(row)
    # --crop with the app's settings on the command line
    assert main(["analyze", str(dataset), *DIRECT, "--trial", tid, "--crop", *map(str, crop),
                 "--out", str(out)]) == 0  # fmt: skip
    (row,) = read_rows(out)
    assert row["settings_source"] == "crop"
    check(row)
    # an invalid record is set aside by the project, reported, and its trial runs with the
    # command-line settings; the valid record is still used
    doc = json.loads(moved.read_text())
    doc["trials"]["dhydei-s4-000"] = {"curated": True, "saved": 1.0,
                                      "settings": {"route": "bogus"}}  # fmt: skip
    moved.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["analyze", str(dataset), *DIRECT, "--project", str(moved), "--out",
                 str(out)]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "dhydei-s4-000" in err and "that trial runs with the command-line settings" in err
    by_id = {r["trial_id"]: r for r in read_rows(out)}
    assert by_id["dhydei-s4-000"]["settings_source"] == "command line"
    check(by_id[tid])
    assert main(["analyze", str(dataset), *DIRECT, "--crop", "0.1", "0.3"]) == 2
    assert "--crop: applies to exactly one trial, but 2 are selected" in capsys.readouterr().err


@pytest.mark.slow
def test_resume_after_kill_9(tmp_path, trials):
    """Kill the client with SIGKILL mid-batch: no output file, the finished parts intact;
    --resume computes only the rest and gives the uninterrupted run's table, no duplicates."""
    files = []
    save_dataset(tmp_path / "d0.h5", trials)
    for i in range(1, 5):  # copies: distinct (file, trial id) rows, one generation
        files.append(tmp_path / f"d{i}.h5")
        shutil.copy(tmp_path / "d0.h5", files[-1])
    files.insert(0, tmp_path / "d0.h5")
    out = tmp_path / "res.parquet"
    cmd = [sys.executable, "-m", "oidviz.cli", "analyze", *map(str, files), *DIRECT]
    cmd += ["--out", str(out)]
    # a part per trial: with the default 1 s, 10 quick trials can all finish within the
    # first part's second, and the kill then comes after the last row (seen: n_done 10)
    kill_cmd = [*cmd, "--checkpoint-s", "0"]
    parts = PartStore(out)
    proc = subprocess.Popen(kill_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not parts.part_files() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(30)
    assert proc.returncode == -signal.SIGKILL, "the batch ended before it could be killed"
    assert not out.exists()
    n_done = len(parts.read())
    assert 0 < n_done < 10
    res = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{10 - n_done} trial(s) analysed" in res.stdout
    assert f"{n_done} already in the output" in res.stdout
    assert not parts.dir.exists()
    resumed = read_rows(out)
    assert len({row_key(r) for r in resumed}) == len(resumed) == 10
    fresh = tmp_path / "fresh.parquet"
    assert main(["analyze", *map(str, files), *DIRECT, "--out", str(fresh)]) == 0
    _same_rows(read_rows(fresh), resumed, tol=0)


def test_bad_arguments_name_themselves(tmp_path, dataset, capsys):
    for argv, msg in (
        (["--resume"], "--resume: needs --out FILE"),
        (["--out", str(tmp_path / "r.xlsx")], "--out: expected a .parquet, .csv or .json"),
        (["--workers", "0"], "--workers: expected a positive integer"),
        (["--workers", "2", "--scheduler", "tcp://x:1"], "--workers and --scheduler"),
        (["--pool", "--out", str(tmp_path / "r.json")], "--pool: needs one dataset file"),
        (["--project", str(tmp_path / "none.json")], "--project: "),
        (["--crop", "0.3", "0.1"], "--crop: expected T0 < T1"),
        (["--checkpoint-s", "-1", "--out", str(tmp_path / "r.json")], "--checkpoint-s: expected"),
    ):
        capsys.readouterr()
        assert main(["analyze", str(dataset), *DIRECT, *argv]) == 2, argv
        assert msg in capsys.readouterr().err, argv


def test_legacy_single_file_output_is_unchanged_with_project(tmp_path, dataset, capsys):
    """One file in-process without --out keeps the full JSON records ({trial, ...})."""
    assert main(["analyze", str(dataset), *DIRECT, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["trial"] for r in rows] == ["dhydei-s4-000", "dhydei-s4-001"]
    assert all(r["route"] == "direct" and "methods" in r for r in rows)
    t = load_trial(dataset, "dhydei-s4-000")
    ref = analyze(prepare_trial(t), AnalysisSettings(route="direct"))
    np.testing.assert_array_equal(np.array(rows[0]["K_hat"]), ref.K_hat)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_a_clear_error_in_time(dataset, capsys):
    addr = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    t0 = time.monotonic()
    argv = ["analyze", str(dataset), *DIRECT, "--scheduler", addr, "--scheduler-timeout", "2"]
    assert main(argv) == 2
    assert time.monotonic() - t0 < 10
    assert f"--scheduler: cannot reach {addr} within 2 s" in capsys.readouterr().err


@pytest.mark.slow
def test_dask_scheduler_and_workers_give_the_in_process_rows(tmp_path, dataset):
    """`dask scheduler` + `dask worker` (two processes, one thread each) on loopback as
    subprocesses; `oidviz analyze --scheduler` gives the in-process rows to 1e-9."""
    from distributed import Client

    dask = str(Path(sys.executable).parent / "dask")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    quiet = dict(stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            **quiet,
        )
    ]
    try:
        procs.append(
            subprocess.Popen(
                [dask, "worker", addr, "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                 "--host", "127.0.0.1"],
                **quiet,
            )
        )  # fmt: skip
        with Client(addr, timeout="60s") as c:
            c.wait_for_workers(2, timeout=180)
            assert sorted(c.nthreads().values()) == [1, 1]
        out_c, out_i = tmp_path / "cluster.parquet", tmp_path / "here.parquet"
        argv = ["analyze", str(dataset), *DIRECT, "--out"]
        assert main([*argv, str(out_c), "--scheduler", addr]) == 0
        assert main([*argv, str(out_i)]) == 0
        _same_rows(read_rows(out_i), read_rows(out_c), tol=1e-9)
        # A worker killed (SIGKILL) while it runs a task: its nanny restarts it, the
        # scheduler runs the task again, and the table is complete and the same.
        out_k = tmp_path / "killed.parquet"
        codes = []
        run = threading.Thread(
            target=lambda: codes.append(main([*argv, str(out_k), "--scheduler", addr]))
        )
        run.start()  # fmt: skip
        killed = None
        with Client(addr, timeout="60s") as c:
            deadline = time.monotonic() + 120
            while killed is None and run.is_alive() and time.monotonic() < deadline:
                busy = [w for w, tasks in c.processing().items() if tasks]
                if busy:
                    killed = c.run(os.getpid, workers=busy[:1])[busy[0]]
                    os.kill(killed, signal.SIGKILL)
                time.sleep(0.05)
        run.join(300)
        assert killed is not None and codes == [0]
        _same_rows(read_rows(out_i), read_rows(out_k), tol=1e-9)
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(60)


@pytest.mark.slow
def test_local_cluster_workers_give_the_in_process_rows(tmp_path, dataset, capsys):
    out_w, out_i = tmp_path / "w.json", tmp_path / "i.json"
    assert main(["analyze", str(dataset), *DIRECT, "--out", str(out_w), "--workers", "2"]) == 0
    assert "on 2 local workers (2 threads" in capsys.readouterr().out
    assert main(["analyze", str(dataset), *DIRECT, "--out", str(out_i)]) == 0
    _same_rows(read_rows(out_i), read_rows(out_w), tol=1e-9)
