"""The rerun viewer's layout (blueprint) and the names it queries.

Every entity path the blueprint names is stable: the same blueprint serves every recompute of
a trial (:mod:`oidviz.app.rr_log` explains how only the latest analysis shows on those paths).
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from oidviz.conventions import INPUT_LABELS, INPUT_NAMES, STATE_LABELS, STATE_NAMES

__all__ = [
    "STATE_NAMES",
    "INPUT_NAMES",
    "STATE_LABELS",
    "INPUT_LABELS",
    "TIME",
    "TENSOR_COLORMAP",
    "POPULATION_WEIGHTS",
    "session_blueprint",
    "microquad_container",
    "video_container",
    "population_container",
]

# STATE_NAMES, INPUT_NAMES and the paper's symbols STATE_LABELS, INPUT_LABELS (Eq 26; the bar
# charts' entity names, so the legend reads them) are oidviz.conventions' (imported above).
TIME = "time"
#: Colour map of the K̂, Q̂, R̂ tensor views (rerun's map for signed values).
TENSOR_COLORMAP = "CyanToYellow"


def _time_panel() -> rrb.TimePanel:
    # Open on the data's own timeline (s); without this the viewer shows ``log_time`` first.
    return rrb.TimePanel(timeline=TIME, state="collapsed")


def session_blueprint(trial_id: str | None, cameras: Sequence[str] = ()) -> rrb.Blueprint:
    """The whole layout: the trial's four tabs (or a welcome tab), micro-quadrotor, population.

    Every path it names is stable (see the module docstring), so the same blueprint serves
    every recompute of the trial; the first tab is active when it is sent.

    Parameters
    ----------
    trial_id : str or None
        The trial whose tabs (body states and criteria, wing kinematics, identified model,
        K̂ Q̂ R̂) are shown; None shows the welcome text instead.
    cameras : sequence of str, optional
        The trial's camera names when it has video: a "video" tab then shows each camera's
        frame with the tracked model drawn on it (``trial/<id>/video/<camera>``).

    Returns
    -------
    rerun.blueprint.Blueprint
        The tabs, and the time panel on the ``time`` timeline (s), collapsed.
    """
    tabs = (
        [rrb.TextDocumentView(origin="/welcome", name="trial")]
        if trial_id is None
        else _trial_tabs(trial_id) + ([video_container(trial_id, cameras)] if cameras else [])
    )
    tabs += [microquad_container(), population_container()]
    return rrb.Blueprint(rrb.Tabs(*tabs), _time_panel(), collapse_panels=True)


_BODY_VIEW_NAMES = {
    "u": "u (mm/s): raw, criteria signal, u0 ± tol",
    "w": "w (mm/s, down)",
    "q": "q (deg/s)",
    "theta": "θ (deg): raw, criteria signal, θ̄ ± tol",
    "r": "r (deg/s): raw, criteria signal, yaw cut-off",
}


def _trial_tabs(trial_id: str) -> list:
    base = f"/trial/{trial_id}"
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
                contents=[f"{base}/body/{s}", f"{base}/criteria/{s}/**", f"{base}/segments/{s}/**"],
                name=name,
            )
            for s, name in _BODY_VIEW_NAMES.items()
        ],
        name="body states + criteria",
    )
    model = rrb.Grid(
        *[
            rrb.TimeSeriesView(origin=f"{base}/model/{s}", name=f"{s}: measured vs model")
            for s in STATE_NAMES
        ],
        rrb.TimeSeriesView(origin=f"{base}/filtered/inputs", name="filtered inputs"),
        name="identified model",
    )
    mapping = rrb.TensorScalarMapping(colormap=TENSOR_COLORMAP, mag_filter="nearest")
    oid = f"{base}/oid"
    tensors = [
        rrb.TensorView(origin=f"{oid}/{key}", name=title, scalar_mapping=mapping, view_fit="fill")
        for key, title in (
            ("K_hat", "K̂ (rows Φ β_c φ_off, cols u w q θ)"),
            ("Q_hat", "Q̂ (u w q θ)"),
            ("R_hat", "R̂ (Φ β_c φ_off)"),
            ("colour_scale", "colour scale of K̂ Q̂ R̂: cyan −max|entry|, dark 0, yellow +max|entry|"),
        )
    ]
    kqr = rrb.Vertical(
        rrb.Horizontal(
            rrb.BarChartView(origin=f"{oid}/Q_diag", name="diag Q̂ / Σ, with interval"),
            rrb.BarChartView(origin=f"{oid}/R_diag", name="diag R̂ / Σ, with interval"),
        ),
        rrb.Vertical(rrb.Horizontal(*tensors[:3]), tensors[3], row_shares=[4, 1]),
        rrb.Horizontal(
            rrb.TextDocumentView(origin=f"{oid}/values", name="values"),
            rrb.TextDocumentView(origin=f"{base}/report", name="report"),
        ),
        row_shares=[3, 3, 2],
        name="K̂ Q̂ R̂",
    )
    return [body, kin, model, kqr]


def video_container(trial_id: str, cameras: Sequence[str]) -> rrb.Container:
    """One 2D view per camera: its frame and the tracked model's outline at the viewer's time.

    Parameters
    ----------
    trial_id : str
        The trial.
    cameras : sequence of str
        Camera names, in the recording's order.

    Returns
    -------
    rerun.blueprint.Container
        The "video" tab.
    """
    return rrb.Horizontal(
        *[
            rrb.Spatial2DView(
                origin=f"/trial/{trial_id}/video/{cam}", name=f"{cam}: frame + tracked model"
            )
            for cam in cameras
        ],
        name="video",
    )


def microquad_container() -> rrb.Container:
    """Fig 14: design Q/R against the recovered Q̂/R̂, and the report.

    Returns
    -------
    rerun.blueprint.Container
        The micro-quadrotor tab: the bar chart of ``/microquad/QR`` above the text of
        ``/microquad/report``.
    """
    return rrb.Vertical(
        rrb.BarChartView(origin="/microquad/QR", name="Fig 14: Q/R design (grey) vs Q̂/R̂"),
        rrb.TextDocumentView(origin="/microquad/report", name="micro-quadrotor report"),
        name="micro-quadrotor",
    )


POPULATION_WEIGHTS = tuple(f"Q_{s}" for s in STATE_NAMES) + tuple(f"R_{s}" for s in INPUT_NAMES)


def population_container() -> rrb.Container:
    """Fig 15: one bar chart per relative weight, bars at each curated trial's u0.

    Returns
    -------
    rerun.blueprint.Container
        The population tab: a grid of bar charts ``/population/<weight>`` (abscissa u0 in
        mm/s) above the text of ``/population/report``.
    """
    return rrb.Vertical(
        rrb.Grid(
            *[
                rrb.BarChartView(origin=f"/population/{name}", name=f"{name} vs u0 (mm/s)")
                for name in POPULATION_WEIGHTS
            ]
        ),
        rrb.TextDocumentView(origin="/population/report", name="population"),
        name="population (Fig 15)",
    )
