"""The rerun web viewer of ``oidviz serve`` as a user sees it, in real headless Chromium.

The viewer draws everything on one canvas, so these tests read its state through the page's
``window._handle`` (the bundled viewer's ``WebHandle``): ``save_blueprint()`` returns the
*active* blueprint (the tab, timeline and layout the user has) and ``save_recording()`` the
data the viewer holds, both as RRD bytes that rerun's ``RrdReader`` reads back. Tabs are found
by clicking along the tab bar and asking the blueprint which tab became active; screenshots
of every tab go to ``test-artifacts/``.
"""

from __future__ import annotations

import base64
import re
import time

import numpy as np
import pytest

from ..app_rrd import (
    ServeProcess,
    active_tab,
    blueprint_tabs,
    latest_static,
    read_blueprint,
    read_chunks,
    settings_versions,
    tab_views,
    view_entities,
)
from .test_browser import (
    TIMEOUT,
    copy_dataset,
    crop_fractions_with_weights,
    drag_thumb,
    open_app,
    pick_trial,
    settled_crop,
    shown_crop,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# Longer than test_browser's: the viewer's software rendering shares the 2 cores with the app.
TIMEOUT_VIEWER = 3 * TIMEOUT

TRIAL_TABS = ["body states + criteria", "wing kinematics", "identified model", "K̂ Q̂ R̂"]
ALL_TABS = TRIAL_TABS + ["micro-quadrotor", "population (Fig 15)"]
KQR = "K̂ Q̂ R̂"


def _png(page) -> np.ndarray:
    cv2 = pytest.importorskip("cv2")
    return cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_COLOR)


# RRD bytes out of the page as base64 (a JSON array of numbers is slow for megabytes).
_SAVE_JS = """(what) => {
    const b = what === "blueprint" ? window._handle.save_blueprint()
                                   : window._handle.save_recording();
    let s = "";
    for (let i = 0; i < b.length; i += 0x8000) {
        s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));
    }
    return btoa(s);
}"""


def _save(viewer, what: str, tmp_path):
    path = tmp_path / f"{what}-{time.monotonic_ns()}.rrd"
    path.write_bytes(base64.b64decode(viewer.evaluate(_SAVE_JS, what)))
    return path


def active_blueprint(viewer, tmp_path) -> dict:
    """The viewer's active blueprint (``WebHandle.save_blueprint``), parsed."""
    return read_blueprint(_save(viewer, "blueprint", tmp_path))


def viewer_store(viewer, tmp_path):
    """The data the viewer holds (``WebHandle.save_recording``), written to an ``.rrd``."""
    return _save(viewer, "recording", tmp_path)


def open_viewer(ctx, url: str, tmp_path, tab_names=ALL_TABS):
    """Open the web viewer and wait until its active blueprint has the tabs ``tab_names``."""
    viewer = ctx.new_page()  # the context has the app's 1400 x 1000 viewport
    viewer.set_default_timeout(TIMEOUT_VIEWER)
    viewer.goto(url)
    viewer.wait_for_function("() => window._handle !== undefined")
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            bp = active_blueprint(viewer, tmp_path)
            if [n for n, _ in blueprint_tabs(bp)] == list(tab_names):
                viewer.wait_for_timeout(3000)  # let the first frames with data render
                return viewer
        except Exception:  # noqa: BLE001 - blueprint not there yet
            pass
        viewer.wait_for_timeout(1000)
    raise AssertionError("the rerun viewer never showed the trial's blueprint")


def find_tabs(viewer, tab_names=ALL_TABS) -> dict[str, tuple[float, float]]:
    """Where each tab title is, from a screenshot of the tab bar: ``{tab name: (x, y)}``.

    Titles are runs of icon and text pixels (gaps within a title are a few pixels, between
    titles more than 10); a selected tab is a run of the highlight colour.
    The runs, left to right, are the tabs in the blueprint's order.
    """
    img = _png(viewer).astype(int)
    w = img.shape[1]
    band = img[34:64, : int(0.85 * w)]  # under the top panel; right-hand icons left out
    bg = np.median(band.reshape(-1, 3), axis=0)
    spread = band.max(axis=2) - band.min(axis=2)
    pill = spread > 80  # the active tab's saturated background
    ink = (np.abs(band - bg).max(axis=2) > 50) & ~pill
    y = 34 + int(np.argmax((ink | pill).sum(axis=1)))
    runs = []
    for mask, gap in ((ink.any(axis=0), 10), (pill.sum(axis=0) > 5, 2)):
        cols = np.flatnonzero(mask)
        if cols.size == 0:
            continue
        start = None
        for a, b in zip(cols, np.r_[cols[1:], 10**6], strict=True):
            start = a if start is None else start
            if b - a > gap:
                if a - start > 6:  # not a stray pixel
                    runs.append((start + a) / 2)
                start = None
    runs.sort()
    assert len(runs) == len(tab_names), f"found {len(runs)} tab titles at x = {runs}"
    return {name: (float(x), float(y)) for name, x in zip(tab_names, runs, strict=True)}


