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

import csv
import io
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import viser
from viser._messages import GuiSliderMark  # marks set after creation (no public setter)

from oidviz.app import compute
from oidviz.app.project import Project, ProjectError, is_saved, project_path_for, same_settings
from oidviz.app.rr_log import (
    RerunSession,
    log_microquad,
    log_population,
    log_trial_failure,
    log_trial_kinematics,
    log_trial_result,
)
from oidviz.app.scene import FlyScene
from oidviz.app.worker import Job, LatestWorker, TabScheduler
from oidviz.atomic import atomic_write_bytes, atomic_write_text
from oidviz.inverse import OBJECTIVES, Cancelled, cancellable
from oidviz.io import load_trial
from oidviz.plants import MAX_PLANT_BYTES

__all__ = ["App", "ClientUI", "crop_marks", "run_analysis", "status_rows", "trial_label"]

#: seconds a crop must rest before a warm-started result is re-solved cold
FINALISE_S = 0.6

PLANT_LABELS = {
    "Eq 26 (paper)": "eq26",
    "quasi-steady (Eq 23–25)": "quasi_steady",
    "plant file…": "file",
}


def _join(head, tail) -> str:
    """``head — tail``, or ``head`` alone when there is no tail (no dangling dash)."""
    head, tail = str(head or "").strip(), str(tail or "").strip()
    return f"{head} — {tail}" if head and tail else head or tail


def _mm_s(v) -> str:
    return "unknown" if v is None or not math.isfinite(v) else f"{1e3 * v:.0f} mm/s"


def trial_label(info: dict, entry: dict, scan: dict | None = None) -> str:
    """The picker's line for one trial, short enough to show whole when selected
    (``✔ ● dhydei-s2018-003 · 2 seg · approximate``, 41 characters; the speeds are in the
    trial panel once picked):

    * ``✔`` curated (saved and in the population); ``●`` an unsaved draft exists;
    * accepted segments of the latest analysis (the saved one, else the draft) with its
      criteria; before any analysis, the start-up scan's count with the paper's criteria
      (``… seg`` until the scan reaches the trial) -- measured, never the synthetic
      generator's ground truth;
    * the latest analysis's status, "not run" before one.

    Parameters
    ----------
    info : dict
        The trial's dataset summary (:func:`oidviz.io.read_summary`).
    entry : dict
        The trial's project entry (curated record and draft; empty if never edited).
    scan : dict, optional
        :attr:`App.scan` entry (``n_accepted``, ``status``).
    """
    draft = entry.get("draft") or {}
    last = (entry.get("last") if is_saved(entry) else None) or draft.get("last") or {}
    n_acc = last.get("n_accepted")
    if n_acc is None and scan is not None:
        n_acc = scan.get("n_accepted")
    seg = f"{'…' if n_acc is None else n_acc} seg"
    status = str(last.get("status") or "not run").replace("_", " ")
    marks = [m for m, on in (("✔", entry.get("curated")), ("●", draft)) if on]
    return " ".join([*marks, f"{info['trial_id']} · {seg} · {status}"])


def describe_record(rec: dict) -> str:
    """A curated record or a draft in a few words: crop, curated flag, when."""
    crop = (rec.get("settings") or {}).get("crop")
    seg = rec.get("segment")
    if crop:
        what = f"crop {crop[0]:.3f}–{crop[1]:.3f} s"
    elif seg:
        what = f"automatic segment {seg[0]:.3f}–{seg[1]:.3f} s"
    else:
        what = "automatic segment"
    parts = [what]
    if "curated" in rec:
        parts.append("curated" if rec["curated"] else "not curated")
    when = rec.get("saved") or rec.get("modified")
    if when:
        parts.append(time.strftime("%Y-%m-%d %H:%M", time.localtime(when)))
    if rec.get("migrated"):
        parts.append("from a version 1 file: may include later edits")
    return ", ".join(parts)


def _ms(t: float) -> str:
    """Seconds rounded to 1 ms, without trailing zeros (``0.745``, ``0``)."""
    return f"{t:.3f}".rstrip("0").rstrip(".") or "0"


