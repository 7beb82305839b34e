"""The rerun pages of the two figures that are not a trial's: Fig 14 and Fig 15.

``microquad/QR/{design,hat/<state>}`` and ``microquad/report`` (Fig 14: the micro-quadrotor's
design Q/R against the recovered Q̂/R̂), ``microquad/v<k>/QR_design`` (run ``k``'s record);
``population/<weight>``, ``population/<weight>/{ci_lo,ci_hi}`` and ``population/report``
(Fig 15: each trial's relative weights at its u0). All static: each call replaces what the
previous one showed (:mod:`oidviz.app.rr_log` explains why). The blueprint's views are
:func:`oidviz.app.blueprint.microquad_container` and
:func:`oidviz.app.blueprint.population_container`.

References
----------
Faruque et al. 2018, Eq 19 (design weights), Fig 14, Fig 15.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import rerun as rr

from oidviz.app.blueprint import POPULATION_WEIGHTS, STATE_NAMES
from oidviz.app.rr_log import CI_HI_COLOR, CI_LO_COLOR, STATE_COLORS
from oidviz.app.rr_session import RerunSession
from oidviz.app.rr_text import microquad_report, population_report

__all__ = ["log_microquad", "log_population"]


def _microquad_labels() -> tuple[str, ...]:
    from oidviz.plants import microquad_position

    return tuple(microquad_position().state_names)


def log_microquad(session: RerunSession, summary: dict, version: int) -> None:
    """Fig 14: design Q/R (grey) vs recovered Q̂/R̂ per state (static), and a text report.

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    summary : dict
        ``MicroquadCase.to_dict()`` of the run (``oidviz.app.compute.run_microquad_case``):
        ``QR_design`` and ``QR_hat`` (diag Q / R, design and recovered; ``QR_hat`` None
        when the inverse LQR failed, then its bars are hidden) and the report's fields.
    version : int
        Run number in the session (``session.next_version("microquad")``); the run's
        design and recovered weights are recorded under ``microquad/v<k>/QR_design``.

    References
    ----------
    Faruque et al. 2018, Eq 19 (design weights), Fig 14.
    """
    rec = session.rec
    design = np.asarray(summary["QR_design"], float)
    n = len(design)
    labels = _microquad_labels()
    if len(labels) != n:
        labels = tuple(f"x{i}" for i in range(n))
    x = np.arange(n, dtype=float)
    with session._lock:
        rec.log(
            "microquad/QR/design",
            rr.BarChart(design, color=[150, 150, 150], abscissa=x - 0.2, widths=[0.38] * n),
            static=True,
        )
        hat = summary.get("QR_hat")
        for i, name in enumerate(labels):
            path = f"microquad/QR/hat/{name}"
            if hat is None:
                session.hide(path)
            else:
                color = STATE_COLORS[i % len(STATE_COLORS)]
                session.show(
                    path,
                    rr.BarChart([float(hat[i])], color=color, abscissa=[i + 0.2], widths=[0.38]),
                )
        text = microquad_report(summary, version, labels)
        rec.log(
            "microquad/report", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True
        )
        # what run k was, as the trial records: the session file keeps every run
        rec.log(
            f"microquad/v{version}/QR_design",
            rr.AnyValues(QR_design_json=json.dumps(design.tolist()), QR_hat_json=json.dumps(hat)),
            static=True,
        )


def log_population(
    session: RerunSession,
    rows: list[dict],
    version: int,
    without: Sequence[tuple[str, str]] = (),
    source: str | None = None,
    pooled: dict | None = None,
) -> None:
    """Fig 15: relative Q̂ and R̂ diagonal weights of each curated trial, bars at its u0.

    Static: the charts show only this call's rows, each weight's bar at the trial's u0 in
    mm/s.

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    rows : list of dict
        ``{"trial_id", "u0" (m/s), "Q" (4,), "R" (3,)}`` (diagonal weights relative to
        their sum), optionally ``"ci"`` with ``Q_rel_lo/hi`` and ``R_rel_lo/hi`` (drawn as
        thin bars either side); rows without ``Q`` or ``u0`` are left out.
    version : int
        Population figure number in the session (``session.next_version("population")``).
    without : list of (str, str), optional
        ``(trial_id, why)`` of curated trials that have no weights (listed in the report
        so the count is not misread).
    source : str or None, optional
        Where the rows come from when they are not the curated trials (a results table
        and its settings point; named in the report).
    pooled : dict or None, optional
        :func:`oidviz.population.pooled_estimate` of these trials: its relative weights
        drawn as a black bar ``/population/<weight>/pooled`` at the segments' mean u0 with
        its 90 % interval, and the report gains the pooled controller and the hierarchical
        rows. None hides the pooled bars.

    References
    ----------
    Faruque et al. 2018, Fig 15.
    """
    rec = session.rec
    rows = [r for r in rows if r.get("Q") is not None and r.get("u0") is not None]
    without = list(without)
    rows.sort(key=lambda r: r["u0"])
    u0 = np.array([1e3 * r["u0"] for r in rows])
    names = list(POPULATION_WEIGHTS)
    width = 8.0
    with session._lock:
        vals = np.array([list(r["Q"]) + list(r["R"]) for r in rows], float).reshape(-1, len(names))
        for j, name in enumerate(names):
            p = f"population/{name}"
            if rows:
                session.show(p, rr.BarChart(vals[:, j], abscissa=u0, widths=[width] * len(rows)))
            else:
                session.hide(p)
            lo, hi = [], []
            for r in rows:
                ci = r.get("ci") if isinstance(r.get("ci"), dict) else {}
                key, k = ("Q", j) if j < len(STATE_NAMES) else ("R", j - len(STATE_NAMES))
                a, b = ci.get(f"{key}_rel_lo"), ci.get(f"{key}_rel_hi")
                lo.append(np.nan if a is None else a[k])
                hi.append(np.nan if b is None else b[k])
            has = np.isfinite(lo) & np.isfinite(hi)
            for end, v, dx, color in (
                ("ci_lo", lo, -0.4, CI_LO_COLOR),
                ("ci_hi", hi, 0.4, CI_HI_COLOR),
            ):
                if has.any():
                    v = np.asarray(v, float)[has]
                    bar = rr.BarChart(
                        v,
                        abscissa=u0[has] + dx * width,
                        widths=[0.15 * width] * v.size,
                        color=color,
                    )
                    session.show(f"{p}/{end}", bar)
                else:
                    session.hide(f"{p}/{end}")
        _log_pooled(session, pooled, names, width)
        text = population_report(rows, version, without, source, pooled)
        rec.log(
            "population/report",
            rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
            static=True,
        )


#: Colour of the pooled controller's bars in Fig 15 (black: not one trial).
POOLED_COLOR = [20, 20, 20]


def _log_pooled(session: RerunSession, pooled: dict | None, names: list, width: float) -> None:
    """The pooled controller's bars (or their removal) in each Fig 15 chart."""
    have = bool(pooled) and pooled.get("Q_rel") is not None and pooled.get("u0") is not None
    ci = (pooled or {}).get("ci") or {}
    for j, name in enumerate(names):
        p = f"population/{name}/pooled"
        if not have:
            for leaf in (p, f"{p}/ci_lo", f"{p}/ci_hi"):
                session.hide(leaf)
            continue
        key, k = ("Q", j) if j < len(STATE_NAMES) else ("R", j - len(STATE_NAMES))
        x = 1e3 * float(pooled["u0"])
        v = float(pooled[f"{key}_rel"][k])
        session.show(p, rr.BarChart([v], abscissa=[x], widths=[0.5 * width], color=POOLED_COLOR))
        for end, dx, color in (("ci_lo", -0.35, CI_LO_COLOR), ("ci_hi", 0.35, CI_HI_COLOR)):
            vals = ci.get(f"{key}_rel_{end[3:]}")
            if vals is None:
                session.hide(f"{p}/{end}")
                continue
            bar = rr.BarChart(
                [float(vals[k])], abscissa=[x + dx * width], widths=[0.15 * width], color=color
            )
            session.show(f"{p}/{end}", bar)