def show_tab(viewer, tabs, name: str, tmp_path) -> None:
    # The viewer (software-rendered wasm) can miss a click while it is busy drawing under
    # load: click again, up to three times, each followed by 5 s of polling.
    for _ in range(3):
        viewer.mouse.click(*tabs[name])
        for _ in range(20):
            viewer.wait_for_timeout(250)
            if active_tab(active_blueprint(viewer, tmp_path)) == name:
                break
        else:
            continue
        break
    assert active_tab(active_blueprint(viewer, tmp_path)) == name
    viewer.wait_for_timeout(2500)  # software rendering of the new tab


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower().replace("̂", "")).strip("-")


def bar_pixels(img: np.ndarray) -> tuple[float, float]:
    """Share of bar pixels in the two bar views of the K̂ Q̂ R̂ tab (Q̂ left, R̂ right): the top
    3/8 of the viewport (row shares 3:3:2) below the view titles, legend corner left out.

    The empty chart is its background colour (the most common one in the region) with grey
    grid lines and text; a pixel counts as bar when it is coloured (channels differ by > 30:
    rerun's palette has muted colours, e.g. the brown of R̂'s β_c bar, (169, 129, 120), whose
    channels differ by 49) and far from that background (> 60 in some channel).
    """
    h, w = img.shape[:2]
    top, bottom = 66, h - 34  # under the tab bar, above the collapsed time panel
    y1 = top + 3 * (bottom - top) // 8
    half = w // 2
    shares = []
    for x0, x1 in ((60, half - 200), (half + 60, w - 200)):
        region = img[top + 30 : y1 - 30, x0:x1].astype(int)
        flat = region.reshape(-1, 3)
        colours, counts = np.unique(flat, axis=0, return_counts=True)
        bg = colours[np.argmax(counts)]
        coloured = (region.max(axis=2) - region.min(axis=2)) > 30
        far = np.abs(region - bg).max(axis=2) > 60
        shares.append(float((coloured & far).mean()))
    return shares[0], shares[1]


def wait_for_analysis(viewer, trial_id: str, version: int, tmp_path, timeout: float = 600.0):
    """Wait until the viewer holds analysis ``version`` (it ingests the stream at its own
    pace: under software rendering on a loaded machine it can lag by minutes); return the
    path of what it holds then."""
    deadline = time.monotonic() + timeout
    while True:
        held = viewer_store(viewer, tmp_path)
        text = latest_static(
            read_chunks(held), f"/trial/{trial_id}/oid/values", "TextDocument:text"
        )
        if text is not None and f"analysis v{version}" in text[0]:
            return held
        assert time.monotonic() < deadline, f"viewer still at {text and text[0][:40]!r}"
        viewer.wait_for_timeout(10_000)


def curate_and_save(page, trial_id: str) -> None:
    page.get_by_text("curated (use in population)").click()
    page.get_by_role("button", name="save curation").click()
    page.get_by_text(re.compile(rf"saved {re.escape(trial_id)}")).wait_for()


def live_version(ent: str) -> int | None:
    m = re.search(r"/v(\d+)$", ent)
    return None if m is None else int(m.group(1))