def crop_marks(
    t_first: float, t_last: float, spans: list[tuple[float, float]], min_gap: float = 0.12
) -> tuple[tuple[float, str | None], ...]:
    """Marks of the crop slider: each accepted segment's start ``[0.059`` and stop
    ``0.21]`` and the trial's ends, rounded to 1 ms.

    A label closer than ``min_gap`` (a fraction of the trial) to a label already placed is
    dropped (the mark stays), accepted segments first, so labels never overlap.
    """
    width = max(t_last - t_first, 1e-12)
    wanted = []
    for a, b in spans:
        a, b = min(max(a, t_first), t_last), min(max(b, t_first), t_last)
        wanted += [(a, f"[{_ms(a)}"), (b, f"{_ms(b)}]")]
    wanted += [(t_first, _ms(t_first)), (t_last, _ms(t_last))]
    placed: list[float] = []
    out = []
    for v, text in wanted:
        free = all(abs(v - p) >= min_gap * width for p in placed)
        out.append((round(float(v), 6), text if free else None))
        if free:
            placed.append(v)
    return tuple(sorted(out, key=lambda m: m[0]))


#: GUI number fields: label in the message, and the rule (">0", ">=0", "int>=1")
GUI_NUMBERS = {
    "pitch_tol_deg": ("pitch tolerance (deg)", ">0"),
    "speed_tol_frac": ("speed tolerance (fraction)", ">0"),
    "yaw_rate_max_deg_s": ("yaw-rate maximum (deg/s)", ">0"),
    "min_wingbeats": ("minimum wingbeats", ">=0"),
    "filter_periods": ("filter window (wingbeats)", ">0"),
    "cutoff_hz": ("cutoff (Hz)", ">=0"),
    "order": ("filter order", "int>=1"),
}


def gui_numbers(**values) -> dict:
    """Check the GUI's number fields; raise ``ValueError`` in the words of the GUI
    ("speed tolerance (fraction) must be > 0, got 0"). Returns the values as floats
    (``order`` as int)."""
    out = {}
    for key, v in values.items():
        label, rule = GUI_NUMBERS[key]
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{label} must be a number, got {v!r}") from None
        if not math.isfinite(x):
            raise ValueError(f"{label} must be a finite number, got {v!r}")
        if rule == ">0" and not x > 0:
            raise ValueError(f"{label} must be > 0, got {x:g}")
        if rule == ">=0" and x < 0:
            raise ValueError(f"{label} must be ≥ 0, got {x:g}")
        if rule == "int>=1":
            if x != int(x) or x < 1:
                raise ValueError(f"{label} must be a whole number ≥ 1, got {x:g}")
            x = int(x)
        out[key] = x
    return out


def settings_line(settings, summary: dict | None = None, f_wingbeat: float | None = None) -> str:
    """The plant, filter, K̂ route and inverse-LQR objective an analysis used, in words."""
    labels = {v: k for k, v in PLANT_LABELS.items()}
    plant = labels.get(settings.plant) or f"file {Path(str(settings.plant)).name}"
    kind = settings.filter_kind
    if kind == "matched":
        filt = f"matched ({settings.filter_periods:g}-wingbeat window)"
    elif kind == "butterworth":
        cut = settings.cutoff_hz
        cut_s = (
            f"{cut:g} Hz"
            if cut
            else ("f_wb/2" if f_wingbeat is None else f"{f_wingbeat / 2:.0f} Hz = f_wb/2")
        )
        filt = f"Butterworth (order {settings.filter_order}, cutoff {cut_s})"
    else:
        filt = "none"
    route = settings.route
    used = (summary or {}).get("route")
    if used is not None and used != route:
        route = f"{used} (asked {route}; it gave no K̂)"
    return f"plant {plant} · filter {filt} · K̂ route {route} · objective {settings.objective}"


def model_note(result, settings) -> str:
    """Why an analysis has no model simulation ("measured vs model" shows only the
    measurement), or "" when it has one."""
    if result is None or getattr(result, "x_sim", None) is not None:
        return ""
    K = getattr(result, "K_hat", None)
    if K is None:
        status = str(getattr(result, "status", "")).replace("_", " ")
        return f"no model: no K̂ ({status})" if status else "no model: no K̂"
    try:
        plant = compute.insect().resolve_plant(str(settings.plant), float(result.u0))
        lam = np.linalg.eigvals(np.asarray(plant.A) - np.asarray(plant.B) @ np.asarray(K))
    except Exception as exc:  # noqa: BLE001 - a note, never a failure
        return f"no model simulation ({type(exc).__name__}: {exc})"
    top = float(np.max(lam.real))
    if top >= 0:
        return (
            f"no model simulation: A − BK̂ is unstable (largest Re λ = {top:+.3g} 1/s), so a "
            "simulation would diverge and no fit % is given"
        )
    return "no model simulation"


