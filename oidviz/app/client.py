"""The GUI of one browser tab (:class:`ClientUI`): viser widgets, drawing, and jobs
forwarded to the app's worker.

The Trials tab's widgets are made by :func:`oidviz.app.trials_tab.build_trials_tab`; the
Micro-quadrotor and Population tabs are their own classes
(:class:`~oidviz.app.microquad_tab.MicroquadTab`,
:class:`~oidviz.app.population_tab.PopulationTab`).
"""

from __future__ import annotations

import json
import threading
import time
from typing import TYPE_CHECKING

import numpy as np
from viser._messages import GuiSliderMark  # marks set after creation (no public setter)

from oidviz.app import compute
from oidviz.app.microquad_tab import MicroquadTab
from oidviz.app.pipeline import run_analysis
from oidviz.app.population_tab import PopulationTab
from oidviz.app.project import ProjectError, same_settings
from oidviz.app.rr_log import (
    log_trial_result,
)
from oidviz.app.scene import FlyScene
from oidviz.app.status import (
    PLANT_LABELS,
    clamp_crop,
    crop_marks,
    describe_record,
    gui_numbers,
    keep_plant_upload,
    md_escape,
    md_table,
    model_note,
    segmentation_text,
    short_text,
    speed_text,
    status_rows,
    trial_label,
)
from oidviz.app.trials_tab import build_trials_tab
from oidviz.app.worker import TabScheduler
from oidviz.inverse import OBJECTIVES

if TYPE_CHECKING:  # the app owns its tabs; a tab only refers back to it
    from oidviz.app.server import App

__all__ = ["FINALISE_S", "ClientUI"]

#: seconds a crop must rest before a warm-started result is re-solved cold
FINALISE_S = 0.6


