"""The oidviz app: a viser GUI per browser tab, one compute worker, one rerun session.

Threads and state
-----------------
* viser runs callbacks on a thread pool. Callbacks here only *submit* jobs to the single
  :class:`~oidviz.app.worker.LatestWorker` (latest request per channel wins) or do cheap GUI
  work (the 3D scrubber). Nothing heavy runs on viser's threads, so the UI never blocks.
* Per-client state (GUI handles, the selected trial, the 3D scene) lives in one
  :class:`ClientUI` per browser tab, built in ``server.on_client_connect`` on that client's own
  ``client.gui`` / ``client.scene``. Shared state -- the project file (its own lock), the trial
  cache (its own lock) and the rerun session (written only from the worker) -- is shared.
* A job that raises is caught by the worker: the message is shown in that tab's status panel
  and logged to rerun; the server keeps running.

Files
-----
* Project file ``<dataset>.oidviz.json`` beside the dataset (:mod:`oidviz.app.project`).
* Exports ``<dataset>.oidviz-results.json`` / ``.csv`` beside it (and offered as a download).
* Session recordings ``<sessions>/oidviz-<UTC>-<pid>.rrd`` (:mod:`oidviz.app.rr_log`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import viser

from oidviz.app import compute
from oidviz.app.project import Project, project_path_for
from oidviz.app.rr_log import (
    RerunSession,
    log_microquad,
    log_population,
    log_trial_failure,
    log_trial_kinematics,
    log_trial_result,
)
from oidviz.app.scene import FlyScene
from oidviz.app.worker import Job, LatestWorker
from oidviz.atomic import atomic_write_text
from oidviz.inverse import OBJECTIVES, Cancelled, cancellable

__all__ = ["App", "ClientUI", "trial_label"]

#: seconds a crop must rest before a warm-started result is re-solved cold
FINALISE_S = 0.6

PLANT_LABELS = {
    "Eq 26 (paper)": "eq26",
    "quasi-steady (Eq 23–25)": "quasi_steady",
    "plant file…": "file",
}


def trial_label(info: dict, entry: dict) -> str:
    """One line per trial: id, speed, duration, accepted segments, last status.

    Measured values only: before the first analysis the speed is the trial's mean tracked
    speed and the segment count is unknown ("? seg"); afterwards u0 is the analysed
    segment's mean forward speed and the count is the segmentation's (never the synthetic
    generator's ground truth).
    """
    last = entry.get("last", {}) or {}
    u0 = last.get("u0")
    if u0 is not None and math.isfinite(u0):
        u0s = f"u0 {1e3 * u0:.0f} mm/s"
    else:
        v = info.get("mean_speed_m_s")
        u0s = "speed ?" if v is None or not math.isfinite(v) else f"mean {1e3 * v:.0f} mm/s"
    n_acc = last.get("n_accepted")
    status = last.get("status", "not run")
    mark = "✔ " if entry.get("curated") else ""
    return (
        f"{mark}{info['trial_id']} | {u0s} | {info.get('duration_s', 0):.2f} s | "
        f"{'?' if n_acc is None else n_acc} seg | {status}"
    )


def _noise_share(nb) -> str:
    """Share of each filtered state's / input's variance that the assumed tracking-noise
    model explains (oidviz.noise_budget), e.g. ``99% 53% 45% 71% | 5% 21% 39%``."""
    if not nb or nb.get("status") != "ok":
        return "—" if not nb else f"— ({nb.get('reason', 'failed')})"

    def pct(v):
        return " ".join("—" if r is None else f"{100 * (1 - r):.0f}%" for r in v)

    return f"{pct(nb['state_reliability'])} | {pct(nb['input_reliability'])} (assumed model)"


def _md_table(rows: list[tuple[str, str]]) -> str:
    return "\n".join(f"**{k}**: {v}  " for k, v in rows)


def _fmt_vec(v, fmt="{:.3g}") -> str:
    if v is None:
        return "—"
    return "[" + ", ".join("—" if x is None else fmt.format(x) for x in np.ravel(v).tolist()) + "]"


def run_analysis(session: RerunSession, data, settings, on_preview=None, warm_cache=None):
    """One recompute, fast stages first: what a settings change runs on the worker.

    1. :func:`compute.analyze_fast` (segment, filter, K̂, model simulation; a few ms) is logged
       to ``trial/<id>/v<k>`` at once (``stage="fast"``) and ``on_preview(preview, summary,
       version, seconds)`` is called (the GUI shows it);
    2. :func:`compute.analyze` (the full analysis, whose inverse LQR can take ~0.7 s) follows;
       if it reproduces the preview's segment and K̂, only its inverse-LQR part is added to the
       same version (``stage="inverse"``), otherwise everything is logged to a new version so
       no plot mixes the two.

    With ``warm_cache`` (a :class:`compute.WarmStartCache`, one per tab) the inverse is
    warm-started from the last approximate solution of this trial, plant and objective, and
    step 1 is skipped when the cache expects the inverse to be fast
    (:meth:`compute.WarmStartCache.expect_fast`): the preview only exists to hide a slow
    inverse, and running the fast stages twice costs more than the warm inverse. Should the
    warm start then be rejected, that one recompute shows nothing until the cold solve ends.

    Returns ``(version, result, summary, times)``; ``times`` has ``fast_s`` (until the preview
    was logged; NaN without one), ``analyze_s``, ``log_s`` (s) and ``preview`` (bool).
    """
    tid = data.trial.trial_id
    sdict = compute.settings_to_dict(settings)
    t0 = time.perf_counter()
    skip_preview = warm_cache is not None and warm_cache.expect_fast(
        compute.WarmStartCache.key(tid, settings)
    )
    preview = None
    if not skip_preview:
        try:
            preview = compute.analyze_fast(data, settings)
        except Exception:  # noqa: BLE001 - the full analysis reports any failure itself
            preview = None
    version = session.next_version(tid)
    t_fast = float("nan")
    if preview is not None:
        psum = compute.result_summary(preview)
        log_trial_result(session, data, preview, psum, sdict, version, stage="fast")
        t_fast = time.perf_counter() - t0
        if on_preview is not None:
            on_preview(preview, psum, version, t_fast)
    t1 = time.perf_counter()
    result = compute.analyze(data, settings, warm_cache=warm_cache)
    t2 = time.perf_counter()
    summary = compute.result_summary(result)
    if compute.same_fast_stages(preview, result):
        log_trial_result(session, data, result, summary, sdict, version, stage="inverse")
    else:
        if preview is not None:
            version = session.next_version(tid)
        log_trial_result(session, data, result, summary, sdict, version, stage="all")
    t3 = time.perf_counter()
    times = {"fast_s": t_fast, "analyze_s": t2 - t1, "log_s": t3 - t2, "preview": not skip_preview}
    return version, result, summary, times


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
    ):
        self.dataset = Path(dataset)
        self.store = compute.TrialStore(self.dataset, cache_size=cache_size)
        self.project = Project(project_path_for(self.dataset), self.dataset)
        self.session = RerunSession(sessions_dir, rerun_grpc_port, rerun_web_port or None, host)
        self.worker = LatestWorker(on_error=self._on_job_error)
        self._kin_logged: set[str] = set()
        self._kin_lock = threading.Lock()
        self.clients: dict[int, ClientUI] = {}
        self.results: dict[str, object] = {}  # latest TrialResult per trial (this session)
        self._mq_cache: dict[tuple, dict] = {}
        self._results_lock = threading.Lock()
        self._clients_lock = threading.Lock()
        self.insect_reason = compute.insect_status()
        self.server = viser.ViserServer(host=host, port=port, label="oidviz", verbose=False)
        self.host = host
        self.port = self.server.get_port()
        self.url = f"http://{host}:{self.port}"
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.closed = False

    # -- clients -------------------------------------------------------------------------------

    def _on_connect(self, client) -> None:
        ui = ClientUI(self, client)
        with self._clients_lock:
            self.clients[client.client_id] = ui

    def _on_disconnect(self, client) -> None:
        with self._clients_lock:
            ui = self.clients.pop(client.client_id, None)
        if ui is not None:
            ui.closed = True
            ui.cancel_finalise()

    def interrupt_resolves(self, requester=None) -> None:
        """Abandon the at-rest cold re-solves running for other tabs (each reschedules
        itself), so one tab's re-solve never delays another tab's drag."""
        with self._clients_lock:
            uis = [ui for ui in self.clients.values() if ui is not requester]
        for ui in uis:
            ui._final_cancel.set()

    def settle_warm(self, trial_ids) -> int:
        """Re-solve cold every listed trial whose stored result is warm-started (path-
        dependent), from the settings stored with it, so exports and the population hold
        what `oidviz analyze` reproduces. Returns how many were re-solved."""
        n = 0
        entries = self.project.trials()
        for tid in trial_ids:
            e = entries.get(tid) or {}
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
            self.project.update(tid, last=compute.result_summary(cold))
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

    def ensure_kinematics_logged(self, data) -> None:
        tid = data.trial.trial_id
        with self._kin_lock:
            if tid in self._kin_logged:
                return
            self._kin_logged.add(tid)
        log_trial_kinematics(self.session, data)

    def remember_result(self, trial_id: str, result) -> None:
        with self._results_lock:
            self.results[trial_id] = result

    def update_population(self, settle: bool = False) -> list[dict]:
        """Fig 15 over the curated trials, logged as a new ``population/v<k>``.

        Trials analysed in this session use :func:`oidviz.insect.population_summary` on their
        latest result; curated trials from an earlier session (no result in memory) use the
        relative weights stored in the project file (the same ``relative_weights`` numbers).
        With ``settle`` (on save), warm-started results are first re-solved cold
        (:meth:`settle_warm`); during a drag the view shows the provisional ones and the
        at-rest re-solve updates it.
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
                    {"trial_id": r["trial"], "u0": r["u0"], "Q": r["Q_rel"], "R": r["R_rel"]}
                )
        seen = {r["trial_id"] for r in rows} | {r.trial_id for r in live}
        for tid in curated:
            last = entries[tid].get("last") or {}
            rel = last.get("QR_diag_rel")
            if tid not in seen and rel and last.get("u0") is not None:
                rows.append({"trial_id": tid, "u0": last["u0"], "Q": rel["Q"], "R": rel["R"]})
        with_weights = {r["trial_id"] for r in rows}
        live_status = {r.trial_id: r.status for r in live}
        without = [
            (tid, live_status.get(tid) or (entries[tid].get("last") or {}).get("status")
             or "not analysed")
            for tid in curated
            if tid not in with_weights
        ]  # fmt: skip
        log_population(self.session, rows, self.session.next_version("population"), without)
        return rows

    def microquad(self, q, r, noise, seed) -> dict:
        """Micro-quadrotor summary, cached per parameter set (each tab starts with Eq 19)."""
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

    def export_results(self) -> tuple[Path, Path, bytes, bytes]:
        """Write ``<dataset>.oidviz-results.{json,csv}`` beside the dataset; return paths+bytes.

        Warm-started (path-dependent) results of any trial are re-solved cold first."""
        self.settle_warm(list(self.project.trials()))
        trials = self.project.trials()
        doc = {"dataset": str(self.dataset), "exported": time.time(), "trials": trials}
        jtext = json.dumps(doc, indent=1, sort_keys=True)
        buf = io.StringIO()
        w = csv.writer(buf)
        head = ["trial_id", "curated", "status", "reason", "t_start", "t_stop", "u0_m_s", "route"]
        head += [f"fit_pct_{s}" for s in ("u", "w", "q", "theta")]
        head += [f"K_{i}{j}" for i in range(3) for j in range(4)]
        head += [f"Qrel_{s}" for s in ("u", "w", "q", "theta")]
        head += [f"Rrel_{s}" for s in ("Phi", "beta_c", "phi_off")]
        head += ["inverse_status", "inverse_reason"]
        w.writerow(head)
        for tid, e in sorted(trials.items()):
            last = e.get("last") or {}
            seg = e.get("segment") or [None, None]
            fit = last.get("fit_pct") or [None] * 4
            K = np.ravel(last.get("K_hat") or [None] * 12).tolist()
            rel = last.get("QR_diag_rel") or {"Q": [None] * 4, "R": [None] * 3}
            w.writerow(
                [
                    tid,
                    e.get("curated", False),
                    last.get("status"),
                    last.get("reason"),
                    *seg,
                    last.get("u0"),
                    last.get("route"),
                    *fit,
                    *K,
                    *rel["Q"],
                    *rel["R"],
                    last.get("inverse_status"),
                    last.get("inverse_reason"),
                ]
            )
        base = self.dataset.with_name(self.dataset.name + ".oidviz-results")
        jpath, cpath = (
            base.with_suffix(base.suffix + ".json"),
            base.with_suffix(base.suffix + ".csv"),
        )
        atomic_write_text(jpath, jtext + "\n")
        atomic_write_text(cpath, buf.getvalue())
        return jpath, cpath, jtext.encode(), buf.getvalue().encode()

    # -- life cycle ----------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the worker, finalise the .rrd, stop the viewer and the viser server."""
        if self.closed:
            return
        self.closed = True
        with self._clients_lock:
            uis = list(self.clients.values())
        for ui in uis:
            ui.closed = True
            ui.cancel_finalise()
        self.worker.stop()
        try:
            self.session.close()
        finally:
            self.server.stop()


