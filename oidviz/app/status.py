"""What the app's panels say: trial labels, status rows, settings lines, and the checks
applied to what a user types (numbers, crops, upload names).

Plain functions of results and settings (no viser), so they are tested without a browser.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from oidviz.app import compute
from oidviz.app.project import is_saved
from oidviz.atomic import atomic_write_bytes
from oidviz.plants import MAX_PLANT_BYTES

#: the plant menu: label shown → ``AnalysisSettings.plant``
PLANT_LABELS = {
    "Eq 26 (paper)": "eq26",
    "quasi-steady (Eq 23–25)": "quasi_steady",
    "plant file…": "file",
}


def join_text(head, tail) -> str:
    """``head — tail``, or ``head`` alone when there is no tail (no dangling dash)."""
    head, tail = str(head or "").strip(), str(tail or "").strip()
    return f"{head} — {tail}" if head and tail else head or tail


def speed_text(v) -> str:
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


def short_text(v, n: int = 60) -> str:
    """``repr(v)`` cut to ``n`` characters, for messages about what a browser sent."""
    r = repr(v)
    return r if len(r) <= n else r[: n - 1] + "…"


def checked_number(v, name: str, lo=None, hi=None) -> float:
    """``v`` as a finite float within ``[lo, hi]`` (None: unbounded), else ``ValueError``
    naming the field and its range."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a finite number, got {short_text(v)}")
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
    """``text`` shown literally in a markdown panel (paths hold ``_`` and ``*``)."""
    return "".join("\\" + c if c in "\\`*_[]<>#|" else c for c in text)


def validate_settings(d: dict) -> None:
    """Raises when a stored settings object would not load (the project sets its entry aside)."""
    compute.settings_from_dict(d)


def md_table(rows: list[tuple[str, str]]) -> str:
    return "\n".join(f"**{k}**: {v}  " for k, v in rows)


def _fmt_vec(v, fmt="{:.3g}") -> str:
    if v is None:
        return "—"
    return "[" + ", ".join("—" if x is None else fmt.format(x) for x in np.ravel(v).tolist()) + "]"


def segmentation_text(result) -> tuple[str, str]:
    """The automatically found segment (longest accepted) and every candidate's fate."""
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
