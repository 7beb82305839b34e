"""The app's compute worker (one thread, latest request per channel wins, errors survive)
and the per-tab warm-start cache of the inverse LQR."""

from __future__ import annotations

import threading
import time
import types

import numpy as np
import pytest

pytest.importorskip("viser")  # the app extra; the worker itself imports neither

from oidviz.app import compute
from oidviz.app.worker import LatestWorker, TabScheduler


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


# --- The per-tab warm-start cache of the inverse LQR (oidviz.app.compute) -------------------


def _result(status="approximate", q=1.0, reason="", inverse_s=0.5):
    inv = types.SimpleNamespace(
        status=status,
        Q=q * np.eye(4),
        R=np.eye(3),
        solver_stats={"warm_start": {"used": True}} if status == "approximate" else {},
    )
    return types.SimpleNamespace(
        inverse=inv,
        K_hat=q * np.ones((3, 4)),
        status=status,
        reason=reason,
        timings={"inverse_s": inverse_s},
    )


def _settings(plant="eq26", objective="max_diagonal"):
    return types.SimpleNamespace(plant=plant, objective=objective)


def test_warm_cache_keys_stores_only_approximate_and_is_read_only():
    c = compute.WarmStartCache(max_entries=2)
    k = c.key("t1", _settings())
    assert c.get(k) is None
    c.update(k, _result("infeasible"))
    assert c.get(k) is None  # no weights to start from
    c.update(k, _result("approximate", q=2.0))
    Q, R, K = c.get(k)
    np.testing.assert_array_equal(Q, 2.0 * np.eye(4))
    np.testing.assert_array_equal(K, 2.0 * np.ones((3, 4)))
    with pytest.raises(ValueError):
        Q[0, 0] = 5.0  # entries are shared between threads: immutable
    # Another plant or objective of the same trial is another key.
    assert c.get(c.key("t1", _settings(plant="quasi_steady"))) is None
    assert c.get(c.key("t1", _settings(objective="condition"))) is None
    # LRU bound: a third key pushes out the least recently used.
    c.update(c.key("t2", _settings()), _result())
    c.get(k)
    c.update(c.key("t3", _settings()), _result())
    assert len(c) == 2 and c.get(k) is not None and c.get(c.key("t2", _settings())) is None


def test_warm_cache_expect_fast():
    c = compute.WarmStartCache()
    k = c.key("t", _settings())
    assert not c.expect_fast(k)  # nothing known: show the preview first
    c.note_inverse_time(k, 0.001)  # e.g. an inverse that stopped at the Hurwitz check
    assert c.expect_fast(k)
    c.note_inverse_time(k, 0.8)
    assert not c.expect_fast(k)
    c.update(k, _result())  # a warm start is cached
    assert c.expect_fast(k)


def test_compute_analyze_threads_the_warm_start(monkeypatch):
    calls = []

    def fake_analyze(prep, settings, warm_start=None, **kw):
        calls.append(warm_start)
        if warm_start is not None and prep == "bad":
            return _result("failed", reason="ValueError: warm_start: Q has shape (2, 2)")
        return _result("approximate", q=float(len(calls)))

    class FakeStages:  # oidviz.insect.FastStages: the slow stage runs in complete()
        def __init__(self, prep, settings):
            self.prep, self.settings = prep, settings

        def complete(self, warm_start=None, should_stop=None):
            return fake_analyze(self.prep, self.settings, warm_start)

    fake = types.SimpleNamespace(fast_stages=FakeStages)
    monkeypatch.setattr(compute.analysis, "insect", lambda: fake)  # where analyze looks it up
    data = types.SimpleNamespace(prepared="ok", trial=types.SimpleNamespace(trial_id="t"))
    cache = compute.WarmStartCache()
    compute.analyze(data, _settings(), warm_cache=cache)
    compute.analyze(data, _settings(), warm_cache=cache)
    assert calls[0] is None  # cold first
    np.testing.assert_array_equal(calls[1][0], np.eye(4))  # the first solution's Q̂
    np.testing.assert_array_equal(calls[1][2], np.ones((3, 4)))  # ... and its K̂
    compute.analyze(data, _settings(), warm_cache=None)
    assert calls[2] is None  # no cache, no warm start
    # A cached start the inverse rejects as malformed is dropped and the solve re-run cold.
    calls.clear()
    bad = types.SimpleNamespace(prepared="bad", trial=types.SimpleNamespace(trial_id="t"))
    r = compute.analyze(bad, _settings(), warm_cache=cache)
    assert calls[0] is not None and calls[1] is None and r.status == "approximate"


