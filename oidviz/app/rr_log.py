"""All rerun logging of the app: one recording per session, ``log_*`` functions, the blueprint.

Session
    :class:`RerunSession` owns one :class:`rerun.RecordingStream` written to two sinks at once:
    an ``.rrd`` file in the sessions folder (``<sessions>/oidviz-<UTC time>.rrd``) and a gRPC
    server bound to loopback (``rr.GrpcServerSink(bind_ip="127.0.0.1", port=...)``). The web
    viewer is the one bundled in the rerun wheel, started as ``rerun --web-viewer --bind
    127.0.0.1`` (``rr.serve_web_viewer`` binds 0.0.0.0, facts.md), so it works offline.
    :meth:`RerunSession.close` flushes and disconnects, which writes the ``.rrd`` footer.

Entity paths (hierarchical, rerun style)
    ``trial/<id>/wing/{left,right}/{phi,theta,alpha,gamma,xi,beta}``, ``trial/<id>/inputs/
    {Phi,beta_c,phi_off}``, ``trial/<id>/body/{u,w,q,theta,r}``: the kinematics, logged once
    per trial (they do not depend on the settings), timeline ``time`` (s), with
    ``send_columns`` (7500 Hz series). Angles are logged in degrees, speeds in mm/s (edge
    units for reading the plots), as the entity names say in their series names.

    ``trial/<id>/v<k>/...``: everything that depends on the settings, for analysis version
    ``k``: ``bands/*`` (criteria bands), ``segment/{accepted,crop}`` (0/1 masks),
    ``filtered/*``, ``model/<state>/{measured,simulated}``, ``oid/{K_hat,Q_hat,R_hat}``
    (tensors), ``oid/{Q_hat_diag,R_hat_diag}`` (bar charts), ``oid/settings`` (AnyValues:
    version, crop, status), ``report`` (text). rerun's ``Clear`` does not clear plots
    (facts.md), so a recompute logs to a new ``v<k+1>`` and sends a blueprint pointing at it:
    no stale plot is ever shown.

    ``microquad/v<k>/...`` (Fig 14: ``QR_design``, ``QR_hat`` bar charts, ``report``) and
    ``population/v<k>/...`` (Fig 15: one bar chart per relative weight, bars at each curated
    trial's ``u0``) follow the same rule.

All calls are made from the app's single worker thread (and the main thread before the
worker starts); rerun's RecordingStream is thread-safe anyway.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = [
    "RerunSession",
    "STATE_NAMES",
    "INPUT_NAMES",
    "trial_blueprint",
    "log_trial_kinematics",
    "log_trial_result",
    "log_trial_failure",
    "log_microquad",
    "log_population",
    "rerun_cli_binary",
]

STATE_NAMES = ("u", "w", "q", "theta")
INPUT_NAMES = ("Phi", "beta_c", "phi_off")
TIME = "time"
DEG = 180.0 / math.pi


def rerun_cli_binary() -> str:
    """Path of the rerun viewer binary shipped in the ``rerun-sdk`` wheel."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun")
    if not exe.is_file():
        raise FileNotFoundError(f"rerun viewer binary not found at {exe}")
    return str(exe)


def _check_port_free(host: str, port: int, option: str) -> None:
    """Raise ``OSError`` naming the option if ``host:port`` cannot be bound.

    rerun's gRPC server sink reports a taken port only on its own thread (the SDK would then
    silently log nowhere), so check first.
    """
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
        try:
            sock.bind((host, int(port)))
        except OSError as exc:
            raise OSError(f"{option}: cannot listen on {host}:{port} ({exc.strerror})") from None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    # Linux: the web viewer gets SIGTERM when the server dies, even by SIGKILL.
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - best effort on other platforms
        pass