def status_rows(s: dict, version: int, t_an: float, t_log: float, settings, data, result):
    """The Status panel's rows for one analysis summary ``s`` (preview or final)."""
    status = s.get("status")
    preview = status == "preview"
    seg = s.get("segment")
    crop = None if settings is None else compute.settings_crop(settings)
    reason = s.get("reason") or ""
    mark = "⏳" if preview else ("✅" if status == "ok" else "⚠")
    stage = str(status or "").replace("_", " ")
    if preview:
        head = f"{mark} fast stages done (segment, filter, K̂, model); inverse LQR running"
    else:
        head = _join(f"{mark} {stage}", reason)
    fwb = None if data is None else data.f_wingbeat
    no_seg = f"none ({stage})"
    note = s.get("model_note") or model_note(result, settings)
    fit = s.get("fit_pct")
    inv = s.get("inverse_status")
    objective = "" if settings is None else f" (objective {settings.objective})"
    route = s.get("route") or (None if settings is None else settings.route)
    if preview:
        inverse = f"⏳ running{objective}"
    elif inv is None and s.get("K_hat") is None:
        inverse = f"not run: no K̂ ({stage})"
    elif inv is None and route == "ml_lqr":
        inverse = "not used: the ml_lqr route estimates Q̂ and R̂ directly"
        if s.get("warm_started"):
            inverse += (
                " (fit warm-started from the previous crop: provisional; re-fitted cold when "
                "the crop rests)"
            )
    elif inv is None:
        inverse = f"not run ({stage})"
    else:
        inverse = _join(f"{inv}{objective}", s.get("inverse_reason"))
        if s.get("warm_started"):
            inverse += (
                " (warm-started from the previous crop: provisional; re-solved cold when the "
                "crop rests)"
            )
    rel = s.get("QR_diag_rel")
    ci = s.get("ci") if isinstance(s.get("ci"), dict) else {}
    interval = _interval(ci)
    tid = "?" if data is None else data.trial.trial_id
    rows = [
        ("analysis", head),
        ("settings used", "unknown" if settings is None else settings_line(settings, s, fwb)),
        ("version", f"v{version} (rerun trial/{tid}/v{version})"),
        ("segment", no_seg if seg is None else f"{seg[0]:.3f}–{seg[1]:.3f} s"),
        ("crop", "automatic" if crop is None else f"manual {crop[0]:.3f}–{crop[1]:.3f} s"),
        ("u0", no_seg if s.get("u0") is None else f"{1e3 * s['u0']:.0f} mm/s"),
        ("fit % (u w q θ)", _fmt_vec(fit, "{:.1f}") if fit is not None else note or no_seg),
        ("K̂ route", no_seg if s.get("route") is None else str(s["route"])),
        (
            "K̂ relative residual (Eq 8, paper's route; ≈ 0 by construction when B spans "
            "the identified rows)",
            _fmt_vec(s.get("gain_relative_residual"))
            if s.get("gain_relative_residual") is not None
            else "not computed (closed-loop route gave no K̂)"
            if s.get("K_hat") is not None
            else no_seg,
        ),
        ("inverse LQR", inverse),
        (
            "inverse gain error",
            "⏳ running"
            if preview
            else _fmt_vec(s.get("inverse_gain_error"))
            if s.get("inverse_gain_error") is not None
            else "none (no inverse)",
        ),
        (
            "Q̂/R̂ rel diag",
            "⏳ running"
            if preview
            else _fmt_vec(rel["Q"] + rel["R"])
            if rel
            else f"none ({str(inv or stage).replace('_', ' ')})",
        ),
        *([("Q̂/R̂ rel diag interval", interval)] if interval else []),
        ("tracking-noise share (u w q θ | Φ β_c φ_off)", _noise_share(s.get("noise_budget"))),
        (
            "K error vs truth",
            _fmt_vec(s.get("K_error"))
            if s.get("K_error") is not None
            else "no ground truth"
            if s.get("K_hat") is not None
            else no_seg,
        ),
        ("time", f"analyse {1e3 * t_an:.0f} ms, log {1e3 * t_log:.0f} ms"),
    ]
    warn = s.get("crop_warning") or ""
    if warn:
        rows.insert(1, ("crop warning", f"⚠ {warn}"))
    return rows


def _interval(ci: dict) -> str:
    """``[lo–hi, ...]`` of the relative Q̂ and R̂ diagonal weights from a summary's ``ci``
    (``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``), or "" when it has none."""
    try:
        lo = list(ci["Q_rel_lo"]) + list(ci["R_rel_lo"])
        hi = list(ci["Q_rel_hi"]) + list(ci["R_rel_hi"])
    except (KeyError, TypeError):
        return ""
    parts = [
        "—" if a is None or b is None else f"{a:.3g}–{b:.3g}" for a, b in zip(lo, hi, strict=False)
    ]
    level = ci.get("level")
    head = f"{100 * level:.0f}% " if isinstance(level, (int, float)) and 0 < level < 1 else ""
    return f"{head}[{', '.join(parts)}]"


