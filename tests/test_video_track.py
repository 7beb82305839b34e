"""Render -> track round trip and bad recordings (oidviz.video.track)."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from oidviz.video.render import true_poses, write_render
from oidviz.video.track import (
    RecordingError,
    TrackConfig,
    open_recording,
    track_recording,
    tracking_errors,
)

N_FRAMES = 16


@pytest.fixture(scope="module")
def clean_trial():
    from oidviz.synth import SynthConfig, generate_trial

    cfg = SynthConfig(n_frames=1500, trigger_frame=1400, escape_fraction=0.0)
    clean, _ = true_poses(generate_trial(7, 0, cfg, straight=False))
    return clean


@pytest.fixture(scope="module")
def recording(tmp_path_factory, clean_trial):
    # 160 x 160 px over 10 mm: the body is 50 px long, a wing 48 px
    out = tmp_path_factory.mktemp("render") / "rec"
    write_render(out, clean_trial, frames=(300, 300 + N_FRAMES), size=160, fov=0.010, seed=1)
    return out


@pytest.fixture(scope="module")
def tracked(recording):
    return track_recording(open_recording(recording))


def test_render_track_round_trip_errors(tracked):
    # Tolerances about twice the errors measured on this rendering (16 frames, 160 px,
    # noise SD 2, blur 0.8 px): position 0.012 mm, yaw 0.47, pitch 0.26, roll 3.6, stroke
    # 3.2 / 3.9, deviation 2.6 / 2.7, rotation 2.1 / 2.8 deg (left / right).
    e = tracking_errors(tracked)
    assert e["valid_fraction"] >= 0.9
    assert e["position_mm"]["rms"] < 0.03
    assert e["yaw_deg"]["rms"] < 1.0 and e["pitch_deg"]["rms"] < 0.6
    assert e["roll_deg"]["rms"] < 8.0
    for side in ("left", "right"):
        assert e[f"{side}_stroke_deg"]["rms"] < 8.0
        assert e[f"{side}_deviation_deg"]["rms"] < 6.0
        assert e[f"{side}_rotation_deg"]["rms"] < 6.0
    assert np.nanmax(tracked.fit_residual_px) < 1.0
    assert np.nanmax(tracked.body_residual_px) < 1.0
    trial = tracked.trial
    assert trial.n_frames == N_FRAMES
    assert len(trial.provenance["quality"]["fit_residual_px"]) == N_FRAMES
    # the tracked trial carries the rendered trial's truth on the same frames
    np.testing.assert_allclose(trial.t[0], 300 / 7500.0, rtol=1e-12)
    assert trial.ground_truth.x_true.shape == (N_FRAMES, 4)


def test_body_only_tracking(recording):
    res = track_recording(open_recording(recording), TrackConfig(fit_wings=False))
    assert res.body_measured.all()
    assert not res.trial.valid.any()  # wings unmeasured: invalid in the data model
    e = tracking_errors(res)
    # measured on this rendering: position 0.012 mm, yaw 0.47 deg, pitch 0.26 deg
    assert e["position_mm"]["rms"] < 0.03
    assert e["pitch_deg"]["rms"] < 1.0


def _copy(recording, tmp_path):
    dst = tmp_path / "rec"
    shutil.copytree(recording, dst)
    return dst


def test_missing_video_and_calibration(recording, tmp_path):
    d = _copy(recording, tmp_path)
    (d / "cam_y.mkv").unlink()
    with pytest.raises(RecordingError, match=r"cam_y\.mkv: missing video of camera cam_y"):
        open_recording(d)
    d2 = tmp_path / "rec2"
    shutil.copytree(recording, d2)
    meta = json.loads((d2 / "render.json").read_text())
    meta["cameras"][2] = "cam_w"
    (d2 / "render.json").write_text(json.dumps(meta))
    with pytest.raises(
        RecordingError, match=r"rig\.yaml: no calibration for camera\(s\) \['cam_w'\]"
    ):
        open_recording(d2)


def test_unreadable_video(recording, tmp_path):
    d = _copy(recording, tmp_path)
    (d / "cam_x.mkv").write_bytes(b"not a video at all" * 100)
    with pytest.raises(RecordingError, match=r"cam_x\.mkv: OpenCV cannot"):
        open_recording(d)


def test_frame_count_and_rate_mismatch(recording, tmp_path):
    d = _copy(recording, tmp_path)
    meta = json.loads((d / "render.json").read_text())
    meta["n_frames"] = N_FRAMES + 2
    (d / "render.json").write_text(json.dumps(meta))
    rec = open_recording(d)
    with pytest.raises(RecordingError, match=rf"cam_x\.mkv: ends after {N_FRAMES} frames"):
        for _ in rec.frames():
            pass
    meta["n_frames"] = N_FRAMES - 2
    (d / "render.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="has more frames than"):
        for _ in open_recording(d).frames():
            pass
    meta["n_frames"] = N_FRAMES
    meta["container_frame_rate_hz"] = 6000.0
    (d / "render.json").write_text(json.dumps(meta))
    with pytest.raises(
        RecordingError, match=r"frame rate 1000 Hz, render\.json container_frame_rate_hz is 6000"
    ):
        open_recording(d)


def _sequential(video) -> list:
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            return out
        out.append(img[..., 0] if img.ndim == 3 else img)


def test_frames_from_any_start_are_the_decoded_frames(recording, tmp_path):
    """A window read from frame k holds frame k of a front-to-back decode, on the container
    ``oidviz render`` writes (1000 frames/s: exact seeks) and on one declaring the true
    7500 frames/s (ms timestamps shared by frames: read from the first frame)."""
    d = _copy(recording, tmp_path)
    rec = open_recording(d)
    assert rec.exact_seek and rec.container_fps == 1000.0
    seq = [_sequential(v) for v in rec.videos]
    assert all(len(s) == N_FRAMES for s in seq)
    for k in range(N_FRAMES):
        ((i, imgs),) = list(rec.frames(k, k + 1))
        assert i == k
        for c, img in enumerate(imgs):
            assert np.array_equal(img, seq[c][k]), (k, c)
    # The same frames three times over (48) in a container at 7500 frames/s, render.json
    # naming no container rate: read from the first frame, still exact.
    seq = [3 * frames for frames in seq]
    for v, frames in zip(rec.videos, seq, strict=True):
        h, w = frames[0].shape
        wr = cv2.VideoWriter(str(v), cv2.VideoWriter_fourcc(*"FFV1"), 7500.0, (w, h), False)
        for f in frames:
            wr.write(f)
        wr.release()
    meta = json.loads((d / "render.json").read_text())
    del meta["container_frame_rate_hz"]
    meta["n_frames"] = 3 * N_FRAMES
    (d / "render.json").write_text(json.dumps(meta))
    old = open_recording(d)
    assert not old.exact_seek
    # (a seek by index in this container, for the record: the reason for the rule)
    cap = cv2.VideoCapture(str(old.videos[0]))
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    cap.set(cv2.CAP_PROP_POS_FRAMES, 40)
    ok, img = cap.read()
    img = img[..., 0] if ok and img.ndim == 3 else img
    got = [j for j in range(38, 44) if ok and np.array_equal(img, seq[0][j])]
    for k in (1, 24, 40, 46):
        ((_, imgs),) = list(old.frames(k, k + 1))
        for c, img in enumerate(imgs):
            assert np.array_equal(img, seq[c][k]), (k, c)
    print(f"7500 frames/s container: seek to frame 40 of 48 read frame {got}")


@pytest.mark.slow
def test_cli_render_then_track(tmp_path, capsys):
    from oidviz.cli import main
    from oidviz.io import load_dataset, save_dataset
    from oidviz.synth import SynthConfig, generate_trial

    # the dataset holds the noisy tracked trial; render recovers its truth from provenance
    cfg = SynthConfig(n_frames=1500, trigger_frame=1400, escape_fraction=0.0)
    noisy = generate_trial(7, 0, cfg, straight=False)
    ds = tmp_path / "ds.h5"
    save_dataset(ds, [noisy])
    out = tmp_path / "video"
    args = ["render", str(ds), "--trial", noisy.trial_id, "--out", str(out)]
    assert main(args + ["--frames", "300:304", "--size", "96", "--fov-mm", "10"]) == 0
    assert "poses: regenerated without tracking noise" in capsys.readouterr().out
    assert main(["track", str(out), "--out", str(tmp_path / "t.h5"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["n_frames"] == 4 and "errors" in report
    (tracked,) = load_dataset(tmp_path / "t.h5")
    assert tracked.trial_id == f"{noisy.trial_id}-tracked"
    assert "true_position" in tracked.ground_truth.series
    # bad input: an error naming the argument, exit code 2
    assert main(["track", str(out), "--out", str(tmp_path / "t.txt")]) == 2
    assert "--out: expected a .h5 file name" in capsys.readouterr().err
    assert main(args + ["--frames", "3-4"]) == 2
    assert "--frames: expected START:STOP" in capsys.readouterr().err


def test_error_correlation_time_of_ar1():
    # analytic: an AR(1) error x[k+1] = a x[k] + w has autocorrelation a^lag, which falls
    # below 1/e after tau * fs frames when a = exp(-1 / (tau fs))
    from oidviz.video.track import _correlation_time

    fs, tau = 7500.0, 0.002
    a = np.exp(-1 / (tau * fs))
    rng = np.random.default_rng(0)
    w = rng.normal(size=200_000)
    x = np.empty_like(w)
    x[0] = 0.0
    for k in range(1, w.size):
        x[k] = a * x[k - 1] + w[k]
    assert _correlation_time(x, fs) == pytest.approx(tau, rel=0.1)
    assert _correlation_time(w, fs) == pytest.approx(1 / fs)  # white: first lag
    x[1000:1010] = np.nan  # the longest finite run is used
    assert _correlation_time(x, fs) == pytest.approx(tau, rel=0.1)


def test_search_window_gives_the_whole_image_result(recording):
    # Each view is first thresholded in a window around the fly's last box; whenever the
    # fly lies inside it the silhouettes are those of the whole image: the same centroid,
    # box, body mask and wing pixels (the same seeded draw), and the distance transform to
    # float32 rounding. A window placed away from the fly falls back to the whole image.
    from oidviz.video.silhouette import _silhouettes, _View

    rec = open_recording(recording)
    cfg = TrackConfig()
    inv_bg = [1.0 / np.maximum(b.astype(np.float32), 1.0) for b in rec.backgrounds]
    r_full, r_win = np.random.default_rng(3), np.random.default_rng(3)
    last = [None] * len(rec.cameras)
    far = _View(np.zeros(2), np.array([1.0, 0.0]), 0.5, 0, 0, np.zeros((4, 4), np.float32),
                np.zeros((4, 4), bool), np.zeros((0, 2)))  # fmt: skip
    n = 0
    for _, imgs in rec.frames(0, N_FRAMES):
        for j, (img, ib) in enumerate(zip(imgs, inv_bg, strict=True)):
            full = _silhouettes(img, ib, cfg, r_full)
            win = _silhouettes(img, ib, cfg, r_win, last[j])
            away = _silhouettes(img, ib, cfg, np.random.default_rng(0), far)
            ref = _silhouettes(img, ib, cfg, np.random.default_rng(0))
            last[j] = win
            assert (full is None) == (win is None)
            if full is None:
                continue
            for a, b in ((full, win), (ref, away)):
                assert (a.x0, a.y0) == (b.x0, b.y0)
                np.testing.assert_array_equal(a.centroid, b.centroid)
                np.testing.assert_array_equal(a.body, b.body)
                np.testing.assert_array_equal(a.wing_px, b.wing_px)
                np.testing.assert_allclose(a.dt_out, b.dt_out, atol=1e-4)
            n += 1
    assert n >= 2 * N_FRAMES


def test_distance_to_the_fly_is_exact_euclidean(recording):
    """The wing fit samples each view's distance to the fly silhouette: it is the exact
    Euclidean distance to the nearest fly pixel (checked by brute force over every pixel),
    so repeated calls agree bit for bit (OpenCV's float32 precise transform did not)."""
    from oidviz.video.silhouette import _silhouettes

    rec = open_recording(recording)
    cfg = TrackConfig()
    _, imgs = next(iter(rec.frames(5, 6)))
    for img, bg in zip(imgs, rec.backgrounds, strict=True):
        ib = 1.0 / np.maximum(bg.astype(np.float32), 1.0)
        v = _silhouettes(img, ib, cfg, np.random.default_rng(0))
        fly = np.argwhere(v.dt_out == 0)  # the fly's pixels (distance 0)
        yy, xx = np.mgrid[: v.dt_out.shape[0], : v.dt_out.shape[1]]
        grid = np.stack([yy.ravel(), xx.ravel()], axis=1)
        brute = np.sqrt(((grid[:, None, :] - fly[None]) ** 2).sum(-1)).min(axis=1)
        np.testing.assert_allclose(v.dt_out.ravel(), brute, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_tracking_is_the_same_in_every_process(recording, tmp_path):
    """Three fresh interpreters track the same recording to the same poses, bit for bit
    (with OpenCV's distance transform two outcomes alternated between processes: body
    quaternions 1e-3 apart on the first frame, up to 0.08 later)."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from oidviz.video.track import open_recording, track_recording\n"
        "r = track_recording(open_recording(sys.argv[1]), frames=(0, 6))\n"
        "np.savez(sys.argv[2], q=r.trial.q_body, ql=r.trial.q_left, qr=r.trial.q_right)\n"
    )
    outs = []
    for i in range(3):
        out = tmp_path / f"run{i}.npz"
        subprocess.run([sys.executable, "-c", code, str(recording), str(out)], check=True)
        outs.append(np.load(out))
    for other in outs[1:]:
        for key in ("q", "ql", "qr"):
            np.testing.assert_array_equal(outs[0][key], other[key])


def _ebml_vint(b: bytes, i: int) -> tuple[int, int, bool]:
    """EBML variable-length integer at ``b[i]`` (Matroska spec, RFC 8794 Sect 4):
    (value, length in bytes, all-ones 'unknown size')."""
    n = 1
    while n <= 8 and not b[i] & (0x80 >> (n - 1)):
        n += 1
    v = b[i] & ((0x80 >> (n - 1)) - 1)
    for k in range(1, n):
        v = (v << 8) | b[i + k]
    return v, n, v == (1 << (7 * n)) - 1


def _ebml_children(b: bytes, lo: int, hi: int):
    i = lo
    while i < hi:
        n_id = _ebml_vint(b, i)[1]
        size, n_size, unknown = _ebml_vint(b, i + n_id)
        data = i + n_id + n_size
        end = hi if unknown else data + size
        yield int.from_bytes(b[i : i + n_id], "big"), data, end
        i = end


def _delay_blocks(path, first: int, ms: int = 1) -> None:
    """Add ``ms`` to the timestamp of every Matroska SimpleBlock from the ``first`` on (the
    block's 16-bit timecode relative to its cluster), as a camera that dropped the frame
    before it would have stamped them."""
    b = bytearray(path.read_bytes())
    k = 0
    for sid, sd, se in _ebml_children(b, 0, len(b)):
        for cid, cd, ce in _ebml_children(b, sd, se) if sid == 0x18538067 else ():  # Segment
            for bid, bd, _ in _ebml_children(b, cd, ce) if cid == 0x1F43B675 else ():  # Cluster
                if bid == 0xA3:  # SimpleBlock: track number (vint), timecode (int16), ...
                    at = bd + _ebml_vint(b, bd)[1]
                    if k >= first:
                        t = int.from_bytes(b[at : at + 2], "big", signed=True) + ms
                        b[at : at + 2] = t.to_bytes(2, "big", signed=True)
                    k += 1
    path.write_bytes(bytes(b))


def _rewrite_without(video, drop: int) -> list:
    """Re-encode ``video`` (FFV1, 1000 frames/s) without its frame ``drop``; the frames
    before."""
    frames = _sequential(video)
    h, w = frames[0].shape
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 1000.0, (w, h), False)
    for k, f in enumerate(frames):
        if k != drop:
            wr.write(f)
    wr.release()
    return frames


def _check_dropped(d, drop, seq):
    """Every frame read from ``d`` is the original's at its index, None for cam_y at
    ``drop`` (round trip), from the first frame and from windows around the gap."""
    rec = open_recording(d)
    for lo, hi in ((0, N_FRAMES), (drop - 2, drop + 3), (drop, drop + 2), (drop + 1, N_FRAMES)):
        got = list(rec.frames(lo, hi))
        assert [i for i, _ in got] == list(range(lo, hi))
        for i, imgs in got:
            for c, img in enumerate(imgs):
                if c == 1 and i == drop:
                    assert img is None
                else:
                    assert np.array_equal(img, seq[c][i]), (lo, i, c)
    res = track_recording(rec)
    assert res.dropped.tolist() == [i == drop for i in range(N_FRAMES)]
    assert not res.trial.valid[drop] and np.isnan(res.trial.position[drop]).all()
    assert res.trial.provenance["quality"]["dropped_frames"] == [drop]
    # later frames keep their times and triangulate as the undropped recording's (a shift of
    # cam_y by one frame would not: the fly moves ~1 px a frame, a wing up to 10 px)
    np.testing.assert_allclose(res.trial.t, (300 + np.arange(N_FRAMES)) / 7500.0, rtol=1e-12)
    other = np.arange(N_FRAMES) != drop
    assert np.nanmax(res.body_residual_px[other]) < 1.0
    assert res.trial.valid[drop + 1 :].mean() >= 0.8
    assert np.nanmax(res.fit_residual_px[other]) < 1.0


def test_dropped_frame_in_the_timestamps_is_an_invalid_frame(recording, tmp_path):
    # cam_y's video lacks frame 5 and its timestamps skip it (0..4, 6..15 ms at the
    # container's 1000 frames/s), as a camera that dropped a frame writes them
    d = _copy(recording, tmp_path)
    seq = [_sequential(v) for v in open_recording(d).videos]
    _rewrite_without(d / "cam_y.mkv", 5)
    _delay_blocks(d / "cam_y.mkv", 5)
    _check_dropped(d, 5, seq)


def test_dropped_frame_in_the_time_list_is_an_invalid_frame(recording, tmp_path):
    # cam_y's video lacks frame 5 with contiguous timestamps; render.json's frame_times_s
    # lists the time of each frame it holds
    d = _copy(recording, tmp_path)
    seq = [_sequential(v) for v in open_recording(d).videos]
    _rewrite_without(d / "cam_y.mkv", 5)
    with pytest.raises(RecordingError, match=r"cam_y\.mkv: ends after 15 frames, render\.json"):
        list(open_recording(d).frames())  # nothing says which frame is missing: an error
    meta = json.loads((d / "render.json").read_text())
    t = meta["t0_s"] + np.arange(N_FRAMES) / meta["frame_rate_hz"]
    meta["frame_times_s"] = {"cam_y": [float(v) for k, v in enumerate(t) if k != 5]}
    (d / "render.json").write_text(json.dumps(meta))
    _check_dropped(d, 5, seq)
    # times that cannot be reconciled: each a one-line error naming the file
    for times, msg in (
        (t.tolist(), r"cam_y\.mkv: ends after 15 frames, render\.json's frame_times_s lists 16"),
        (t[:14].tolist(), r"cam_y\.mkv: has more frames than the 14 times"),
        ([float(t[0] + 0.5 / 7500)] + t[2:].tolist(), r"render\.json: .* not on the 7500 Hz"),
        (t[::-1][1:].tolist(), r"render\.json: frame_times_s\['cam_y'\] must increase"),
    ):
        meta["frame_times_s"] = {"cam_y": times}
        (d / "render.json").write_text(json.dumps(meta))
        with pytest.raises(RecordingError, match=msg):
            list(open_recording(d).frames())


@pytest.mark.parametrize("distorted", [False, True])
def test_wing_fit_jacobian_is_the_derivative(recording, distorted):
    """The wing fit's analytic Jacobian (rotations, projection, bilinear lookup, nearest
    model point) equals central differences of its residuals (step 1e-6 rad), with
    OpenCV distortion too (cv2.projectPoints' derivative)."""
    import dataclasses

    from oidviz.video.silhouette import _body_axis, _silhouettes
    from oidviz.video.triangulation import triangulate
    from oidviz.video.wing_fit import _grid_start, _WingFit

    rec = open_recording(recording)
    cfg = TrackConfig()
    cams = rec.cameras
    if distorted:
        cams = [dataclasses.replace(c, dist=np.array([0.3, -0.1, 0.01, 0.02, 0.05])) for c in cams]
    _, imgs = next(iter(rec.frames(8, 9)))
    views = [
        _silhouettes(im, 1.0 / np.maximum(b.astype(np.float32), 1.0), cfg, np.random.default_rng(0))
        for im, b in zip(imgs, rec.backgrounds, strict=True)
    ]
    X = triangulate(rec.cameras, np.array([[v.centroid] for v in views])).X[0]
    fit = _WingFit(cams, views, rec.model, X, _body_axis(rec.cameras, views), cfg)
    p = fit.solve(_grid_start(fit))
    J = fit.data_jacobian(p)
    h = 1e-6
    Jn = np.stack(
        [
            (fit.data_residuals((p + h * e)[None])[0] - fit.data_residuals((p - h * e)[None])[0])
            / (2 * h)
            for e in np.eye(7)
        ],
        axis=1,
    )
    assert J.shape == Jn.shape and np.abs(Jn).max() > 1.0
    np.testing.assert_allclose(J, Jn, atol=1e-5 * np.abs(Jn).max())
