"""One compute thread, latest request wins; one request book per browser tab.

viser (1.1.1) runs GUI callbacks on a thread pool, so several can run at once, and one slider
drag fires many of them; setting ``handle.value`` from Python fires ``on_update`` too.
Callbacks therefore never compute: they call :meth:`LatestWorker.submit` with a *channel* (for
example ``"client-3/trial"``) and a job. The worker keeps only the newest pending job of each
channel, runs the jobs one at a time in submission order, and hands each job's exception to
``on_error`` instead of dying, so a failed stage never stops the server.

:class:`TabScheduler` is one tab's state machine around it: request counters (is what the tab
shows up to date, or is a newer request waiting?), the timer of the at-rest cold re-solve and
the event that cancels a running one. The tab's viser code only draws what it reports.

No viser or rerun import here.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Job", "LatestWorker", "TabScheduler"]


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

    def submit(
        self, channel: str, fn: Callable[[], object], label: str = "", **meta: object
    ) -> int:
        """Queue ``fn`` on ``channel``, replacing any job of that channel not yet started.

        Never blocks on running work.

        Parameters
        ----------
        channel : str
            Coalescing key (e.g. ``"c3/analysis"``: one tab's analyses): a newer job of the
            same channel replaces a pending one.
        fn : callable
            The job, called without arguments on the worker thread; its return value is
            ignored and an exception goes to ``on_error``.
        label : str, optional
            What the job does, in words (named in error messages).
        **meta : object
            Kept on the :class:`Job` for ``on_error`` (the app passes ``ui`` and
            ``trial_id``).

        Returns
        -------
        int
            The job's sequence number (1, 2, ... in submission order).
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
        """Block until nothing is pending or running.

        Parameters
        ----------
        timeout : float or None, optional
            Longest wait, s; None waits as long as it takes.

        Returns
        -------
        bool
            True when the worker became idle before ``timeout``.
        """
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._busy, timeout)

    def stop(self, timeout: float = 10.0) -> None:
        """Finish the running job (pending ones are dropped) and end the thread.

        Parameters
        ----------
        timeout : float, optional
            Longest wait for the running job, s; the thread is a daemon, so a job still
            running then does not keep the process alive.
        """
        with self._cond:
            self._stop = True
            self._pending.clear()
            self._cond.notify_all()
        self._thread.join(timeout)