class RerunSession:
    """One recording: ``.rrd`` file + loopback gRPC server (+ optional bundled web viewer).

    Parameters
    ----------
    sessions_dir : path-like
        Folder for the ``.rrd`` files (created).
    grpc_port : int
        Port of the gRPC server (0 = no gRPC server, file only).
    web_port : int or None
        Port of the web viewer (None = do not start one).
    host : str
        Bind address of the gRPC server and the web viewer (loopback by default).
    grpc_memory_limit : str
        Buffer of the gRPC server for late-joining viewers (rerun's default is 1 GiB).
    """

    def __init__(
        self,
        sessions_dir: str | os.PathLike,
        grpc_port: int = 9876,
        web_port: int | None = 9090,
        host: str = "127.0.0.1",
        application_id: str = "oidviz",
        grpc_memory_limit: str = "384MiB",
    ):
        if grpc_port:
            _check_port_free(host, grpc_port, "--rerun-port")
        if web_port is not None and grpc_port:
            _check_port_free(host, web_port, "--rerun-web-port")
        self.sessions_dir = Path(sessions_dir)
        self.sessions_dir.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.path = self.sessions_dir / f"oidviz-{stamp}-{os.getpid()}.rrd"
        self.rec = rr.RecordingStream(application_id, recording_id=f"oidviz-{stamp}-{os.getpid()}")
        sinks: list = [rr.FileSink(str(self.path))]
        self.grpc_uri: str | None = None
        if grpc_port:
            # The gRPC server buffers the whole stream for late-joining viewers, 1 GiB by
            # default; cap it so a long session cannot grow the server past its budget
            # (late viewers then miss the oldest data; the .rrd file keeps everything).
            grpc = rr.GrpcServerSink(
                bind_ip=host, port=int(grpc_port), server_memory_limit=grpc_memory_limit
            )
            sinks.append(grpc)
            self.grpc_uri = grpc.uri
        self.rec.set_sinks(*sinks)
        self.viewer: subprocess.Popen | None = None
        self.web_url: str | None = None
        if web_port is not None and self.grpc_uri:
            env = dict(os.environ, BROWSER="true")  # never open a desktop browser
            self.viewer = subprocess.Popen(
                [
                    rerun_cli_binary(),
                    "--web-viewer",
                    "--bind",
                    host,
                    "--web-viewer-port",
                    str(int(web_port)),
                    "--hide-welcome-screen",
                    self.grpc_uri,
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                stdin=subprocess.DEVNULL,
                env=env,
                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
            )
            self.web_url = (
                f"http://{host}:{int(web_port)}/?url={urllib.parse.quote(self.grpc_uri, safe='')}"
            )
        self.versions: dict[str, int] = {}
        self.focus_trial: tuple[str | None, int] = (None, 0)
        self.closed = False
        self.rec.send_blueprint(welcome_blueprint())

    def refresh_blueprint(self, active: str | None = None) -> None:
        """Send the blueprint of the focused trial version + latest micro-quadrotor/population."""
        tid, version = self.focus_trial
        self.rec.send_blueprint(
            trial_blueprint(
                tid,
                version,
                self.versions.get("microquad", 0),
                self.versions.get("population", 0),
                active=active,
            )
        )

    def next_version(self, key: str) -> int:
        """1, 2, ... per key (a trial id, "microquad", "population")."""
        self.versions[key] = self.versions.get(key, 0) + 1
        return self.versions[key]

    def close(self) -> None:
        """Flush, write the ``.rrd`` footer, stop the gRPC server and the web viewer."""
        if self.closed:
            return
        self.closed = True
        try:
            self.rec.flush(timeout_sec=10.0)
        finally:
            self.rec.disconnect()
            if self.viewer is not None and self.viewer.poll() is None:
                self.viewer.terminate()
                try:
                    self.viewer.wait(5)
                except subprocess.TimeoutExpired:
                    self.viewer.kill()
                    self.viewer.wait(5)


# ---------------------------------------------------------------------------------------------
# Blueprints


def _time_panel() -> rrb.TimePanel:
    # Open on the data's own timeline (s); without this the viewer shows ``log_time`` first,
    # on which the time-series views are empty.
    return rrb.TimePanel(timeline="time", state="collapsed")


def welcome_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.TimeSeriesView(origin="/trial", name="trials"),
            rrb.BarChartView(origin="/microquad", name="micro-quadrotor"),
            rrb.BarChartView(origin="/population", name="population"),
        ),
        _time_panel(),
        collapse_panels=True,
    )


def trial_blueprint(
    trial_id: str | None,
    version: int,
    mq_version: int = 0,
    pop_version: int = 0,
    active: str | None = None,
) -> rrb.Blueprint:
    """Views of one trial's analysis version and the latest micro-quadrotor / population.

    ``active`` names the tab shown first ("micro-quadrotor", "population (Fig 15)", ...).
    """
    tabs = [] if trial_id is None else _trial_tabs(trial_id, version)
    if mq_version:
        tabs.append(microquad_container(mq_version))
    if pop_version:
        tabs.append(population_container(pop_version))
    if not tabs:
        return welcome_blueprint()
    # rerun resolves a tab *name* only for views; containers are selected by index.
    names = [str(t.name) if t.name is not None else "" for t in tabs]
    index = names.index(active) if active in names else None
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=index), _time_panel(), collapse_panels=True)


