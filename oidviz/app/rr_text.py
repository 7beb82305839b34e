"""The markdown the rerun views show: the K̂ Q̂ R̂ values tab and the reports.

Pure functions of a result summary (no rerun calls): :mod:`oidviz.app.rr_log` logs what they
return as ``rr.TextDocument`` (markdown) on the paths its module docstring lists. A field
that only says something when set (a warning, a failure's reason) is left out when it is
empty, so no report line ends in a dangling ``key:``.

References
----------
Faruque et al. 2018, Eq 7 (K̂), Eq 9-12 (Q̂, R̂), Fig 14 (micro-quadrotor), Fig 15 (population).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from oidviz.app.blueprint import INPUT_LABELS, POPULATION_WEIGHTS, STATE_LABELS, TENSOR_COLORMAP
from oidviz.app.compute.analysis import summary_weights
from oidviz.app.status import md_escape

__all__ = [
    "values_markdown",
    "trial_report",
    "microquad_report",
    "population_report",
    "pooled_report",
]


def symmetric_range(a: Any) -> tuple[float, float]:
    """``(-m, m)`` with ``m = max|a|`` over the finite entries (1 when there is none, or 0)."""
    m = float(np.nanmax(np.abs(a))) if np.size(a) and np.isfinite(a).any() else 1.0
    m = m if m > 0 else 1.0
    return (-m, m)


def fmt_value(v: Any) -> str:
    """A summary value in a report: ``—`` for None, 4 significant digits for floats."""
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(fmt_value(x) for x in v) + "]"
    return str(v)


def fmt_number(x: float | None) -> str:
    """A number in a table cell: ``—`` for None or a non-finite value, else 4 digits."""
    return "—" if x is None or not np.isfinite(x) else f"{x:.4g}"


def _md_row(cells: Iterable[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def markdown_table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A markdown table: the header row ``head``, a rule, then ``rows`` (cells as text)."""
    lines = [_md_row(head), _md_row(["---"] * len(head))]
    lines += [_md_row(r) for r in rows]
    return "\n".join(lines)


