"""Synthetic backlit high-speed video of a trial's true body and wing poses.

A trial's true poses (:func:`true_poses`, optionally cut by :func:`slice_trial`, as
:func:`poses_of` hands them over) are drawn frame by frame by :mod:`oidviz.video.draw`
(the fly model, its silhouettes, motion blur, optics blur and sensor noise: see there) and
written to a recording folder by :func:`write_render`.

Output folder (:func:`write_render`, read by :mod:`oidviz.video.track`)
------------------------------------------------------------------------
``rig.yaml`` (OpenCV YAML, :func:`oidviz.video.calibration.write_opencv_yaml`), one
``<camera>.mkv`` per camera (FFV1, 8-bit grey, lossless), ``background_<camera>.png`` (the mean
of 16 rendered empty-arena frames, as a lab records frames before the fly enters),
``render.json`` (frame indices, times, settings, source) and, when the trial has ground truth,
``truth.h5`` (the true trial on the rendered frames, with the true poses).

FFV1 in Matroska was chosen after measuring, on 60 noisy 1024 × 1024 frames on this machine
(2 shared cores): FFV1/MKV 446 kB a frame, decoded bit-exact; PNG (compression 1) 538 kB a
frame, exact; MJPG lossy (max error 178 grey levels, and only 12 of 60 frames read back from
AVI at this frame rate). FFV1 decoding ran at 5-8 frames/s wall-clock under that load
(24 frames/s of CPU) and is the tracker's largest cost at full resolution.

References
----------
Muijres, F. T., Elzinga, M. J., Melis, J. M. and Dickinson, M. H. (2014) Science 344:172-177.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from oidviz.trials import GroundTruth, Trial
from oidviz.video.calibration import write_opencv_yaml
from oidviz.video.camera import Camera, default_rig
from oidviz.video.draw import (
    FlyModel,
    Poses,
    RenderConfig,
    backlight,
    fly_model,
    render_frame,
)

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Iterable

__all__ = [
    "RenderConfig",  # defined in oidviz.video.draw; imported from here by oidviz.commands.render
    "true_poses",
    "slice_trial",
    "poses_of",
    "model_from_info",
    "write_render",
    "VIDEO_FOURCC",
    "VIDEO_SUFFIX",
]

VIDEO_FOURCC = "FFV1"
VIDEO_SUFFIX = ".mkv"
CONTAINER_FPS = 1000.0
"""Frame rate written into the video container; the true rate is ``render.json``'s
``frame_rate_hz``. Matroska stores timestamps in whole milliseconds: at 7500 frames/s several
frames share one, OpenCV's frame count is an estimate and a seek by frame index lands a frame
or more off (a 48-frame FFV1 video: frame 40 asked, frame 41 read).
At 1000 frames/s every frame has its own millisecond, and seeks and counts are exact."""


# ---------------------------------------------------------------------------------- truth
def slice_trial(trial: Trial, start: int, stop: int) -> Trial:
    """Frames ``start:stop`` of a trial, ground truth included (segments clipped to the range).

    Parameters
    ----------
    trial : Trial
        The trial to cut.
    start, stop : int
        Frame range, Python slice semantics (``stop`` excluded; not range-checked here).

    Returns
    -------
    Trial
        A new trial with every per-frame series (poses, ``valid``, ground-truth states,
        inputs and series) cut to the range, straight-flight segments (times, s) clipped to
        it and dropped when empty, and ``provenance["frames"] = [start, stop]``. Times are
        kept, not shifted to start at 0.
    """
    sl = slice(int(start), int(stop))
    gt = trial.ground_truth
    new_gt = None
    if gt is not None:
        t = trial.t[sl]
        segs = gt.straight_segments
        if segs.shape[0]:
            segs = np.column_stack([np.maximum(segs[:, 0], t[0]), np.minimum(segs[:, 1], t[-1])])
            segs = segs[segs[:, 1] > segs[:, 0]]
        new_gt = replace(
            gt,
            x_true=gt.x_true[sl],
            u_true=gt.u_true[sl],
            straight_segments=segs,
            series={k: v[sl] for k, v in gt.series.items()},
            params=dict(gt.params),
        )
    return replace(
        trial,
        t=trial.t[sl],
        position=trial.position[sl],
        q_body=trial.q_body[sl],
        q_left=trial.q_left[sl],
        q_right=trial.q_right[sl],
        valid=trial.valid[sl],
        ground_truth=new_gt,
        provenance=dict(trial.provenance, frames=[int(start), int(stop)]),
    )


def _synth_config(cfg: dict):
    from oidviz.synth import SynthConfig

    cfg = dict(cfg)
    extra = cfg.pop("extra", {})
    for k, v in cfg.items():
        if isinstance(v, list):
            cfg[k] = tuple(v)
    return SynthConfig(**cfg, extra=extra)


def true_poses(trial: Trial) -> tuple[Trial, str]:
    """The trial with its true poses, and where they came from.

    A trial written by :func:`oidviz.synth.generate_dataset` stores tracked (noisy) poses with
    dropouts; its true poses are recomputed by generating it again from its provenance with
    the tracking noise and dropouts switched off (the generator draws them last, so the truth
    is unchanged), and the recomputed truth is checked against the stored ``x_true``. Any
    other trial is returned as it is (its stored poses are rendered; invalid frames render
    empty).

    Parameters
    ----------
    trial : Trial
        A trial as loaded from a dataset; synthetic ones carry ``provenance`` with
        ``generator``, ``config``, ``seed`` and ``index``.

    Returns
    -------
    trial : Trial
        The trial whose poses are the truth (the regenerated one, or ``trial`` itself).
    source : str
        ``"regenerated without tracking noise"`` or ``"stored poses"``.

    Raises
    ------
    ValueError
        A synthetic trial whose regenerated truth disagrees with the stored ground truth.
    """
    prov = trial.provenance
    gt = trial.ground_truth
    if gt is None or prov.get("generator") != "oidviz.synth.generate_dataset":
        return trial, "stored poses"
    from oidviz.synth import generate_trial

    try:
        cfg = replace(_synth_config(prov["config"]), tracking_noise_scale=0.0, dropout_rate_hz=0.0)
        seed, index = int(prov["seed"]), int(prov["index"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"trial {trial.trial_id}: provenance does not describe a generator run ({exc})"
        ) from exc
    first = gt.straight_segments.shape[0] > 0
    for straight in (first, not first):
        clean = generate_trial(seed, index, cfg, straight=straight)
        if np.array_equal(clean.ground_truth.x_true, gt.x_true):
            return clean, "regenerated without tracking noise"
    raise ValueError(
        f"trial {trial.trial_id}: regenerating it from its provenance does not reproduce its "
        "ground truth (different oidviz version?); cannot recover the true poses"
    )


def poses_of(trial: Trial) -> Poses:
    """The poses of a trial as the renderer takes them (no copy, no check).

    Parameters
    ----------
    trial : Trial
        Usually the output of :func:`true_poses` (or a :func:`slice_trial` of it).

    Returns
    -------
    Poses
        Frame times (s), frame rate (Hz), centre-of-mass position (lab, m) and the body ->
        lab and wing -> body quaternions of ``trial``, shared with it.
    """
    return Poses(
        t=trial.t,
        frame_rate=trial.frame_rate,
        position=trial.position,
        q_body=trial.q_body,
        q_left=trial.q_left,
        q_right=trial.q_right,
    )


def write_render(
    out_dir: str | os.PathLike[str],
    trial: Trial,
    *,
    cameras: Iterable[Camera] | None = None,
    frames: tuple[int, int] | None = None,
    model: FlyModel | None = None,
    config: RenderConfig | None = None,
    seed: int = 0,
    fov: float = 0.04,
    size: int = 1024,
    source: dict | None = None,
    progress: Callable[[int, int], object] | None = None,
) -> dict:
    """Render a trial's true poses to a folder of videos and a calibration.

    Parameters
    ----------
    out_dir : path-like
        Created if missing; existing files of the same names are overwritten.
    trial : Trial
        With true poses (see :func:`true_poses`).
    cameras : list of Camera, optional
        Default :func:`oidviz.video.camera.default_rig` centred on the fly's position at the
        middle rendered frame, ``fov`` wide, ``size`` pixels square.
    frames : (int, int), optional
        Frame range ``start:stop`` to render (``stop`` excluded; default all).
    model : FlyModel, optional
        The drawn fly; default :func:`~oidviz.video.draw.fly_model` of the *D. hydei*
        morphology.
    config : RenderConfig, optional
        Image formation settings; default :class:`RenderConfig`.
    seed : int
        Seed of the sensor noise.
    fov : float
        Width of the default rig's field of view at the fly, m (ignored when ``cameras`` is
        given).
    size : int
        Width and height of the default rig's images, pixels (ignored when ``cameras`` is
        given).
    source : dict, optional
        Recorded in ``render.json`` (dataset file, trial id, where the truth came from).
    progress : callable, optional
        Called as ``progress(frames_done, n_frames)`` after each rendered frame.

    Returns
    -------
    dict
        What ``render.json`` holds, plus timing (``seconds``, ``frames_per_s``) and file sizes
        (``video_bytes``: bytes per video file name).

    Raises
    ------
    ValueError
        If ``frames`` is not ``0 <= start < stop <= n_frames``, no rendered frame has a
        finite position (default rig), or camera names repeat.
    OSError
        If OpenCV cannot open an FFV1 video writer.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    N = trial.n_frames
    start, stop = (0, N) if frames is None else (int(frames[0]), int(frames[1]))
    if not (0 <= start < stop <= N):
        raise ValueError(f"frames: need 0 <= start < stop <= {N}, got {start}:{stop}")
    part = slice_trial(trial, start, stop) if (start, stop) != (0, N) else trial
    poses = poses_of(part)
    model = fly_model() if model is None else model
    cfg = RenderConfig() if config is None else config
    if cameras is None:
        finite = np.flatnonzero(np.all(np.isfinite(part.position), axis=1))
        if finite.size == 0:
            raise ValueError(f"trial {trial.trial_id}: no finite position in frames {start}:{stop}")
        mid = finite[np.argmin(np.abs(finite - (part.n_frames - 1) / 2))]
        cameras = default_rig(part.position[mid], fov=fov, size=size)
    cameras = list(cameras)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise ValueError(f"cameras: names must be unique, got {names}")
    cv2.setRNGSeed(int(np.random.default_rng(seed).integers(0, 2**31 - 1)))
    write_opencv_yaml(out / "rig.yaml", cameras)
    bgs = [backlight(c, cfg) for c in cameras]
    for cam, bg in zip(cameras, bgs, strict=True):
        acc = np.zeros_like(bg)
        for _ in range(16):
            noise = np.empty_like(bg)
            cv2.randn(noise, 0.0, cfg.noise_sd)
            acc += np.clip(np.rint(bg + noise), 0, 255)
        cv2.imwrite(str(out / f"background_{cam.name}.png"), np.rint(acc / 16).astype(np.uint8))
    writers = []
    for cam in cameras:
        path = out / f"{cam.name}{VIDEO_SUFFIX}"
        w = cv2.VideoWriter(
            str(path),
            cv2.VideoWriter_fourcc(*VIDEO_FOURCC),
            CONTAINER_FPS,
            (cam.width, cam.height),
            False,
        )
        if not w.isOpened():
            raise OSError(f"{path}: OpenCV cannot open an {VIDEO_FOURCC} video writer here")
        writers.append(w)
    t0 = time.perf_counter()
    try:
        for i in range(part.n_frames):
            imgs = render_frame(cameras, poses, i, model, cfg, bgs)
            for w, img in zip(writers, imgs, strict=True):
                w.write(img)
            if progress is not None:
                progress(i + 1, part.n_frames)
    finally:
        for w in writers:
            w.release()
    seconds = time.perf_counter() - t0
    truth_file = None
    if part.ground_truth is not None:
        from oidviz.io import save_dataset

        truth = _with_true_pose_series(part)
        save_dataset(out / "truth.h5", [truth], description="true trial of a rendered video")
        truth_file = "truth.h5"
    info = {
        "format": "oidviz-render",
        "version": 1,
        "trial_id": trial.trial_id,
        "frames": [start, stop],
        "n_frames": part.n_frames,
        "frame_rate_hz": float(part.frame_rate),
        "container_frame_rate_hz": CONTAINER_FPS,
        "t0_s": float(part.t[0]),
        "cameras": names,
        "videos": [f"{n}{VIDEO_SUFFIX}" for n in names],
        "backgrounds": [f"background_{n}.png" for n in names],
        "calibration": "rig.yaml",
        "truth": truth_file,
        "config": asdict(cfg),
        "model": {
            "body_axes_m": model.body_axes.tolist(),
            "hinge_m": model.hinge.tolist(),
            "wing_outline_m": model.wing_outline.tolist(),
            "wing_grid_m": model.wing_grid.tolist(),
        },
        "seed": int(seed),
        "source": dict(source or {}),
    }
    (out / "render.json").write_text(json.dumps(info, indent=1))
    sizes = {v: (out / v).stat().st_size for v in info["videos"]}
    return dict(
        info,
        seconds=seconds,
        frames_per_s=part.n_frames / seconds if seconds > 0 else float("inf"),
        video_bytes=sizes,
    )