def _trial_tabs(trial_id: str, version: int) -> list:
    base = f"/trial/{trial_id}"
    v = f"{base}/v{version}"
    kin = rrb.Vertical(
        rrb.TimeSeriesView(
            origin=f"{base}/wing",
            contents=[f"{base}/wing/left/**", f"{base}/wing/right/**"],
            name="wing angles φ θ α γ ξ β (deg)",
        ),
        rrb.TimeSeriesView(origin=f"{base}/inputs", name="inputs Φ β_c φ_off (deg)"),
        name="wing kinematics",
    )
    body = rrb.Grid(
        *[
            rrb.TimeSeriesView(
                contents=[f"{base}/body/{s}", f"{v}/bands/{s}/**", f"{v}/segment/{s}/**"],
                name=f"{s}",
            )
            for s in ("u", "w", "q", "theta", "r")
        ],
        name="body states + criteria",
    )
    model = rrb.Grid(
        *[
            rrb.TimeSeriesView(origin=f"{v}/model/{s}", name=f"{s}: measured vs model")
            for s in STATE_NAMES
        ],
        rrb.TimeSeriesView(origin=f"{v}/filtered/inputs", name="filtered inputs"),
        name="identified model",
    )
    oid = rrb.Vertical(
        rrb.Horizontal(
            rrb.BarChartView(origin=f"{v}/oid/Q_hat_diag", name="diag Q̂ (relative)"),
            rrb.BarChartView(origin=f"{v}/oid/R_hat_diag", name="diag R̂ (relative)"),
        ),
        rrb.Horizontal(
            rrb.TensorView(origin=f"{v}/oid/K_hat", name="K̂"),
            rrb.TensorView(origin=f"{v}/oid/Q_hat", name="Q̂"),
            rrb.TensorView(origin=f"{v}/oid/R_hat", name="R̂"),
        ),
        rrb.TextDocumentView(origin=f"{v}/report", name="report"),
        name="K̂ Q̂ R̂",
    )
    return [body, kin, model, oid]


def microquad_container(version: int) -> rrb.Container:
    m = f"/microquad/v{version}"
    return rrb.Vertical(
        rrb.BarChartView(
            contents=[f"{m}/QR_design", f"{m}/QR_hat"], name="Fig 14: Q/R design vs Q̂/R̂"
        ),
        rrb.TextDocumentView(origin=f"{m}/report", name="micro-quadrotor report"),
        name="micro-quadrotor",
    )


def population_container(version: int) -> rrb.Container:
    p = f"/population/v{version}"
    return rrb.Vertical(
        rrb.Grid(
            *[
                rrb.BarChartView(origin=f"{p}/{name}", name=f"{name} vs u0 (mm/s)")
                for name in ("Q_u", "Q_w", "Q_q", "Q_theta", "R_Phi", "R_beta_c", "R_phi_off")
            ]
        ),
        rrb.TextDocumentView(origin=f"{p}/report", name="population"),
        name="population (Fig 15)",
    )


# ---------------------------------------------------------------------------------------------
# Logging helpers


VERSIONED_MAX_POINTS = 1500
"""Per-version series (segment overlays, filtered signals, model fit) are decimated to at most
this many points (every k-th sample): a plot is ~1000 px wide, and each recompute adds a new
version to the session file. The raw kinematics are logged once per trial at the full rate."""


def _columns(
    rec,
    path: str,
    t: np.ndarray,
    y: np.ndarray,
    name: str | None = None,
    color=None,
    width=None,
    max_points: int | None = None,
) -> None:
    y = np.asarray(y, float)
    t = np.asarray(t, float)
    if max_points is not None and y.size > max_points:
        step = -(-y.size // max_points)
        y, t = y[::step], t[::step]
    ok = np.isfinite(y)
    if not ok.any():
        return
    if name is not None or color is not None:
        rec.log(path, rr.SeriesLines(names=name, colors=color, widths=width), static=True)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(TIME, duration=t[ok])],
        columns=rr.Scalars.columns(scalars=y[ok]),
    )


def _vcolumns(*args, **kw) -> None:
    """:func:`_columns` for per-version series, decimated to :data:`VERSIONED_MAX_POINTS`."""
    _columns(*args, max_points=VERSIONED_MAX_POINTS, **kw)


def log_trial_kinematics(session: RerunSession, data) -> None:
    """Wing kinematics, inputs and body states of a trial (once per trial), ``send_columns``."""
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


_STATE_SCALE = {"u": 1e3, "w": 1e3, "q": DEG, "theta": DEG}
_STATE_UNIT = {"u": "mm/s", "w": "mm/s", "q": "deg/s", "theta": "deg"}