def values_markdown(trial_id: str, version: int, summary: dict, ci: dict, running: bool) -> str:
    """The K̂ Q̂ R̂ tab's numbers: labelled weights with their intervals, the matrices.

    Parameters
    ----------
    trial_id : str
        Trial the analysis is of (the heading names it).
    version : int
        Analysis number of that trial in the session (1, 2, ...; heading ``analysis v<k>``).
    summary : dict
        ``oidviz.app.compute.result_summary`` of the analysis: reads ``Q_rel`` (4) and
        ``R_rel`` (3), diagonal weights relative to their sum (Fig 15), ``K_hat``
        (3 × 4, input rad per state unit: m/s, rad/s, rad), ``Q_hat``, ``R_hat`` (normalised
        so that tr R̂ = 3), ``status`` and ``inverse_status``.
    ci : dict
        Interval dict of the analysis (``oidviz.app.compute.summary_intervals``; ``{}``
        when there is none): ``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``, ``K_lo``/``K_hi``,
        the ``level`` in (0, 1), the ``route`` and the ``n_resamples`` it came from.
        Missing keys leave the intervals out.
    running : bool
        True while the inverse LQR is still running (the fast stage has been shown): Q̂ and
        R̂ are announced rather than tabulated.

    Returns
    -------
    str
        Markdown: the relative diagonal weights with their interval ends, K̂ with its
        interval per entry, Q̂ and R̂, and the colour scale of the tensor views.
    """
    lines = [f"## {trial_id} — analysis v{version}", ""]
    level = ci.get("level")
    what = "interval" if level is None else f"{100 * float(level):.0f} % interval"
    src = ", ".join(
        str(x)
        for x in (
            f"{ci['route']} route" if ci.get("route") else None,
            f"{ci['n_resamples']} resamples" if ci.get("n_resamples") else None,
        )
        if x
    )
    rel = summary_weights(summary)
    if running:
        lines.append("*inverse LQR running: Q̂ and R̂ follow*")
    elif rel is None:
        lines.append(f"*no Q̂/R̂: {summary.get('inverse_status') or summary.get('status')}*")
    for key, labels in (("Q", STATE_LABELS), ("R", INPUT_LABELS)):
        if running or rel is None:
            break
        lo, hi = ci.get(f"{key}_rel_lo"), ci.get(f"{key}_rel_hi")
        rows = [["estimate", *(fmt_number(v) for v in rel[key])]]
        if lo is not None and hi is not None:
            rows += [
                [f"{what} low", *(fmt_number(v) for v in lo)],
                [f"{what} high", *(fmt_number(v) for v in hi)],
            ]
        lines += ["", f"**diag {key}̂ / Σ**" + (f" ({what}: {src})" if lo and src else ""), ""]
        lines.append(markdown_table(["", *labels], rows))
    K = summary.get("K_hat")
    if K is not None:
        Klo, Khi = ci.get("K_lo"), ci.get("K_hi")
        rows = []
        for i, name in enumerate(INPUT_LABELS):
            cells = [name]
            for j in range(len(STATE_LABELS)):
                c = fmt_number(K[i][j])
                if Klo is not None and Khi is not None:
                    c += f" [{fmt_number(Klo[i][j])}, {fmt_number(Khi[i][j])}]"
                cells.append(c)
            rows.append(cells)
        unit = "input rad per state unit (m/s, rad/s, rad)"
        lines += ["", f"**K̂** ({unit}" + (f"; {what}" if Klo is not None else "") + ")", ""]
        lines.append(markdown_table(["", *STATE_LABELS], rows))
    for key, labels in (("Q_hat", STATE_LABELS), ("R_hat", INPUT_LABELS)):
        M = None if running else summary.get(key)
        if M is None:
            continue
        lines += ["", f"**{key[0]}̂** (tr R̂ = 3)", ""]
        lines.append(
            markdown_table(
                ["", *labels], [[n, *(fmt_number(x) for x in M[i])] for i, n in enumerate(labels)]
            )
        )
    scale = []
    for key in ("K_hat", "Q_hat", "R_hat"):
        M = summary.get(key)
        if M is not None and not (running and key != "K_hat"):
            scale.append(f"{key[0]}̂ ±{symmetric_range(np.asarray(M, float))[1]:.3g}")
    if scale:
        lines += [
            "",
            f"Colour scale ({TENSOR_COLORMAP}): cyan = −max|entry|, dark = 0, yellow = +max|entry|,"
            f" per matrix: {', '.join(scale)}.",
        ]
    return "\n".join(lines)


def _empty(value: Any) -> bool:
    return value in (None, "", [], {})


_OPTIONAL_REPORT_KEYS = frozenset({"crop_warning", "inverse_reason", "warm_started"})


def trial_report(
    trial_id: str, version: int, summary: dict, settings_dict: dict, ci: dict | None = None
) -> str:
    """Markdown report of one analysis: status, segment, K̂, Q̂/R̂, intervals, settings.

    Parameters
    ----------
    trial_id : str
        Trial the analysis is of (the heading names it).
    version : int
        Analysis number of that trial in the session (1, 2, ...).
    summary : dict
        ``oidviz.app.compute.result_summary`` of the analysis (SI units: ``u0`` in m/s,
        ``segment`` in s, ``fit_pct`` in %); ``crop_warning``, ``inverse_reason`` and
        ``warm_started`` are left out when empty, and ``noise_budget`` (when its status is
        ``"ok"``) adds the tracking-noise share of each filtered signal's variance.
    settings_dict : dict
        The analysis settings as ``compute.settings_to_dict`` writes them (shown as JSON).
    ci : dict or None, optional
        Interval dict of the analysis (``oidviz.app.compute.summary_intervals``); its
        scalar entries (level, route, number of resamples, ...) are listed, the interval
        ends (``*_lo``/``*_hi``) are not.

    Returns
    -------
    str
        Markdown: one bullet per field, then the settings as a JSON block.
    """
    lines = [f"# {trial_id} — analysis v{version}", ""]
    for key in (
        "status",
        "reason",
        "segment",
        "crop_warning",
        "u0",
        "fit_pct",
        "route",
        "K_hat",
        "inverse_status",
        "inverse_reason",
        "inverse_gain_error",
        "Q_hat",
        "R_hat",
        "Q_rel",
        "R_rel",
        "K_error",
        "warm_started",
        "timings",
    ):
        value = summary.get(key)
        if key in _OPTIONAL_REPORT_KEYS and _empty(value):
            continue  # a field that only says something when set (no dangling "key:")
        lines.append(f"* **{key}**: {fmt_value(value)}")
    if ci:
        shown = {k: v for k, v in ci.items() if not k.endswith(("_lo", "_hi"))}
        lines.append(f"* **intervals**: {fmt_value(json.dumps(shown, sort_keys=True))}")
    nb = summary.get("noise_budget") or {}
    if nb.get("status") == "ok":
        names = nb["states"] + nb["inputs"]
        rel = nb["state_reliability"] + nb["input_reliability"]
        share = ", ".join(
            f"{n} {'—' if r is None else f'{100 * (1 - r):.0f}%'}"
            for n, r in zip(names, rel, strict=True)
        )
        lines.append(f"* **tracking-noise share of the variance** ({nb['model']}): {share}")
    lines += ["", "## settings", "```json", json.dumps(settings_dict, indent=1), "```"]
    return "\n".join(lines)


