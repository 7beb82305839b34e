"""The app's compute worker: one thread, latest request per channel wins, errors survive."""

from __future__ import annotations

import threading
import time

import pytest

pytest.importorskip("viser")  # the app extra; the worker itself imports neither

from oidviz.app.worker import LatestWorker


def test_latest_wins_per_channel_and_order_kept():
    ran: list[tuple[str, int]] = []
    gate = threading.Event()
    w = LatestWorker()
    try:
        # The first job blocks the worker, so the next 50 submissions on "a" pile up.
        w.submit("a", lambda: (gate.wait(5), ran.append(("a", 0))))
        time.sleep(0.05)
        for i in range(1, 51):
            w.submit("a", lambda i=i: ran.append(("a", i)))
        w.submit("b", lambda: ran.append(("b", 1)))
        gate.set()
        assert w.wait_idle(5)
    finally:
        w.stop()
    # Only the running job and the newest pending job of each channel ran, in the order of
    # their (newest) submissions: a50 was submitted before b1.
    assert ran == [("a", 0), ("a", 50), ("b", 1)]
    assert w.n_dropped == 49  # the 49 superseded "a" requests (analytic count)


def test_exception_reported_and_worker_keeps_running():
    errors = []
    done = threading.Event()
    w = LatestWorker(on_error=lambda job, exc, tb: errors.append((job.channel, str(exc))))
    try:
        w.submit("x", lambda: 1 / 0)
        w.submit("y", done.set)
        assert done.wait(5)
        assert w.wait_idle(5)
    finally:
        w.stop()
    assert errors == [("x", "division by zero")]


def test_submit_never_blocks_on_running_work():
    w = LatestWorker()
    gate = threading.Event()
    try:
        w.submit("slow", lambda: gate.wait(5))
        t0 = time.perf_counter()
        for _ in range(1000):
            w.submit("fast", lambda: None)
        elapsed = time.perf_counter() - t0
        gate.set()
        assert w.wait_idle(5)
    finally:
        w.stop()
    assert elapsed < 0.5  # 1000 submissions while the worker is busy
