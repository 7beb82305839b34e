"""The oidviz app: a viser GUI per browser tab, one compute worker, one rerun session.

Threads and state
-----------------
* viser runs callbacks on a thread pool. Callbacks here only *submit* jobs to the single
  :class:`~oidviz.app.worker.LatestWorker` (latest request per channel wins) or do cheap GUI
  work (the 3D scrubber). Nothing heavy runs on viser's threads, so the UI never blocks.
* Per-client state (GUI handles, the selected trial, the 3D scene) lives in one
  :class:`~oidviz.app.client.ClientUI` per browser tab, built in ``server.on_client_connect``
  on that client's own ``client.gui`` / ``client.scene``. Shared state -- the project file
  (its own lock), the trial cache (its own lock) and the rerun session (written only from
  the worker) -- is shared.
* Each tab's request book -- counters, the at-rest re-solve timer, cancellation -- is a
  :class:`~oidviz.app.worker.TabScheduler` (plain Python, tested without a browser); the
  Status panel says "computing…" until the newest request is answered, "up to date" after.
* A job that raises is caught by the worker: the message is shown in that tab's status panel
  and logged to rerun; the server keeps running.
* At start one worker job per trial counts its accepted segments with the paper's criteria
  (:attr:`App.scan`), so the trial picker shows them before any trial is visited; a tab's
  request submitted meanwhile runs before the next trial's count.

Files
-----
* Project file ``<dataset>.oidviz.json`` beside the dataset (:mod:`oidviz.app.project`): per
  trial the curated record, written only by "save curation", and the unsaved draft of the
  latest analysis, kept apart; a trial reopens on its curated record and offers the draft.
* Exports ``<dataset>.oidviz-results.json`` / ``.csv`` beside it (and offered as a download).
* Session recordings ``<sessions>/oidviz-<UTC>-<pid>.rrd`` (:mod:`oidviz.app.rr_log`).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING

import viser

import oidviz
from oidviz.app import compute
from oidviz.app.client import ClientUI
from oidviz.app.project import Project, is_saved, project_path_for
from oidviz.app.rr_figures import log_microquad, log_population
from oidviz.app.rr_log import (
    log_trial_failure,
    log_trial_kinematics,
)
from oidviz.app.rr_session import RerunSession
from oidviz.app.status import validate_settings
from oidviz.app.worker import Job, LatestWorker
from oidviz.atomic import atomic_write_text
from oidviz.batch.table import csv_text
from oidviz.blas import limit_process
from oidviz.io import load_trial
from oidviz.jsonsafe import json_safe
from oidviz.summary import FIELDS, settings_hash
from oidviz.video.overlay import TrialVideo, trial_video
from oidviz.video.recording import RecordingError

if TYPE_CHECKING:
    from oidviz.app.compute import TrialData
    from oidviz.insect import TrialResult

__all__ = ["App"]


def _has_shape(v, shape: tuple[int, ...]) -> bool:
    """Whether ``v`` is nested lists of exactly ``shape`` (leaves not checked)."""
    if not shape:
        return not isinstance(v, list)
    return isinstance(v, list) and len(v) == shape[0] and all(_has_shape(x, shape[1:]) for x in v)


def prestart_callback_threads(server: viser.ViserServer, timeout: float = 10.0) -> int:
    """Start every thread of viser's GUI-callback pool now, so the count stays constant.

    viser runs GUI callbacks on ``ThreadPoolExecutor(max_workers=32)`` (``ViserServer``'s
    ``_thread_executor`` in viser 1.1), and Python's executor adds a thread whenever a task
    finds no idle one, so a running server's thread count climbs to its plateau over the
    first minutes of use (measured: 12.7 -> 23 threads in a 10-minute soak, then flat). Here
    ``max_workers`` tasks wait on one barrier, which makes the executor start them all at
    once; afterwards they are idle workers that later callbacks reuse.

    Returns
    -------
    int
        Threads started (0 when this viser has no such pool).
    """
    pool = getattr(server, "_thread_executor", None)
    n = getattr(pool, "_max_workers", 0)
    if not isinstance(pool, ThreadPoolExecutor) or n <= 0:
        return 0
    barrier = threading.Barrier(n)

    def wait() -> None:
        try:
            barrier.wait(timeout)
        except threading.BrokenBarrierError:
            pass

    for future in [pool.submit(wait) for _ in range(n)]:
        future.result(timeout + 1.0)
    return n


class App:
    """The running app (viser server + rerun session + worker + project).

    Parameters
    ----------
    dataset : path
        HDF5 dataset (read lazily).
    host : str
        Bind address of every listening socket (viser, rerun gRPC, rerun web viewer).
    port : int
        viser port (viser moves to the next free one if taken; :attr:`port` is the real one).
    rerun_grpc_port, rerun_web_port : int
        rerun gRPC server and web viewer ports (web 0/None: no web viewer).
    sessions_dir : path
        Folder for the session ``.rrd`` files.
    """

    def __init__(
        self,
        dataset: str | Path,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        rerun_grpc_port: int = 9876,
        rerun_web_port: int | None = 9090,
        sessions_dir: str | Path = "sessions",
        cache_size: int = 4,
        rerun_history: str = "384MiB",
    ):
        limit_process()  # one compute worker on small matrices: one BLAS thread (oidviz.blas)
        self.dataset = Path(dataset)
        self.store = compute.TrialStore(self.dataset, cache_size=cache_size)
        self.cache_size = max(1, int(cache_size))
        self.project = Project(
            project_path_for(self.dataset), self.dataset, validate_settings=validate_settings
        )
        # said once at start in the log, and at the top of every tab
        self.project_notes = list(self.project.problems)
        if self.project.write_problem:
            self.project_notes.append(
                f"{self.project.write_problem}: analysis works, curation is kept in this "
                "session only and 'save curation' fails"
            )
        for note in self.project_notes:
            print(f"oidviz serve: project: {note}", flush=True)
        self.session = RerunSession(
            sessions_dir,
            rerun_grpc_port,
            rerun_web_port or None,
            host,
            grpc_memory_limit=rerun_history,
        )
        log_population(self.session, [], 0)  # Fig 15 says "no curated trial" until one is
        self.worker = LatestWorker(on_error=self._on_job_error)
        self._kin_logged: set[str] = set()
        self._kin_lock = threading.Lock()
        # trial id -> (its video or None, why it could not be opened or None)
        self._videos: dict[str, tuple[TrialVideo | None, str | None]] = {}
        self.clients: dict[int, ClientUI] = {}
        # the TrialResult of each trial's curated record saved in this session (drafts are
        # the tabs' own; the population and exports use saved results only)
        self.results: dict[str, object] = {}
        # accepted segments per trial with the paper's criteria, measured in the background
        # at start (the picker shows them before any trial is visited): {id: {n_accepted, ...}}
        self.scan: dict[str, dict] = {}
        self.scan_done = threading.Event()
        self._mq_cache: dict[tuple, dict] = {}
        self._results_lock = threading.Lock()
        self._clients_lock = threading.Lock()
        self.insect_reason = compute.insect_status()
        self.server = viser.ViserServer(host=host, port=port, label="oidviz", verbose=False)
        prestart_callback_threads(self.server)
        self.host = host
        self.port = self.server.get_port()
        self.url = f"http://{host}:{self.port}"
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.closed = False
        self._scan_refreshed = 0.0
        self.start_scan()

    # -- clients -------------------------------------------------------------------------------

    def _on_connect(self, client) -> None:
        ui = ClientUI(self, client)
        with self._clients_lock:
            self.clients[client.client_id] = ui

    def _on_disconnect(self, client) -> None:
        with self._clients_lock:
            ui = self.clients.pop(client.client_id, None)
        if ui is not None:
            ui.sched.close()

    def interrupt_resolves(self, requester: ClientUI | None = None) -> None:
        """Abandon the at-rest cold re-solves running for other tabs (each reschedules
        itself), so one tab's re-solve never delays another tab's drag.

        Parameters
        ----------
        requester : ClientUI or None, optional
            The tab whose request this is (its own re-solve is left alone); None
            interrupts every tab's.
        """
        with self._clients_lock:
            uis = [ui for ui in self.clients.values() if ui is not requester]
        for ui in uis:
            ui.sched.cancel_event.set()

    def settle_warm(self, trial_ids: Iterable[str]) -> int:
        """Re-solve cold every listed trial whose stored result is warm-started (path-
        dependent), from the settings stored with it, so exports and the population hold
        what `oidviz analyze` reproduces (curated records only: drafts are not exported).

        Parameters
        ----------
        trial_ids : iterable of str
            Trials to check; those without a curated record, or whose result was solved
            cold, are skipped. Each re-solved summary replaces ``last`` in the project file.

        Returns
        -------
        int
            How many were re-solved (a failed re-solve is printed and keeps the stored
            result).
        """
        n = 0
        entries = self.project.trials()
        for tid in trial_ids:
            e = entries.get(tid) or {}
            if not is_saved(e):
                continue
            with self._results_lock:
                res = self.results.get(tid)
            warm = (res is not None and compute.warm_started(res)) or (
                (e.get("last") or {}).get("warm_started")
            )
            if not warm or not e.get("settings"):
                continue
            try:
                data = self.store.get(tid)
                settings = compute.settings_from_dict(e["settings"])
                cold = compute.analyze(data, settings)
            except Exception as exc:  # noqa: BLE001 - report, keep the stored result
                print(f"oidviz serve: re-solving {tid} cold failed: {exc}", flush=True)
                continue
            self.remember_result(tid, cold)
            self.project.update(tid, last=compute.result_summary(cold, data, settings))
            n += 1
        return n

    def _on_job_error(self, job: Job, exc: BaseException, tb: str) -> None:
        ui = job.meta.get("ui")
        msg = f"{job.label or job.channel} failed: {type(exc).__name__}: {exc}"
        print(f"oidviz serve: {msg}\n{tb}", flush=True)
        if ui is not None:
            ui.show_error(msg)
        tid = job.meta.get("trial_id")
        if tid:
            try:
                log_trial_failure(self.session, tid, self.session.next_version(tid), msg)
            except Exception:  # noqa: BLE001
                pass

    # -- shared work (worker thread) -----------------------------------------------------------

    def allowed_plant_path(self, text: str, what: str = "plant file") -> Path:
        """The file a tab typed (a plant file, a results table), resolved, if it lies in the
        dataset's folder or the sessions folder (uploads land there); otherwise ValueError.
        The server reads only where it was told to: a path typed into the page must not
        reach any file the server's user can read.

        Parameters
        ----------
        text : str
            The path as typed; ``~`` is expanded, a relative path is taken from the
            dataset's folder, and symbolic links are resolved before the check.
        what : str, optional
            What the file is for, named in the error (``"plant file"`` also suggests an
            upload).

        Returns
        -------
        Path
            The resolved absolute path (it need not exist).

        Raises
        ------
        ValueError
            When the path lies outside the dataset's folder and the sessions folder.
        """
        path = Path(text).expanduser()
        if not path.is_absolute():
            path = self.dataset.parent / path
        path = path.resolve()
        roots = [self.dataset.resolve().parent, self.session.sessions_dir.resolve()]
        if not any(path.is_relative_to(r) for r in roots):
            raise ValueError(
                f"{what}: {text!r} is outside the folders the app reads files from "
                f"({', '.join(str(r) for r in roots)}); copy it there"
                + (" or upload it" if what == "plant file" else "")
            )
        return path

    def ensure_kinematics_logged(self, data: TrialData) -> None:
        """Log a trial's kinematics to the rerun session once per session (the first tab
        that opens the trial logs them; the others find them there).

        Parameters
        ----------
        data : TrialData
            The loaded trial.
        """
        tid = data.trial.trial_id
        self.video(data)  # its cameras go into the blueprint sent when it is focused
        with self._kin_lock:
            if tid in self._kin_logged:
                return
            self._kin_logged.add(tid)
        log_trial_kinematics(self.session, data)

    def video(self, data: TrialData) -> tuple[TrialVideo | None, str | None]:
        """The trial's video, opened once per session (:func:`oidviz.video.overlay.trial_video`).

        Parameters
        ----------
        data : TrialData
            The loaded trial.

        Returns
        -------
        video : TrialVideo or None
            None when the trial names no recording, or it could not be opened.
        problem : str or None
            Why a named recording could not be opened (the file and the reason).
        """
        tid = data.trial.trial_id
        with self._kin_lock:
            hit = self._videos.get(tid)
        if hit is not None:
            return hit
        try:
            video = trial_video(data.trial, self.store.path)
            hit = (video, None)
        except (RecordingError, OSError, ValueError) as exc:
            hit = (None, f"video of {tid} not shown: {exc}")
        with self._kin_lock:
            hit = self._videos.setdefault(tid, hit)
        if hit[0] is not None:
            self.session.set_cameras(tid, hit[0].cameras)
        return hit

    def remember_result(self, trial_id: str, result: TrialResult | None) -> None:
        """Keep the result of a trial's curated record for the population view.

        Parameters
        ----------
        trial_id : str
            Trial id.
        result : TrialResult or None
            The analysis its curated record was saved from; None forgets it.
        """
        with self._results_lock:
            if result is None:
                self.results.pop(trial_id, None)
            else:
                self.results[trial_id] = result

    def update_population(self, settle: bool = False, pooled: dict | None = None) -> list[dict]:
        """Fig 15 over the curated trials, logged as a new ``population/v<k>``.

        Only curated records count, never a tab's unsaved draft: trials saved in this
        session use :func:`oidviz.insect.population_summary` on their saved result; curated
        trials from an earlier session (no result in memory) use the relative weights stored
        in the project file (the same ``relative_weights`` numbers). With ``settle`` (on
        save), warm-started results left in the file are first re-solved cold
        (:meth:`settle_warm`).

        Parameters
        ----------
        settle : bool, optional
            Re-solve warm-started curated results cold first (slow: a cold fit takes
            seconds per trial).
        pooled : dict or None, optional
            A pooled estimate of these trials (:meth:`pool_population`), drawn beside them.

        Returns
        -------
        list of dict
            The rows drawn (:func:`oidviz.app.rr_figures.log_population`): ``trial_id``,
            ``u0`` (m/s), the relative diagonals ``Q`` and ``R`` and their intervals ``ci``.
        """
        curated = [tid for tid, e in self.project.trials().items() if e.get("curated")]
        if settle:
            self.settle_warm(curated)
        entries = self.project.trials()
        with self._results_lock:
            live = [self.results[t] for t in curated if t in self.results]
        rows = []
        if live and not self.insect_reason:
            for r in compute.population_summary(live)["rows"]:
                rows.append(
                    {"trial_id": r["trial"], "u0": r["u0"], "Q": r["Q_rel"], "R": r["R_rel"],
                     "ci": r.get("ci") or {}}
                )  # fmt: skip
        seen = {r["trial_id"] for r in rows} | {r.trial_id for r in live}
        for tid in curated:
            last = entries[tid].get("last") or {}
            w = compute.summary_weights(last)
            if tid not in seen and w and w["Q"] and w["R"] and last.get("u0") is not None:
                rows.append(
                    {"trial_id": tid, "u0": last["u0"], "Q": w["Q"], "R": w["R"],
                     "ci": compute.summary_intervals(last)}
                )  # fmt: skip
        with_weights = {r["trial_id"] for r in rows}
        live_status = {r.trial_id: r.status for r in live}
        without = [
            (tid, live_status.get(tid) or (entries[tid].get("last") or {}).get("status")
             or "not analysed")
            for tid in curated
            if tid not in with_weights
        ]  # fmt: skip
        log_population(
            self.session, rows, self.session.next_version("population"), without, pooled=pooled
        )
        return rows

    def pool_population(
        self, noise: str = "per_segment", should_stop: Callable[[], bool] | None = None
    ) -> dict:
        """One controller for the curated trials, drawn in Fig 15 with each trial shrunk
        toward it (structured OID pooled; hierarchical rows in the report).

        Warm-started curated results are first re-solved cold (:meth:`settle_warm`); a
        curated trial from an earlier session (no result in memory) is analysed cold from
        the settings stored with its record and remembered. Slow: the pooled fit takes tens
        of seconds.

        Parameters
        ----------
        noise : {"per_segment", "shared"}
            Noise levels per segment or one set for all.
        should_stop : callable or None, optional
            Polled by the fits; True abandons the pooling (nothing is drawn).

        Returns
        -------
        dict
            The pooled estimate (:func:`oidviz.app.compute.pooled_population`); its
            ``status`` is ``"no_segment"`` when no curated trial has an analysed segment.

        Raises
        ------
        ValueError
            ``noise`` is not one of the pooling modes, or the curated trials were analysed
            with different plants.
        """
        from oidviz.population import POOL_NOISE

        if noise not in POOL_NOISE:
            raise ValueError(f"noise: expected one of {POOL_NOISE}, got {noise!r}")
        entries = self.project.trials()
        curated = [t for t, e in entries.items() if e.get("curated") and e.get("settings")]
        self.settle_warm(curated)
        pairs, plants = [], set()
        for tid in curated:
            data = self.store.get(tid)
            settings = compute.settings_from_dict(entries[tid]["settings"])
            with self._results_lock:
                res = self.results.get(tid)
            if res is None:
                res = compute.analyze(data, settings, should_stop=should_stop)
                if res.status == "cancelled":
                    return {"status": "cancelled", "reason": res.reason}
                self.remember_result(tid, res)
            plants.add(settings.plant)
            pairs.append((data, res))
        if len(plants) > 1:
            raise ValueError(
                f"pool: the curated trials use different plants ({sorted(plants)}); one "
                "controller needs one plant"
            )
        pooled = compute.pooled_population(
            pairs, plants.pop() if plants else "eq26", noise, should_stop
        )
        if pooled.get("status") != "cancelled":
            self.update_population(pooled=pooled)
        return pooled

    def show_population(
        self, rows: list[dict], without: Sequence[tuple[str, str]], source: str
    ) -> None:
        """Fig 15 from other rows than the curated trials' (a results table's settings
        point); the next curation save shows the curated trials again.

        Parameters
        ----------
        rows : list of dict
            Rows as :func:`oidviz.app.rr_figures.log_population` takes them (``trial_id``,
            ``u0`` in m/s, relative ``Q`` and ``R`` diagonals, optional ``ci``).
        without : sequence of (str, str)
            ``(trial_id, why)`` of the table's trials without weights.
        source : str
            The table and settings point the rows come from (named in the report).
        """
        log_population(self.session, rows, self.session.next_version("population"), without, source)

    def microquad(self, q: Sequence[float], r: float, noise: float, seed: int) -> dict:
        """Micro-quadrotor summary, cached per parameter set (each tab starts with Eq 19).

        A run not in the cache is simulated, identified and inverted, and logged as Fig 14
        (:func:`oidviz.app.rr_figures.log_microquad`); the 32 most recent runs are kept.

        Parameters
        ----------
        q : sequence of float, shape (5,)
            Diagonal of the design Q, non-negative (Faruque et al. 2018, Eq 19).
        r : float
            The design R, > 0.
        noise : float
            Measurement noise σ as a fraction of each state's standard deviation, >= 0.
        seed : int
            Seed of the noise.

        Returns
        -------
        dict
            ``MicroquadCase.to_dict()`` of the run (the same object for a cached run).
        """
        key = (tuple(q), r, noise, seed)
        with self._results_lock:
            hit = self._mq_cache.get(key)
        if hit is not None:
            return hit
        _, summary = compute.run_microquad_case(q, r, noise, seed)
        log_microquad(self.session, summary, self.session.next_version("microquad"))
        with self._results_lock:
            self._mq_cache[key] = summary
            while len(self._mq_cache) > 32:
                self._mq_cache.pop(next(iter(self._mq_cache)))
        return summary

    def export_row(self, trial_id: str, entry: dict) -> dict:
        """One curated record as a summary row, the shape of ``oidviz analyze``'s outputs.

        Parameters
        ----------
        trial_id : str
            The trial.
        entry : dict
            Its project entry (:meth:`oidviz.app.project.Project.trial`), with a curated
            record.

        Returns
        -------
        dict
            The keys of :data:`oidviz.summary.FIELDS`: the record's ``last`` summary, with
            the record's own ``settings`` (every setting: criteria, crop, filter, plant,
            route, objective, ...), ``segment`` (s) and ``curated`` flag, ``settings_source``
            ``"project"`` (as ``oidviz analyze --project`` writes it), and the identity keys
            (``file``, ``file_sha256``, ``settings_hash``) filled in when the record predates
            them; strict JSON (a non-finite number is None), an array not of its field's
            shape None.
        """
        last = entry.get("last") or {}
        settings = entry.get("settings") or last.get("settings") or {}
        row = {f.name: last.get(f.name) for f in FIELDS}
        seg = entry.get("segment") if "segment" in entry else last.get("segment")
        row.update(
            trial_id=trial_id,
            file=last.get("file") or str(self.dataset.resolve()),
            file_sha256=last.get("file_sha256") or self.store.file_sha256(),
            settings_hash=settings_hash(settings),
            oidviz_version=last.get("oidviz_version") or oidviz.__version__,
            settings_source="project",
            curated=bool(entry.get("curated", False)),
            status=last.get("status") or "not analysed",
            reason=last.get("reason") or "",
            crop_warning=last.get("crop_warning") or "",
            segment=seg,
            timings=last.get("timings") or {},
            settings=settings,
        )
        for f in FIELDS:  # an array of another shape (a hand-edited record) is left out
            if f.shape and row[f.name] is not None and not _has_shape(row[f.name], f.shape):
                row[f.name] = None
        return json_safe(row)  # a hand-edited record's NaN or Infinity becomes None

    def export_results(self) -> tuple[Path, Path, bytes, bytes]:
        """Write ``<dataset>.oidviz-results.{json,csv}`` beside the dataset; return paths+bytes.

        The curated records (what "save curation" kept, curated or not) are exported;
        trials with unsaved drafts only are listed under ``unsaved`` in the JSON, not as
        results. Warm-started (path-dependent) results are re-solved cold first.

        Returns
        -------
        json_path, csv_path : Path
            ``<dataset>.oidviz-results.json`` and ``.csv`` beside the dataset (when one
            cannot be written, :attr:`export_problem` says why and the bytes still hold
            the results).
        json_bytes, csv_bytes : bytes
            Their contents, UTF-8 (sent to the browser as downloads). Both carry one
            summary row per curated record (:meth:`export_row`: the keys of
            :data:`oidviz.summary.FIELDS`, every setting and the segment): the JSON under
            ``rows`` beside the records themselves (``trials``), the CSV in the columns of
            ``oidviz analyze --out <file>.csv`` (:func:`oidviz.batch.table.csv_text`;
            :func:`oidviz.batch.table.read_rows` reads it back).
        """
        self.settle_warm(self.project.saved_ids())
        entries = self.project.trials()
        trials = {
            tid: {k: v for k, v in e.items() if k != "draft"}
            for tid, e in entries.items()
            if is_saved(e)
        }
        unsaved = sorted(tid for tid, e in entries.items() if e.get("draft"))
        rows = [self.export_row(tid, e) for tid, e in sorted(trials.items())]
        doc = {
            "dataset": str(self.dataset),
            "exported": time.time(),
            "trials": trials,
            "rows": rows,
            "unsaved": unsaved,
        }
        jtext = json.dumps(doc, indent=1, sort_keys=True)
        ctext = csv_text(rows)
        base = self.dataset.with_name(self.dataset.name + ".oidviz-results")
        jpath, cpath = (
            base.with_suffix(base.suffix + ".json"),
            base.with_suffix(base.suffix + ".csv"),
        )
        self.export_problem = None
        for path, text in ((jpath, jtext + "\n"), (cpath, ctext)):
            try:
                atomic_write_text(path, text)
            except OSError as exc:  # the downloads still carry the results
                self.export_problem = f"{path}: cannot write ({exc.strerror or exc})"
                break
        return jpath, cpath, jtext.encode(), ctext.encode()

    # -- the start-up scan of accepted segments (worker thread) --------------------------------

    def start_scan(self) -> None:
        """Count each trial's accepted segments with the paper's criteria, one trial per
        worker job, so the picker shows them before any trial is visited. Each job queues the
        next when it ends: a tab's request submitted meanwhile runs first."""
        if self.insect_reason or not self.store.ids:
            self.scan_done.set()
            return
        self.worker.submit("app/scan", lambda: self._scan_step(0), label="segment scan")

    def _scan_step(self, i: int) -> None:
        ids = self.store.ids
        if self.closed:
            return
        if i < len(ids):
            tid = ids[i]
            try:
                self.scan[tid] = self._scan_trial(tid)
            except Exception as exc:  # noqa: BLE001 - the picker shows why
                self.scan[tid] = {"n_accepted": None, "status": "failed", "reason": str(exc)}
        last = i + 1 >= len(ids)
        now = time.monotonic()
        if last or now - self._scan_refreshed > 2.0:
            self._scan_refreshed = now
            with self._clients_lock:
                uis = list(self.clients.values())
            for ui in uis:
                ui.refresh_trial_labels()
        if last:
            self.scan_done.set()
        else:
            self.worker.submit("app/scan", lambda: self._scan_step(i + 1), label="segment scan")

    def _scan_trial(self, tid: str) -> dict:
        cached = self.store.cached_ids()
        if tid in cached or len(cached) < self.cache_size:
            prep = self.store.get(tid).prepared  # kept: a later pick need not prepare again
        else:  # not through the store: a scan must not evict the trials the tabs use
            prep = compute.insect().prepare_trial(load_trial(self.dataset, tid))
        seg = getattr(prep, "default_segmentation", None)
        if seg is None:
            return {"n_accepted": None, "status": "failed", "reason": "no segmentation"}
        return {"n_accepted": len(seg.accepted), "status": seg.status}

    # -- life cycle ----------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the worker, finalise the .rrd, stop the viewer and the viser server."""
        if self.closed:
            return
        self.closed = True
        with self._clients_lock:
            uis = list(self.clients.values())
        for ui in uis:
            ui.sched.close()
        self.worker.stop()
        try:
            self.session.close()
        finally:
            self.server.stop()