def test_warm_caches_of_two_tabs_are_independent_and_thread_safe():
    tabs = [compute.WarmStartCache(max_entries=8) for _ in range(2)]
    errors = []

    def hammer(cache, q):
        try:
            for i in range(300):
                k = cache.key(f"t{i % 5}", _settings())
                cache.update(k, _result(q=q))
                ws = cache.get(k)
                assert ws is not None and ws[0][0, 0] == q
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(tabs[i % 2], 1.0 + i % 2)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert not errors
    # Each tab only ever saw its own solutions.
    for q, cache in zip((1.0, 2.0), tabs, strict=True):
        for i in range(5):
            assert cache.get(cache.key(f"t{i}", _settings()))[0][0, 0] == q


@pytest.mark.slow
def test_warm_started_result_is_replaced_by_the_cold_solve(monkeypatch, tmp_path):
    """A warm start makes Q̂/R̂ depend on the crops visited before; the tab's finaliser
    re-solves the same settings cold, which is exactly what a fresh analysis gives (what
    `oidviz analyze` and the saved project reproduce). Real data: the shipped trial 003,
    whose 0.5 s crops near 0.24 s take the approximate inverse."""
    from oidviz.app import client
    from oidviz.app.project import Project
    from oidviz.io import default_dataset_path

    store = compute.TrialStore(default_dataset_path())
    tid = "dhydei-s2018-003"
    data = store.get(tid)
    # the direct route's approximate inverse (the app's default route is ml_lqr)
    base = compute.gui_default_settings(data).replace(route="direct")
    s1, s2 = (base.replace(crop=(a, a + 0.5)) for a in (0.24, 0.241))
    cache = compute.WarmStartCache()
    r1 = compute.analyze(data, s1, warm_cache=cache)
    assert r1.inverse_status == "approximate" and not compute.warm_started(r1)
    r2 = compute.analyze(data, s2, warm_cache=cache)
    assert compute.warm_started(r2)
    logged = []
    monkeypatch.setattr(client, "log_trial_result", lambda *a, **k: logged.append(k["stage"]))
    ui = client.ClientUI.__new__(client.ClientUI)
    ui.data, ui.settings, ui.result, ui.version = data, s2, r2, 1
    ui.warm_cache = cache
    ui.sched = TabScheduler(lambda *a: None)
    ui._show_result = lambda *a, **k: None
    ui._draw_saved_state = lambda: None
    ui.refresh_labels_if_changed = lambda: None
    ui.app = types.SimpleNamespace(
        session=types.SimpleNamespace(next_version=lambda t: 2),
        project=Project(tmp_path / "p.json"),
    )
    assert ui._job_finalise(tid, compute.settings_to_dict(s2))
    cold = compute.analyze(data, s2)  # fresh, no cache
    assert not compute.warm_started(ui.result) and ui.version == 2 and logged == ["all"]
    np.testing.assert_array_equal(ui.result.Q_hat, cold.Q_hat)
    np.testing.assert_array_equal(ui.result.R_hat, cold.R_hat)
    # the tab's working state is a draft: never the curated record
    assert ui.app.project.saved(tid) is None
    draft, want = ui.app.project.draft(tid)["last"], compute.result_summary(cold, data, s2)
    assert draft["Q_rel"] == want["Q_rel"] and draft["R_rel"] == want["R_rel"]
    # the next warm start is anchored on the reproducible solution
    Q, _, K = cache.get(cache.key(tid, s2))
    np.testing.assert_array_equal(Q, cold.inverse.Q)
    assert not ui._job_finalise(tid)  # nothing warm left to replace
    # A re-solve scheduled before a newer crop request is dropped without solving.
    ui.result = r2
    for _ in range(5):
        ui.sched.request()
    assert not ui._job_finalise(tid, compute.settings_to_dict(s2), requests=4)
    assert ui.result is r2 and logged == ["all"]