class ClientUI:
    """The GUI of one browser tab (``gui_*`` handles) and its per-tab state."""

    def __init__(self, app: App, client):
        self.app = app
        self.client = client
        self.cid = client.client_id
        self.data = None  # TrialData of the selected trial
        self.settings = None  # AnalysisSettings last applied
        self.result = None
        self.scene: FlyScene | None = None
        self.version = 0
        self._plant_file = ""
        self._crop_by_code: tuple[float, float] | None = None
        self._last_sdict: dict | None = None
        self._label_to_id: dict[str, str] = {}
        # This tab's last approximate inverse-LQR solutions (warm starts for crop drags);
        # per tab so that two tabs never share one, locked inside for the worker's use.
        self.warm_cache = compute.WarmStartCache()
        self._final_timer: threading.Timer | None = None
        self._final_cancel = threading.Event()  # set: abandon a running cold re-solve
        self._n_requests = 0  # analysis requests so far (a re-solve for an older one is moot)
        self.closed = False  # set when the tab disconnects or the app closes
        self._build()

    # -- layout --------------------------------------------------------------------------------

    def _build(self) -> None:
        gui = self.client.gui
        app = self.app
        gui.configure_theme(control_width="large")
        tabs = gui.add_tab_group()
        trials_tab = tabs.add_tab("Trials")
        mq_tab = tabs.add_tab("Micro-quadrotor")
        with trials_tab:
            links = (
                f"[rerun viewer]({app.session.web_url})"
                if app.session.web_url
                else "rerun: file only"
            )
            self.gui_links = gui.add_markdown(
                f"{links} · session `{app.session.path.name}` · project `{app.project.path.name}`"
            )
            if app.insect_reason:
                gui.add_markdown(f"⚠ {app.insect_reason}")
            with gui.add_folder("Trial"):
                labels = self._trial_labels()
                self.gui_trial = gui.add_dropdown("trial", ["(pick a trial)", *labels])
                self.gui_trial_info = gui.add_markdown("")
            with gui.add_folder("Segment criteria"):
                self.gui_pitch_tol = gui.add_number(
                    "pitch tol (deg)",
                    compute.GUI_DEFAULTS["pitch_tol_deg"],
                    min=0.1,
                    max=90.0,
                    step=0.5,
                )
                self.gui_speed_tol = gui.add_number(
                    "speed tol (frac)",
                    compute.GUI_DEFAULTS["speed_tol_frac"],
                    min=0.005,
                    max=1.0,
                    step=0.005,
                )
                self.gui_yaw_max = gui.add_number(
                    "yaw-rate max (deg/s)",
                    compute.GUI_DEFAULTS["yaw_rate_max_deg_s"],
                    min=1.0,
                    max=20000.0,
                    step=10.0,
                )
                self.gui_min_wb = gui.add_number(
                    "min wingbeats",
                    compute.GUI_DEFAULTS["min_wingbeats"],
                    min=0.0,
                    max=500.0,
                    step=1.0,
                )
                self.gui_segment = gui.add_markdown("automatic segment: —")
                with gui.add_folder("candidates", expand_by_default=False):
                    self.gui_candidates = gui.add_markdown("—")
            with gui.add_folder("Crop"):
                self.gui_use_crop = gui.add_checkbox("manual crop", False)
                self.gui_crop = gui.add_multi_slider(
                    "crop (s)", min=0.0, max=1.0, step=0.001, initial_value=(0.0, 1.0)
                )
                self.gui_crop_warning = gui.add_markdown("")
            with gui.add_folder("Filter"):
                self.gui_filter = gui.add_dropdown(
                    "filter",
                    list(compute.FILTER_KINDS),
                    initial_value=compute.GUI_DEFAULTS["filter_kind"],
                )
                self.gui_periods = gui.add_number(
                    "window (wingbeats)",
                    compute.GUI_DEFAULTS["filter_periods"],
                    min=0.1,
                    max=20.0,
                    step=0.1,
                )
                self.gui_cutoff = gui.add_number(
                    "cutoff (Hz; 0 = f_wb/2)",
                    compute.GUI_DEFAULTS["cutoff_hz"],
                    min=0.0,
                    max=3000.0,
                    step=1.0,
                )
                self.gui_order = gui.add_number(
                    "order", compute.GUI_DEFAULTS["order"], min=1, max=10, step=1
                )
            with gui.add_folder("Plant and inverse LQR"):
                self.gui_plant = gui.add_dropdown(
                    "plant", list(PLANT_LABELS), initial_value="Eq 26 (paper)"
                )
                self.gui_plant_path = gui.add_text("plant file", "")
                self.gui_plant_upload = gui.add_upload_button("upload plant file (.json/.toml)")
                self.gui_objective = gui.add_dropdown(
                    "objective", list(OBJECTIVES), initial_value=compute.GUI_DEFAULTS["objective"]
                )
                self.gui_route = gui.add_dropdown(
                    "K̂ route", list(compute.ROUTES), initial_value=compute.ROUTES[0]
                )
            with gui.add_folder("Status"):
                self.gui_status = gui.add_markdown("pick a trial")
            with gui.add_folder("Curation"):
                self.gui_curated = gui.add_checkbox("curated (use in population)", False)
                self.gui_save = gui.add_button("save curation")
                self.gui_export = gui.add_button("export results (CSV + JSON)")
                self.gui_curation_msg = gui.add_markdown("")
            with gui.add_folder("3D scene"):
                self.gui_time = gui.add_slider(
                    "time (s)", min=0.0, max=1.0, step=1 / 7500, initial_value=0.0
                )
                self.gui_play = gui.add_checkbox("play (slow motion)", False)
        with mq_tab:
            gui.add_markdown(
                "Design Q = diag(q1..q5), R, measurement noise → recovered Q̂/R̂ (Fig 14)."
            )
            from oidviz.microquad import Q_DESIGN, R_DESIGN

            self.gui_mq_q = [
                gui.add_number(f"Q[{i},{i}]", float(Q_DESIGN[i, i]), min=0.0, max=1e4, step=0.1)
                for i in range(5)
            ]
            self.gui_mq_r = gui.add_number("R", float(R_DESIGN[0, 0]), min=1e-3, max=1e4, step=0.1)
            self.gui_mq_noise = gui.add_number(
                "noise (frac of std)", 0.0, min=0.0, max=0.5, step=0.005
            )
            self.gui_mq_seed = gui.add_number("seed", 0, min=0, max=10_000, step=1)
            self.gui_mq_status = gui.add_markdown("…")
        self._wire()
        self.submit_microquad()

    def _wire(self) -> None:
        self.gui_trial.on_update(lambda _: self.submit_pick())
        for h in (
            self.gui_pitch_tol,
            self.gui_speed_tol,
            self.gui_yaw_max,
            self.gui_min_wb,
            self.gui_use_crop,
            self.gui_filter,
            self.gui_periods,
            self.gui_cutoff,
            self.gui_order,
            self.gui_plant,
            self.gui_objective,
            self.gui_route,
        ):
            h.on_update(lambda _: self.submit_analysis())
        self.gui_plant_path.on_update(lambda _: self._on_plant_path())
        self.gui_use_crop.on_update(lambda _: self._sync_scrubber())
        self.gui_plant_upload.on_upload(lambda _: self._on_upload())
        self.gui_crop.on_update(lambda _: self._on_crop())
        self.gui_time.on_update(lambda _: self.draw_scene())
        self.gui_play.on_update(lambda _: self._on_play())
        self.gui_save.on_click(lambda _: self.submit_save())
        self.gui_export.on_click(lambda _: self.submit_export())
        for h in (*self.gui_mq_q, self.gui_mq_r, self.gui_mq_noise, self.gui_mq_seed):
            h.on_update(lambda _: self.submit_microquad())

    def _trial_labels(self) -> list[str]:
        entries = self.app.project.trials()
        labels = []
        self._label_to_id = {}
        for info in self.app.store.summary:
            lab = trial_label(info, entries.get(info["trial_id"], {}))
            labels.append(lab)
            self._label_to_id[lab] = info["trial_id"]
        return labels

    def refresh_trial_labels(self) -> None:
        current = self.data.trial.trial_id if self.data is not None else None
        labels = self._trial_labels()
        opts = ["(pick a trial)", *labels]
        new_value = next((lab for lab in labels if self._label_to_id[lab] == current), opts[0])
        # Setting options/value fires on_update; submit_pick ignores a re-pick of the same trial.
        self.gui_trial.options = opts
        self.gui_trial.value = new_value

    def refresh_labels_if_changed(self) -> None:
        """Refresh the picker after an analysis of this tab's trial, only when its summary
        line changed (u0, accepted segments, status): a crop drag neither resends the
        options nor rebuilds all the lines each step."""
        if self.data is None:
            return
        tid = self.data.trial.trial_id
        line = trial_label(self.app.store.info(tid), self.app.project.trial(tid))
        if line not in self.gui_trial.options:
            self.refresh_trial_labels()

    def selected_trial_id(self) -> str | None:
        return self._label_to_id.get(self.gui_trial.value)

    # -- messages ------------------------------------------------------------------------------

    def show_error(self, msg: str) -> None:
        self.gui_status.content = f"❌ **error**: {msg}"
        try:
            self.client.add_notification("oidviz", msg, color="red", auto_close_seconds=8.0)
        except Exception:  # noqa: BLE001 - notifications are a convenience
            pass

    # -- jobs (submitted from viser threads, run on the worker) ---------------------------------

    def _submit(self, kind: str, fn, label: str, **meta) -> None:
        self.app.worker.submit(f"c{self.cid}/{kind}", fn, label=label, ui=self, **meta)

    def submit_pick(self) -> None:
        tid = self.selected_trial_id()
        if tid is None or (self.data is not None and self.data.trial.trial_id == tid):
            return
        self.gui_status.content = f"⏳ loading {tid} …"
        self._submit("trial", lambda: self._job_pick(tid), f"load {tid}", trial_id=tid)

    def submit_analysis(self) -> None:
        if self.data is None:
            return
        self._n_requests += 1
        self.cancel_finalise()
        self.app.interrupt_resolves(self)  # other tabs' at-rest re-solves reschedule themselves
        tid = self.data.trial.trial_id
        self._submit("analysis", lambda: self._job_analyze(tid), f"analyse {tid}", trial_id=tid)

    def cancel_finalise(self) -> None:
        """Drop a scheduled cold re-solve and abandon a running one (a new crop came)."""
        self._final_cancel.set()
        t, self._final_timer = self._final_timer, None
        if t is not None:
            t.cancel()

    def _schedule_finalise(self, tid: str, sdict: dict) -> None:
        """After a warm-started result: re-solve cold once the crop has rested FINALISE_S."""
        self.cancel_finalise()
        if self.closed:
            return
        n = self._n_requests

        def fire():
            self._submit(
                "final",
                lambda: self._job_finalise(tid, sdict, requests=n),
                f"re-solve {tid}",
                trial_id=tid,
            )

        t = threading.Timer(FINALISE_S, fire)
        t.daemon = True
        self._final_timer = t
        t.start()

    def submit_save(self) -> None:
        if self.data is None:
            self.gui_curation_msg.content = "pick a trial first"
            return
        tid = self.data.trial.trial_id
        curated = bool(self.gui_curated.value)
        self._submit("save", lambda: self._job_save(tid, curated), f"save {tid}", trial_id=tid)

    def submit_export(self) -> None:
        self._submit("export", self._job_export, "export")

    def submit_microquad(self) -> None:
        self.gui_mq_status.content = "⏳ running …"
        self._submit("microquad", self._job_microquad, "micro-quadrotor")

    # -- job bodies ----------------------------------------------------------------------------

    def _job_pick(self, tid: str) -> None:
        t0 = time.perf_counter()
        data = self.app.store.get(tid)
        self.app.ensure_kinematics_logged(data)
        self.data = data
        tr = data.trial
        t_first, t_last = float(tr.t[0]), float(tr.t[-1])
        entry = self.app.project.trial(tid)
        info = self.app.store.info(tid)
        self.gui_trial_info.content = _md_table(
            [
                ("frames", f"{tr.n_frames} at {tr.frame_rate:.0f} Hz"),
                ("wingbeat", f"{data.f_wingbeat:.1f} Hz"),
                ("notes", info.get("notes", "")),
                ("load", f"{time.perf_counter() - t0:.2f} s"),
            ]
        )
        # Restore this trial's saved settings (or defaults) into this tab's GUI.
        sdict = entry.get("settings")
        crop = None
        self.settings = None
        if sdict is not None and not self.app.insect_reason:
            try:
                s = compute.settings_from_dict(sdict)
                self._settings_to_gui(s)
                self.settings = s
                crop = compute.settings_crop(s)
            except Exception as exc:  # noqa: BLE001 - a bad stored entry must not stop the app
                self.show_error(f"stored settings of {tid} ignored: {exc}")
        seg = entry.get("segment")
        lo, hi = crop or seg or (t_first, t_last)
        self.gui_crop.min, self.gui_crop.max = t_first, t_last
        self._crop_by_code = (round(max(lo, t_first), 3), round(min(hi, t_last), 3))
        self.gui_crop.value = self._crop_by_code
        self.gui_use_crop.value = crop is not None
        self.gui_curated.value = bool(entry.get("curated", False))
        self.gui_time.min, self.gui_time.max = t_first, t_last
        self.gui_time.step = 1.0 / tr.frame_rate
        if self.scene is not None:
            self.scene.remove()
        self.scene = FlyScene(self.client.scene, data)
        try:  # a view from the front-left, above, that frames the fly and the path inset
            self.client.camera.up_direction = (0.0, 0.0, 1.0)
            self.client.camera.look_at = (0.0, 0.0, -2.0)
            self.client.camera.position = (14.0, 14.0, 8.0)
        except Exception:  # noqa: BLE001 - camera state is cosmetic
            pass
        self.gui_time.value = float(self.gui_crop.value[0])
        self.draw_scene()
        self.version = 0
        self._last_sdict = None
        self._job_analyze(tid)

    def _settings_to_gui(self, s) -> None:
        g = compute.gui_values(s)
        self.gui_pitch_tol.value = round(g["pitch_tol_deg"], 6)
        self.gui_speed_tol.value = g["speed_tol_frac"]
        self.gui_yaw_max.value = round(g["yaw_rate_max_deg_s"], 6)
        self.gui_min_wb.value = g["min_wingbeats"]
        self.gui_filter.value = g["filter_kind"]
        self.gui_periods.value = g["filter_periods"]
        self.gui_cutoff.value = 0.0 if g["cutoff_hz"] is None else g["cutoff_hz"]
        self.gui_order.value = int(g["filter_order"])
        if g["plant"] in compute.PLANT_CHOICES:
            self.gui_plant.value = next(k for k, v in PLANT_LABELS.items() if v == g["plant"])
        else:
            self.gui_plant.value = "plant file…"
            self._plant_file = g["plant"]
            self.gui_plant_path.value = g["plant"]
        if g["objective"] in OBJECTIVES:
            self.gui_objective.value = g["objective"]
        if g["route"] in compute.ROUTES:
            self.gui_route.value = g["route"]

    def _gui_settings(self, data):
        """The settings the GUI shows now (raises ValueError naming the field)."""
        base = self.settings if self.settings is not None else compute.default_settings(data)
        plant = PLANT_LABELS[self.gui_plant.value]
        if plant == "file":
            plant = self._plant_file or self.gui_plant_path.value.strip()
            if not plant:
                raise ValueError("plant: choose a plant file (path or upload)")
        crop = tuple(self.gui_crop.value) if self.gui_use_crop.value else None
        return compute.make_settings(
            base,
            data,
            pitch_tol_deg=float(self.gui_pitch_tol.value),
            speed_tol_frac=float(self.gui_speed_tol.value),
            yaw_rate_max_deg_s=float(self.gui_yaw_max.value),
            min_wingbeats=float(self.gui_min_wb.value),
            crop=crop,
            filter_kind=self.gui_filter.value,
            filter_periods=float(self.gui_periods.value),
            cutoff_hz=float(self.gui_cutoff.value),
            order=int(self.gui_order.value),
            plant=plant,
            objective=self.gui_objective.value,
            route=self.gui_route.value,
        )

    def _job_analyze(self, tid: str) -> None:
        data = self.data
        if data is None or data.trial.trial_id != tid:
            return  # a newer pick replaced this trial
        if self.app.insect_reason:
            self.gui_status.content = f"⚠ {self.app.insect_reason}; kinematics are logged to rerun"
            return
        try:
            settings = self._gui_settings(data)
        except ValueError as exc:
            self.show_error(str(exc))
            return
        sdict = compute.settings_to_dict(settings)
        if sdict == self._last_sdict:
            # nothing changed (e.g. a programmatic GUI update echoed back); the request did
            # cancel a pending re-solve, so schedule it again if it is still needed
            if self.result is not None and compute.warm_started(self.result):
                self._schedule_finalise(tid, sdict)
            return
        self._last_sdict = sdict
        crop = compute.settings_crop(settings)

        def on_preview(preview, psum, version, t_fast):
            self.result = preview
            self._show_result(psum, version, t_fast, 0.0, crop)

        version, result, summary, times = run_analysis(
            self.app.session, data, settings, on_preview=on_preview, warm_cache=self.warm_cache
        )
        self.settings, self.result, self.version = settings, result, version
        if settings.crop is None and result.segment is not None:
            # Show the automatic segment on the crop slider (a code set: not a manual crop).
            self._crop_by_code = tuple(round(float(v), 3) for v in result.segment)
            self.gui_crop.value = self._crop_by_code
        self._show_result(summary, version, times["analyze_s"], times["log_s"], crop)
        self.app.remember_result(tid, result)
        self.app.project.update(tid, settings=sdict, last=summary)
        if self.app.project.trial(tid).get("curated"):
            self.app.update_population()
        self.refresh_labels_if_changed()
        if compute.warm_started(result):
            self._schedule_finalise(tid, sdict)

    def _job_finalise(
        self, tid: str, sdict: dict | None = None, interruptible=True, requests: int | None = None
    ) -> bool:
        """Replace a warm-started result by a cold solve of the same settings.

        A warm start makes Q̂/R̂ depend on the crops visited before (the refinement is local);
        the cold solve is what ``oidviz analyze`` computes for these settings, so it is what
        is shown at rest, saved, exported and used as the next warm start. Returns whether it
        re-solved. Skipped when the trial or the settings have changed meanwhile; when
        ``interruptible`` (the at-rest re-solve), a new crop abandons it within one residual
        evaluation (:func:`oidviz.inverse.cancellable`), so it never delays a drag; save and
        export run it to the end.
        """
        data, res, settings = self.data, self.result, self.settings
        if self.closed and interruptible:
            return False
        if data is None or res is None or settings is None or data.trial.trial_id != tid:
            return False
        sd = compute.settings_to_dict(settings)
        if (sdict is not None and sd != sdict) or not compute.warm_started(res):
            return False
        t0 = time.perf_counter()
        ev = threading.Event()
        if interruptible:
            self._final_cancel = ev
            if requests is not None and requests != self._n_requests:
                return False  # a newer crop is queued: its analysis comes first
        try:
            with cancellable(ev):
                result = compute.analyze(data, settings)  # cold: no warm start
        except Cancelled:
            # another tab's request (or a new crop of this one: then the requests check
            # drops the rescheduled job) interrupted it: try again at the next rest
            self._schedule_finalise(tid, sd)
            return False
        t1 = time.perf_counter()
        summary = compute.result_summary(result)
        version = self.app.session.next_version(tid)
        log_trial_result(self.app.session, data, result, summary, sd, version, stage="all")
        t2 = time.perf_counter()
        if self.data is not data or self.settings is not settings:
            return False  # superseded while solving: the newer analysis has been shown
        self.result, self.version = result, version
        self.warm_cache.update(compute.WarmStartCache.key(tid, settings), result)
        self._show_result(summary, version, t1 - t0, t2 - t1, compute.settings_crop(settings))
        self.app.remember_result(tid, result)
        self.app.project.update(tid, settings=sd, last=summary)
        if self.app.project.trial(tid).get("curated"):
            self.app.update_population()
        self.refresh_labels_if_changed()
        return True

    def _show_result(self, s: dict, version: int, t_an: float, t_log: float, crop=None) -> None:
        seg = s.get("segment")
        self.gui_segment.content, self.gui_candidates.content = self._segmentation_text()
        warn = s.get("crop_warning") or ""
        self.gui_crop_warning.content = f"⚠ **{warn}**" if warn else ""
        ok = "✅" if s.get("status") == "ok" else "⚠"
        rows = [
            ("analysis", f"{ok} {s.get('status')} — {s.get('reason') or ''}"),
            ("version", f"v{version} (rerun trial/{self.data.trial.trial_id}/v{version})"),
            ("segment", "—" if seg is None else f"{seg[0]:.3f}–{seg[1]:.3f} s"),
            ("crop", "automatic" if crop is None else f"manual {crop[0]:.3f}–{crop[1]:.3f} s"),
            ("u0", "—" if s.get("u0") is None else f"{1e3 * s['u0']:.0f} mm/s"),
            ("fit % (u w q θ)", _fmt_vec(s.get("fit_pct"), "{:.1f}")),
            ("K̂ route", "—" if s.get("route") is None else str(s["route"])),
            (
                "K̂ relative residual (Eq 8, paper's route; ≈ 0 by construction when B spans "
                "the identified rows)",
                _fmt_vec(s.get("gain_relative_residual")),
            ),
            (
                "inverse LQR",
                f"{s.get('inverse_status')} — {s.get('inverse_reason') or ''}"
                + (
                    " (warm-started from the previous crop: provisional; re-solved cold when "
                    "the crop rests)"
                    if s.get("warm_started")
                    else ""
                ),
            ),
            ("inverse gain error", _fmt_vec(s.get("inverse_gain_error"))),
            (
                "Q̂/R̂ rel diag",
                "—"
                if not s.get("QR_diag_rel")
                else _fmt_vec(s["QR_diag_rel"]["Q"] + s["QR_diag_rel"]["R"]),
            ),
            ("tracking-noise share (u w q θ | Φ β_c φ_off)", _noise_share(s.get("noise_budget"))),
            ("K error vs truth", _fmt_vec(s.get("K_error"))),
            ("time", f"analyse {1e3 * t_an:.0f} ms, log {1e3 * t_log:.0f} ms"),
        ]
        if warn:
            rows.insert(1, ("crop warning", f"⚠ {warn}"))
        self.gui_status.content = _md_table(rows)

    def _segmentation_text(self) -> tuple[str, str]:
        """The automatically found segment (longest accepted) and every candidate's fate."""
        segm = None if self.result is None else self.result.segmentation
        if segm is None:
            return "automatic segment: —", "—"
        best = segm.longest
        head = (
            "automatic segment: **none**"
            if best is None
            else f"automatic segment: **{best.t_start:.3f}–{best.t_stop:.3f} s** "
            f"({best.n_wingbeats:.0f} wingbeats)"
        )
        n_acc = len(segm.accepted)
        head += f"; {n_acc} of {len(segm.candidates)} candidate(s) accepted"
        lines = [f"u0 {1e3 * segm.u0:.0f} mm/s; {segm.status}: {segm.reason}"]
        for c in segm.candidates:
            mark = "✔" if c.accepted else "✘"
            lines.append(f"{mark} {c.t_start:.3f}–{c.t_stop:.3f} s: {c.reason}")
        return head, "  \n".join(lines)

    def _job_save(self, tid: str, curated: bool) -> None:
        self.cancel_finalise()
        # save what `oidviz analyze` reproduces, never a warm start
        self._job_finalise(tid, interruptible=False)
        seg = None
        if (
            self.result is not None
            and self.result.trial_id == tid
            and self.result.segment is not None
        ):
            seg = [float(v) for v in self.result.segment]
        sdict = None if self.settings is None else compute.settings_to_dict(self.settings)
        fields = {"curated": curated, "segment": seg}
        if sdict is not None:
            fields["settings"] = sdict
        self.app.project.update(tid, **fields)
        rows = self.app.update_population(settle=True)
        self.gui_curation_msg.content = (
            f"saved {tid} ({'curated' if curated else 'not curated'}) "
            f"to `{self.app.project.path.name}`; "
            f"population: {len(rows)} trial(s)"
        )
        for ui in list(self.app.clients.values()):
            ui.refresh_trial_labels()

    def _job_export(self) -> None:
        if self.data is not None:
            self.cancel_finalise()
            self._job_finalise(self.data.trial.trial_id, interruptible=False)
        jpath, cpath, jbytes, cbytes = self.app.export_results()
        self.gui_curation_msg.content = f"exported `{jpath.name}` and `{cpath.name}`"
        self.client.send_file_download(cpath.name, cbytes)
        self.client.send_file_download(jpath.name, jbytes)

    def _job_microquad(self) -> None:
        q = [float(h.value) for h in self.gui_mq_q]
        s = self.app.microquad(
            q,
            float(self.gui_mq_r.value),
            float(self.gui_mq_noise.value),
            int(self.gui_mq_seed.value),
        )
        rows = [
            ("status", f"{s['status']} — {s.get('reason') or ''}"),
            ("K true", _fmt_vec(s["K_true"], "{:.4f}")),
            ("K̂", _fmt_vec(s["K_hat"], "{:.4f}")),
            ("max K deviation", f"{s['K_max_deviation_pct']:.3g} %"),
            ("Q/R design", _fmt_vec(s["QR_design"], "{:.4g}")),
            ("Q̂/R̂", _fmt_vec(s["QR_hat"], "{:.4g}")),
            (
                "mean Q/R error",
                "—" if s["QR_mean_error_pct"] is None else f"{s['QR_mean_error_pct']:.3g} %",
            ),
            ("inverse", f"{s['inverse_status']} — {s.get('inverse_reason') or ''}"),
        ]
        self.gui_mq_status.content = _md_table(rows)

    # -- plant file ------------------------------------------------------------------------------

    def _on_crop(self) -> None:
        # A programmatic set also fires on_update; only a user's drag switches manual crop on.
        value = tuple(round(float(v), 3) for v in self.gui_crop.value)
        if value != self._crop_by_code and not self.gui_use_crop.value:
            self.gui_use_crop.value = True  # fires submit_analysis itself
            return
        self._sync_scrubber()
        self.submit_analysis()

    def _sync_scrubber(self) -> None:
        """The 3D time scrubber spans the manual crop (or the whole trial)."""
        if self.data is None:
            return
        t = self.data.trial.t
        lo, hi = self.gui_crop.value if self.gui_use_crop.value else (float(t[0]), float(t[-1]))
        if hi > lo:
            self.gui_time.min, self.gui_time.max = float(lo), float(hi)
            self.gui_time.value = float(np.clip(self.gui_time.value, lo, hi))

    def _on_plant_path(self) -> None:
        self._plant_file = self.gui_plant_path.value.strip()
        if self.gui_plant.value == "plant file…":
            self.submit_analysis()

    def _on_upload(self) -> None:
        up = self.gui_plant_upload.value
        name = Path(up.name).name
        if not name.endswith((".json", ".toml")):
            self.show_error(f"plant upload {name!r}: expected a .json or .toml plant file")
            return
        dest = self.app.session.sessions_dir / "uploads" / f"c{self.cid}-{name}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_bytes(up.content)
        try:
            compute.validate_plant_file(dest)
        except Exception as exc:  # noqa: BLE001 - show any malformed-file error
            self.show_error(f"plant upload {name!r} rejected: {exc}")
            return
        self._plant_file = str(dest)
        self.gui_plant_path.value = str(dest)
        self.gui_plant.value = "plant file…"
        self.submit_analysis()

    # -- 3D ----------------------------------------------------------------------------------------

    def draw_scene(self) -> None:
        if self.scene is not None:
            self.scene.draw_frame(self.scene.frame_at(float(self.gui_time.value)))

    def _on_play(self) -> None:
        if not self.gui_play.value:
            return

        def run():
            # 1/100 real time: one wingbeat (~5 ms) takes ~0.5 s; stops at the crop end.
            while self.gui_play.value and self.scene is not None:
                lo, hi = (
                    self.gui_crop.value
                    if self.gui_use_crop.value
                    else (self.gui_time.min, self.gui_time.max)
                )
                t = float(self.gui_time.value) + 0.0002
                self.gui_time.value = lo if t > hi or t < lo else t
                time.sleep(0.02)

        threading.Thread(target=run, daemon=True, name=f"play-c{self.cid}").start()