_MICROQUAD_REPORT_KEYS = (
    "noise",
    "seed",
    "K_true",
    "K_hat",
    "K_max_deviation_pct",
    "QR_design",
    "QR_hat",
    "QR_mean_error_pct",
    "inverse_status",
    "inverse_reason",
    "status",
    "reason",
)
_MICROQUAD_OPTIONAL_KEYS = frozenset({"inverse_reason", "reason"})


def microquad_report(summary: dict, version: int, labels: Sequence[str]) -> str:
    """Markdown report of one micro-quadrotor run (Fig 14): the Q/R table and the summary.

    Parameters
    ----------
    summary : dict
        ``MicroquadCase.to_dict()`` of the run (``oidviz.app.compute.run_microquad_case``):
        ``QR_design`` and ``QR_hat`` are the diagonal of Q divided by R, design and recovered
        (``QR_hat`` None when the inverse LQR failed); ``noise`` is the measurement noise as
        a fraction of each signal's standard deviation, ``K_max_deviation_pct`` and
        ``QR_mean_error_pct`` are in %. ``inverse_reason`` and ``reason`` are left out when
        empty (a run that succeeded has none).
    version : int
        Run number in the session (1, 2, ...; heading ``micro-quadrotor v<k>``).
    labels : sequence of str
        State names of the rows, one per entry of ``QR_design`` (Faruque et al. 2018, Eq 18
        order).

    Returns
    -------
    str
        Markdown: a table state / design Q/R / recovered Q̂/R̂, then one bullet per field.
    """
    design = np.asarray(summary["QR_design"], float)
    hat = summary.get("QR_hat")
    rows = [
        [name, fmt_number(design[i]), "—" if hat is None else fmt_number(hat[i])]
        for i, name in enumerate(labels)
    ]
    fields = [
        f"* **{k}**: {fmt_value(summary.get(k))}"
        for k in _MICROQUAD_REPORT_KEYS
        if not (k in _MICROQUAD_OPTIONAL_KEYS and _empty(summary.get(k)))
    ]
    return (
        f"# micro-quadrotor v{version}\n\n"
        + markdown_table(["state", "Q/R design", "Q̂/R̂"], rows)
        + "\n\n"
        + "\n".join(fields)
    )