def test_every_tab_shows_data_after_crop_change(browser, small_dataset, tmp_path, artifacts):
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.io import read_summary

    tid = read_summary(dataset)[1]["trial_id"]
    f_end, _ = crop_fractions_with_weights(dataset, tid)
    srv = ServeProcess(dataset, tmp_path / "sessions")
    try:
        ctx, page = open_app(browser, srv.url)
        page.set_default_timeout(TIMEOUT_VIEWER)
        pick_trial(page, tid)
        drag_thumb(page, 1, f_end)
        version, crop = settled_crop(page, tid)
        curate_and_save(page, tid)  # Fig 15 then has this trial
        version, crop = settled_crop(page, tid, after_version=version - 1)  # a cold re-solve?
        viewer = open_viewer(ctx, srv.info["rerun"], tmp_path)
        wait_for_analysis(viewer, tid, version, tmp_path)
        tabs = find_tabs(viewer)
        shots = {}
        for name in ALL_TABS:
            show_tab(viewer, tabs, name, tmp_path)
            path = artifacts / f"viewer-tab-{ALL_TABS.index(name) + 1}-{slug(name)}.png"
            viewer.screenshot(path=str(path))
            shots[name] = _png(viewer)
        bp = active_blueprint(viewer, tmp_path)
        held = viewer_store(viewer, tmp_path)
        ctx.close()
    finally:
        code = srv.stop()
    assert code == 0, "".join(srv.lines)
    # The K̂ Q̂ R̂ tab draws bars (the analysed crop gives Q̂/R̂, crop_fractions_with_weights).
    q_share, r_share = bar_pixels(shots[KQR])
    assert q_share > 0.02 and r_share > 0.02, (q_share, r_share)
    # Every view of every tab shows data on the timeline the blueprint selects, in the
    # session file and in what the viewer holds; what does not show is an older analysis.
    assert bp["timeline"] == "time"
    latest = max(settings_versions(_rrd_dict(srv.session_path), tid))
    assert latest == version
    for source in (srv.session_path, held):
        chunks = read_chunks(source)
        for name, tab_id in blueprint_tabs(bp):
            for view in tab_views(bp, tab_id):
                ents = view_entities(chunks, view, bp["timeline"])
                shown = [e for e, s in ents.items() if s == "data"]
                assert shown, (source.name, name, view["name"], ents)
                bad = {e: s for e, s in ents.items() if s not in ("data", "retired")}
                assert not bad, (name, view["name"], bad)
                for e in shown:  # live per-analysis leaves belong to one analysis each
                    v = live_version(e)
                    assert v is None or v <= latest, e
                if view["cls"] == "TimeSeries" and "/model/" in str(view["origin"]):
                    assert {live_version(e) for e in shown} == {latest}, (view["name"], shown)


def _rrd_dict(path):
    from ..app_rrd import read_rrd

    return read_rrd(path)


def test_viewer_stays_on_its_tab_through_three_crop_drags(
    browser, small_dataset, tmp_path, artifacts
):
    dataset = copy_dataset(small_dataset, tmp_path)
    from oidviz.io import read_summary

    tid = read_summary(dataset)[1]["trial_id"]
    f_end, f_start = crop_fractions_with_weights(dataset, tid)
    srv = ServeProcess(dataset, tmp_path / "sessions")
    try:
        ctx, page = open_app(browser, srv.url)
        page.set_default_timeout(TIMEOUT_VIEWER)
        pick_trial(page, tid)
        version = 0
        viewer = open_viewer(ctx, srv.info["rerun"], tmp_path)
        tabs = find_tabs(viewer)
        show_tab(viewer, tabs, KQR, tmp_path)
        before = active_blueprint(viewer, tmp_path)
        assert active_tab(before) == KQR
        for index, frac in ((1, f_end), (0, f_start), (1, f_end - 0.04)):
            drag_thumb(page, index, frac)
            version, crop = shown_crop(page, tid, after_version=version)
        version, crop = settled_crop(page, tid, after_version=version - 1)
        held = wait_for_analysis(viewer, tid, version, tmp_path)
        after = active_blueprint(viewer, tmp_path)
        viewer.screenshot(path=str(artifacts / "viewer-kqr-after-three-drags.png"))
        img = _png(viewer)
        ctx.close()
    finally:
        code = srv.stop()
    assert code == 0, "".join(srv.lines)
    # Still on the tab the user chose, on the same timeline, with the same layout: three
    # recomputes changed nothing of the active blueprint.
    assert active_tab(after) == KQR
    assert after == before
    # Showing the newest analysis only: the viewer's own data says v<latest> everywhere.
    logged = settings_versions(_rrd_dict(srv.session_path), tid)
    latest = max(logged)
    assert latest == version, (latest, version)
    chunks = read_chunks(held)
    values = latest_static(chunks, f"/trial/{tid}/oid/values", "TextDocument:text")
    assert f"analysis v{latest}" in values[0]
    K = latest_static(chunks, f"/trial/{tid}/oid/K_hat", "Tensor:data")
    K_shown = np.asarray(K[0]["buffer"], float).reshape(3, 4)
    np.testing.assert_allclose(K_shown, logged[latest]["K_hat"], rtol=1e-12)
    bp = read_blueprint(srv.session_path)
    for _name, tab_id in blueprint_tabs(bp):
        for view in tab_views(bp, tab_id):
            if view["cls"] != "TimeSeries" or "/model/" not in str(view["origin"]):
                continue
            ents = view_entities(chunks, view, "time")
            shown = {live_version(e) for e, s in ents.items() if s == "data"}
            assert shown == {latest}, (view["name"], ents)
            assert all(live_version(e) < latest for e, s in ents.items() if s == "retired")
    if logged[latest]["Q_rel"] is not None:
        assert min(bar_pixels(img)) > 0.02
