"""The rerun logging of the app: a trial's ``log_*`` functions, and how the viewer keeps its place.

The recording is :mod:`oidviz.app.rr_session`'s, the layout :mod:`oidviz.app.blueprint`'s, the
markdown of the reports and the values tab :mod:`oidviz.app.rr_text`'s; the Fig 14 and Fig 15
pages are logged by :mod:`oidviz.app.rr_figures` on the paths listed here.

Session
    :class:`RerunSession` owns one :class:`rerun.RecordingStream` written to two sinks at once:
    an ``.rrd`` file in the sessions folder (``<sessions>/oidviz-<UTC time>.rrd``) and a gRPC
    server bound to loopback (``rr.GrpcServerSink(bind_ip="127.0.0.1", port=...)``). The web
    viewer is the one bundled in the rerun wheel, started as ``rerun --web-viewer --bind
    127.0.0.1`` (``rr.serve_web_viewer`` binds 0.0.0.0), so it works offline.
    :meth:`RerunSession.close` flushes and disconnects, which writes the ``.rrd`` footer.

The viewer stays where the user put it
    The active tab, the timeline and the zoom of a plot are state of the viewer's *active
    blueprint*, and a selection names views and entity paths. Sending a blueprint
    (``make_active=True``) replaces the active one, and a blueprint sent with
    ``make_active=False`` never reaches a viewer whose user has touched the layout (rerun
    makes it the default for a reset only). So the blueprint names entity paths that never
    change, and is sent once per focused trial (:meth:`RerunSession.focus`: the first trial,
    and whenever the analysed trial changes), never per recompute. Only the latest analysis
    is shown on those stable paths:

    * results that have no time axis (K̂, Q̂, R̂, their bars and intervals, the reports, Fig 14,
      Fig 15) are logged ``static=True``: a static row replaces the previous one and has no
      timeline, so these views show data whichever timeline the viewer is on;
    * series over the trial's time (criteria signals and bands, segment overlays, filtered
      signals, the model fit) cannot be static -- a time series needs its time axis -- and a
      new row never removes an old one (``rr.Clear`` does not act on range queries). Each
      analysis therefore logs them to new leaves ``.../<series>/v<k>`` under a parent that
      the blueprint queries with ``/**``, and the previous analysis' leaves are *retired*:
      an empty ``Scalars`` logged ``static=True`` on each, which shadows its temporal data
      (rerun: static data unconditionally shadows temporal data of the same component), so
      the plot draws nothing for it and its legend entry disappears. (rerun may list such a
      leaf among a view's problems as "logged statically in a time series"; the retired
      leaves stay in the entity tree and in the viewer's memory, as every analysis did when
      each went to its own versioned subtree.)

Entity paths (hierarchical, rerun style)
    ``trial/<id>/wing/{left,right}/{phi,theta,alpha,gamma,xi,beta}``, ``trial/<id>/inputs/
    {Phi,beta_c,phi_off}``, ``trial/<id>/body/{u,w,q,theta,r}``: the kinematics, logged once
    per trial (they do not depend on the settings), timeline ``time`` (s), with
    ``send_columns`` (7500 Hz series). Angles are logged in degrees, speeds in mm/s (edge
    units for reading the plots), as the series names say.

    Temporal leaves of analysis ``k`` (retired by the next): ``trial/<id>/criteria/{u,theta,
    r}/{smoothed,hi,lo}/v<k>`` (the signals the straight-flight criteria test, smoothed as
    :func:`oidviz.segments.straight_segments` smooths them, and their bands; kept as long as
    the criteria are unchanged), ``trial/<id>/segments/<state>/{accepted_<j>,analysed}/v<k>``,
    ``trial/<id>/model/<state>/v<k>`` (two series: filtered measurement, model simulation),
    ``trial/<id>/filtered/inputs/v<k>`` (three series). When analysis ``k``'s slow stage
    changes K̂ (the ML-LQR fit completing a preview of the direct K̂), its model and
    filtered leaves are logged again as ``.../fit/v<k>``, which retire the preview's (the
    segment's stay: the fit does not change it).

    Static, replaced by each analysis: ``trial/<id>/oid/{K_hat,Q_hat,R_hat}`` (tensors, a
    signed colour map over ±max|entry|), ``trial/<id>/oid/colour_scale``, ``trial/<id>/oid/
    Q_diag/{u,w,q,θ}`` and ``trial/<id>/oid/R_diag/{Φ,β_c,φ_off}`` (one bar chart per named
    weight, so the legend names each bar), ``.../{Q,R}_diag/{ci_lo,ci_hi}`` (interval ends as
    thin bars either side), ``trial/<id>/oid/values`` (the numbers as markdown tables),
    ``trial/<id>/report``; ``microquad/QR/{design,hat/<state>}`` and ``microquad/report``
    (Fig 14); ``population/<weight>`` and ``population/report`` (Fig 15).

    ``trial/<id>/video/<camera>/{frame,model}``: a trial with video, the frames a user
    scrubbed to (JPEG) and the pose drawn on them (line strips, px), temporal on ``time``,
    each frame logged once (:func:`log_video_frame`); the blueprint's "video" tab.

    ``trial/<id>/settings``: what each analysis was computed from (version, crop, status,
    K̂, the relative diagonals ``Q_rel``/``R_rel`` and the intervals as JSON, keys of
    :data:`oidviz.summary.FIELDS`), one row per analysis at ``analysis = k`` (a sequence
    timeline of its own), so the session file records every analysis on one entity; and
    ``microquad/v<k>/QR_design`` (run ``k``'s design and recovered weights, static). No view
    shows them.

All calls are made from the app's worker thread (and the main thread before the worker
starts); the session's own bookkeeping is locked anyway.

References
----------
Faruque et al. 2018, Sect 4.2 (criteria), Eq 7 (K̂), Eq 9-12 (Q̂, R̂), Fig 14, Fig 15.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr

from oidviz.app.blueprint import (
    INPUT_LABELS,
    INPUT_NAMES,
    STATE_LABELS,
    STATE_NAMES,
    TIME,
)
from oidviz.app.compute.analysis import summary_intervals, summary_weights
from oidviz.app.rr_session import RerunSession
from oidviz.app.rr_text import (
    symmetric_range,
    trial_report,
    values_markdown,
)
from oidviz.video.overlay import OVERLAY_COLORS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from oidviz.app.compute import TrialData
    from oidviz.insect import TrialResult

__all__ = [
    "weight_bars",
    "log_trial_kinematics",
    "log_trial_result",
    "log_trial_failure",
    "log_video_frame",
]

DEG = 180.0 / math.pi
#: Sequence timeline of the per-analysis settings records (the analysis version).
ANALYSIS_TIMELINE = "analysis"

STATE_COLORS = ([31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [23, 190, 207])
INPUT_COLORS = ([148, 103, 189], [140, 86, 75], [227, 119, 194])
CI_LO_COLOR = [170, 170, 170]
CI_HI_COLOR = [90, 90, 90]
_GREY = [128, 128, 128]
_SMOOTH_COLOR = [20, 20, 20]
_ACCEPTED_COLOR = [255, 140, 0]
_ANALYSED_COLOR = [30, 160, 60]
_MEASURED_COLOR = [31, 119, 180]
_MODEL_COLOR = [214, 39, 40]


# ---------------------------------------------------------------------------------------------
# Logging helpers


VERSIONED_MAX_POINTS = 1500
"""Per-analysis series (criteria signals, segment overlays, filtered signals, model fit) are
decimated to at most this many points (every k-th sample): a plot is ~1000 px wide, and each
recompute adds its series to the session file. The raw kinematics are logged once per trial at
the full rate."""

SMOOTH_MAX_POINTS = 500
"""The same for series without wingbeat-rate content (filtered signals, model fit, smoothed
criteria signals under the analysed span): ≥ 1000 samples/s on a 0.5 s crop. Each sample costs
~32 bytes in the session file (time, value, rerun's row id): on the app's ml_lqr path the file
grew 308 KiB per analysis at 1500 points, 212 at these 500 (``benchmarks/bench_app_memory.py
--case file --route ml_lqr``). Resident memory did not change with it: rerun's grows per
chunk, not per sample."""


def _style(rec, path: str, names, colors=None, width=None) -> None:
    """Static ``SeriesLines`` of a leaf (one name and colour per series), sent at once like
    its data (``send_columns``), so a new line never shows without its name."""
    fields = {"names": list(names)}
    if colors is not None:
        fields["colors"] = [list(c) for c in colors]
    if width is not None:
        fields["widths"] = [float(width)] * len(fields["names"])
    cols = rr.SeriesLines.columns(**fields).partition([len(fields["names"])])
    rec.send_columns(path, indexes=[], columns=cols)


def _columns(
    rec,
    path: str,
    t: np.ndarray,
    y: np.ndarray,
    name: str | None = None,
    color=None,
    width=None,
    max_points: int | None = None,
) -> bool:
    """One series on the ``time`` timeline with ``send_columns``; False if all NaN."""
    y = np.asarray(y, float)
    t = np.asarray(t, float)
    if max_points is not None and y.size > max_points:
        step = -(-y.size // max_points)
        y, t = y[::step], t[::step]
    ok = np.isfinite(y)
    if not ok.any():
        return False
    if name is not None or color is not None:
        _style(rec, path, [name], None if color is None else [color], width)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(TIME, duration=t[ok])],
        columns=rr.Scalars.columns(scalars=y[ok]),
    )
    return True


class _Leaves:
    """Collects the temporal leaves ``<parent>/v<k>`` one analysis logs (``<parent>/<tag>/v<k>``
    with ``tag``: a second set of leaves for the same analysis, e.g. its completed fit)."""

    def __init__(self, rec, version: int, tag: str | None = None):
        self.rec = rec
        self.suffix = f"v{version}" if tag is None else f"{tag}/v{version}"
        self.paths: list[str] = []

    def series(
        self, parent: str, t, y, name: str, color=None, width=None, max_points=VERSIONED_MAX_POINTS
    ) -> None:
        path = f"{parent}/{self.suffix}"
        if _columns(self.rec, path, t, y, name, color, width, max_points=max_points):
            self.paths.append(path)

    def multi(self, parent: str, t, Y, names, colors, max_points=VERSIONED_MAX_POINTS) -> None:
        """Several series in one leaf (one scalar column each): fewer messages per analysis."""
        Y = np.asarray(Y, float)
        t = np.asarray(t, float)
        if Y.shape[0] > max_points:
            step = -(-Y.shape[0] // max_points)
            Y, t = Y[::step], t[::step]
        ok = np.isfinite(Y).all(axis=1)
        if not ok.any():
            return
        path = f"{parent}/{self.suffix}"
        _style(self.rec, path, names, colors)
        self.rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIME, duration=t[ok])],
            columns=rr.Scalars.columns(scalars=Y[ok]),
        )
        self.paths.append(path)

    def band(self, parent: str, t0: float, t1: float, value: float, name: str) -> None:
        if math.isfinite(value) and t1 > t0:
            self.series(parent, [t0, t1], [value, value], name, color=_GREY)


def criteria_labels(crit) -> dict[str, str]:
    """Names of the criteria bands, from the thresholds in force (``SegmentCriteria``)."""
    pct, ptol, ymax = 100 * crit.speed_tol_frac, DEG * crit.pitch_tol, DEG * crit.yaw_rate_max
    return {
        "u_hi": f"u0 + {pct:.3g} %",
        "u_lo": f"u0 − {pct:.3g} %",
        "theta_hi": f"θ̄ + {ptol:.3g}°",
        "theta_lo": f"θ̄ − {ptol:.3g}°",
        "r_hi": f"+{ymax:.5g} deg/s cut-off",
        "r_lo": f"−{ymax:.5g} deg/s cut-off",
    }


def log_trial_kinematics(session: RerunSession, data: TrialData) -> None:
    """Wing kinematics, inputs and body states of a trial (once per trial), ``send_columns``.

    Angles are logged in degrees, speeds in mm/s and rates in deg/s (the series names say
    so), on the ``time`` timeline (s); then the viewer is focused on the trial.

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    data : TrialData
        The loaded trial: its wing kinematics (the six angles of each wing), the three
        model inputs Φ, β_c, φ_off and the body states u, w, q, θ, r.
    """
    rec = session.rec
    tid = data.trial.trial_id
    base = f"trial/{tid}"
    w = data.wings
    t = np.asarray(w.t, float)
    for side in ("left", "right"):
        s = getattr(w, side)
        for name in ("phi", "theta", "alpha", "gamma", "xi", "beta"):
            _columns(
                rec, f"{base}/wing/{side}/{name}", t, DEG * getattr(s, name), f"{name} {side} (deg)"
            )
    for name in INPUT_NAMES:
        _columns(rec, f"{base}/inputs/{name}", t, DEG * getattr(w, name), f"{name} (deg)")
    b = data.body
    tb = np.asarray(b.t, float)
    _columns(rec, f"{base}/body/u", tb, 1e3 * b.u, "u (mm/s)")
    _columns(rec, f"{base}/body/w", tb, 1e3 * b.w, "w (mm/s, down)")
    _columns(rec, f"{base}/body/q", tb, DEG * b.q, "q (deg/s)")
    _columns(rec, f"{base}/body/theta", tb, DEG * b.theta, "theta (deg)")
    _columns(rec, f"{base}/body/r", tb, DEG * b.r, "r (deg/s)")
    session.focus(tid)


_STATE_SCALE = {"u": 1e3, "w": 1e3, "q": DEG, "theta": DEG, "r": DEG}
_STATE_UNIT = {"u": "mm/s", "w": "mm/s", "q": "deg/s", "theta": "deg", "r": "deg/s"}


def _log_criteria(leaves: _Leaves, base: str, data, seg, sig: dict) -> None:
    """Criteria signals, their bands and the accepted segments, drawn on the signals tested."""
    t = np.asarray(data.body.t, float)
    crit = seg.criteria
    scaled = {s: _STATE_SCALE[s] * sig[s] for s in ("u", "theta", "r")}
    for s in ("u", "theta", "r"):
        what = "average over %g wingbeats" % (
            crit.yaw_rate_smooth_wingbeats if s == "r" else crit.smooth_wingbeats
        )
        leaves.series(
            f"{base}/criteria/{s}/smoothed",
            t,
            scaled[s],
            f"{s} tested ({what}, {_STATE_UNIT[s]})",
            color=_SMOOTH_COLOR,
            width=1.5,
        )
    t0, t1 = float(t[0]), float(t[-1])
    t_end = t1 if seg.t_cutoff is None else float(seg.t_cutoff)
    if crit.reference == "trial":
        refs = [("", t0, t_end, seg.u0, seg.theta_mean)]
    else:  # each segment is tested against its own means
        refs = [
            (f"_{j}", c.t_start, c.t_stop, c.u0, c.theta_mean) for j, c in enumerate(seg.accepted)
        ]
    tol = crit.speed_tol_frac
    ptol = DEG * crit.pitch_tol
    lab = criteria_labels(crit)
    for tag, a, b, u0, th0 in refs:
        leaves.band(f"{base}/criteria/u/hi{tag}", a, b, 1e3 * u0 * (1 + tol), lab["u_hi"])
        leaves.band(f"{base}/criteria/u/lo{tag}", a, b, 1e3 * u0 * (1 - tol), lab["u_lo"])
        leaves.band(f"{base}/criteria/theta/hi{tag}", a, b, DEG * th0 + ptol, lab["theta_hi"])
        leaves.band(f"{base}/criteria/theta/lo{tag}", a, b, DEG * th0 - ptol, lab["theta_lo"])
    ymax = DEG * crit.yaw_rate_max
    leaves.band(f"{base}/criteria/r/hi", t0, t1, ymax, lab["r_hi"])
    leaves.band(f"{base}/criteria/r/lo", t0, t1, -ymax, lab["r_lo"])
    raw = _raw_series(data.body)
    for name in raw:
        y = scaled.get(name, raw[name])
        for j, c in enumerate(seg.accepted):
            leaves.series(
                f"{base}/segments/{name}/accepted_{j}",
                t[c.start : c.stop],
                y[c.start : c.stop],
                "accepted segment",
                color=_ACCEPTED_COLOR,
                width=3.0,
            )


def _raw_series(body) -> dict[str, np.ndarray]:
    return {s: _STATE_SCALE[s] * np.asarray(getattr(body, s), float) for s in _STATE_SCALE}


def _log_analysed(leaves: _Leaves, base: str, data, result, sig: dict | None) -> None:
    """The analysed span over each state."""
    t = np.asarray(data.body.t, float)
    raw = _raw_series(data.body)
    smooth = () if sig is None else ("u", "theta", "r")
    for s in smooth:
        raw[s] = _STATE_SCALE[s] * sig[s]  # drawn on what the criteria test
    if result.segment is not None:
        inside = (t >= result.segment[0]) & (t <= result.segment[1])
        for name, y in raw.items():
            n_max = SMOOTH_MAX_POINTS if name in smooth else VERSIONED_MAX_POINTS
            leaves.series(
                f"{base}/segments/{name}/analysed",
                t[inside],
                y[inside],
                "analysed",
                color=_ANALYSED_COLOR,
                width=1.5,
                max_points=n_max,
            )


def _log_fit(leaves: _Leaves, base: str, result) -> None:
    """The filtered signals and the model fit."""
    if result.t_seg is not None and result.x_seg is not None:
        ts = np.asarray(result.t_seg, float)
        for i, s in enumerate(STATE_NAMES):
            k, unit = _STATE_SCALE[s], _STATE_UNIT[s]
            cols, names, colors = (
                [k * result.x_seg[:, i]],
                [f"{s} filtered ({unit})"],
                [_MEASURED_COLOR],
            )
            if result.x_sim is not None:
                cols.append(k * result.x_sim[:, i])
                names.append(f"{s} model ({unit})")
                colors.append(_MODEL_COLOR)
            leaves.multi(
                f"{base}/model/{s}", ts, np.column_stack(cols), names, colors, SMOOTH_MAX_POINTS
            )
        if result.u_seg is not None:
            leaves.multi(
                f"{base}/filtered/inputs",
                ts,
                DEG * np.asarray(result.u_seg, float),
                [f"{s} filtered (deg)" for s in INPUT_NAMES],
                list(INPUT_COLORS),
                SMOOTH_MAX_POINTS,
            )


def _criteria_token(seg) -> str:
    if seg is None or seg.status == "failed":
        return "none"
    return json.dumps(seg.criteria.to_dict(), sort_keys=True)


def weight_bars(
    values: ArrayLike,
    lo: ArrayLike | None = None,
    hi: ArrayLike | None = None,
    labels: Sequence[str] = STATE_LABELS,
    colors: Sequence[Sequence[int]] = STATE_COLORS,
) -> dict:
    """Bar charts of named weights: one entity per name, interval ends as two thin series.

    Parameters
    ----------
    values : sequence of float, shape (n,)
        Relative weights (diag Q̂ / Σ or diag R̂ / Σ).
    lo, hi : sequence of float, shape (n,), optional
        Interval ends; both or neither.
    labels : sequence of str
        Entity names (the legend shows them), one per value.
    colors : sequence of (int, int, int)
        RGB colour (0-255) of each bar, at least one per label.

    Returns
    -------
    dict
        ``{name: rr.BarChart}`` with keys ``labels`` (bar ``i`` at abscissa ``i``), and
        ``"ci_lo"``/``"ci_hi"`` (thin bars at ``i ∓ 0.33``) when an interval is given.
    """
    v = np.asarray(values, float)
    if v.shape != (len(labels),):
        raise ValueError(f"weights: expected {len(labels)} values, got shape {v.shape}")
    out = {
        name: rr.BarChart([float(v[i])], abscissa=[float(i)], widths=[0.5], color=colors[i])
        for i, name in enumerate(labels)
    }
    if lo is not None and hi is not None:
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
        if lo_a.shape == v.shape and hi_a.shape == v.shape:
            x = np.arange(v.size, dtype=float)
            out["ci_lo"] = rr.BarChart(
                lo_a, abscissa=x - 0.33, widths=[0.12] * v.size, color=CI_LO_COLOR
            )
            out["ci_hi"] = rr.BarChart(
                hi_a, abscissa=x + 0.33, widths=[0.12] * v.size, color=CI_HI_COLOR
            )
    return out


def _log_bars(session, parent: str, bars: dict | None, names) -> None:
    """Log ``bars`` static under ``parent``; hide every name in ``names`` it does not have."""
    bars = bars or {}
    for name in list(names) + ["ci_lo", "ci_hi"]:
        if name in bars:
            session.show(f"{parent}/{name}", bars[name])
        else:
            session.hide(f"{parent}/{name}")


def _log_tensor(session, path: str, a, dim_names) -> None:
    if a is None:
        session.hide(path)
        return
    a = np.asarray(a, float)
    session.show(path, rr.Tensor(a, dim_names=dim_names, value_range=symmetric_range(a)))


def _log_inverse_cleared(session, oid: str) -> None:
    for key in ("Q_hat", "R_hat"):
        session.hide(f"{oid}/{key}")
    _log_bars(session, f"{oid}/Q_diag", None, STATE_LABELS)
    _log_bars(session, f"{oid}/R_diag", None, INPUT_LABELS)


def log_trial_result(
    session: RerunSession,
    data: TrialData,
    result: TrialResult,
    summary: dict,
    settings_dict: dict,
    version: int,
    *,
    stage: str = "all",
) -> None:
    """Log analysis ``version`` of a trial (paths in the module docstring); focus the viewer.

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    data : TrialData
        The trial analysed (its body states are drawn under the segments).
    result : TrialResult
        The analysis: a preview (fast stages) or complete.
    summary : dict
        ``oidviz.app.compute.result_summary`` of ``result`` (what the values and the report
        show, with its intervals).
    settings_dict : dict
        The settings of the analysis (``settings_to_dict``); its ``crop`` (s) is recorded.
    version : int
        Analysis number of the trial in the session (``session.next_version(trial_id)``).
    stage : {"fast", "inverse", "all", "complete"}, optional
        ``"fast"`` logs segment, criteria, filtered signals, model fit and K̂ (Faruque et
        al. 2018, Eq 7), and clears Q̂/R̂ until the inverse arrives; ``"inverse"`` adds Q̂/R̂
        (Eq 9-12), their bars and intervals, the values, the report and the settings
        record; ``"all"`` both. ``"complete"`` completes a ``"fast"`` version whose slow
        stage changed K̂ (the ML-LQR fit): K̂, the model fit and the analysed signals are
        logged again (to leaves ``.../fit/v<k>``, which retire the preview's
        ``.../v<k>``), then everything ``"inverse"`` logs.

    Raises
    ------
    ValueError
        For another ``stage``.
    """
    if stage not in ("fast", "inverse", "all", "complete"):
        raise ValueError(f"stage: expected fast, inverse, all or complete, got {stage!r}")
    rec = session.rec
    tid = data.trial.trial_id
    base = f"trial/{tid}"
    oid = f"{base}/oid"
    crop = settings_dict.get("crop")
    ci = summary_intervals(summary)
    with session._lock:
        if stage in ("fast", "all", "complete"):
            seg = result.segmentation
            token = _criteria_token(seg)
            sig = None if token == "none" else session.signals(data, seg, token)
            if session.live_token(tid, "criteria") != token:
                leaves = _Leaves(rec, version)
                if sig is not None:
                    _log_criteria(leaves, base, data, seg, sig)
                session.replace_leaves(tid, "criteria", token, leaves.paths)
            if stage != "complete":  # a completed fit has its preview's segment
                leaves = _Leaves(rec, version)
                _log_analysed(leaves, base, data, result, sig)
                session.replace_leaves(tid, "segment", leaves.suffix, leaves.paths)
            leaves = _Leaves(rec, version, tag="fit" if stage == "complete" else None)
            _log_fit(leaves, base, result)
            session.replace_leaves(tid, "fit", leaves.suffix, leaves.paths)
            _log_tensor(
                session, f"{oid}/K_hat", result.K_hat, ["input Φ β_c φ_off", "state u w q θ"]
            )
            if f"{oid}/colour_scale" not in session._shown:
                scale = np.linspace(-1.0, 1.0, 64)[None, :]
                session.show(
                    f"{oid}/colour_scale",
                    rr.Tensor(scale, dim_names=["", "−max … +max"], value_range=(-1.0, 1.0)),
                )
            if stage == "fast":
                _log_inverse_cleared(session, oid)
                _log_values(rec, oid, tid, version, summary, ci, running=True)
                rec.log(
                    f"{base}/report",
                    rr.TextDocument(
                        trial_report(tid, version, summary, settings_dict, ci),
                        media_type=rr.MediaType.MARKDOWN,
                    ),
                    static=True,
                )
        if stage in ("inverse", "all", "complete"):
            rel = summary_weights(summary)
            _log_tensor(session, f"{oid}/Q_hat", result.Q_hat, ["state u w q θ", "state u w q θ"])
            _log_tensor(session, f"{oid}/R_hat", result.R_hat, ["input Φ β_c φ_off"] * 2)
            for key, labels, colors in (
                ("Q", STATE_LABELS, STATE_COLORS),
                ("R", INPUT_LABELS, INPUT_COLORS),
            ):
                bars = None
                if rel is not None:
                    lo, hi = ci.get(f"{key}_rel_lo"), ci.get(f"{key}_rel_hi")
                    bars = weight_bars(rel[key], lo, hi, labels, colors)
                _log_bars(session, f"{oid}/{key}_diag", bars, labels)
            _log_values(rec, oid, tid, version, summary, ci, running=False)
            # one entity for every analysis of the trial, a row per version on the
            # ``analysis`` timeline: a new path per analysis would cost rerun's per-path
            # state for good (benchmarks/bench_app_memory.py)
            rec.set_time(ANALYSIS_TIMELINE, sequence=version)
            try:
                rec.log(
                    f"{base}/settings",
                    rr.AnyValues(
                        version=version,
                        crop_start=float("nan") if crop is None else float(crop[0]),
                        crop_stop=float("nan") if crop is None else float(crop[1]),
                        status=str(summary.get("status")),
                        inverse_status=str(summary.get("inverse_status")),
                        Q_rel_json=json.dumps(summary.get("Q_rel")),
                        R_rel_json=json.dumps(summary.get("R_rel")),
                        K_hat_json=json.dumps(summary.get("K_hat")),
                        segment_json=json.dumps(summary.get("segment")),
                        ci_json=json.dumps(ci or None),
                    ),
                )
            finally:
                rec.reset_time()
            rec.log(
                f"{base}/report",
                rr.TextDocument(
                    trial_report(tid, version, summary, settings_dict, ci),
                    media_type=rr.MediaType.MARKDOWN,
                ),
                static=True,
            )
    session.focus(tid)


def _log_values(rec, oid, tid, version, summary, ci, running: bool) -> None:
    rec.log(
        f"{oid}/values",
        rr.TextDocument(
            values_markdown(tid, version, summary, ci, running), media_type=rr.MediaType.MARKDOWN
        ),
        static=True,
    )


def log_trial_failure(session: RerunSession, trial_id: str, version: int, message: str) -> None:
    """A failed recompute: its report says why; nothing of the previous analysis stays.

    The previous analysis' series are retired, K̂, Q̂, R̂ and the weight bars hidden, and the
    report and the values tab show ``message``; then the viewer is focused on the trial.

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    trial_id : str
        The trial whose recompute failed.
    version : int
        The analysis number the failure takes.
    message : str
        Why it failed (markdown, shown as is).
    """
    rec = session.rec
    base = f"trial/{trial_id}"
    with session._lock:
        for group in ("criteria", "segment", "fit"):
            session.replace_leaves(trial_id, group, f"failed v{version}", [])
        session.hide(f"{base}/oid/K_hat")
        _log_inverse_cleared(session, f"{base}/oid")
        text = f"# {trial_id} v{version}: FAILED\n\n{message}"
        for path in (f"{base}/report", f"{base}/oid/values"):
            rec.log(path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
    session.focus(trial_id)


_VIDEO_PARTS = {"body": "body", "left": "left wing", "right": "right wing"}


def log_video_frame(
    session: RerunSession,
    trial_id: str,
    t: float,
    cameras: Sequence[str],
    images: Sequence[np.ndarray],
    outlines: Sequence[dict[str, np.ndarray]],
) -> None:
    """One video frame of each camera and the tracked model on it, at time ``t`` (s).

    Logged on ``trial/<id>/video/<camera>/frame`` (JPEG-compressed grey image) and
    ``.../model`` (closed line strips: body contour, left and right wing outline, pixels) on
    the ``time`` timeline, each frame once per session (the app logs the frames a user
    scrubs to: the viewer shows the latest of them at or before its time cursor).

    Parameters
    ----------
    session : RerunSession
        The app's recording.
    trial_id : str
        Trial id.
    t : float
        The frame's time on the trial's clock, s.
    cameras : sequence of str
        Camera names.
    images : sequence of ndarray, each shape (height, width), uint8
        Each camera's grey frame.
    outlines : sequence of dict of str to ndarray
        Each camera's :meth:`oidviz.video.overlay.TrialVideo.outlines` (a part missing where
        the frame is untracked).
    """
    rec = session.rec
    rec.set_time(TIME, duration=float(t))
    try:
        for cam, img, parts in zip(cameras, images, outlines, strict=True):
            base = f"trial/{trial_id}/video/{cam}"
            rec.log(f"{base}/frame", rr.Image(img, color_model="L").compress(jpeg_quality=85))
            names = [p for p in _VIDEO_PARTS if p in parts]
            rec.log(
                f"{base}/model",
                rr.LineStrips2D(
                    [np.vstack([parts[p], parts[p][:1]]) for p in names],
                    colors=[OVERLAY_COLORS[p] for p in names],
                    labels=[_VIDEO_PARTS[p] for p in names],
                    radii=rr.Radius.ui_points(1.0),
                ),
            )
    finally:
        rec.reset_time()
