"""A trial with video in ``oidviz serve``, as a user sees it in real headless Chromium.

The trial is a rendered window of a generated trial (``oidviz render``) whose provenance names
the recording folder, so the app shows each camera's frame with the trial's pose drawn on it
(:mod:`oidviz.app.video_panel`). The test scrubs to two times, reads the three images the viser
page shows back through a canvas, and compares them with the frames and outlines computed here
from the files (:func:`oidviz.video.overlay.zoomed_overlay`); then it opens the rerun viewer's
"video" tab, checks what it draws, and reads the frames back from the session ``.rrd``.
Screenshots go to ``test-artifacts/``.
"""

from __future__ import annotations

import base64
import dataclasses
import re

import numpy as np
import pytest

from ..app_rrd import ServeProcess, read_chunks
from .test_browser import TIMEOUT, open_app
from .test_viewer import TRIAL_TABS, _png, find_tabs, open_viewer, show_tab

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VIDEO_TABS = [*TRIAL_TABS, "video", "micro-quadrotor", "population (Fig 15)"]
N_FRAMES = 48
FRAMES = (3, 40)  # the two scrubber positions (trial frames)

# Each <img> of the page drawn onto a canvas and returned as a PNG data URL.
_IMAGES_JS = """() => Array.from(document.querySelectorAll('img'))
    .filter(im => im.naturalWidth === im.naturalHeight && im.naturalWidth > 200)
    .map(im => {
        const c = document.createElement('canvas');
        c.width = im.naturalWidth; c.height = im.naturalHeight;
        c.getContext('2d').drawImage(im, 0, 0);
        return c.toDataURL('image/png');
    })"""


@pytest.fixture(scope="module")
def video_dataset(small_dataset, tmp_path_factory):
    """One trial of ``N_FRAMES`` rendered frames (3 cameras, 384 px) naming its recording."""
    from oidviz.io import load_dataset, read_summary, save_dataset

    root = tmp_path_factory.mktemp("video")
    tid = read_summary(small_dataset)[1]["trial_id"]
    from oidviz.cli import main

    code = main(
        ["render", str(small_dataset), "--trial", tid, "--out", str(root / "rec"),
         "--frames", f"300:{300 + N_FRAMES}", "--size", "384", "--fov-mm", "24", "--seed", "1"]
    )  # fmt: skip
    assert code == 0
    (truth,) = load_dataset(root / "rec" / "truth.h5")
    trial = dataclasses.replace(
        truth,
        trial_id=f"{tid}-video",
        provenance={**truth.provenance, "recording": "rec", "frames": [0, N_FRAMES]},
    )
    path = root / "video.h5"
    save_dataset(path, [trial])
    return path, trial


def _shown_images(page) -> list[np.ndarray]:
    import cv2

    out = []
    for url in page.evaluate(_IMAGES_JS):
        png = base64.b64decode(url.split(",", 1)[1])
        bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(float))
    return out


def _set_time(page, t: float) -> None:
    """Type ``t`` into the number box of the 3D scene's time slider."""
    row = page.get_by_text("time (s)", exact=True).locator("xpath=ancestor::div[3]")
    box = row.locator("input").last
    box.fill(f"{t:.6f}")
    box.press("Enter")


