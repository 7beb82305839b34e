"""The widgets of the Trials tab of one browser tab (:func:`build_trials_tab`).

The layout only: each widget is made with its handler attached, and the handlers are the
owning :class:`~oidviz.app.client.ClientUI`'s (requests to its worker channel, drawing).
The widget handles are attributes of that tab (``ui.gui_*``), as the rest of the tab reads
and sets them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from oidviz.app import compute
from oidviz.app.status import PLANT_LABELS, md_escape
from oidviz.app.video_panel import VideoPanel
from oidviz.inverse import OBJECTIVES

if TYPE_CHECKING:
    from oidviz.app.client import ClientUI

__all__ = ["build_trials_tab"]


def _number(ui: ClientUI, gui: Any, label: str, key: str, **kw: Any) -> Any:
    """A number input starting at ``GUI_DEFAULTS[key]`` that re-analyses on change."""
    h = gui.add_number(label, compute.GUI_DEFAULTS[key], **kw)
    h.on_update(lambda _: ui.submit_analysis())
    return h


def build_trials_tab(ui: ClientUI, gui: Any) -> None:
    """Make the Trials tab's widgets (picker, criteria, crop, filter, plant, status, curation,
    3D time scrubber) inside the current tab of ``gui`` and attach their handlers.

    Parameters
    ----------
    ui : ClientUI
        The browser tab the widgets belong to: they are stored on it as ``ui.gui_*`` and
        their handlers call its methods. Its ``app`` gives the rerun session, the project
        and the dataset's trials.
    gui : viser.GuiApi
        The tab's viser GUI (``client.gui``), inside the Trials tab of its tab group. The
        number fields take the units their labels name: degrees and deg/s for the criteria,
        a fraction for the speed tolerance, wingbeats for the filter window, Hz for the
        cutoff, seconds for the crop and time sliders.
    """
    app = ui.app
    links = f"[rerun viewer]({app.session.web_url})" if app.session.web_url else "rerun: file only"
    ui.gui_links = gui.add_markdown(
        f"{links} · session `{app.session.path.name}` · project `{app.project.path.name}`"
    )
    if app.insect_reason:
        gui.add_markdown(f"⚠ {app.insect_reason}")
    for note in app.project_notes:
        gui.add_markdown(f"⚠ {md_escape(note)}")
    with gui.add_folder("Trial"):
        ui.gui_trial = gui.add_dropdown(
            "trial",
            ["(pick a trial)", *ui._trial_labels()],
            hint="✔ curated · ● unsaved draft · accepted segments (paper's criteria until "
            "analysed) · last status",
        )
        ui.gui_trial.on_update(lambda _: ui.submit_pick())
        ui.gui_saved_state = gui.add_markdown("")
        ui.gui_draft = gui.add_button("open the unsaved draft", visible=False)
        ui.gui_draft.on_click(lambda _: ui.submit_open_draft())
        ui.gui_trial_info = gui.add_markdown("")
    with gui.add_folder("Segment criteria"):
        ui.gui_pitch_tol = _number(
            ui, gui, "pitch tol (deg)", "pitch_tol_deg", min=0.1, max=90.0, step=0.5
        )
        ui.gui_speed_tol = _number(
            ui, gui, "speed tol (frac)", "speed_tol_frac", min=0.005, max=1.0, step=0.005
        )
        ui.gui_yaw_max = _number(
            ui, gui, "yaw-rate max (deg/s)", "yaw_rate_max_deg_s", min=1.0, max=20000.0, step=10.0
        )
        ui.gui_min_wb = _number(
            ui, gui, "min wingbeats", "min_wingbeats", min=0.0, max=500.0, step=1.0
        )
        ui.gui_segment = gui.add_markdown("automatic segment: pick a trial")
        with gui.add_folder("candidates", expand_by_default=False):
            ui.gui_candidates = gui.add_markdown("pick a trial")
    with gui.add_folder("Crop"):
        ui.gui_use_crop = gui.add_checkbox("manual crop", False)
        ui.gui_use_crop.on_update(lambda _: ui._on_use_crop())
        ui.gui_crop = gui.add_multi_slider(
            "crop (s)",
            min=0.0,
            max=1.0,
            step=0.001,
            initial_value=(0.0, 1.0),
            marks=((0.0, "0"), (1.0, "1")),
            hint="[ and ] below the slider mark the accepted segments of these criteria",
        )
        ui.gui_crop.on_update(lambda _: ui._on_crop())
        ui.gui_crop_legend = gui.add_markdown("")
        ui.gui_crop_warning = gui.add_markdown("")
    with gui.add_folder("Filter"):
        ui.gui_filter = gui.add_dropdown(
            "filter",
            list(compute.FILTER_KINDS),
            initial_value=compute.GUI_DEFAULTS["filter_kind"],
        )
        ui.gui_filter.on_update(lambda _: ui.submit_analysis())
        ui.gui_periods = _number(
            ui, gui, "window (wingbeats)", "filter_periods", min=0.1, max=20.0, step=0.1
        )
        ui.gui_cutoff = _number(
            ui, gui, "cutoff (Hz; 0 = f_wb/2)", "cutoff_hz", min=0.0, max=3000.0, step=1.0
        )
        ui.gui_order = _number(ui, gui, "order", "order", min=1, max=10, step=1)
    with gui.add_folder("Plant and inverse LQR"):
        ui.gui_plant = gui.add_dropdown("plant", list(PLANT_LABELS), initial_value="Eq 26 (paper)")
        ui.gui_plant.on_update(lambda _: ui.submit_analysis())
        ui.gui_plant_path = gui.add_text("plant file", "")
        ui.gui_plant_path.on_update(lambda _: ui._on_plant_path())
        ui.gui_plant_upload = gui.add_upload_button("upload plant file (.json/.toml)")
        ui.gui_plant_upload.on_upload(lambda _: ui._on_upload())
        ui.gui_objective = gui.add_dropdown(
            "objective", list(OBJECTIVES), initial_value=compute.GUI_DEFAULTS["objective"]
        )
        ui.gui_objective.on_update(lambda _: ui.submit_analysis())
        routes = list(compute.ROUTES)
        route0 = compute.GUI_DEFAULTS.get("route", routes[0])
        ui.gui_route = gui.add_dropdown(
            "K̂ route", routes, initial_value=route0 if route0 in routes else routes[0]
        )
        ui.gui_route.on_update(lambda _: ui.submit_analysis())
    with gui.add_folder("Status"):
        ui.gui_state = gui.add_markdown("")
        ui.gui_status = gui.add_markdown("pick a trial")
    with gui.add_folder("Curation"):
        ui.gui_curated = gui.add_checkbox("curated (use in population)", False)
        ui.gui_curated.on_update(lambda _: ui._draw_saved_state())
        ui.gui_save = gui.add_button("save curation")
        ui.gui_save.on_click(lambda _: ui.submit_save())
        ui.gui_export = gui.add_button("export results (CSV + JSON)")
        ui.gui_export.on_click(lambda _: ui.submit_export())
        ui.gui_curation_msg = gui.add_markdown("")
    with gui.add_folder("3D scene"):
        ui.gui_time = gui.add_slider("time (s)", min=0.0, max=1.0, step=1 / 7500, initial_value=0.0)
        ui.gui_time.on_update(lambda _: ui.draw_scene())
        ui.gui_play = gui.add_checkbox("play (slow motion)", False)
        ui.gui_play.on_update(lambda _: ui._on_play())
    ui.video_panel = VideoPanel(ui, gui, gui.add_folder("camera frames at the scrubber time"))
