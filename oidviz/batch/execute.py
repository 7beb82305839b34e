"""Run batch tasks in-process or on ``dask.distributed``; results stream back as they finish.

``dask`` and ``distributed`` are an optional extra (``pip install "oidviz[cluster]"``): a
single-dataset user never needs them, and they bring a scheduler, a nanny per worker and
their own dependencies. Imported only when ``--workers`` or ``--scheduler`` is given.

Workers are processes with one thread each: the inverse-LQR SDP (Clarabel via cvxpy) and the
ML-LQR's small dense LAPACK calls run serial per trial, and processes sidestep the GIL held by
the Python between them. Dask's nanny starts each worker with ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS`` and ``OPENBLAS_NUM_THREADS`` = 1 (``distributed.nanny.pre-spawn-environ``),
so N workers use N cores, not N × the BLAS pool.

At most ``max_in_flight`` tasks are submitted at once (new ones as old ones finish), so the
client holds a bounded number of futures however many trials the archive has; a task whose
worker dies is retried by the scheduler (``retries``), and one that still fails becomes
``"error"`` rows built on the client.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Any

from oidviz.batch.tasks import run_task
from oidviz.summary import error_summary

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["dask_client", "iter_dask", "iter_in_process", "warm_up", "CLUSTER_EXTRA"]

CLUSTER_EXTRA = 'pip install "oidviz[cluster]"'


def iter_in_process(tasks: Iterable[dict], keep: bool = False) -> Iterator[tuple[dict, object]]:
    """``(task, rows or TaskOutput)`` for each task, run here, in order.

    Parameters
    ----------
    tasks : iterable of dict
        Batch tasks (:mod:`oidviz.batch.plan`), consumed lazily.
    keep : bool
        Yield a :class:`~oidviz.batch.tasks.TaskOutput` (rows, full results and the
        prepared trial) instead of the rows alone.

    Yields
    ------
    task : dict
        The task just run.
    output : list of dict or TaskOutput
        Its summary rows (one per run), or the :class:`~oidviz.batch.tasks.TaskOutput`
        with ``keep=True``.
    """
    for task in tasks:
        yield task, run_task(task, keep=keep)


@contextlib.contextmanager
def dask_client(
    workers: int | None = None, scheduler: str | None = None, timeout_s: float = 10.0
) -> Iterator[Client]:
    """A ``distributed.Client``: a new ``LocalCluster`` of ``workers`` processes (one thread
    each), or connected to ``scheduler`` (``tcp://host:port``) within ``timeout_s``.

    A context manager: the client (and a cluster it started) is closed on exit.

    Parameters
    ----------
    workers : int, optional
        Number of local worker processes, one thread each (≥ 1); used when ``scheduler``
        is not given.
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:port``); takes precedence over
        ``workers``.
    timeout_s : float
        How long to try to connect to ``scheduler``, s.

    Yields
    ------
    Client
        The connected ``distributed.Client``.

    Raises
    ------
    ValueError
        The extra is not installed, or ``workers`` < 1.
    OSError
        The scheduler cannot be reached in time (the message names ``--scheduler``).
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ValueError(
            f"--workers/--scheduler: dask.distributed is not installed ({exc}); {CLUSTER_EXTRA}"
        ) from None
    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{timeout_s}s")
        except (OSError, TimeoutError) as exc:
            raise OSError(
                f"--scheduler: cannot reach {scheduler} within {timeout_s:g} s ({exc})"
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    if workers is None or workers < 1:
        raise ValueError(f"--workers: expected a positive integer, got {workers}")
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def warm_up(client: Client) -> None:
    """Import the analysis on every worker now (cvxpy, scipy, oidviz: seconds per process),
    so that the first task's time is the analysis, not imports.

    Parameters
    ----------
    client : distributed.Client
        Client of the cluster whose workers import ``oidviz.insect`` and
        ``oidviz.batch.tasks``; returns when every worker has.
    """
    import importlib

    client.run(importlib.import_module, "oidviz.insect")
    client.run(importlib.import_module, "oidviz.batch.tasks")


def _failed_rows(task: dict, exc: BaseException) -> list[dict]:
    reason = f"task failed on the cluster: {type(exc).__name__}: {exc}"
    return [
        error_summary(
            task["trial_id"], file=task["file"], file_hash=task["file_sha256"],
            settings=r["settings"], reason=reason, settings_source=r["settings_source"],
            curated=r["curated"],
        ).to_dict()
        for r in task["runs"]
    ]  # fmt: skip


def iter_dask(
    client: Client,
    tasks: Iterable[dict],
    max_in_flight: int | None = None,
    retries: int = 2,
    *,
    fn: Callable[[dict], Any] = run_task,
    on_error: Callable[[dict, BaseException], Any] | None = None,
) -> Iterator[tuple[dict, list[dict]]]:
    """``(task, rows)`` as tasks finish on ``client``'s cluster (any order).

    ``max_in_flight`` defaults to four tasks per worker thread. ``fn(task)`` is what runs
    (default :func:`~oidviz.batch.tasks.run_task`); a task that still fails after
    ``retries`` yields ``on_error(task, exc)`` instead (default: its ``"error"`` rows).

    Parameters
    ----------
    client : distributed.Client
        Client of the cluster that runs the tasks.
    tasks : iterable of dict
        The tasks, consumed lazily as slots free up (plain, picklable dicts).
    max_in_flight : int, optional
        Most tasks submitted and not yet collected at once; default four per worker
        thread of the cluster.
    retries : int
        Times the scheduler re-runs a task whose worker failed or died.
    fn : callable
        ``fn(task)`` runs on a worker and returns what is yielded for the task.
    on_error : callable, optional
        ``on_error(task, exc)`` builds what is yielded for a task that failed after its
        retries; default: one ``"error"`` summary row per run of the task.

    Yields
    ------
    task : dict
        A finished task.
    rows : list of dict
        ``fn(task)``'s result (summary rows with the default ``fn``), or
        ``on_error(task, exc)``'s.
    """
    on_error = _failed_rows if on_error is None else on_error
    from distributed import as_completed

    if max_in_flight is None:
        n = sum(client.nthreads().values()) or 1
        max_in_flight = 4 * n
    it = iter(tasks)
    by_key: dict[str, dict] = {}

    def submit():
        task = next(it, None)
        if task is None:
            return None
        fut = client.submit(fn, task, pure=False, retries=retries)
        by_key[fut.key] = task
        return fut

    first = [f for f in (submit() for _ in range(max_in_flight)) if f is not None]
    if not first:
        return
    ac = as_completed(first, with_results=True, raise_errors=False)
    for fut, result in ac:
        task = by_key.pop(fut.key)
        fut.release()
        if isinstance(result, BaseException):
            rows = on_error(task, result)
        else:
            rows = result
        nxt = submit()
        if nxt is not None:
            ac.add(nxt)
        yield task, rows
