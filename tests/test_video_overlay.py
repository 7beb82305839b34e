"""A trial's video and its pose drawn on it (oidviz.video.overlay)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import cv2
import numpy as np
import pytest

from oidviz.io import load_dataset
from oidviz.video.overlay import trial_video, video_folder, zoomed_overlay
from oidviz.video.recording import RecordingError, open_recording
from oidviz.video.render import true_poses, write_render

N_FRAMES = 24


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A 24-frame, 160 px rendering of a synthetic trial, and its true trial naming it."""
    from oidviz.synth import SynthConfig, generate_trial

    cfg = SynthConfig(n_frames=1500, trigger_frame=1400, escape_fraction=0.0)
    clean, _ = true_poses(generate_trial(7, 0, cfg, straight=False))
    root = tmp_path_factory.mktemp("overlay")
    write_render(root / "rec", clean, frames=(300, 300 + N_FRAMES), size=160, fov=0.010, seed=1)
    (truth,) = load_dataset(root / "rec" / "truth.h5")
    trial = dataclasses.replace(
        truth, provenance={**truth.provenance, "recording": "rec", "frames": [0, N_FRAMES]}
    )
    return root, trial


def _dark_share(img: np.ndarray, polygon: np.ndarray) -> float:
    mask = np.zeros(img.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(polygon).astype(np.int32)], 1)
    return float(np.mean(img[mask > 0] < 100))


def test_true_pose_outlines_cover_the_rendered_silhouettes(rendered):
    """The renderer draws the body from the same occluding contour (Hartley & Zisserman 2003,
    Sect 8.3), so the true pose's body polygon lies on the dark body in every view; the same
    polygon moved by its own length does not."""
    root, trial = rendered
    video = trial_video(trial, root / "d.h5")
    assert video.cameras == ["cam_x", "cam_y", "cam_z"]
    for k in (0, N_FRAMES // 2, N_FRAMES - 1):
        for img, parts in zip(video.images(k), video.outlines(k), strict=True):
            assert set(parts) == {"body", "left", "right"}
            body = parts["body"]
            assert _dark_share(img, body) > 0.85
            shift = np.ptp(body, axis=0).max()
            assert _dark_share(img, body + [shift, shift]) < 0.3


def test_windowed_frames_equal_a_front_to_back_decode(rendered):
    """Frames asked in a random order (several windows, backwards and forwards) are those of
    one sequential pass over the recording."""
    root, trial = rendered
    video = trial_video(trial, root / "d.h5")
    seq = [imgs for _, imgs in open_recording(root / "rec").frames()]
    order = np.random.default_rng(0).permutation(N_FRAMES)
    for k in [*order, N_FRAMES - 1, 0]:
        for a, b in zip(video.images(int(k)), seq[int(k)], strict=True):
            assert np.array_equal(a, b), k


def test_untracked_frame_draws_nothing_and_shows_the_whole_frame(rendered):
    root, trial = rendered
    q = np.array(trial.q_body, float)
    q[5] = np.nan
    video = trial_video(dataclasses.replace(trial, q_body=q), root / "d.h5")
    assert video.outlines(5) == [{}, {}, {}]
    rgb, (u0, v0, side) = zoomed_overlay(video.images(5)[0], {}, 120)
    assert rgb.shape == (120, 120, 3) and (u0, v0, side) == (0, 0, 160)
    # a tracked frame: the window is centred on the body and holds every drawn point
    parts = video.outlines(6)[0]
    _, (u0, v0, side) = zoomed_overlay(video.images(6)[0], parts, 120)
    pts = np.vstack(list(parts.values()))
    inside = (pts >= [u0, v0]) & (pts <= [u0 + side, v0 + side])
    assert side < 160 and inside.mean() > 0.95


def test_trial_without_recording_has_no_video(rendered):
    _, trial = rendered
    bare = dataclasses.replace(trial, provenance={"generator": "x"})
    assert video_folder(bare, None) is None and trial_video(bare, None) is None
    assert trial_video(trial, rendered[0] / "d.h5").quality(0) == {}  # not tracked


def test_bad_recordings_name_the_file(rendered, tmp_path):
    root, trial = rendered
    rec = tmp_path / "rec"
    shutil.copytree(root / "rec", rec)
    ds = tmp_path / "d.h5"

    def with_prov(**kw):
        return dataclasses.replace(trial, provenance={**trial.provenance, **kw})

    # the trial's frames and the recording disagree in count, range or rate
    with pytest.raises(RecordingError, match=r"render\.json: frames 0:20 are 20 frames, trial"):
        trial_video(with_prov(frames=[0, 20]), ds)
    with pytest.raises(RecordingError, match=r"names frames 10:34, the recording has 24"):
        trial_video(with_prov(frames=[10, 34]), ds)
    with pytest.raises(RecordingError, match=r"provenance frames must be \[start, stop\]"):
        trial_video(with_prov(frames="all"), ds)
    meta = json.loads((rec / "render.json").read_text())
    (rec / "render.json").write_text(json.dumps({**meta, "frame_rate_hz": 6000.0}))
    with pytest.raises(RecordingError, match=r"frame rate 6000 Hz, trial .* has 7500 Hz"):
        trial_video(trial, ds)
    (rec / "render.json").write_text(json.dumps(meta))
    # a missing folder, a missing camera video
    with pytest.raises(RecordingError, match=r"elsewhere: not a folder"):
        trial_video(with_prov(recording="elsewhere"), ds)
    (rec / "cam_y.mkv").unlink()
    with pytest.raises(RecordingError, match=r"cam_y\.mkv: missing video of camera cam_y"):
        trial_video(trial, ds)


def test_tracked_trial_names_its_recording_relative_to_the_output(rendered, tmp_path):
    """``oidviz track`` records the folder relative to the file it writes, so the two can be
    moved together and the app still finds the video."""
    from oidviz.cli import main

    root, _ = rendered
    out = tmp_path / "sub" / "t.h5"
    out.parent.mkdir()
    assert main(["track", str(root / "rec"), "--out", str(out), "--frames", "0:4", "--json"]) == 0
    (tracked,) = load_dataset(out)
    assert not tracked.provenance["recording"].startswith("/")
    video = trial_video(tracked, out)
    assert video.folder.resolve() == (root / "rec").resolve()
    assert video.images(0)[0].shape == (160, 160) and video.start == 0
    # the tracker's per-frame residuals, as the app's camera panel shows them
    q = tracked.provenance["quality"]
    for k in range(4):
        got = video.quality(k)
        for key in ("fit_residual_px", "body_residual_px"):
            want = q[key][k]
            assert got[key] == want or (want is None and np.isnan(got[key]))
    assert json.loads((root / "rec" / "render.json").read_text())["container_frame_rate_hz"] == 1000
