"""What the app's panels say: trial labels, status rows, settings lines, and the checks
applied to what a user types (numbers, crops, upload names).

Plain functions of results and settings (no viser), so they are tested without a browser.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from oidviz.app import compute
from oidviz.app.project import is_saved
from oidviz.atomic import atomic_write_bytes
from oidviz.plants import MAX_PLANT_BYTES

if TYPE_CHECKING:
    from collections.abc import Sequence

    from oidviz.app.compute.trials import TrialData
    from oidviz.insect import AnalysisSettings, TrialResult

#: the plant menu: label shown → ``AnalysisSettings.plant``
PLANT_LABELS = {
    "Eq 26 (paper)": "eq26",
    "quasi-steady (Eq 23–25)": "quasi_steady",
    "plant file…": "file",
}


def join_text(head: object, tail: object) -> str:
    """``head — tail``, or ``head`` alone when there is no tail (no dangling dash).

    Parameters
    ----------
    head : object
        The first part, usually a status; None or blank counts as missing.
    tail : object
        The second part, usually a reason; None or blank counts as missing.

    Returns
    -------
    str
        Both parts (as stripped ``str``) joined by an em dash, else the one that is there,
        else "".
    """
    head, tail = str(head or "").strip(), str(tail or "").strip()
    return f"{head} — {tail}" if head and tail else head or tail


def speed_text(v: float | None) -> str:
    """A speed for the trial panel, in whole mm/s (``368 mm/s``).

    Parameters
    ----------
    v : float or None
        The speed, m/s; None or not finite when unknown.

    Returns
    -------
    str
        ``"<mm/s> mm/s"``, or ``"unknown"``.
    """
    return "unknown" if v is None or not math.isfinite(v) else f"{1e3 * v:.0f} mm/s"


def trial_label(info: dict, entry: dict, scan: dict | None = None) -> str:
    """The picker's line for one trial, short enough to show whole when selected.

    E.g. ``✔ ● dhydei-s2018-003 · 2 seg · approximate`` (41 characters; the speeds are in
    the trial panel once picked):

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

    Returns
    -------
    str
        The marks, then ``<trial id> · <n> seg · <status>``.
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
    """A curated record or a draft in a few words: crop, curated flag, when.

    Parameters
    ----------
    rec : dict
        A project entry's curated record or draft: ``settings`` (its ``crop``, s),
        ``segment`` (the automatic segment, s), ``curated`` (bool), ``saved`` or
        ``modified`` (Unix time, s) and ``migrated`` (read from a version 1 project file);
        any of them may be missing.

    Returns
    -------
    str
        E.g. ``"crop 0.059–0.210 s, curated, <YYYY-MM-DD HH:MM>"`` (the time saved or
        modified, local).
    """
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
    """Marks of the crop slider: the accepted segments' ends and the trial's ends.

    Each accepted segment's start ``[0.059`` and stop ``0.21]`` and the trial's ends are
    labelled in seconds rounded to 1 ms.

    A label closer than ``min_gap`` (a fraction of the trial) to a label already placed is
    dropped (the mark stays), accepted segments first, so labels never overlap.

    Parameters
    ----------
    t_first, t_last : float
        The trial's first and last time, s (the slider's range).
    spans : list of tuple of float
        The accepted segments' ``(start, stop)``, s; clamped to the trial.
    min_gap : float, optional
        Smallest distance between two labels, as a fraction of ``t_last - t_first``.

    Returns
    -------
    tuple of tuple
        ``(time, label)`` marks sorted by time (s, rounded to 1 µs); ``label`` is None for
        a mark whose label was dropped.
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


def gui_numbers(**values: object) -> dict:
    """Check the GUI's number fields, in the words of the GUI.

    Parameters
    ----------
    **values : object
        Field name (a key of :data:`GUI_NUMBERS`: ``pitch_tol_deg``, ``speed_tol_frac``,
        ``yaw_rate_max_deg_s``, ``min_wingbeats``, ``filter_periods``, ``cutoff_hz``,
        ``order``) → the value the browser sent.

    Returns
    -------
    dict
        The same keys, the values as floats (``order`` as int).

    Raises
    ------
    ValueError
        A value that is not a finite number or breaks its field's rule, naming the field
        as the GUI labels it ("speed tolerance (fraction) must be > 0, got 0").
    KeyError
        A name that is not a GUI number field.
    """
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


def settings_line(
    settings: AnalysisSettings, summary: dict | None = None, f_wingbeat: float | None = None
) -> str:
    """The plant, filter, K̂ route and inverse-LQR objective an analysis used, in words.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings the analysis ran with.
    summary : dict, optional
        Its :func:`oidviz.app.compute.result_summary`; when its ``route`` differs from the
        one asked for (that one gave no K̂), both are named.
    f_wingbeat : float, optional
        The trial's wingbeat frequency, Hz, to give the default Butterworth cut-off
        (f_wb/2) in Hz.

    Returns
    -------
    str
        ``plant … · filter … · K̂ route … · objective …``.
    """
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


def model_note(result: TrialResult | None, settings: AnalysisSettings | None) -> str:
    """Why an analysis has no model simulation, or "" when it has one.

    Without one, "measured vs model" shows only the measurement. Never raises: a plant that
    cannot be resolved is named in the note.

    Parameters
    ----------
    result : TrialResult or None
        The analysis (a preview or the final one); None gives "".
    settings : AnalysisSettings or None
        Its settings, for the plant whose A − BK̂ is checked for stability.

    Returns
    -------
    str
        "" with a simulation; else no K̂ (with the status), A − BK̂ unstable (with its
        largest Re λ, 1/s), the plant error, or plain ``"no model simulation"``.
    """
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


def status_rows(
    s: dict,
    version: int,
    t_an: float,
    t_log: float,
    settings: AnalysisSettings | None,
    data: TrialData | None,
    result: TrialResult | None,
) -> list[tuple[str, str]]:
    """The Status panel's rows for one analysis summary ``s`` (preview or final).

    Parameters
    ----------
    s : dict
        The analysis summary (:func:`oidviz.app.compute.result_summary`, with
        ``model_note``); status ``"preview"`` for the fast stages' preview.
    version : int
        The rerun version it is logged to (``trial/<id>/v<version>``).
    t_an, t_log : float
        Time spent analysing and logging it, s.
    settings : AnalysisSettings or None
        The settings it ran with; None when unknown.
    data : TrialData or None
        The trial (its id and wingbeat frequency); None when unknown.
    result : TrialResult or None
        The analysis itself, for :func:`model_note` when ``s`` has no note.

    Returns
    -------
    list of tuple of str
        ``(label, text)`` rows: analysis status, settings, version, segment, crop, u0, fit,
        K̂ route and residual, inverse LQR, gain error, relative Q̂/R̂ diagonal and its
        interval, tracking-noise share, K error against the truth, times; a crop warning
        second when there is one.
    """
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
        head = join_text(f"{mark} {stage}", reason)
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
        inverse = join_text(f"{inv}{objective}", s.get("inverse_reason"))
        if s.get("warm_started"):
            inverse += (
                " (warm-started from the previous crop: provisional; re-solved cold when the "
                "crop rests)"
            )
    w = compute.summary_weights(s)
    rel = None if w is None else list(w["Q"]) + list(w["R"])
    interval = _interval(s)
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
            else _fmt_vec(rel)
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


def _interval(s: dict) -> str:
    """``[lo–hi, ...]`` of the relative Q̂ and R̂ diagonal weights from a summary's
    ``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``, or "" when it has none."""
    try:
        lo = list(s["Q_rel_lo"]) + list(s["R_rel_lo"])
        hi = list(s["Q_rel_hi"]) + list(s["R_rel_hi"])
    except (KeyError, TypeError):
        return ""
    parts = [
        "—" if a is None or b is None else f"{a:.3g}–{b:.3g}" for a, b in zip(lo, hi, strict=False)
    ]
    level = s.get("interval_level")
    head = f"{100 * level:.0f}% " if isinstance(level, (int, float)) and 0 < level < 1 else ""
    return f"{head}[{', '.join(parts)}]"


def microquad_rows(s: dict) -> list[tuple[str, str]]:
    """The micro-quadrotor panel's rows for a ``MicroquadCase.to_dict()`` summary.

    Parameters
    ----------
    s : dict
        :meth:`oidviz.microquad.MicroquadCase.to_dict` (``K_true``, ``K_hat``,
        ``K_max_deviation_pct``, ``QR_design`` required; ``QR_hat``,
        ``QR_mean_error_pct``, the statuses and reasons may be None).

    Returns
    -------
    list of tuple of str
        ``(label, text)`` rows: status, settings, K and K̂, largest K deviation (%), design
        and identified Q/R, mean Q/R error (%), inverse status.
    """
    method = s.get("method") or "?"
    deriv = s.get("derivative")
    ident = f"{method}" + (f", {deriv} derivatives" if deriv and method != "output_error" else "")
    err = s.get("QR_mean_error_pct")
    return [
        ("status", join_text(s.get("status"), s.get("reason"))),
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
        ("inverse", join_text(s.get("inverse_status"), s.get("inverse_reason"))),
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


def short_text(v: object, n: int = 60) -> str:
    """``repr(v)`` cut to ``n`` characters, for messages about what a browser sent.

    Parameters
    ----------
    v : object
        Anything the browser sent.
    n : int, optional
        Longest result, characters (a cut one ends in ``…``).

    Returns
    -------
    str
        ``repr(v)``, or its first ``n - 1`` characters and ``…``.
    """
    r = repr(v)
    return r if len(r) <= n else r[: n - 1] + "…"


def checked_number(v: object, name: str, lo: float | None = None, hi: float | None = None) -> float:
    """``v`` as a finite float within ``[lo, hi]``, else ``ValueError`` naming the field.

    Parameters
    ----------
    v : object
        The value a browser sent for a number field (an int or float; a bool is refused).
    name : str
        The field's name in the message (``"noise"``, ``"Q[0,0]"``).
    lo, hi : float, optional
        The field's bounds, inclusive; None: unbounded on that side.

    Returns
    -------
    float
        ``v`` as a float.

    Raises
    ------
    ValueError
        ``v`` is not a finite number, or is outside ``[lo, hi]`` (the message gives the
        range).
    """
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {short_text(v)}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ValueError(f"{name}: {v:g} is outside [{lo_s}, {hi_s}]")
    return float(v)


def clamp_crop(
    value: object, t: Sequence[float] | np.ndarray | None = None
) -> tuple[float, float] | None:
    """(lo, hi) from a crop-slider message: two finite numbers, ordered, clamped to the trial.

    Parameters
    ----------
    value : object
        What the slider sent: expected two numbers (s), in either order.
    t : sequence of float, optional
        The trial's times, s (increasing); the crop is clamped to ``[t[0], t[-1]]``. None
        or empty: not clamped.

    Returns
    -------
    tuple of float or None
        ``(lo, hi)`` with ``lo < hi``, s; None when ``value`` is not two finite numbers or
        the clamped crop is empty.
    """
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
    """The base name of an uploaded plant file if it is safe to keep, else None.

    Parameters
    ----------
    name : str
        The file name the browser sent; a directory part (``/`` or ``\\``) is dropped.

    Returns
    -------
    str or None
        The base name when it is printable, without NUL, at most :data:`MAX_UPLOAD_NAME`
        characters, not hidden (no leading ``.``) and ends in ``.json`` or ``.toml`` (any
        case); else None.
    """
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    if not base or len(base) > MAX_UPLOAD_NAME or not base.isprintable() or "\0" in base:
        return None
    if base.startswith(".") or not base.lower().endswith((".json", ".toml")):
        return None
    return base


def keep_plant_upload(name: object, content: object, folder: Path, prefix: str) -> Path:
    """Check a plant file uploaded from the page and keep it where the server may read it.

    Parameters
    ----------
    name : object
        The file name the browser sent (anything: it is checked with
        :func:`safe_upload_name`).
    content : object
        The bytes it sent; at most :data:`oidviz.plants.MAX_PLANT_BYTES`.
    folder : Path
        Where uploads are kept (the sessions folder's ``uploads``; created).
    prefix : str
        Put before the name so that two tabs' uploads never overwrite each other
        (``"c<client id>-"``).

    Returns
    -------
    Path
        The kept file, ``folder / (prefix + name)``, written atomically and validated as a
        4-state, 3-input plant (:func:`oidviz.app.compute.validate_plant_file`).

    Raises
    ------
    ValueError
        With the message the tab shows: an unsafe name, too many bytes, a folder that
        cannot be written, or a malformed plant (the file then stays in ``folder``).
    """
    safe = safe_upload_name(str(name))
    if safe is None:
        raise ValueError(
            f"plant upload {short_text(name)}: expected a file name of at "
            f"most {MAX_UPLOAD_NAME} printable characters ending in .json or .toml"
        )
    if not isinstance(content, bytes) or len(content) > MAX_PLANT_BYTES:
        size = len(content) if isinstance(content, bytes) else "?"
        raise ValueError(
            f"plant upload {safe!r}: {size} bytes exceeds the plant-file limit of "
            f"{MAX_PLANT_BYTES} bytes (not kept)"
        )
    dest = folder / f"{prefix}{safe}"
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(dest, content)
    except OSError as exc:
        raise ValueError(
            f"plant upload {safe!r}: cannot keep it in {dest.parent} ({exc})"
        ) from None
    try:
        compute.validate_plant_file(dest)
    except Exception as exc:  # noqa: BLE001 - show any malformed-file error
        raise ValueError(f"plant upload {safe!r} rejected: {exc}") from None
    return dest


def md_escape(text: str) -> str:
    """``text`` shown literally in a markdown panel (paths hold ``_`` and ``*``).

    Parameters
    ----------
    text : str
        Plain text, e.g. a path or an error message.

    Returns
    -------
    str
        ``text`` with a backslash before each markdown character of ``\\`*_[]<>#|``.
    """
    return "".join("\\" + c if c in "\\`*_[]<>#|" else c for c in text)


def validate_settings(d: dict) -> None:
    """Check that a stored settings object would load (else the project sets its entry aside).

    Parameters
    ----------
    d : dict
        A settings object as stored in a project file (``AnalysisSettings.to_dict()``).

    Raises
    ------
    ValueError
        A key that is not a settings field, or an invalid value.
    InsectUnavailable
        Without the per-trial insect analysis (:class:`oidviz.app.compute.InsectUnavailable`).
    """
    compute.settings_from_dict(d)


def md_table(rows: list[tuple[str, str]]) -> str:
    """Label and text rows as markdown lines of a panel: ``**label**: text``.

    Parameters
    ----------
    rows : list of tuple of str
        ``(label, text)`` pairs, e.g. from :func:`status_rows`; both are used as markdown.

    Returns
    -------
    str
        One line per row, each ending in a markdown line break (two spaces).
    """
    return "\n".join(f"**{k}**: {v}  " for k, v in rows)


def _fmt_vec(v, fmt="{:.3g}") -> str:
    if v is None:
        return "—"
    return "[" + ", ".join("—" if x is None else fmt.format(x) for x in np.ravel(v).tolist()) + "]"


def segmentation_text(result: TrialResult | None) -> tuple[str, str]:
    """The automatically found segment (longest accepted) and every candidate's fate.

    Parameters
    ----------
    result : TrialResult or None
        The trial's analysis; its ``segmentation`` may be None (not computed).

    Returns
    -------
    head : str
        ``automatic segment: **T0–T1 s** (N wingbeats); k of n candidate(s) accepted``
        (markdown), or why there is none.
    candidates : str
        The segmentation's u0 and status, then one ``✔``/``✘`` line per candidate with its
        span and reason (markdown lines).
    """
    segm = None if result is None else result.segmentation
    if segm is None:
        reason = "" if result is None else f" ({result.reason})"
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
    lines = [f"u0 {1e3 * segm.u0:.0f} mm/s; {join_text(segm.status, segm.reason)}"]
    for c in segm.candidates:
        mark = "✔" if c.accepted else "✘"
        lines.append(f"{mark} {c.t_start:.3f}–{c.t_stop:.3f} s: {c.reason}")
    return head, "  \n".join(lines)