class ClientUI:
    """The GUI of one browser tab: builds the ``gui_*`` widgets with their handlers, draws
    results, and forwards every edit as a job to the app's worker.

    The tab's request bookkeeping -- counters (is what the tab shows up to date?), the timer
    of the at-rest cold re-solve and its cancellation -- is :attr:`sched`, a
    :class:`~oidviz.app.worker.TabScheduler` (no viser, tested on its own); this class draws
    what it reports. Job bodies (``_job_*``) run on the worker thread.

    Parameters
    ----------
    app : App
        The server: worker, rerun session, project file, trial store.
    client : viser.ClientHandle
        The browser tab's viser client (its ``gui``, ``scene`` and ``camera``).
    """

    def __init__(self, app: App, client):
        self.app = app
        self.client = client
        self.cid = client.client_id
        self.data = None  # TrialData of the selected trial
        self.settings = None  # AnalysisSettings last applied
        self.result = None
        self.summary: dict | None = None  # result_summary of self.result
        self.scene: FlyScene | None = None
        self.version = 0
        self._plant_file = ""
        self._crop_by_code: tuple[float, float] | None = None
        self._crop_marks: tuple | None = None
        self._last_sdict: dict | None = None
        self._error_shown = False
        self._label_to_id: dict[str, str] = {}
        # This tab's last approximate inverse-LQR solutions (warm starts for crop drags);
        # per tab so that two tabs never share one, locked inside for the worker's use.
        self.warm_cache = compute.WarmStartCache()
        self.sched = TabScheduler(self._submit, on_pending=self._draw_pending, rest_s=FINALISE_S)
        self._build()

    @property
    def closed(self) -> bool:
        """True once the tab has disconnected or the app has closed."""
        return self.sched.closed

    # -- layout (handlers attached where each widget is made) -----------------------------------

    def _build(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Trials"):
            build_trials_tab(self, gui)
        with tabs.add_tab("Micro-quadrotor"):
            self.microquad = MicroquadTab(self, gui)
        with tabs.add_tab("Population"):
            self.population = PopulationTab(self, gui)
        self.microquad.submit()

    # -- the trial picker ------------------------------------------------------------------------

    def _trial_labels(self) -> list[str]:
        entries = self.app.project.trials()
        labels = []
        mapping = {}
        for info in self.app.store.summary:
            tid = info["trial_id"]
            lab = trial_label(info, entries.get(tid, {}), self.app.scan.get(tid))
            labels.append(lab)
            mapping[lab] = tid
        self._label_to_id = mapping
        return labels

    def refresh_trial_labels(self) -> None:
        """Rebuild the trial picker's lines (curated mark, draft mark, accepted segments,
        last status) and keep the tab's trial selected."""
        current = self.data.trial.trial_id if self.data is not None else None
        labels = self._trial_labels()
        opts = ["(pick a trial)", *labels]
        new_value = next((lab for lab in labels if self._label_to_id[lab] == current), opts[0])
        # Setting options/value fires on_update; submit_pick ignores a re-pick of the same trial.
        self.gui_trial.options = opts
        self.gui_trial.value = new_value

    def refresh_labels_if_changed(self) -> None:
        """Refresh the picker after an analysis of this tab's trial, only when its summary
        line changed (accepted segments, status, draft mark): a crop drag neither resends the
        options nor rebuilds all the lines each step."""
        if self.data is None:
            return
        tid = self.data.trial.trial_id
        line = trial_label(
            self.app.store.info(tid), self.app.project.trial(tid), self.app.scan.get(tid)
        )
        if line not in self.gui_trial.options:
            self.refresh_trial_labels()

    def selected_trial_id(self) -> str | None:
        """The trial the picker shows.

        Returns
        -------
        str or None
            Its id, or None while the picker shows "(pick a trial)".
        """
        return self._label_to_id.get(self.gui_trial.value)

    # -- drawing ---------------------------------------------------------------------------------

    def show_error(self, msg: str) -> None:
        """Show an error in the Status panel and as a notification of 8 s.

        Parameters
        ----------
        msg : str
            The message (markdown); the next unchanged request redraws the result over it.
        """
        self._error_shown = True  # the next unchanged request redraws the result
        self.gui_status.content = f"❌ **error**: {msg}"
        try:
            self.client.add_notification("oidviz", msg, color="red", auto_close_seconds=8.0)
        except Exception:  # noqa: BLE001 - notifications are a convenience
            pass

    def _draw_pending(self, pending: bool) -> None:
        """Whether the status shown answers the latest request (from :attr:`sched`)."""
        h = getattr(self, "gui_state", None)
        if h is None:
            return
        if pending:
            h.content = "⏳ **computing…** (the status below may be for earlier settings)"
        elif self.data is not None:
            h.content = "✔ **up to date**: the status below is for the settings shown"

    def _draw_saved_state(self) -> None:
        """ "saved" or "unsaved changes" for this tab's trial, against its curated record."""
        if self.data is None:
            self.gui_saved_state.content = ""
            return
        saved = self.app.project.saved(self.data.trial.trial_id)
        cur = None if self.settings is None else compute.settings_to_dict(self.settings)
        curated = bool(self.gui_curated.value)
        if saved is None:
            text = "● **unsaved**: nothing saved for this trial yet (save curation keeps it)"
        elif same_settings(saved.get("settings"), cur) and bool(saved.get("curated")) == curated:
            text = f"✔ **saved**: {describe_record(saved)}"
        else:
            text = f"● **unsaved changes** (saved: {describe_record(saved)})"
        self.gui_saved_state.content = text

    def _draw_draft_offer(self, saved: dict | None, draft: dict | None) -> None:
        """Offer an unsaved draft that differs from the curated record, labelled as such."""
        if draft and not same_settings(draft.get("settings"), (saved or {}).get("settings")):
            crop = (draft.get("settings") or {}).get("crop")
            what = "automatic segment" if not crop else f"crop {crop[0]:.3f}–{crop[1]:.3f} s"
            self.gui_draft.label = f"open unsaved draft: {what}"
            self.gui_draft.visible = True
        else:
            self.gui_draft.visible = False

    def _draw_crop_marks(self, segmentation) -> None:
        """The slider's ends and the accepted segments as marks, rounded to 1 ms."""
        if self.data is None:
            return
        t = self.data.trial.t
        spans = (
            []
            if segmentation is None
            else [(float(c.t_start), float(c.t_stop)) for c in segmentation.accepted]
        )
        marks = crop_marks(float(t[0]), float(t[-1]), spans)
        if marks != self._crop_marks:
            self._crop_marks = marks
            self.gui_crop._marks = tuple(GuiSliderMark(value=v, label=lab) for v, lab in marks)
        self.gui_crop_legend.content = (
            "accepted ([ ] on the slider): " + ", ".join(f"{a:.3f}–{b:.3f} s" for a, b in spans)
            if spans
            else ("no accepted segment with these criteria" if segmentation is not None else "")
        )

    def _show_result(self, s: dict, version: int, t_an: float, t_log: float, settings) -> None:
        self._error_shown = False
        self.gui_segment.content, self.gui_candidates.content = segmentation_text(self.result)
        self._draw_crop_marks(None if self.result is None else self.result.segmentation)
        warn = s.get("crop_warning") or ""
        self.gui_crop_warning.content = f"⚠ **{warn}**" if warn else ""
        self.gui_status.content = md_table(
            status_rows(s, version, t_an, t_log, settings, self.data, self.result)
        )

    # -- requests (viser threads: count, draw, forward to the worker) ----------------------------

    def _submit(self, kind: str, fn, label: str, **meta) -> None:
        self.app.worker.submit(f"c{self.cid}/{kind}", fn, label=label, ui=self, **meta)

    def submit_pick(self) -> None:
        """Load and analyse the trial the picker shows (nothing when it is already open)."""
        tid = self.selected_trial_id()
        if tid is None or (self.data is not None and self.data.trial.trial_id == tid):
            return
        self.sched.request()
        self.gui_status.content = f"⏳ loading {tid} …"
        self._submit("trial", lambda: self._job_pick(tid), f"load {tid}", trial_id=tid)

    def submit_analysis(self) -> None:
        """Analyse the open trial with the settings the widgets show (latest edit wins)."""
        if self.data is None:
            return
        self.sched.request()
        self.app.interrupt_resolves(self)  # other tabs' at-rest re-solves reschedule themselves
        tid = self.data.trial.trial_id
        self._submit("analysis", lambda: self._job_analyze(tid), f"analyse {tid}", trial_id=tid)

    def _schedule_finalise(self, tid: str, sdict: dict) -> None:
        """After a warm-started result: re-solve cold once the crop has rested FINALISE_S."""
        self.sched.schedule_resolve(
            lambda n: self._job_finalise(tid, sdict, requests=n), f"re-solve {tid}"
        )

    def submit_save(self) -> None:
        """Save the open trial's curated record (re-solved cold first if warm-started)."""
        if self.data is None:
            self.gui_curation_msg.content = "pick a trial first"
            return
        tid = self.data.trial.trial_id
        curated = bool(self.gui_curated.value)
        self._submit("save", lambda: self._job_save(tid, curated), f"save {tid}", trial_id=tid)

    def submit_open_draft(self) -> None:
        """Put the open trial's unsaved draft settings on the widgets and analyse them."""
        if self.data is None:
            return
        tid = self.data.trial.trial_id
        self._submit("draft", lambda: self._job_open_draft(tid), f"open draft {tid}", trial_id=tid)

    def submit_export(self) -> None:
        """Export the curated records as JSON and CSV beside the dataset and as downloads."""
        self._submit("export", self._job_export, "export")

    def _on_use_crop(self) -> None:
        self._sync_scrubber()
        self.submit_analysis()

    def _crop_value(self) -> tuple[float, float] | None:
        """The crop slider's (lo, hi) as two finite, ordered times inside the trial (a
        message from the browser may hold anything); None when it cannot be read."""
        return clamp_crop(self.gui_crop.value, None if self.data is None else self.data.trial.t)

    def _on_crop(self) -> None:
        # A programmatic set also fires on_update; only a user's drag switches manual crop on.
        raw = self.gui_crop.value
        value = self._crop_value()
        if value is None:
            self.show_error(f"crop: expected two finite times (lo, hi), got {short_text(raw)}")
            if self._crop_by_code is not None:
                self.gui_crop.value = self._crop_by_code
            return
        if tuple(raw) != value:  # out of range or reversed: put the clamped crop back
            self.gui_crop.value = value  # fires _on_crop with it
            return
        by_code = self._crop_by_code
        moved = by_code is None or not np.allclose(value, by_code, rtol=0.0, atol=1e-9)
        if moved and not self.gui_use_crop.value:
            self.gui_use_crop.value = True  # fires _on_use_crop itself
            return
        self._sync_scrubber()
        self.submit_analysis()

    # -- job bodies (worker thread) ------------------------------------------------------------

    def _job_pick(self, tid: str) -> None:
        n = self.sched.begin()
        try:
            self._pick(tid)
        except BaseException:
            self.sched.finish(n)  # the error shown is the answer
            raise
        self._job_analyze(tid)

    def _pick(self, tid: str) -> None:
        t0 = time.perf_counter()
        data = self.app.store.get(tid)
        self.app.ensure_kinematics_logged(data)
        self.data = data
        self.result = self.summary = None
        tr = data.trial
        t_first, t_last = float(tr.t[0]), float(tr.t[-1])
        saved = self.app.project.saved(tid) or {}
        draft = self.app.project.draft(tid)
        info = self.app.store.info(tid)
        self.gui_trial_info.content = md_table(
            [
                ("frames", f"{tr.n_frames} at {tr.frame_rate:.0f} Hz ({t_last - t_first:.3f} s)"),
                ("wingbeat", f"{data.f_wingbeat:.1f} Hz"),
                ("mean tracked speed", speed_text(info.get("mean_speed_m_s"))),
                ("notes", info.get("notes") or "none"),
                ("load", f"{time.perf_counter() - t0:.2f} s"),
            ]
        )
        # Reopen the trial's curated record (or the tab's current settings with an automatic
        # segment): never an unsaved draft, which is only offered.
        crop = None
        self.settings = None
        if saved.get("settings") is not None and not self.app.insect_reason:
            try:
                s = compute.settings_from_dict(saved["settings"])
                self._settings_to_gui(s)
                self.settings = s
                crop = compute.settings_crop(s)
            except Exception as exc:  # noqa: BLE001 - a bad stored entry must not stop the app
                self.show_error(f"saved settings of {tid} ignored: {exc}")
        self._set_crop(crop or saved.get("segment"), manual=crop is not None)
        self.gui_curated.value = bool(saved.get("curated", False))
        self._crop_marks = None
        self._draw_crop_marks(None)
        self._draw_draft_offer(saved, draft)
        self._draw_saved_state()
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
        self.video_panel.open(data)
        self.draw_scene()
        self.version = 0
        self._last_sdict = None

    def _set_crop(self, crop, manual: bool) -> None:
        """Put ``crop`` (or the whole trial) on the slider as a code set, exactly (no
        rounding: a reopened crop is the saved one), and set the manual-crop box."""
        t = self.data.trial.t
        t_first, t_last = float(t[0]), float(t[-1])
        lo, hi = crop or (t_first, t_last)
        self.gui_crop.min, self.gui_crop.max = t_first, t_last
        self._crop_by_code = (max(float(lo), t_first), min(float(hi), t_last))
        self.gui_crop.value = self._crop_by_code
        self.gui_use_crop.value = manual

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
        """The settings the GUI shows now (raises ValueError naming the field as the GUI
        labels it, e.g. "speed tolerance must be > 0")."""
        base = self.settings if self.settings is not None else compute.default_settings(data)
        # a crafted message can set a dropdown to any text: refuse what is not a choice
        choices = [(self.gui_plant, "plant"), (self.gui_filter, "filter"),
                   (self.gui_objective, "objective"), (self.gui_route, "K̂ route")]  # fmt: skip
        for handle, what in choices:
            if handle.value not in handle.options:
                shown = repr(handle.value)
                shown = shown if len(shown) <= 40 else shown[:37] + "..."
                raise ValueError(f"{what}: {shown} is not one of {', '.join(handle.options)}")
        plant = PLANT_LABELS[self.gui_plant.value]
        if plant == "file":
            plant = self._plant_file or self.gui_plant_path.value.strip()
            if not plant:
                raise ValueError("plant: choose a plant file (path or upload)")
            plant = str(self.app.allowed_plant_path(plant))
        crop = self._crop_value() if self.gui_use_crop.value else None
        values = gui_numbers(
            pitch_tol_deg=self.gui_pitch_tol.value,
            speed_tol_frac=self.gui_speed_tol.value,
            yaw_rate_max_deg_s=self.gui_yaw_max.value,
            min_wingbeats=self.gui_min_wb.value,
            filter_periods=self.gui_periods.value,
            cutoff_hz=self.gui_cutoff.value,
            order=self.gui_order.value,
        )
        nyquist = float(data.trial.frame_rate) / 2
        if self.gui_filter.value == "butterworth" and values["cutoff_hz"] >= nyquist:
            raise ValueError(
                f"cutoff must be below the Nyquist frequency ({nyquist:.0f} Hz), "
                f"got {values['cutoff_hz']:g} Hz"
            )
        return compute.make_settings(
            base,
            data,
            crop=crop,
            filter_kind=self.gui_filter.value,
            plant=plant,
            objective=self.gui_objective.value,
            route=self.gui_route.value,
            **values,
        )

    def _job_analyze(self, tid: str) -> None:
        n = self.sched.begin()
        # the tab's next request sets this event and abandons the fit (a cold ML-LQR fit
        # takes seconds: a new pick or crop must not wait for the old one to finish)
        cancel = self.sched.start_analysis(n)
        answered = True  # an exception is answered by the error it shows
        try:
            answered = self._analyze(tid, cancel)
        finally:
            if answered:
                self.sched.finish(n)

    def _analyze(self, tid: str, cancel: threading.Event | None = None) -> bool:
        """Analyse the GUI's settings; False when a newer pick replaced the trial or a
        newer request abandoned the analysis (``cancel`` set; that request answers)."""
        data = self.data
        if data is None or data.trial.trial_id != tid:
            return False
        if self.app.insect_reason:
            self.gui_status.content = f"⚠ {self.app.insect_reason}; kinematics are logged to rerun"
            return True
        try:
            settings = self._gui_settings(data)
        except ValueError as exc:
            self.show_error(str(exc))
            return True
        sdict = compute.settings_to_dict(settings)
        if sdict == self._last_sdict:
            # nothing changed (e.g. a programmatic GUI update echoed back, or a bad value
            # corrected back to the last good one: then redraw the result over the error);
            # the request did cancel a pending re-solve, so schedule it again if needed
            if self._error_shown and self.summary is not None:
                self._show_result(self.summary, self.version, 0.0, 0.0, self.settings)
            if self.result is not None and compute.warm_started(self.result):
                self._schedule_finalise(tid, sdict)
            return True
        self._last_sdict = sdict

        def on_preview(preview, psum, version, t_fast):
            self.result, self.summary = preview, psum
            self._show_result(psum, version, t_fast, 0.0, settings)

        version, result, summary, times = run_analysis(
            self.app.session, data, settings, on_preview=on_preview, warm_cache=self.warm_cache,
            should_stop=None if cancel is None else cancel.is_set,
        )  # fmt: skip
        if result.status == "cancelled":
            self._last_sdict = None  # the same settings again must be analysed, not skipped
            return False
        self.settings, self.result, self.summary, self.version = settings, result, summary, version
        if settings.crop is None and result.segment is not None:
            # Show the automatic segment on the crop slider (a code set: not a manual crop).
            self._crop_by_code = tuple(float(v) for v in result.segment)
            self.gui_crop.value = self._crop_by_code
        self._show_result(summary, version, times["analyze_s"], times["log_s"], settings)
        self.app.project.set_draft(tid, settings=sdict, last=summary)
        self._draw_saved_state()
        self.refresh_labels_if_changed()
        if compute.warm_started(result):
            self._schedule_finalise(tid, sdict)
        return True

    def _job_finalise(
        self, tid: str, sdict: dict | None = None, interruptible=True, requests: int | None = None
    ) -> bool:
        """Replace a warm-started result by a cold solve of the same settings.

        A warm start makes Q̂/R̂ depend on the crops visited before (the refinement is local);
        the cold solve is what ``oidviz analyze`` computes for these settings, so it is what
        is shown at rest, saved, exported and used as the next warm start. Returns whether it
        re-solved. Skipped when the trial or the settings have changed meanwhile; when
        ``interruptible`` (the at-rest re-solve), a new request abandons it within one
        residual evaluation (the slow stage's ``should_stop``), so it never delays a drag,
        and it is dropped when a request came after ``requests``; save and export run it to
        the end.
        """
        data, res, settings = self.data, self.result, self.settings
        if data is None or res is None or settings is None or data.trial.trial_id != tid:
            return False
        sd = compute.settings_to_dict(settings)
        if (sdict is not None and sd != sdict) or not compute.warm_started(res):
            return False
        t0 = time.perf_counter()
        if interruptible:
            ev = self.sched.start_resolve(requests)
            if ev is None:
                return False  # closed, or a newer request is queued: its analysis comes first
        else:
            ev = threading.Event()
        result = compute.analyze(data, settings, should_stop=ev.is_set)  # cold: no warm start
        if result.status == "cancelled":
            # another tab's request (or a new crop of this one: then the requests check
            # drops the rescheduled job) interrupted it: try again at the next rest
            self._schedule_finalise(tid, sd)
            return False
        t1 = time.perf_counter()
        summary = compute.result_summary(result, data, sd)
        summary["model_note"] = model_note(result, settings)
        version = self.app.session.next_version(tid)
        log_trial_result(self.app.session, data, result, summary, sd, version, stage="all")
        t2 = time.perf_counter()
        if self.data is not data or self.settings is not settings:
            return False  # superseded while solving: the newer analysis has been shown
        self.result, self.summary, self.version = result, summary, version
        self.warm_cache.update(compute.WarmStartCache.key(tid, settings), result)
        self._show_result(summary, version, t1 - t0, t2 - t1, settings)
        self.app.project.set_draft(tid, settings=sd, last=summary)
        self._draw_saved_state()
        self.refresh_labels_if_changed()
        return True

    def _job_save(self, tid: str, curated: bool) -> None:
        if self.data is None or self.data.trial.trial_id != tid:
            self.gui_curation_msg.content = f"not saved: the tab left {tid} before saving"
            return
        self.sched.cancel_resolve()
        # save what `oidviz analyze` reproduces, never a warm start
        self._job_finalise(tid, interruptible=False)
        res = self.result if self.result is not None and self.result.trial_id == tid else None
        seg = None if res is None or res.segment is None else [float(v) for v in res.segment]
        sdict = None if self.settings is None else compute.settings_to_dict(self.settings)
        summary = None
        if res is not None:
            summary = self.summary or compute.result_summary(res, self.data, sdict or {})
        try:
            self.app.project.save_curated(
                tid, curated=curated, segment=seg, settings=sdict, last=summary
            )
        except ProjectError as exc:  # e.g. the project folder cannot be written
            self.gui_curation_msg.content = f"not saved: {md_escape(str(exc))}"
            return
        self.app.remember_result(tid, res)
        rows = self.app.update_population(settle=True)
        self.gui_curation_msg.content = (
            f"saved {tid} ({'curated' if curated else 'not curated'}) "
            f"to `{self.app.project.path.name}`; "
            f"population: {len(rows)} trial(s)"
        )
        self.gui_draft.visible = False
        with self.app._clients_lock:
            uis = list(self.app.clients.values())
        for ui in uis:
            ui.refresh_trial_labels()
            ui._draw_saved_state()

    def _job_open_draft(self, tid: str) -> None:
        draft = self.app.project.draft(tid)
        if draft is None or self.data is None or self.data.trial.trial_id != tid:
            self.gui_curation_msg.content = f"no unsaved draft of {tid} to open"
            self.gui_draft.visible = False
            return
        try:
            s = compute.settings_from_dict(draft["settings"])
        except Exception as exc:  # noqa: BLE001 - a bad stored draft must not stop the app
            self.show_error(f"unsaved draft of {tid} ignored: {exc}")
            return
        self._settings_to_gui(s)
        self._set_crop(compute.settings_crop(s), manual=compute.settings_crop(s) is not None)
        self.gui_draft.visible = False
        self.gui_curation_msg.content = (
            f"opened the unsaved draft of {tid}; save curation to keep it"
        )
        self.submit_analysis()

    def _job_export(self) -> None:
        if self.data is not None:
            self.sched.cancel_resolve()
            self._job_finalise(self.data.trial.trial_id, interruptible=False)
        jpath, cpath, jbytes, cbytes = self.app.export_results()
        unsaved = json.loads(jbytes).get("unsaved") or []
        problem = getattr(self.app, "export_problem", None)
        head = (
            f"downloads only: {md_escape(problem)}"
            if problem
            else f"exported `{jpath.name}` and `{cpath.name}`"
        )
        self.gui_curation_msg.content = head + (
            f" (saved curation only; not exported, unsaved: {', '.join(unsaved)})"
            if unsaved
            else ""
        )
        self.client.send_file_download(cpath.name, cbytes)
        self.client.send_file_download(jpath.name, jbytes)

    # -- plant file ------------------------------------------------------------------------------

    def _sync_scrubber(self) -> None:
        """The 3D time scrubber spans the manual crop (or the whole trial)."""
        if self.data is None:
            return
        t = self.data.trial.t
        crop = self._crop_value() if self.gui_use_crop.value else None
        lo, hi = crop or (float(t[0]), float(t[-1]))
        if hi > lo:
            self.gui_time.min, self.gui_time.max = float(lo), float(hi)
            self.gui_time.value = float(np.clip(self.gui_time.value, lo, hi))

    def _on_plant_path(self) -> None:
        self._plant_file = self.gui_plant_path.value.strip()
        if self.gui_plant.value == "plant file…":
            self.submit_analysis()

    def _on_upload(self) -> None:
        up = self.gui_plant_upload.value
        folder = self.app.session.sessions_dir / "uploads"
        try:
            dest = keep_plant_upload(
                getattr(up, "name", ""), getattr(up, "content", b""), folder, f"c{self.cid}-"
            )
        except ValueError as exc:
            self.show_error(str(exc))
            return
        self._plant_file = str(dest)
        self.gui_plant_path.value = str(dest)
        self.gui_plant.value = "plant file…"
        self.submit_analysis()

    # -- 3D ----------------------------------------------------------------------------------------

    def draw_scene(self) -> None:
        """Draw the 3D fly at the time slider's time (nothing before a trial is open)."""
        if self.scene is not None:
            k = self.scene.frame_at(float(self.gui_time.value))
            self.scene.draw_frame(k)
            self.video_panel.request(k)

    def _on_play(self) -> None:
        if not self.gui_play.value:
            return

        def run():
            # 1/100 real time: one wingbeat (~5 ms) takes ~0.5 s; stops at the crop end.
            while self.gui_play.value and self.scene is not None:
                lo, hi = (self._crop_value() if self.gui_use_crop.value else None) or (
                    self.gui_time.min,
                    self.gui_time.max,
                )
                t = float(self.gui_time.value) + 0.0002
                self.gui_time.value = lo if t > hi or t < lo else t
                time.sleep(0.02)

        threading.Thread(target=run, daemon=True, name=f"play-c{self.cid}").start()