def microquad_rows(s: dict) -> list[tuple[str, str]]:
    """The micro-quadrotor panel's rows for a ``MicroquadCase.to_dict()`` summary."""
    method = s.get("method") or "?"
    deriv = s.get("derivative")
    ident = f"{method}" + (f", {deriv} derivatives" if deriv and method != "output_error" else "")
    err = s.get("QR_mean_error_pct")
    return [
        ("status", _join(s.get("status"), s.get("reason"))),
        (
            "settings used",
            "plant micro-quadrotor position loop (Eq 13/14) · filter none · "
            f"identification {ident} · K̂ route closed-loop (Eq 7) · objective max_diagonal",
        ),
        ("K true", _fmt_vec(s["K_true"], "{:.4f}")),
        ("K̂", _fmt_vec(s["K_hat"], "{:.4f}")),
        ("max K deviation", f"{s['K_max_deviation_pct']:.3g} %"),
        ("Q/R design", _fmt_vec(s["QR_design"], "{:.4g}")),
        ("Q̂/R̂", _fmt_vec(s["QR_hat"], "{:.4g}") if s.get("QR_hat") is not None else "none"),
        ("mean Q/R error", "none (no Q̂/R̂)" if err is None else f"{err:.3g} %"),
        ("inverse", _join(s.get("inverse_status"), s.get("inverse_reason"))),
    ]


def _noise_share(nb) -> str:
    """Share of each filtered state's / input's variance that the assumed tracking-noise
    model explains (oidviz.noise_budget), e.g. ``99% 53% 45% 71% | 5% 21% 39%``."""
    if not nb:
        return "not estimated"
    if nb.get("status") != "ok":
        return f"not estimated ({nb.get('reason', 'failed')})"

    def pct(v):
        return " ".join("—" if r is None else f"{100 * (1 - r):.0f}%" for r in v)

    return f"{pct(nb['state_reliability'])} | {pct(nb['input_reliability'])} (assumed model)"


#: Longest plant-upload file name kept (file systems allow 255 bytes; the copy adds a prefix).
MAX_UPLOAD_NAME = 120


def _short(v, n: int = 60) -> str:
    """``repr(v)`` cut to ``n`` characters, for messages about what a browser sent."""
    r = repr(v)
    return r if len(r) <= n else r[: n - 1] + "…"


def checked_number(v, name: str, lo=None, hi=None) -> float:
    """``v`` as a finite float within ``[lo, hi]`` (None: unbounded), else ``ValueError``
    naming the field and its range."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {_short(v)}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name}: {v:g} is outside [{lo:g}, {hi:g}]")
    return float(v)


def clamp_crop(value, t=None) -> tuple[float, float] | None:
    """(lo, hi) from a crop-slider message: two finite numbers, ordered, clamped to ``[t[0],
    t[-1]]`` when the trial's times are given; None when ``value`` is not two finite numbers
    or the clamped crop is empty."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    lo, hi = min(lo, hi), max(lo, hi)
    if t is not None and len(t):
        t0, t1 = float(t[0]), float(t[-1])
        lo, hi = min(max(lo, t0), t1), min(max(hi, t0), t1)
    return (lo, hi) if hi > lo else None


def safe_upload_name(name: str) -> str | None:
    """The base name of an uploaded plant file if it is safe to keep, else None: printable,
    no path separators or NUL, at most :data:`MAX_UPLOAD_NAME` characters, ``.json`` or
    ``.toml``."""
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    if not base or len(base) > MAX_UPLOAD_NAME or not base.isprintable() or "\0" in base:
        return None
    if base.startswith(".") or not base.lower().endswith((".json", ".toml")):
        return None
    return base


def _md_escape(text: str) -> str:
    """``text`` shown literally in a markdown panel (paths hold ``_`` and ``*``)."""
    return "".join("\\" + c if c in "\\`*_[]<>#|" else c for c in text)


