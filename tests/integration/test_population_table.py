"""The Population tab in real Chromium: a results table opened by path, a settings point
picked, Fig 15 in the .rrd shows that point's rows; a path outside the allowed folders is
refused in words and nothing is read."""

from __future__ import annotations

import copy
import json
import re
import shutil

import pytest

from oidviz.batch.table import write_rows
from oidviz.cli import main

from ..app_rrd import ServeProcess, latest_static, read_chunks
from .test_browser import open_app

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_population_tab_shows_a_results_tables_settings_point(browser, small_dataset, tmp_path):
    ds = tmp_path / "d.h5"
    shutil.copy(small_dataset, ds)
    rows_path = tmp_path / "rows.json"
    assert main(["analyze", str(ds), "--route", "direct", "--out", str(rows_path), "--quiet"]) == 0
    rows = json.loads(rows_path.read_text())
    other = copy.deepcopy(rows)
    for r in other:  # a sweep's second point (pitch tolerance 0.2 rad)
        r["settings"]["criteria"]["pitch_tol"] = 0.2
        r["settings_hash"] = "f" * 64
    other[0].update(u0=0.35, Q_rel=[0.1, 0.5, 0.3, 0.1], R_rel=[0.5, 0.25, 0.25])
    write_rows(tmp_path / "sweep.json", rows + other)
    srv = ServeProcess(ds, tmp_path / "sessions")
    try:
        ctx, page = open_app(browser, srv.url)
        page.get_by_text("Population", exact=True).click()
        page.locator("input:visible").first.fill("sweep.json")
        page.get_by_role("button", name="open table").click()
        page.get_by_text(
            re.compile(r"Fig 15 \(rerun, population tab\) shows sweep\.json")
        ).wait_for()
        page.get_by_role("combobox", name="settings point").click()
        page.get_by_text(re.compile(r"pitch_tol 11\.46°: 1 of")).last.click()
        page.get_by_text(re.compile(r"settings ffffffffffff \(pitch_tol 11\.46°")).wait_for()
        page.locator("input:visible").first.fill("/etc/passwd")
        page.get_by_role("button", name="open table").click()
        page.get_by_text(re.compile("outside the folders the app reads files from")).wait_for()
        ctx.close()
    finally:
        assert srv.stop() == 0
    rrd = next((tmp_path / "sessions").glob("*.rrd"))
    text = latest_static(read_chunks(rrd), "/population/report", "TextDocument:text")[0]
    assert "from sweep.json, settings ffffffffffff" in text
    assert f"| {other[0]['trial_id']} | 350 | 0.1 | 0.5 | 0.3 | 0.1 | 0.5 | 0.25 | 0.25 |" in text


def test_pool_button_fits_one_controller_for_the_curated_trials(browser, small_dataset, tmp_path):
    # A trial curated in the browser, then "pool the curated trials" (shared noise levels):
    # the tab says what was pooled, and Fig 15's report in the .rrd has the pooled table.
    from oidviz.io import read_summary

    from .test_browser import drag_thumb, pick_trial, settled_crop

    ds = tmp_path / "d.h5"
    shutil.copy(small_dataset, ds)
    tid = read_summary(ds)[1]["trial_id"]
    srv = ServeProcess(ds, tmp_path / "sessions")
    try:
        ctx, page = open_app(browser, srv.url)
        pick_trial(page, tid)
        drag_thumb(page, 1, 0.6)
        settled_crop(page, tid)
        page.get_by_text("curated (use in population)").click()
        page.get_by_role("button", name="save curation").click()
        page.get_by_text(re.compile(r"✔ saved: crop")).wait_for()
        page.get_by_text("Population", exact=True).click()
        page.get_by_role("combobox", name="noise levels").click()
        page.get_by_role("option", name="shared").click()
        page.get_by_role("button", name="pool the curated trials").click()
        page.get_by_text(re.compile(r"✔ pooled 1 segment\(s\)")).wait_for()
        ctx.close()
    finally:
        assert srv.stop() == 0, "".join(srv.lines)
    rrd = next((tmp_path / "sessions").glob("*.rrd"))
    text = latest_static(read_chunks(rrd), "/population/report", "TextDocument:text")[0]
    assert "## pooled controller" in text and "noise levels shared" in text
    assert "| pooled |" in text and f"| {tid} |" in text
