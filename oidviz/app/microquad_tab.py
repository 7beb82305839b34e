"""The Micro-quadrotor tab of one browser tab: a design Q, R and noise level in, Fig 14 out.

The run itself (:meth:`oidviz.app.server.App.microquad`: simulate the closed loop of the
design, identify K̂, recover Q̂/R̂ by inverse LQR, log Fig 14) runs on the owning tab's
worker channel; this tab holds the fields and shows the run's summary.

References
----------
Faruque et al. 2018, Sect 3 (micro-quadrotor example), Eq 19 (design Q, R), Fig 14.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from oidviz.app.status import checked_number, md_escape, md_table, microquad_rows

if TYPE_CHECKING:
    from oidviz.app.client import ClientUI

__all__ = ["MicroquadTab"]


class MicroquadTab:
    """Widgets and job of the Micro-quadrotor tab; the job goes to the owning tab's worker.

    Parameters
    ----------
    ui : ClientUI
        The browser tab this tab belongs to (its worker channel and its app).
    gui : viser.GuiApi
        The tab's viser GUI, inside the Micro-quadrotor tab of its tab group.
    """

    def __init__(self, ui: ClientUI, gui: Any) -> None:
        from oidviz.microquad import Q_DESIGN, R_DESIGN

        self.ui = ui
        gui.add_markdown("Design Q = diag(q1..q5), R, measurement noise → recovered Q̂/R̂ (Fig 14).")
        self.gui_q = [
            gui.add_number(f"Q[{i},{i}]", float(Q_DESIGN[i, i]), min=0.0, max=1e4, step=0.1)
            for i in range(5)
        ]
        self.gui_r = gui.add_number("R", float(R_DESIGN[0, 0]), min=1e-3, max=1e4, step=0.1)
        self.gui_noise = gui.add_number("noise (frac of std)", 0.0, min=0.0, max=0.5, step=0.005)
        self.gui_seed = gui.add_number("seed", 0, min=0, max=10_000, step=1)
        for h in (*self.gui_q, self.gui_r, self.gui_noise, self.gui_seed):
            h.on_update(lambda _: self.submit())
        self.gui_status = gui.add_markdown("…")

    def submit(self) -> None:
        """Run the fields' design on the worker (a newer edit replaces a queued run)."""
        self.gui_status.content = "⏳ running …"
        self.ui._submit("microquad", self._job, "micro-quadrotor")

    def _job(self) -> None:
        # the page enforces the fields' ranges, a crafted message need not (noise 1e6 made
        # the simulation run for 15 s and every tab wait): check them here too
        try:
            q = [checked_number(h.value, f"Q[{i},{i}]", h.min, h.max)
                 for i, h in enumerate(self.gui_q)]  # fmt: skip
            r = checked_number(self.gui_r.value, "R", self.gui_r.min, self.gui_r.max)
            noise = checked_number(
                self.gui_noise.value, "noise", self.gui_noise.min, self.gui_noise.max
            )
            seed = checked_number(self.gui_seed.value, "seed", self.gui_seed.min, self.gui_seed.max)
        except ValueError as exc:
            self.gui_status.content = f"❌ not run: {md_escape(str(exc))}"
            return
        s = self.ui.app.microquad(q, r, noise, int(seed))
        self.gui_status.content = md_table(microquad_rows(s))
