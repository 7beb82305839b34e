"""The app's rerun session keeps its threads and memory flat under repeated use.

Threads are the process's OS threads (``/proc/self/status``; rerun's are not Python threads,
so ``threading.active_count`` does not see them).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("rerun")

from oidviz.app import blueprint, rr_session  # noqa: E402

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="reads /proc/self/status"
)


def _status() -> tuple[int, float]:
    text = Path("/proc/self/status").read_text()
    threads = int(re.search(r"Threads:\s+(\d+)", text).group(1))
    rss = int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024
    return threads, rss


def test_blueprint_sends_keep_thread_count_constant(tmp_path):
    session = rr_session.RerunSession(tmp_path, grpc_port=0, web_port=None)
    try:
        for tid in ("A", "B", "A"):  # warm-up: the first sends allocate rerun's pools
            session.focus(tid)
        threads0, _ = _status()
        n = 60
        for i in range(n):
            assert session.focus("A" if i % 2 else "B")
        threads1, _ = _status()
        assert session.blueprints_sent == 1 + 3 + n
        # Each leaked blueprint stream kept two batcher threads (120 here before the fix).
        assert threads1 - threads0 <= 2, (threads0, threads1)
    finally:
        session.close()


def test_send_blueprint_releases_its_stream(tmp_path):
    import rerun as rr

    rec = rr.RecordingStream("oidviz-test")
    rec.set_sinks(rr.FileSink(str(tmp_path / "bp.rrd")))
    bp = blueprint.session_blueprint("T")
    rr_session.send_blueprint(rec, bp)
    threads0, _ = _status()
    for _ in range(40):
        rr_session.send_blueprint(rec, bp)
    threads1, _ = _status()
    assert threads1 - threads0 <= 2, (threads0, threads1)
    rec.flush()
    rec.disconnect()
    # what was sent is a blueprint in the file (rerun's reader lists its stores)
    from rerun.chunk import RrdReader

    assert len(list(RrdReader(str(tmp_path / "bp.rrd")).blueprints())) >= 1


def test_viser_callback_pool_is_started_whole_and_stays_so():
    import threading
    import time

    import viser

    from oidviz.app.launch import free_port
    from oidviz.app.server import prestart_callback_threads

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        pool = server._thread_executor
        n = prestart_callback_threads(server)
        assert n == pool._max_workers == len(pool._threads)  # every worker exists now
        threads0, _ = _status()
        # bursts of concurrent callbacks, as GUI events arrive while others still run
        for _ in range(5):
            gate = threading.Event()
            futures = [pool.submit(gate.wait, 5.0) for _ in range(n)]
            time.sleep(0.05)
            gate.set()
            for f in futures:
                f.result(10)
        threads1, _ = _status()
        assert len(pool._threads) == n and threads1 == threads0, (threads0, threads1)
    finally:
        server.stop()
