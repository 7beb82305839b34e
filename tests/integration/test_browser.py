"""End-to-end tests of ``oidviz serve`` in real headless Chromium (Debian package + playwright).

Each test starts the app on a small generated dataset in a subprocess on free ports, drives
the viser GUI like a user (dropdown, multi-slider drag, checkbox, buttons, file upload), then
stops the server with SIGTERM and reads the session ``.rrd`` back with rerun's RrdReader and
the project file with :class:`oidviz.app.project.Project`.
"""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from ..app_rrd import ServeProcess, read_rrd, settings_versions

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TIMEOUT = 120_000  # ms; generous: software rendering on a 2-core machine shared by others


def open_app(browser, url):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = ctx.new_page()
    page.set_default_timeout(TIMEOUT)
    page.goto(url)
    page.get_by_role("combobox", name="trial").wait_for()
    return ctx, page


def pick_trial(page, trial_id: str) -> None:
    page.get_by_role("combobox", name="trial").click()
    page.get_by_role("option", name=re.compile(re.escape(trial_id))).click()
    page.get_by_text(re.compile(rf"version: v\d+ \(rerun trial/{re.escape(trial_id)}/")).wait_for()


def drag_thumb(page, index: int, frac: float) -> None:
    """Drag crop-slider thumb ``index`` to ``frac`` of the track, like a mouse user."""
    thumb = page.locator(".multi-slider-thumb").nth(index)
    thumb.scroll_into_view_if_needed()
    track = page.locator(".multi-slider-track").first.bounding_box()
    box = thumb.bounding_box()
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + box["width"] / 2, y)
    page.mouse.down()
    page.mouse.move(track["x"] + frac * track["width"], y, steps=12)
    page.mouse.up()


def shown_crop(page, trial_id: str, after_version: int = 0) -> tuple[int, tuple[float, float]]:
    """Wait for a *manual* crop result newer than ``after_version`` that answers the tab's
    latest request (the status panel says "up to date": no newer crop is queued behind the
    other tab's work, and it is not the fast-stages preview) with a cold-solved Q̂/R̂;
    return (version, crop)."""
    pat = re.compile(r"version: v(\d+) \(rerun trial/" + re.escape(trial_id))
    crop_pat = re.compile(r"crop: manual ([0-9.]+)–([0-9.]+) s")

    def current():
        text = page.locator("body").inner_text()
        v, c = pat.search(text), crop_pat.search(text)
        return (int(v.group(1)), (float(c.group(1)), float(c.group(2)))) if v and c else None

    page.wait_for_function(
        """([vpat, cpat, after]) => {
            const t = document.body.innerText;
            const v = t.match(new RegExp(vpat)); const c = t.match(new RegExp(cpat));
            // and not a warm-started (provisional) Q̂/R̂: its cold re-solve follows at rest
            return v && c && parseInt(v[1]) > after && t.includes("up to date")
                && !t.includes("provisional");
        }""",
        arg=[pat.pattern, crop_pat.pattern, after_version],
    )
    got = current()
    assert got is not None
    return got


def settled_crop(page, trial_id: str, after_version: int = 0) -> tuple[int, tuple[float, float]]:
    """Like :func:`shown_crop`, but wait until no newer result arrives for 2 s.

    A drag sends many intermediate crops; the worker computes whichever is latest when it
    is free. "up to date" already excludes a shown intermediate crop whose successor is
    queued; the wait covers a last crop still in flight from the browser (its messages are
    throttled) when the previous one was answered.
    """
    got = shown_crop(page, trial_id, after_version)
    # 6 s: the tab's cold re-solve at rest (0.6 s after the last crop) replaces a
    # warm-started Q̂/R̂; under load it takes several seconds, and a 2 s window took the
    # provisional result for the settled one (Q̂/R̂ up to 97 % off a fresh cold solve).
    for _ in range(30):
        page.wait_for_timeout(6000)
        again = shown_crop(page, trial_id, got[0] - 1)
        if again == got:
            return got
        got = again
    raise AssertionError(f"results for {trial_id} did not settle: last {got}")


def expected_summary(dataset, trial_id, crop):
    """What the worker must have logged for this crop, computed here independently."""
    from oidviz.app import compute

    data = compute.TrialStore(dataset).get(trial_id)
    s = compute.gui_default_settings(data, crop)
    return compute.result_summary(compute.analyze(data, s), data, s)


def crop_fractions_with_weights(dataset, trial_id) -> tuple[float, float]:
    """Slider fractions (end, start) whose crops, and crops 4 ms either side, all give Q̂/R̂.

    The drag lands within a few pixels of the target, and with this synthetic trial about
    40% of crops give no weights (the inverse is infeasible), so aim where it is robust.
    """
    from oidviz.io import load_trial

    t = load_trial(dataset, trial_id).t
    t0, t1 = float(t[0]), float(t[-1])
    auto = expected_summary(dataset, trial_id, None)["segment"]

    def has_weights(crop):
        return expected_summary(dataset, trial_id, crop)["Q_rel"] is not None

    for fe in (0.62, 0.58, 0.66, 0.55, 0.7, 0.52):
        e = t0 + fe * (t1 - t0)
        if not all(has_weights((auto[0], e + d)) for d in (-0.004, 0.0, 0.004)):
            continue
        for fs in (0.15, 0.2, 0.1, 0.25, 0.3):
            s = t0 + fs * (t1 - t0)
            if s < e - 0.06 and all(has_weights((s + d, e)) for d in (-0.004, 0.0, 0.004)):
                return fe, fs
    pytest.fail(f"no crop pair of {trial_id} gives Q̂/R̂ robustly; regenerate the test dataset")


