"""The session file: written footerless while the app runs, finalised with its footer on close,
and a live file left by a server that died is finalised by the next session in its folder."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rerun")

import rerun as rr  # noqa: E402
from rerun.chunk import RrdReader  # noqa: E402

from oidviz.app import rr_file  # noqa: E402
from oidviz.app.rr_file import (  # noqa: E402
    LIVE_SUFFIX,
    finalise_session_file,
    orphaned_live_files,
)
from oidviz.app.rr_session import RerunSession  # noqa: E402
from tests.app_rrd import read_chunks, rows  # noqa: E402


def _dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _write_live(path, n: int = 5) -> None:
    rec = rr.RecordingStream("oidviz", recording_id=path.name)
    rec.set_sinks(rr.FileSink(str(path), write_footer=False))
    for i in range(n):
        rec.set_time("time", duration=0.01 * i)
        rec.log("trial/T/x", rr.Scalars(float(i)))
    rec.flush(timeout_sec=10.0)
    rec.disconnect()


def test_close_turns_the_live_file_into_a_footed_rrd(tmp_path):
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    assert session.live_path.name.endswith(LIVE_SUFFIX)
    for i in range(4):
        session.rec.set_time("time", duration=0.1 * i)
        session.rec.log("trial/T/x", rr.Scalars(float(i)))
    session.rec.flush(timeout_sec=10.0)
    assert session.live_path.is_file() and not session.path.exists()
    with pytest.raises(Exception):  # noqa: B017 - rerun's own error type: no footer yet
        RrdReader(str(session.live_path)).store()
    session.close()
    assert session.finalise_problem is None
    assert not session.live_path.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [session.path.name]  # no temporaries
    RrdReader(str(session.path)).store()  # the footer is there
    got = [v[0] for v in rows(read_chunks(session.path), "/trial/T/x", "Scalars:scalars")]
    np.testing.assert_array_equal(np.ravel(got), [0.0, 1.0, 2.0, 3.0])  # logged above


def test_a_dead_servers_live_file_is_finalised_by_the_next_session(tmp_path):
    pid = _dead_pid()
    live = tmp_path / f"oidviz-20260101T000000Z-{pid}{LIVE_SUFFIX}"
    _write_live(live)
    mine = tmp_path / f"oidviz-20260101T000000Z-{os.getpid()}{LIVE_SUFFIX}"
    mine.write_bytes(b"")  # this process's own name: never taken for an orphan
    assert orphaned_live_files(tmp_path) == [live]
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    final = tmp_path / f"oidviz-20260101T000000Z-{pid}.rrd"
    deadline = time.monotonic() + 60
    while live.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    session.close()
    assert not live.exists() and mine.exists()
    got = [v[0] for v in rows(read_chunks(final), "/trial/T/x", "Scalars:scalars")]
    np.testing.assert_array_equal(np.ravel(got), np.arange(5.0))
    RrdReader(str(final)).store()


def test_a_file_that_cannot_be_finalised_is_kept_and_the_reason_given(tmp_path):
    live = tmp_path / f"oidviz-x-1{LIVE_SUFFIX}"
    live.write_bytes(b"not an rrd stream" * 10)
    final = tmp_path / "oidviz-x-1.rrd"
    why = finalise_session_file(live, final)
    assert why and "rerun rrd optimize" in why, why
    assert live.read_bytes() == b"not an rrd stream" * 10  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == [live.name]  # nothing else left


def test_a_large_live_file_is_finalised_by_a_detached_process(tmp_path, monkeypatch):
    """Beyond FINALISE_INLINE_BYTES, close() hands the file to a process of its own and
    returns; that process writes the same footed file and removes its lock."""
    from oidviz.app import rr_session

    monkeypatch.setattr(rr_session, "FINALISE_INLINE_BYTES", 0)
    session = RerunSession(tmp_path, grpc_port=0, web_port=None)
    for i in range(3):
        session.rec.set_time("time", duration=0.1 * i)
        session.rec.log("trial/T/x", rr.Scalars(float(i)))
    session.close()
    assert session.finalising_pid and session.finalise_problem is None
    deadline = time.monotonic() + 60
    while session.live_path.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not session.live_path.exists()
    got = [v[0] for v in rows(read_chunks(session.path), "/trial/T/x", "Scalars:scalars")]
    np.testing.assert_array_equal(np.ravel(got), [0.0, 1.0, 2.0])
    assert sorted(p.name for p in tmp_path.iterdir()) == [session.path.name]  # lock removed


def test_a_file_held_by_a_running_finaliser_is_left_to_it(tmp_path):
    pid = _dead_pid()
    live = tmp_path / f"oidviz-x-{pid}{LIVE_SUFFIX}"
    _write_live(live)
    lock = rr_file._lock_path(live)
    lock.write_text(str(os.getpid()))  # a running process holds it
    assert orphaned_live_files(tmp_path) == []
    why = finalise_session_file(live, tmp_path / "out.rrd")
    assert why == f"{live.name} is being finalised by process {os.getpid()}"
    assert live.exists() and lock.exists() and not (tmp_path / "out.rrd").exists()
    lock.write_text(str(_dead_pid()))  # its finaliser died: the lock is stale
    assert orphaned_live_files(tmp_path) == [live]
    assert finalise_session_file(live, tmp_path / "out.rrd") is None
    assert not lock.exists() and not live.exists()