# --- A tab's request book (TabScheduler), without a browser ---------------------------------


class ManualTimer:
    """A timer that fires only when the test says so."""

    made: list = []

    def __init__(self, seconds, fn):
        self.seconds, self.fn, self.cancelled, self.started = seconds, fn, False, False
        ManualTimer.made.append(self)

    def start(self):
        self.started = True

    def cancel(self):
        self.cancelled = True

    def fire(self):
        if not self.cancelled:
            self.fn()


def _scheduler():
    submitted, states = [], []
    ManualTimer.made = []
    sched = TabScheduler(
        lambda kind, fn, label: submitted.append((kind, fn, label)),
        on_pending=states.append,
        rest_s=0.6,
        timer=ManualTimer,
    )
    return sched, submitted, states


def test_scheduler_up_to_date_only_when_the_job_answered_the_newest_request():
    sched, _, states = _scheduler()
    assert not sched.pending
    sched.request()  # a drag step
    n = sched.begin()  # its job starts, reading the GUI now
    sched.request()  # another step while the job runs
    assert not sched.finish(n) and sched.pending  # the shown result is for older settings
    assert states == [True, True, True]
    m = sched.begin()  # the queued job starts: it reads the newest settings
    assert sched.finish(m) and not sched.pending and states[-1] is False
    assert sched.is_current(m) and not sched.is_current(n)
    # a stale job that finishes late never turns an answered tab back to pending
    assert sched.finish(n) and not sched.pending


def test_scheduler_resolve_fires_after_rest_and_a_request_cancels_it():
    sched, submitted, _ = _scheduler()
    ran = []
    assert sched.schedule_resolve(ran.append, "re-solve t")
    (t1,) = ManualTimer.made
    assert t1.seconds == 0.6 and t1.started and sched.resolve_scheduled
    sched.request()  # a new crop before the rest ends
    assert t1.cancelled and not sched.resolve_scheduled and sched.cancel_event.is_set()
    t1.fire()
    assert submitted == []  # a cancelled timer submits nothing
    sched.schedule_resolve(ran.append, "re-solve t")
    t2 = ManualTimer.made[-1]
    t2.fire()
    ((kind, fn, label),) = submitted
    assert (kind, label) == ("final", "re-solve t") and not sched.resolve_scheduled
    fn()
    assert ran == [1]  # the request count when it was scheduled


def test_scheduler_start_resolve_refuses_moot_or_closed():
    sched, _, _ = _scheduler()
    sched.request()
    ev = sched.start_resolve(1)
    assert ev is not None and not ev.is_set()
    sched.request()  # a new request abandons the running re-solve ...
    assert ev.is_set()
    assert sched.start_resolve(1) is None  # ... and a re-solve for request 1 is moot
    sched.close()
    assert sched.start_resolve(None) is None and sched.closed
    assert not sched.schedule_resolve(lambda n: None)  # a closed tab schedules nothing


def test_scheduler_threads_count_every_request():
    sched = TabScheduler(lambda *a: None)
    threads = [
        threading.Thread(target=lambda: [sched.request() for _ in range(200)]) for _ in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert sched.requests == 800 and sched.pending
    assert sched.finish(sched.begin()) and not sched.pending


def test_scheduler_analysis_is_abandoned_only_by_this_tabs_next_request():
    # A running analysis (a cold ML-LQR fit takes seconds) is abandoned by the tab's next
    # request -- whose job then answers -- and by nothing else: scheduling or cancelling the
    # at-rest re-solve (which another tab's request does) must leave it running, or the tab
    # would wait for an answer no job gives.
    sched, _, _ = _scheduler()
    n = sched.request()
    ev = sched.start_analysis(n)
    assert not ev.is_set()
    sched.cancel_resolve()  # another tab's request interrupts this tab's re-solves
    assert sched.schedule_resolve(lambda n: None)
    assert not ev.is_set()
    sched.request()  # a newer pick or crop of this tab
    assert ev.is_set()
    assert sched.start_analysis(n).is_set()  # a job that began before it is moot at once
    ev2 = sched.start_analysis(sched.begin())
    assert not ev2.is_set()
    sched.close()
    assert ev2.is_set()