def test_video_frame_and_overlay_at_two_scrubber_times(browser, video_dataset, tmp_path, artifacts):
    from oidviz.app.video_panel import PANEL_PX
    from oidviz.video.overlay import OVERLAY_COLORS, trial_video, zoomed_overlay

    dataset, trial = video_dataset
    video = trial_video(trial, dataset)
    assert video.cameras == ["cam_x", "cam_y", "cam_z"]
    expected = {
        k: [zoomed_overlay(im, p, PANEL_PX)[0].astype(float)
            for im, p in zip(video.images(k), video.outlines(k), strict=True)]
        for k in FRAMES
    }  # fmt: skip
    srv = ServeProcess(dataset, tmp_path / "sessions")
    shown = {}
    try:
        ctx, page = open_app(browser, srv.url)
        page.get_by_role("combobox", name="trial").click()
        page.get_by_role("option", name=re.compile(re.escape(trial.trial_id))).click()
        page.get_by_text(re.compile(r"rec`?: 3 cameras|frame 0 \(recording frame 0\)")).wait_for()
        for k in FRAMES:
            _set_time(page, float(trial.t[k]))
            page.get_by_text(f"frame {k} (recording frame {k})", exact=False).wait_for(
                timeout=TIMEOUT
            )
            page.wait_for_timeout(1500)  # the image messages follow the text
            page.get_by_text("camera frames at the scrubber time").scroll_into_view_if_needed()
            page.screenshot(path=str(artifacts / f"app-video-frame-{k}.png"), full_page=True)
            shown[k] = _shown_images(page)
        viewer = open_viewer(ctx, srv.info["rerun"], tmp_path, VIDEO_TABS)
        tabs = find_tabs(viewer, VIDEO_TABS)
        show_tab(viewer, tabs, "video", tmp_path)
        viewer.screenshot(path=str(artifacts / "viewer-video.png"))
        view_png = _png(viewer)
        ctx.close()
    finally:
        code = srv.stop()
    assert code == 0, "".join(srv.lines)

    # The page shows, per camera, the frame at the scrubber time with the pose drawn on it:
    # each image matches this frame's expected image (JPEG error only) far better than the
    # other time's, and the two times differ (the wings move ~100 deg in 37 frames).
    for k, other in (FRAMES, FRAMES[::-1]):
        assert len(shown[k]) == 3, len(shown[k])
        for c in range(3):
            same = np.abs(shown[k][c] - expected[k][c]).mean()
            wrong = np.abs(shown[k][c] - expected[other][c]).mean()
            assert same < 4.0, (k, c, same)
            assert wrong > 2 * same, (k, c, same, wrong)
    # The outlines are drawn on the page's images: where the expected image's lines differ from
    # the bare frame, the page's pixels are the lines' (JPEG-blurred), not the frame's.
    import cv2

    for c, (im, p) in enumerate(
        zip(video.images(FRAMES[1]), video.outlines(FRAMES[1]), strict=True)
    ):
        _, (u0, v0, side) = zoomed_overlay(im, p, PANEL_PX)
        bare = cv2.resize(im[v0 : v0 + side, u0 : u0 + side], (PANEL_PX, PANEL_PX),
                          interpolation=cv2.INTER_AREA)  # fmt: skip
        bare = cv2.cvtColor(bare, cv2.COLOR_GRAY2RGB).astype(float)
        lines = np.abs(expected[FRAMES[1]][c] - bare).max(axis=2) > 60
        assert lines.sum() > 100, (c, lines.sum())
        to_lines = np.abs(shown[FRAMES[1]][c] - expected[FRAMES[1]][c])[lines].mean()
        to_bare = np.abs(shown[FRAMES[1]][c] - bare)[lines].mean()
        assert to_lines < 0.5 * to_bare, (c, to_lines, to_bare)
    body = np.array(OVERLAY_COLORS["body"], float)

    # The rerun viewer's "video" tab draws the frames (dark fly on a bright backlight) with the
    # outlines: body-yellow pixels below the tab bar.
    img = view_png[70:-40].astype(int)[..., ::-1]  # BGR -> RGB
    yellow = (np.abs(img - body).max(axis=2) < 50).sum()
    assert yellow > 30, yellow

    # The session file holds each scrubbed frame once per camera on the ``time`` timeline
    # (and the frame shown when the trial opened), and the outlines beside them.
    chunks = read_chunks(srv.session_path)
    for cam in video.cameras:
        base = f"/trial/{trial.trial_id}/video/{cam}"
        times = sorted(
            t
            for ch in chunks
            if ch["entity"] == f"{base}/frame" and "time" in ch["index"]
            for t in ch["index"]["time"]
        )
        assert len(times) == len(set(times)) <= 3, (cam, times)
        for k in FRAMES:
            assert np.min(np.abs(np.array(times) - float(trial.t[k]) * 1e9)) < 2, (cam, k, times)
        assert any(ch["entity"] == f"{base}/model" for ch in chunks), cam