def _band(rec, path: str, t0: float, t1: float, value: float, name: str) -> None:
    if math.isfinite(value):
        rec.log(path, rr.SeriesLines(names=name, colors=[128, 128, 128]), static=True)
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIME, duration=[t0, t1])],
            columns=rr.Scalars.columns(scalars=[value, value]),
        )


def log_trial_result(
    session: RerunSession,
    data,
    result,
    summary: dict,
    settings_dict: dict,
    version: int,
    *,
    stage: str = "all",
) -> None:
    """Log one analysis version ``trial/<id>/v<version>/...`` (see the module docstring).

    ``stage="fast"`` logs segment, bands, filtered signals, model fit and K̂; ``"inverse"``
    adds Q̂/R̂ and the report; ``"all"`` both (the app uses "all": the insect inverse is fast
    enough; see benchmarks/bench_app_recompute.py).
    """
    rec = session.rec
    tid = data.trial.trial_id
    v = f"trial/{tid}/v{version}"
    t = np.asarray(data.body.t, float)
    t0, t1 = float(t[0]), float(t[-1])
    seg = result.segmentation
    crop = settings_dict.get("crop")
    if stage in ("fast", "all"):
        u0 = getattr(seg, "u0", float("nan"))
        th = getattr(seg, "theta_mean", float("nan"))
        crit = getattr(seg, "criteria", None)
        if crit is not None:
            _band(rec, f"{v}/bands/u/hi", t0, t1, 1e3 * u0 * (1 + crit.speed_tol_frac), "u0 + 10%")
            _band(rec, f"{v}/bands/u/lo", t0, t1, 1e3 * u0 * (1 - crit.speed_tol_frac), "u0 − 10%")
            _band(rec, f"{v}/bands/theta/hi", t0, t1, DEG * (th + crit.pitch_tol), "θ̄ + tol")
            _band(rec, f"{v}/bands/theta/lo", t0, t1, DEG * (th - crit.pitch_tol), "θ̄ − tol")
            _band(rec, f"{v}/bands/r/hi", t0, t1, DEG * crit.yaw_rate_max, "+yaw cut-off")
            _band(rec, f"{v}/bands/r/lo", t0, t1, -DEG * crit.yaw_rate_max, "−yaw cut-off")
        # The accepted segments and the analysed one, drawn over each body state: the state
        # itself, restricted to the segment (one entity per segment, so lines never bridge).
        body = data.body
        series = {
            "u": 1e3 * body.u,
            "w": 1e3 * body.w,
            "q": DEG * body.q,
            "theta": DEG * body.theta,
            "r": DEG * body.r,
        }
        spans = [] if seg is None else [(c.start, c.stop) for c in seg.accepted]
        for name, y in series.items():
            for j, (a, b) in enumerate(spans):
                _vcolumns(
                    rec,
                    f"{v}/segment/{name}/accepted_{j}",
                    t[a:b],
                    y[a:b],
                    "accepted segment",
                    color=[255, 140, 0],
                    width=3.0,
                )
            if result.segment is not None:
                inside = (t >= result.segment[0]) & (t <= result.segment[1])
                _vcolumns(
                    rec,
                    f"{v}/segment/{name}/analysed",
                    t[inside],
                    y[inside],
                    "analysed",
                    color=[30, 160, 60],
                    width=1.5,
                )
        if result.t_seg is not None and result.x_seg is not None:
            ts = np.asarray(result.t_seg, float)
            for i, s in enumerate(STATE_NAMES):
                k = _STATE_SCALE[s]
                _vcolumns(
                    rec,
                    f"{v}/model/{s}/measured",
                    ts,
                    k * result.x_seg[:, i],
                    f"{s} filtered ({_STATE_UNIT[s]})",
                )
                if result.x_sim is not None:
                    _vcolumns(
                        rec,
                        f"{v}/model/{s}/simulated",
                        ts,
                        k * result.x_sim[:, i],
                        f"{s} model ({_STATE_UNIT[s]})",
                    )
            if result.u_seg is not None:
                for i, s in enumerate(INPUT_NAMES):
                    _vcolumns(
                        rec,
                        f"{v}/filtered/inputs/{s}",
                        ts,
                        DEG * result.u_seg[:, i],
                        f"{s} filtered (deg)",
                    )
        if result.K_hat is not None:
            rec.log(
                f"{v}/oid/K_hat",
                rr.Tensor(np.asarray(result.K_hat, float), dim_names=["input", "state"]),
            )
    if stage in ("inverse", "all"):
        rel = summary.get("QR_diag_rel")
        if result.Q_hat is not None:
            rec.log(
                f"{v}/oid/Q_hat",
                rr.Tensor(np.asarray(result.Q_hat, float), dim_names=["state", "state"]),
            )
        if result.R_hat is not None:
            rec.log(
                f"{v}/oid/R_hat",
                rr.Tensor(np.asarray(result.R_hat, float), dim_names=["input", "input"]),
            )
        if rel is not None:
            rec.log(f"{v}/oid/Q_hat_diag", rr.BarChart(rel["Q"], color=[70, 130, 180]))
            rec.log(f"{v}/oid/R_hat_diag", rr.BarChart(rel["R"], color=[220, 120, 60]))
        rec.log(
            f"{v}/oid/settings",
            rr.AnyValues(
                version=version,
                crop_start=float("nan") if crop is None else float(crop[0]),
                crop_stop=float("nan") if crop is None else float(crop[1]),
                status=str(summary.get("status")),
                inverse_status=str(summary.get("inverse_status")),
                QR_json=json.dumps(rel),
                K_hat_json=json.dumps(summary.get("K_hat")),
                segment_json=json.dumps(summary.get("segment")),
            ),
        )
        rec.log(
            f"{v}/report",
            rr.TextDocument(
                trial_report(tid, version, summary, settings_dict), media_type=rr.MediaType.MARKDOWN
            ),
        )
    session.focus_trial = (tid, version)
    session.refresh_blueprint(active="body states + criteria")