class TabScheduler:
    """One browser tab's request book: counters, the at-rest re-solve timer, its cancellation.

    An analysis job reads the tab's settings when it *starts*, so it answers every request made
    before that (:meth:`begin` returns their count); when it has shown its result it calls
    :meth:`finish`, and the tab is up to date unless a request came meanwhile. A request also
    cancels the scheduled re-solve and abandons a running one (:attr:`cancel_event`).

    Parameters
    ----------
    submit : callable(kind, fn, label)
        Queues ``fn`` on this tab's worker channel ``kind`` (the app's :class:`LatestWorker`).
    on_pending : callable(pending: bool), optional
        Called, under the scheduler's lock, after every request and every finished job with
        whether a request still waits; the tab draws it. Runs on the caller's thread.
    rest_s : float
        Seconds without a new request before a scheduled re-solve is submitted.
    timer : callable(seconds, fn) -> object with ``start()`` and ``cancel()``
        ``threading.Timer`` by default (tests pass a manual one).
    """

    def __init__(
        self,
        submit: Callable[..., object],
        on_pending: Callable[[bool], None] | None = None,
        rest_s: float = 0.6,
        timer: Callable[[float, Callable[[], None]], object] | None = None,
    ):
        self._submit = submit
        self._on_pending = on_pending
        self.rest_s = float(rest_s)
        self._make_timer = timer or _daemon_timer
        self._lock = threading.RLock()
        self._timer = None
        #: analysis requests so far (a re-solve scheduled for an older one is moot)
        self.requests = 0
        #: the newest request whose analysis has been shown
        self.answered = 0
        #: set to abandon the running at-rest re-solve
        self.cancel_event = threading.Event()
        #: set by the next request (only) to abandon the running analysis
        self.analysis_cancel = threading.Event()
        self.closed = False

    @property
    def pending(self) -> bool:
        """True while a request waits for its analysis."""
        return self.answered < self.requests

    def request(self) -> int:
        """Count a new analysis request, abandon the running analysis and cancel any re-solve.

        Returns
        -------
        int
            The request's number (1, 2, ...).
        """
        with self._lock:
            self.requests += 1
            self.analysis_cancel.set()
            self.cancel_resolve()
            self._notify()
            return self.requests

    def begin(self) -> int:
        """An analysis job starts (it reads the tab's settings now).

        Returns
        -------
        int
            The number of the newest request it answers (pass it to :meth:`finish`).
        """
        with self._lock:
            return self.requests

    def start_analysis(self, n: int) -> threading.Event:
        """An analysis job that began at ``n`` starts: an event that the tab's next request
        sets (already set if one came after ``n``), so a fit of seconds never delays a newer
        pick or crop. Other tabs' requests and re-solve scheduling never set it: the job is
        abandoned only when a newer job of this tab will answer.

        Parameters
        ----------
        n : int
            What :meth:`begin` returned for this job.

        Returns
        -------
        threading.Event
            Polled by the analysis (``should_stop=event.is_set``).
        """
        with self._lock:
            self.analysis_cancel = threading.Event()
            if n != self.requests or self.closed:
                self.analysis_cancel.set()
            return self.analysis_cancel

    def finish(self, n: int) -> bool:
        """The job that began at ``n`` has shown its result (or found nothing to do).

        Parameters
        ----------
        n : int
            What :meth:`begin` returned for this job.

        Returns
        -------
        bool
            True when no newer request waits (the tab is up to date).
        """
        with self._lock:
            self.answered = max(self.answered, n)
            self._notify()
            return not self.pending

    def is_current(self, n: int) -> bool:
        """Whether request ``n`` is still the newest.

        Parameters
        ----------
        n : int
            A request number (:meth:`request`, :meth:`begin`).

        Returns
        -------
        bool
            True when no request came after it.
        """
        with self._lock:
            return n == self.requests

    def _notify(self) -> None:
        if self._on_pending is not None:
            self._on_pending(self.pending)

    # -- the at-rest re-solve -------------------------------------------------------------------

    def schedule_resolve(self, fn: Callable[[int], object], label: str = "") -> bool:
        """Submit ``fn(requests)`` on channel ``"final"`` once no request has come for
        :attr:`rest_s` (``requests`` = the count when scheduled; ``fn`` drops itself if it is no
        longer current). Replaces any earlier schedule; nothing once closed.

        Parameters
        ----------
        fn : callable(int)
            The re-solve, given the request count when it was scheduled.
        label : str, optional
            What it does, in words (the worker job's label).

        Returns
        -------
        bool
            True if scheduled (False once the tab is closed).
        """
        with self._lock:
            self.cancel_resolve()
            if self.closed:
                return False
            n = self.requests

            def fire():
                with self._lock:
                    if self._timer is not t:
                        return  # cancelled or replaced meanwhile
                    self._timer = None
                self._submit("final", lambda: fn(n), label)

            t = self._make_timer(self.rest_s, fire)
            self._timer = t
            t.start()
            return True

    def start_resolve(self, requests: int | None = None) -> threading.Event | None:
        """A re-solve starts: a fresh cancel event for it.

        Parameters
        ----------
        requests : int or None, optional
            The request count when the re-solve was scheduled; None (a save or an export,
            which must re-solve) skips the check.

        Returns
        -------
        threading.Event or None
            The event a newer request sets (see :attr:`cancel_event`), or None when a
            request came after ``requests`` (its analysis comes first) or the tab is closed.
        """
        with self._lock:
            if self.closed or (requests is not None and requests != self.requests):
                return None
            self.cancel_event = threading.Event()
            return self.cancel_event

    def cancel_resolve(self) -> None:
        """Drop the scheduled re-solve and abandon a running one."""
        with self._lock:
            self.cancel_event.set()
            t, self._timer = self._timer, None
        if t is not None:
            t.cancel()

    @property
    def resolve_scheduled(self) -> bool:
        return self._timer is not None

    def close(self) -> None:
        """The tab is gone: nothing is scheduled any more, a running re-solve is abandoned."""
        with self._lock:
            self.closed = True
            self.analysis_cancel.set()
            self.cancel_resolve()


def _daemon_timer(seconds: float, fn: Callable[[], None]) -> threading.Timer:
    t = threading.Timer(seconds, fn)
    t.daemon = True
    return t