def copy_dataset(src, tmp_path):
    dst = tmp_path / src.name
    shutil.copy(src, dst)
    return dst


def test_pick_drag_crop_logs_new_qr(browser, small_dataset, tmp_path, artifacts):
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.io import read_summary

    tid = read_summary(dataset)[1]["trial_id"]
    f_end, f_start = crop_fractions_with_weights(dataset, tid)
    srv = ServeProcess(dataset, tmp_path / "sessions")
    try:
        ctx, page = open_app(browser, srv.url)
        pick_trial(page, tid)
        drag_thumb(page, 1, f_end)
        version, crop = shown_crop(page, tid)
        page.screenshot(path=str(artifacts / "app-crop.png"), full_page=True)
        # A second drag: a newer version for another crop.
        drag_thumb(page, 0, f_start)
        version2, crop2 = shown_crop(page, tid, after_version=version)
        # Micro-quadrotor page: R = 10 makes the design diag(Q)/R = [1, 1, 0.5, 0.1, 0.1]
        # (Eq 19's Q over the new R, analytic), recomputed live.
        page.get_by_role("tab", name="Micro-quadrotor").click()
        page.get_by_text(re.compile(r"mean Q/R error")).wait_for()
        r_box = page.get_by_label("R", exact=True)
        r_box.fill("10")
        r_box.press("Enter")
        page.get_by_text("Q/R design: [1, 1, 0.5, 0.1, 0.1]").wait_for()
        ctx.close()
    finally:
        code = srv.stop()
    assert code == 0, "".join(srv.lines)
    assert crop2 != crop
    logged = settings_versions(read_rrd(srv.session_path), tid)
    for v, c in ((version, crop), (version2, crop2)):
        assert v in logged, sorted(logged)
        got = logged[v]
        assert got["crop"] == pytest.approx(list(c), abs=6e-4)  # GUI shows 3 decimals
        want = expected_summary(dataset, tid, tuple(got["crop"]))
        assert got["status"] == want["status"]
        np.testing.assert_allclose(got["K_hat"], want["K_hat"], rtol=1e-9, atol=1e-12)
        # New Q̂/R̂ relative weights for the new crop, as computed independently here.
        assert got["Q_rel"] is not None and want["Q_rel"] is not None, (got, want)
        np.testing.assert_allclose(
            got["Q_rel"] + got["R_rel"],
            want["Q_rel"] + want["R_rel"],
            rtol=1e-6,
            err_msg=f"version {v}, crop {got['crop']}",
        )
    assert not np.allclose(logged[version]["K_hat"], logged[version2]["K_hat"])
    rrd = read_rrd(srv.session_path)
    designs = [e for e in rrd if e.startswith("/microquad/v") and e.endswith("/QR_design")]
    assert len(designs) >= 2  # Eq 19 at connect, then R = 10


def test_two_tabs_different_trials_at_once(browser, small_dataset, tmp_path):
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.app.project import Project, project_path_for
    from oidviz.io import read_summary

    t0, t1 = (s["trial_id"] for s in read_summary(dataset)[:2])
    srv = ServeProcess(dataset, tmp_path / "sessions", viewer=False)
    try:
        ca, pa = open_app(browser, srv.url)
        cb, pb = open_app(browser, srv.url)
        pick_trial(pa, t0)
        pick_trial(pb, t1)
        # Interleaved edits: both drags are in flight before either result is read.
        drag_thumb(pa, 1, 0.55)
        drag_thumb(pb, 0, 0.2)
        va, crop_a = settled_crop(pa, t0)
        vb, crop_b = settled_crop(pb, t1)
        for page in (pa, pb):
            page.get_by_text("curated (use in population)").click()
        pa.get_by_role("button", name="save curation").click()
        pb.get_by_role("button", name="save curation").click()
        pa.get_by_text(re.compile(rf"saved {re.escape(t0)}")).wait_for()
        pb.get_by_text(re.compile(rf"saved {re.escape(t1)}")).wait_for()
        # Each tab still shows its own trial.
        assert f"rerun trial/{t0}/" in pa.locator("body").inner_text()
        assert f"rerun trial/{t1}/" in pb.locator("body").inner_text()
        ca.close()
        cb.close()
    finally:
        assert srv.stop() == 0, "".join(srv.lines)
    path = project_path_for(dataset)
    json.loads(path.read_text())  # parses
    pr = Project(path)  # and validates
    ea, eb = pr.trial(t0), pr.trial(t1)
    assert ea["curated"] and eb["curated"]
    assert ea["settings"]["crop"] == pytest.approx(list(crop_a), abs=6e-4)
    assert eb["settings"]["crop"] == pytest.approx(list(crop_b), abs=6e-4)
    assert ea["segment"] is not None and eb["segment"] is not None, (ea, eb)