def _validate_settings(d: dict) -> None:
    """Raises when a stored settings object would not load (the project sets its entry aside)."""
    compute.settings_from_dict(d)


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
        psum["model_note"] = model_note(preview, settings)
        log_trial_result(session, data, preview, psum, sdict, version, stage="fast")
        t_fast = time.perf_counter() - t0
        if on_preview is not None:
            on_preview(preview, psum, version, t_fast)
    t1 = time.perf_counter()
    result = compute.analyze(data, settings, warm_cache=warm_cache)
    t2 = time.perf_counter()
    summary = compute.result_summary(result)
    summary["model_note"] = model_note(result, settings)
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
        rerun_history: str = "384MiB",
    ):
        self.dataset = Path(dataset)
        self.store = compute.TrialStore(self.dataset, cache_size=cache_size)
        self.cache_size = max(1, int(cache_size))
        self.project = Project(
            project_path_for(self.dataset), self.dataset, validate_settings=_validate_settings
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
        self.worker = LatestWorker(on_error=self._on_job_error)
        self._kin_logged: set[str] = set()
        self._kin_lock = threading.Lock()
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

    def interrupt_resolves(self, requester=None) -> None:
        """Abandon the at-rest cold re-solves running for other tabs (each reschedules
        itself), so one tab's re-solve never delays another tab's drag."""
        with self._clients_lock:
            uis = [ui for ui in self.clients.values() if ui is not requester]
        for ui in uis:
            ui.sched.cancel_event.set()

    def settle_warm(self, trial_ids) -> int:
        """Re-solve cold every listed trial whose stored result is warm-started (path-
        dependent), from the settings stored with it, so exports and the population hold
        what `oidviz analyze` reproduces (curated records only: drafts are not exported).
        Returns how many were re-solved."""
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

    def allowed_plant_path(self, text: str) -> Path:
        """The plant file a tab typed, resolved, if it lies in the dataset's folder or the
        sessions folder (uploads land there); otherwise ValueError. The server reads only
        where it was told to: a path typed into the page must not reach any file the
        server's user can read."""
        path = Path(text).expanduser()
        if not path.is_absolute():
            path = self.dataset.parent / path
        path = path.resolve()
        roots = [self.dataset.resolve().parent, self.session.sessions_dir.resolve()]
        if not any(path.is_relative_to(r) for r in roots):
            raise ValueError(
                f"plant file: {text!r} is outside the folders the app reads plant files "
                f"from ({', '.join(str(r) for r in roots)}); copy it there or upload it"
            )
        return path

    def ensure_kinematics_logged(self, data) -> None:
        tid = data.trial.trial_id
        with self._kin_lock:
            if tid in self._kin_logged:
                return
            self._kin_logged.add(tid)
        log_trial_kinematics(self.session, data)

    def remember_result(self, trial_id: str, result) -> None:
        """Keep the result of a trial's curated record (None: forget it)."""
        with self._results_lock:
            if result is None:
                self.results.pop(trial_id, None)
            else:
                self.results[trial_id] = result

    def update_population(self, settle: bool = False) -> list[dict]:
        """Fig 15 over the curated trials, logged as a new ``population/v<k>``.

        Only curated records count, never a tab's unsaved draft: trials saved in this
        session use :func:`oidviz.insect.population_summary` on their saved result; curated
        trials from an earlier session (no result in memory) use the relative weights stored
        in the project file (the same ``relative_weights`` numbers). With ``settle`` (on
        save), warm-started results left in the file are first re-solved cold
        (:meth:`settle_warm`).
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

        The curated records (what "save curation" kept, curated or not) are exported;
        trials with unsaved drafts only are listed under ``unsaved`` in the JSON, not as
        results. Warm-started (path-dependent) results are re-solved cold first."""
        self.settle_warm(self.project.saved_ids())
        entries = self.project.trials()
        trials = {
            tid: {k: v for k, v in e.items() if k != "draft"}
            for tid, e in entries.items()
            if is_saved(e)
        }
        unsaved = sorted(tid for tid, e in entries.items() if e.get("draft"))
        doc = {
            "dataset": str(self.dataset),
            "exported": time.time(),
            "trials": trials,
            "unsaved": unsaved,
        }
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
        self.export_problem = None
        for path, text in ((jpath, jtext + "\n"), (cpath, buf.getvalue())):
            try:
                atomic_write_text(path, text)
            except OSError as exc:  # the downloads still carry the results
                self.export_problem = f"{path}: cannot write ({exc.strerror or exc})"
                break
        return jpath, cpath, jtext.encode(), buf.getvalue().encode()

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


class ClientUI:
    """The GUI of one browser tab: builds the ``gui_*`` widgets with their handlers, draws
    results, and forwards every edit as a job to the app's worker.

    The tab's request bookkeeping -- counters (is what the tab shows up to date?), the timer
    of the at-rest cold re-solve and its cancellation -- is :attr:`sched`, a
    :class:`~oidviz.app.worker.TabScheduler` (no viser, tested on its own); this class draws
    what it reports. Job bodies (``_job_*``) run on the worker thread.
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
            self._build_trials(gui)
        with tabs.add_tab("Micro-quadrotor"):
            self._build_microquad(gui)
        self.submit_microquad()

    def _number(self, gui, label: str, key: str, **kw):
        """A number input starting at ``GUI_DEFAULTS[key]`` that re-analyses on change."""
        h = gui.add_number(label, compute.GUI_DEFAULTS[key], **kw)
        h.on_update(lambda _: self.submit_analysis())
        return h

    def _build_trials(self, gui) -> None:
        app = self.app
        links = (
            f"[rerun viewer]({app.session.web_url})" if app.session.web_url else "rerun: file only"
        )
        self.gui_links = gui.add_markdown(
            f"{links} · session `{app.session.path.name}` · project `{app.project.path.name}`"
        )
        if app.insect_reason:
            gui.add_markdown(f"⚠ {app.insect_reason}")
        for note in app.project_notes:
            gui.add_markdown(f"⚠ {_md_escape(note)}")
        with gui.add_folder("Trial"):
            self.gui_trial = gui.add_dropdown(
                "trial",
                ["(pick a trial)", *self._trial_labels()],
                hint="✔ curated · ● unsaved draft · accepted segments (paper's criteria until "
                "analysed) · last status",
            )
            self.gui_trial.on_update(lambda _: self.submit_pick())
            self.gui_saved_state = gui.add_markdown("")
            self.gui_draft = gui.add_button("open the unsaved draft", visible=False)
            self.gui_draft.on_click(lambda _: self.submit_open_draft())
            self.gui_trial_info = gui.add_markdown("")
        with gui.add_folder("Segment criteria"):
            self.gui_pitch_tol = self._number(
                gui, "pitch tol (deg)", "pitch_tol_deg", min=0.1, max=90.0, step=0.5
            )
            self.gui_speed_tol = self._number(
                gui, "speed tol (frac)", "speed_tol_frac", min=0.005, max=1.0, step=0.005
            )
            self.gui_yaw_max = self._number(
                gui, "yaw-rate max (deg/s)", "yaw_rate_max_deg_s", min=1.0, max=20000.0, step=10.0
            )
            self.gui_min_wb = self._number(
                gui, "min wingbeats", "min_wingbeats", min=0.0, max=500.0, step=1.0
            )
            self.gui_segment = gui.add_markdown("automatic segment: pick a trial")
            with gui.add_folder("candidates", expand_by_default=False):
                self.gui_candidates = gui.add_markdown("pick a trial")
        with gui.add_folder("Crop"):
            self.gui_use_crop = gui.add_checkbox("manual crop", False)
            self.gui_use_crop.on_update(lambda _: self._on_use_crop())
            self.gui_crop = gui.add_multi_slider(
                "crop (s)",
                min=0.0,
                max=1.0,
                step=0.001,
                initial_value=(0.0, 1.0),
                marks=((0.0, "0"), (1.0, "1")),
                hint="[ and ] below the slider mark the accepted segments of these criteria",
            )
            self.gui_crop.on_update(lambda _: self._on_crop())
            self.gui_crop_legend = gui.add_markdown("")
            self.gui_crop_warning = gui.add_markdown("")
        with gui.add_folder("Filter"):
            self.gui_filter = gui.add_dropdown(
                "filter",
                list(compute.FILTER_KINDS),
                initial_value=compute.GUI_DEFAULTS["filter_kind"],
            )
            self.gui_filter.on_update(lambda _: self.submit_analysis())
            self.gui_periods = self._number(
                gui, "window (wingbeats)", "filter_periods", min=0.1, max=20.0, step=0.1
            )
            self.gui_cutoff = self._number(
                gui, "cutoff (Hz; 0 = f_wb/2)", "cutoff_hz", min=0.0, max=3000.0, step=1.0
            )
            self.gui_order = self._number(gui, "order", "order", min=1, max=10, step=1)
        with gui.add_folder("Plant and inverse LQR"):
            self.gui_plant = gui.add_dropdown(
                "plant", list(PLANT_LABELS), initial_value="Eq 26 (paper)"
            )
            self.gui_plant.on_update(lambda _: self.submit_analysis())
            self.gui_plant_path = gui.add_text("plant file", "")
            self.gui_plant_path.on_update(lambda _: self._on_plant_path())
            self.gui_plant_upload = gui.add_upload_button("upload plant file (.json/.toml)")
            self.gui_plant_upload.on_upload(lambda _: self._on_upload())
            self.gui_objective = gui.add_dropdown(
                "objective", list(OBJECTIVES), initial_value=compute.GUI_DEFAULTS["objective"]
            )
            self.gui_objective.on_update(lambda _: self.submit_analysis())
            routes = list(compute.ROUTES)
            route0 = compute.GUI_DEFAULTS.get("route", routes[0])
            self.gui_route = gui.add_dropdown(
                "K̂ route", routes, initial_value=route0 if route0 in routes else routes[0]
            )
            self.gui_route.on_update(lambda _: self.submit_analysis())
        with gui.add_folder("Status"):
            self.gui_state = gui.add_markdown("")
            self.gui_status = gui.add_markdown("pick a trial")
        with gui.add_folder("Curation"):
            self.gui_curated = gui.add_checkbox("curated (use in population)", False)
            self.gui_curated.on_update(lambda _: self._draw_saved_state())
            self.gui_save = gui.add_button("save curation")
            self.gui_save.on_click(lambda _: self.submit_save())
            self.gui_export = gui.add_button("export results (CSV + JSON)")
            self.gui_export.on_click(lambda _: self.submit_export())
            self.gui_curation_msg = gui.add_markdown("")
        with gui.add_folder("3D scene"):
            self.gui_time = gui.add_slider(
                "time (s)", min=0.0, max=1.0, step=1 / 7500, initial_value=0.0
            )
            self.gui_time.on_update(lambda _: self.draw_scene())
            self.gui_play = gui.add_checkbox("play (slow motion)", False)
            self.gui_play.on_update(lambda _: self._on_play())

    def _build_microquad(self, gui) -> None:
        from oidviz.microquad import Q_DESIGN, R_DESIGN

        gui.add_markdown("Design Q = diag(q1..q5), R, measurement noise → recovered Q̂/R̂ (Fig 14).")
        self.gui_mq_q = [
            gui.add_number(f"Q[{i},{i}]", float(Q_DESIGN[i, i]), min=0.0, max=1e4, step=0.1)
            for i in range(5)
        ]
        self.gui_mq_r = gui.add_number("R", float(R_DESIGN[0, 0]), min=1e-3, max=1e4, step=0.1)
        self.gui_mq_noise = gui.add_number("noise (frac of std)", 0.0, min=0.0, max=0.5, step=0.005)
        self.gui_mq_seed = gui.add_number("seed", 0, min=0, max=10_000, step=1)
        for h in (*self.gui_mq_q, self.gui_mq_r, self.gui_mq_noise, self.gui_mq_seed):
            h.on_update(lambda _: self.submit_microquad())
        self.gui_mq_status = gui.add_markdown("…")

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
        return self._label_to_id.get(self.gui_trial.value)

    # -- drawing ---------------------------------------------------------------------------------

    def show_error(self, msg: str) -> None:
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
        self.gui_segment.content, self.gui_candidates.content = self._segmentation_text()
        self._draw_crop_marks(None if self.result is None else self.result.segmentation)
        warn = s.get("crop_warning") or ""
        self.gui_crop_warning.content = f"⚠ **{warn}**" if warn else ""
        self.gui_status.content = _md_table(
            status_rows(s, version, t_an, t_log, settings, self.data, self.result)
        )

    def _segmentation_text(self) -> tuple[str, str]:
        """The automatically found segment (longest accepted) and every candidate's fate."""
        segm = None if self.result is None else self.result.segmentation
        if segm is None:
            reason = "" if self.result is None else f" ({self.result.reason})"
            return f"automatic segment: not computed{reason}", "not computed"
        best = segm.longest
        head = (
            "automatic segment: **none**"
            if best is None
            else f"automatic segment: **{best.t_start:.3f}–{best.t_stop:.3f} s** "
            f"({best.n_wingbeats:.0f} wingbeats)"
        )
        n_acc = len(segm.accepted)
        head += f"; {n_acc} of {len(segm.candidates)} candidate(s) accepted"
        lines = [f"u0 {1e3 * segm.u0:.0f} mm/s; {_join(segm.status, segm.reason)}"]
        for c in segm.candidates:
            mark = "✔" if c.accepted else "✘"
            lines.append(f"{mark} {c.t_start:.3f}–{c.t_stop:.3f} s: {c.reason}")
        return head, "  \n".join(lines)

    # -- requests (viser threads: count, draw, forward to the worker) ----------------------------

    def _submit(self, kind: str, fn, label: str, **meta) -> None:
        self.app.worker.submit(f"c{self.cid}/{kind}", fn, label=label, ui=self, **meta)

    def submit_pick(self) -> None:
        tid = self.selected_trial_id()
        if tid is None or (self.data is not None and self.data.trial.trial_id == tid):
            return
        self.sched.request()
        self.gui_status.content = f"⏳ loading {tid} …"
        self._submit("trial", lambda: self._job_pick(tid), f"load {tid}", trial_id=tid)

    def submit_analysis(self) -> None:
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
        if self.data is None:
            self.gui_curation_msg.content = "pick a trial first"
            return
        tid = self.data.trial.trial_id
        curated = bool(self.gui_curated.value)
        self._submit("save", lambda: self._job_save(tid, curated), f"save {tid}", trial_id=tid)

    def submit_open_draft(self) -> None:
        if self.data is None:
            return
        tid = self.data.trial.trial_id
        self._submit("draft", lambda: self._job_open_draft(tid), f"open draft {tid}", trial_id=tid)

    def submit_export(self) -> None:
        self._submit("export", self._job_export, "export")

    def submit_microquad(self) -> None:
        self.gui_mq_status.content = "⏳ running …"
        self._submit("microquad", self._job_microquad, "micro-quadrotor")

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
            self.show_error(f"crop: expected two finite times (lo, hi), got {_short(raw)}")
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
        self.gui_trial_info.content = _md_table(
            [
                ("frames", f"{tr.n_frames} at {tr.frame_rate:.0f} Hz ({t_last - t_first:.3f} s)"),
                ("wingbeat", f"{data.f_wingbeat:.1f} Hz"),
                ("mean tracked speed", _mm_s(info.get("mean_speed_m_s"))),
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

        try:
            with cancellable(cancel if cancel is not None else threading.Event()):
                version, result, summary, times = run_analysis(
                    self.app.session, data, settings, on_preview=on_preview,
                    warm_cache=self.warm_cache,
                )  # fmt: skip
        except Cancelled:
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
        residual evaluation (:func:`oidviz.inverse.cancellable`), so it never delays a drag,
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
        summary = None if res is None else (self.summary or compute.result_summary(res))
        try:
            self.app.project.save_curated(
                tid, curated=curated, segment=seg, settings=sdict, last=summary
            )
        except ProjectError as exc:  # e.g. the project folder cannot be written
            self.gui_curation_msg.content = f"not saved: {_md_escape(str(exc))}"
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
            f"downloads only: {_md_escape(problem)}"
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

    def _job_microquad(self) -> None:
        # the page enforces the fields' ranges, a crafted message need not (noise 1e6 made
        # the simulation run for 15 s and every tab wait): check them here too
        try:
            q = [checked_number(h.value, f"Q[{i},{i}]", h.min, h.max)
                 for i, h in enumerate(self.gui_mq_q)]  # fmt: skip
            r = checked_number(self.gui_mq_r.value, "R", self.gui_mq_r.min, self.gui_mq_r.max)
            noise = checked_number(
                self.gui_mq_noise.value, "noise", self.gui_mq_noise.min, self.gui_mq_noise.max
            )
            seed = checked_number(
                self.gui_mq_seed.value, "seed", self.gui_mq_seed.min, self.gui_mq_seed.max
            )
        except ValueError as exc:
            self.gui_mq_status.content = f"❌ not run: {_md_escape(str(exc))}"
            return
        s = self.app.microquad(q, r, noise, int(seed))
        self.gui_mq_status.content = _md_table(microquad_rows(s))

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
        name = safe_upload_name(str(getattr(up, "name", "")))
        if name is None:
            self.show_error(
                f"plant upload {_short(getattr(up, 'name', ''))}: expected a file name of at "
                f"most {MAX_UPLOAD_NAME} printable characters ending in .json or .toml"
            )
            return
        content = getattr(up, "content", b"")
        if not isinstance(content, bytes) or len(content) > MAX_PLANT_BYTES:
            size = len(content) if isinstance(content, bytes) else "?"
            self.show_error(
                f"plant upload {name!r}: {size} bytes exceeds the plant-file limit of "
                f"{MAX_PLANT_BYTES} bytes (not kept)"
            )
            return
        dest = self.app.session.sessions_dir / "uploads" / f"c{self.cid}-{name}"
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dest, content)
        except OSError as exc:
            self.show_error(f"plant upload {name!r}: cannot keep it in {dest.parent} ({exc})")
            return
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
                lo, hi = (self._crop_value() if self.gui_use_crop.value else None) or (
                    self.gui_time.min,
                    self.gui_time.max,
                )
                t = float(self.gui_time.value) + 0.0002
                self.gui_time.value = lo if t > hi or t < lo else t
                time.sleep(0.02)

        threading.Thread(target=run, daemon=True, name=f"play-c{self.cid}").start()
