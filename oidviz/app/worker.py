"""One compute thread, latest request wins.

viser runs GUI callbacks on a thread pool, and one slider drag fires many of them (facts.md).
Callbacks therefore never compute: they call :meth:`LatestWorker.submit` with a *channel* (for
example ``"client-3/trial"``) and a job. The worker keeps only the newest pending job of each
channel, runs the jobs one at a time in submission order, and hands each job's exception to
``on_error`` instead of dying, so a failed stage never stops the server.

No viser or rerun import here.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Job", "LatestWorker"]


@dataclass
class Job:
    """A unit of work: ``fn()`` runs on the worker; ``seq`` orders submissions."""

    channel: str
    fn: Callable[[], object]
    seq: int = 0
    label: str = ""
    meta: dict = field(default_factory=dict)


class LatestWorker:
    """A single worker thread with per-channel latest-wins coalescing.

    Parameters
    ----------
    on_error : callable(job, exc, traceback_text), optional
        Called on the worker thread when a job raises. Default: print the traceback.
    name : str
        Thread name.
    """

    def __init__(
        self,
        on_error: Callable[[Job, BaseException, str], None] | None = None,
        name: str = "oidviz-worker",
    ):
        self._pending: dict[str, Job] = {}
        self._cond = threading.Condition()
        self._seq = 0
        self._stop = False
        self._busy = False
        self._on_error = on_error or (lambda job, exc, tb: print(tb, flush=True))
        self.n_run = 0
        self.n_dropped = 0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, channel: str, fn: Callable[[], object], label: str = "", **meta) -> int:
        """Queue ``fn`` on ``channel``, replacing any job of that channel not yet started.

        Returns the job's sequence number. Never blocks on running work.
        """
        with self._cond:
            self._seq += 1
            if channel in self._pending:
                self.n_dropped += 1
            self._pending[channel] = Job(channel, fn, self._seq, label, meta)
            self._cond.notify()
            return self._seq

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                channel = min(self._pending, key=lambda c: self._pending[c].seq)
                job = self._pending.pop(channel)
                self._busy = True
            try:
                job.fn()
            except BaseException as exc:  # noqa: BLE001 - the server must keep running
                try:
                    self._on_error(job, exc, traceback.format_exc())
                except Exception:  # noqa: BLE001
                    traceback.print_exc()
            finally:
                with self._cond:
                    self._busy = False
                    self.n_run += 1
                    self._cond.notify_all()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until nothing is pending or running; True if idle before ``timeout``."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._busy, timeout)

    def stop(self, timeout: float = 10.0) -> None:
        """Finish the running job (pending ones are dropped) and end the thread."""
        with self._cond:
            self._stop = True
            self._pending.clear()
            self._cond.notify_all()
        self._thread.join(timeout)