def _with_true_pose_series(trial: Trial) -> Trial:
    """The trial with its (true) poses also stored as ground-truth series ``true_*``."""
    gt: GroundTruth = trial.ground_truth
    series = dict(gt.series)
    series.update(
        true_position=trial.position,
        true_q_body=trial.q_body,
        true_q_left=trial.q_left,
        true_q_right=trial.q_right,
    )
    return replace(trial, ground_truth=replace(gt, series=series))


def model_from_info(info: dict) -> FlyModel:
    """The :class:`~oidviz.video.draw.FlyModel` recorded in a ``render.json``.

    Parameters
    ----------
    info : dict
        Parsed ``render.json`` (:func:`write_render`); its ``"model"`` entry holds
        ``body_axes_m``, ``hinge_m``, ``wing_outline_m`` and ``wing_grid_m`` (lists, m).

    Returns
    -------
    FlyModel
        The drawn fly, to fit the tracker's model to the rendered one.

    Raises
    ------
    KeyError
        If ``info`` lacks the model or one of its entries.
    """
    m = info["model"]
    return FlyModel(
        body_axes=np.asarray(m["body_axes_m"], float),
        hinge=np.asarray(m["hinge_m"], float),
        wing_outline=np.asarray(m["wing_outline_m"], float),
        wing_grid=np.asarray(m["wing_grid_m"], float),
    )