def test_bad_input_shows_message_and_server_survives(browser, small_dataset, tmp_path):
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.io import read_summary
    from oidviz.plants import microquad_position, save_plant

    t0, t1 = (s["trial_id"] for s in read_summary(dataset)[:2])
    wrong = save_plant(microquad_position(), tmp_path / "mq_plant.json")  # 5 states, 1 input
    srv = ServeProcess(dataset, tmp_path / "sessions", viewer=False)
    try:
        ctx, page = open_app(browser, srv.url)
        pick_trial(page, t0)
        upload = page.locator("input[type=file]").first
        upload.set_input_files(
            files=[{"name": "bad.json", "mimeType": "application/json", "buffer": b"{bad"}]
        )
        page.get_by_text(re.compile(r"'bad.json' rejected: .*not valid JSON")).first.wait_for()
        upload.set_input_files(str(wrong))
        page.get_by_text(re.compile(r"'mq_plant.json' rejected: .*\(5, 5\)")).first.wait_for()
        # A criterion out of range: named in the GUI's words, rejected, then corrected.
        speed = page.get_by_label("speed tol (frac)")
        speed.fill("0")
        speed.press("Enter")
        page.get_by_text("❌ error: speed tolerance (fraction) must be > 0, got 0").wait_for()
        speed.fill("0.1")
        speed.press("Enter")
        page.get_by_text(re.compile(r"version: v\d+ \(rerun trial/")).wait_for()
        # Collapse the crop to (near) zero length: the left thumb onto the right one.
        page.locator(".multi-slider-thumb").nth(1).scroll_into_view_if_needed()
        right = page.locator(".multi-slider-thumb").nth(1).bounding_box()
        track = page.locator(".multi-slider-track").first.bounding_box()
        drag_thumb(page, 0, (right["x"] + right["width"] / 2 - track["x"]) / track["width"])
        page.get_by_text(re.compile(r"zero-length|too short")).first.wait_for()
        # The server keeps running: another trial still analyses.
        pick_trial(page, t1)
        ctx.close()
    finally:
        assert srv.stop() == 0, "".join(srv.lines)


def test_saved_crop_survives_unsaved_drags_and_a_restart(browser, small_dataset, tmp_path):
    """Save a crop, drag on without saving, restart the server: the trial reopens on the
    curated crop ("saved"), the later crop is offered as an unsaved draft, and opening the
    draft shows it as "unsaved changes" without touching the curated record."""
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.app.project import Project, project_path_for
    from oidviz.io import read_summary

    tid = read_summary(dataset)[1]["trial_id"]
    srv = ServeProcess(dataset, tmp_path / "sessions", viewer=False)
    try:
        ctx, page = open_app(browser, srv.url)
        pick_trial(page, tid)
        drag_thumb(page, 1, 0.6)
        v1, crop1 = settled_crop(page, tid)
        page.get_by_text("curated (use in population)").click()
        page.get_by_role("button", name="save curation").click()
        page.get_by_text(re.compile(rf"saved {re.escape(tid)}")).wait_for()
        page.get_by_text(re.compile(r"✔ saved: crop")).wait_for()
        drag_thumb(page, 1, 0.85)  # not saved
        v2, crop2 = settled_crop(page, tid, v1)
        page.get_by_text(re.compile(r"● unsaved changes \(saved: crop")).wait_for()
        ctx.close()
    finally:
        assert srv.stop() == 0, "".join(srv.lines)
    assert crop2[1] > crop1[1] + 0.01, (crop1, crop2)
    pr = Project(project_path_for(dataset))
    assert pr.saved(tid)["settings"]["crop"] == pytest.approx(list(crop1), abs=6e-4)
    assert pr.saved(tid)["curated"] is True
    assert pr.draft(tid)["settings"]["crop"] == pytest.approx(list(crop2), abs=6e-4)

    srv = ServeProcess(dataset, tmp_path / "sessions-2", viewer=False)
    try:
        ctx, page = open_app(browser, srv.url)
        pick_trial(page, tid)
        _, reopened = settled_crop(page, tid)
        assert reopened == pytest.approx(crop1, abs=6e-4)  # the curated crop, not the draft
        page.get_by_text(re.compile(r"✔ saved: crop")).wait_for()
        draft = page.get_by_role("button", name=re.compile(r"open unsaved draft: crop"))
        draft.click()
        _, opened = settled_crop(page, tid)
        assert opened == pytest.approx(crop2, abs=6e-4)
        page.get_by_text(re.compile(r"● unsaved changes \(saved: crop")).wait_for()
        ctx.close()
    finally:
        assert srv.stop() == 0, "".join(srv.lines)
    # Reopening and opening the draft left the curated record as saved.
    again = Project(project_path_for(dataset)).saved(tid)
    assert again["settings"]["crop"] == pytest.approx(list(crop1), abs=6e-4)