def population_report(
    rows: Sequence[dict],
    version: int,
    without: Sequence[tuple[str, str]] = (),
    source: str | None = None,
    pooled: dict | None = None,
) -> str:
    """Markdown report of Fig 15: how many trials, which have no weights, a table of rows.

    Parameters
    ----------
    rows : sequence of dict
        Trials that have weights, in the order to list them: ``{"trial_id", "u0" (m/s),
        "Q" (4 relative diagonal weights), "R" (3)}``.
    version : int
        Population figure number in the session (1, 2, ...).
    without : sequence of (str, str), optional
        ``(trial_id, why)`` of the trials that have no weights (counted and listed).
    source : str or None, optional
        Where the rows come from when they are not the curated trials (a results table and
        its settings point); None for the curated trials.
    pooled : dict or None, optional
        :func:`oidviz.population.pooled_estimate` of the trials: a section with the pooled
        controller's relative weights and 90 % intervals, its Cramér–Rao relative SD of K,
        and each trial shrunk toward it (hierarchical), when present.

    Returns
    -------
    str
        Markdown: the count, the source, the trials without weights, and a table of
        trial, u0 (mm/s) and the seven relative weights.
    """
    names = list(POPULATION_WEIGHTS)
    what = "curated trial(s)" if source is None else "trial(s)"
    text = (
        f"# population v{version}: {len(rows) + len(without)} {what}, "
        f"{len(rows)} with Q̂/R̂"
        + ("" if source is None else f"\n\nfrom {source}")
        + "".join(f"\n\n* {tid}: no weights ({why})" for tid, why in without)
        + "\n\n| trial | u0 (mm/s) | "
        + " | ".join(names)
        + " |\n|---|---|"
        + "---|" * len(names)
        + "\n"
    )
    for r in rows:
        text += (
            f"| {r['trial_id']} | {1e3 * r['u0']:.0f} | "
            + " | ".join(f"{x:.3g}" for x in list(r["Q"]) + list(r["R"]))
            + " |\n"
        )
    if pooled:
        text += pooled_report(pooled, names)
    return text


def pooled_report(pooled: dict, names: Sequence[str]) -> str:
    """Markdown of the pooled controller (one controller for all the trials' segments).

    Parameters
    ----------
    pooled : dict
        :func:`oidviz.population.pooled_estimate`'s result.
    names : sequence of str
        The seven weight names (Q's four diagonal entries, then R's three).

    Returns
    -------
    str
        A heading with the status, segments and flight time, and, when there is an
        estimate, a table of the relative weights with their 90 % interval, the relative
        Cramér–Rao SD of K, and the hierarchical rows (trial, weights, K̂ error when the
        truth is known).
    """
    head = (
        f"\n\n## pooled controller: {pooled.get('status')} — {pooled.get('n_segments', 0)} "
        f"segment(s), {pooled.get('duration_s', 0.0):.2f} s of flight, noise levels "
        f"{pooled.get('noise_mode', '?').replace('_', ' ')}"
    )
    if pooled.get("Q_rel") is None:
        return head + f"\n\n{md_escape(str(pooled.get('reason', '')))}\n"
    ci = pooled.get("ci") or {}
    vals = list(pooled["Q_rel"]) + list(pooled["R_rel"])
    lo = list(ci.get("Q_rel_lo") or [float("nan")] * 4) + list(
        ci.get("R_rel_lo") or [float("nan")] * 3
    )
    hi = list(ci.get("Q_rel_hi") or [float("nan")] * 4) + list(
        ci.get("R_rel_hi") or [float("nan")] * 3
    )
    text = head + f" (black bars, at the segments' mean u0 {1e3 * pooled['u0']:.0f} mm/s)\n\n"
    text += "| | " + " | ".join(names) + " |\n|---|" + "---|" * len(names) + "\n"
    for label, row in (("pooled", vals), ("90 % low", lo), ("90 % high", hi)):
        text += f"| {label} | " + " | ".join(f"{x:.3g}" for x in row) + " |\n"
    text += f"\nK̂ relative SD (Cramér–Rao): {pooled.get('K_rel_sd', float('nan')):.3g}"
    if pooled.get("K_error") is not None:
        text += f"; ‖K̂ − K_true‖/‖K_true‖ {pooled['K_error']:.3g}"
    text += "\n"
    hier = pooled.get("hierarchical") or {}
    if hier.get("trials"):
        text += (
            f"\n### each trial shrunk toward the pool (τ = {hier['tau']:.3g}, "
            "between-trial SD of the log-weights)\n\n| trial | "
            + " | ".join(names)
            + " |\n|---|"
            + "---|" * len(names)
            + "\n"
        )
        for row in hier["trials"]:
            if row.get("Q_rel") is None:
                text += f"| {row['trial_id']} | {row.get('status')} |" + " |" * (len(names) - 1)
                text += "\n"
                continue
            text += (
                f"| {row['trial_id']} | "
                + " | ".join(f"{x:.3g}" for x in list(row["Q_rel"]) + list(row["R_rel"]))
                + " |\n"
            )
    return text