def log_trial_failure(session: RerunSession, trial_id: str, version: int, message: str) -> None:
    """A failed recompute: a report saying why, and the blueprint pointing at it."""
    v = f"trial/{trial_id}/v{version}"
    session.rec.log(
        f"{v}/report",
        rr.TextDocument(
            f"# {trial_id} v{version}: FAILED\n\n{message}", media_type=rr.MediaType.MARKDOWN
        ),
    )
    session.focus_trial = (trial_id, version)
    session.refresh_blueprint(active="K̂ Q̂ R̂")


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def trial_report(trial_id: str, version: int, summary: dict, settings_dict: dict) -> str:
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
        "K_error",
        "warm_started",
        "timings",
    ):
        lines.append(f"* **{key}**: {_fmt(summary.get(key))}")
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


def log_microquad(session: RerunSession, summary: dict, version: int) -> None:
    """Fig 14: design Q/R vs recovered Q̂/R̂ (bar charts) and a text report."""
    rec = session.rec
    m = f"microquad/v{version}"
    design = np.asarray(summary["QR_design"], float)
    n = len(design)
    rec.log(
        f"{m}/QR_design",
        rr.BarChart(design, color=[150, 150, 150], abscissa=np.arange(n) - 0.2, widths=[0.38] * n),
    )
    if summary.get("QR_hat") is not None:
        rec.log(
            f"{m}/QR_hat",
            rr.BarChart(
                np.asarray(summary["QR_hat"], float),
                color=[70, 130, 180],
                abscissa=np.arange(n) + 0.2,
                widths=[0.38] * n,
            ),
        )
    keys = (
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
    text = f"# micro-quadrotor v{version}\n\n" + "\n".join(
        f"* **{k}**: {_fmt(summary.get(k))}" for k in keys
    )
    rec.log(f"{m}/report", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))
    session.refresh_blueprint(active="micro-quadrotor")


def log_population(
    session: RerunSession, rows: list[dict], version: int, without: list[tuple[str, str]] = ()
) -> None:
    """Fig 15: relative Q̂ and R̂ diagonal weights of each curated trial, bars at its u0.

    ``rows``: ``{"trial_id", "u0" (m/s), "Q" (4,), "R" (3,)}`` (relative weights);
    ``without``: ``(trial_id, why)`` of curated trials that have no weights (listed in the
    report so the count is not misread).
    """
    rec = session.rec
    p = f"population/v{version}"
    rows = [r for r in rows if r.get("Q") is not None and r.get("u0") is not None]
    without = list(without)
    rows.sort(key=lambda r: r["u0"])
    u0 = np.array([1e3 * r["u0"] for r in rows])
    names = [f"Q_{s}" for s in STATE_NAMES] + [f"R_{s}" for s in INPUT_NAMES]
    if rows:
        vals = np.array([list(r["Q"]) + list(r["R"]) for r in rows], float)
        for j, name in enumerate(names):
            rec.log(f"{p}/{name}", rr.BarChart(vals[:, j], abscissa=u0, widths=[8.0] * len(rows)))
    text = (
        f"# population v{version}: {len(rows) + len(without)} curated trial(s), "
        f"{len(rows)} with Q̂/R̂"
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
    rec.log(f"{p}/report", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))
    session.refresh_blueprint()
