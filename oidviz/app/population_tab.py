"""The Population tab of one browser tab: Fig 15 from a results table (``oidviz analyze`` or
``oidviz sweep --out``), one settings point at a time, or the curated trials."""

from __future__ import annotations

from oidviz.app import compute
from oidviz.app.status import md_escape, short_text


class PopulationTab:
    """Widgets and jobs of the Population tab; jobs go to the owning tab's worker channel."""

    def __init__(self, ui, gui) -> None:
        self.ui = ui
        gui.add_markdown(
            "Fig 15 shows the curated trials. To see a results table instead (`oidviz analyze"
            " --out` or `oidviz sweep --out`: .parquet, .csv, .json in the dataset's or the "
            "sessions folder), open it and pick a settings point."
        )
        self.gui_path = gui.add_text("results table", initial_value="")
        open_button = gui.add_button("open table")
        open_button.on_click(lambda _: self.submit_table())
        self.gui_point = gui.add_dropdown("settings point", ["—"], initial_value="—")
        self.gui_point.on_update(lambda _: self.submit_point())
        back = gui.add_button("show the curated trials")
        back.on_click(lambda _: self.submit_curated())
        gui.add_markdown(
            "One controller for all curated trials (structured OID, pooled), with each trial "
            "shrunk toward it: black bars in Fig 15, the table in its report. Takes tens of "
            "seconds."
        )
        self.gui_pool_noise = gui.add_dropdown(
            "noise levels", ["per segment", "shared"], initial_value="per segment"
        )
        pool = gui.add_button("pool the curated trials")
        pool.on_click(lambda _: self.submit_pool())
        self.gui_status = gui.add_markdown("")
        self._points: list[dict] = []
        self._source = ""
        self._requests = 0  # a newer population request abandons a running pooled fit

    def submit_table(self) -> None:
        """Open the results table whose path is typed in the tab, on the tab's worker.

        Shows "reading …" at once; the job then fills the settings-point menu from the
        table and shows its first point in Fig 15, or shows why the table cannot be used
        (an empty path, a path outside the allowed folders, not a results table).
        """
        text = str(self.gui_path.value or "").strip()
        self.gui_status.content = f"⏳ reading {md_escape(short_text(text))} …"
        self.ui._submit("population", lambda: self._job_table(text), "results table")

    def submit_curated(self) -> None:
        """Show the curated trials in Fig 15 again (abandons a running pooled fit)."""
        self._requests += 1
        self.ui._submit("population", self._job_curated, "Fig 15")

    def submit_pool(self) -> None:
        """Fit one controller to the curated trials and draw it in Fig 15 (background)."""
        self._requests += 1
        n = self._requests
        noise = "shared" if self.gui_pool_noise.value == "shared" else "per_segment"
        self.gui_status.content = "⏳ pooling the curated trials (tens of seconds) …"
        self.ui._submit("population", lambda: self._job_pool(noise, n), "pool")

    def _job_pool(self, noise: str, n: int) -> None:
        try:
            pooled = self.ui.app.pool_population(noise, should_stop=lambda: self._requests != n)
        except ValueError as exc:
            self.gui_status.content = f"⚠ {md_escape(str(exc))}"
            return
        status = pooled.get("status")
        if status == "cancelled":
            self.gui_status.content = "pooling stopped (a newer request came)"
        elif pooled.get("Q_rel") is None:
            self.gui_status.content = (
                f"⚠ no pooled controller: {md_escape(str(pooled.get('reason')))}"
            )
        else:
            self.gui_status.content = (
                f"✔ pooled {pooled['n_segments']} segment(s) ({status}): K̂ relative SD "
                f"{pooled.get('K_rel_sd', float('nan')):.2f}; Fig 15 shows it in black, the "
                "report lists each trial shrunk toward it"
            )

    def submit_point(self) -> None:
        """Show the settings point picked in the menu in Fig 15, on the tab's worker.

        Fig 15 then shows that point's rows of the open table (a label no longer in the
        table is ignored).
        """
        label = self.gui_point.value
        self.ui._submit("population", lambda: self._job_point(label), "Fig 15 point")

    def _job_table(self, text: str) -> None:
        try:
            if not text:
                raise ValueError("results table: type the path of an oidviz --out table")
            path = self.ui.app.allowed_plant_path(text, what="results table")
            points = compute.population_from_table(path)
        except ValueError as exc:
            self.gui_status.content = f"⚠ {md_escape(str(exc))}"
            return
        self._points, self._source = points, path.name
        labels = [p["label"] for p in points]
        self.gui_point.options = labels
        if self.gui_point.value != labels[0]:
            self.gui_point.value = labels[0]  # its update shows it
        else:
            self._job_point(labels[0])

    def _job_point(self, label: str) -> None:
        point = next((p for p in self._points if p["label"] == label), None)
        if point is None:
            return
        source = f"{self._source}, settings {point['hash'][:12]} ({label})"
        self.ui.app.show_population(point["rows"], point["without"], source)
        self.gui_status.content = (
            f"✔ Fig 15 (rerun, population tab) shows {md_escape(source)}; saving a curation "
            "shows the curated trials again"
        )

    def _job_curated(self) -> None:
        rows = self.ui.app.update_population()
        self.gui_status.content = f"✔ Fig 15 shows the curated trials ({len(rows)} with weights)"
