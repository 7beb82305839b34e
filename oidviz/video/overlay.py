"""A trial's video beside its kinematics: frames read lazily, the tracked model drawn on them.

A trial has video when its provenance names a recording folder (``provenance["recording"]``,
the layout :func:`oidviz.video.render.write_render` writes and :func:`oidviz.video.track`
records in the trials it tracks; a relative path is taken from the dataset file's folder) and
``provenance["frames"] = [start, stop]`` says which recording frames the trial's frames are
(default: all of them). :func:`trial_video` opens it and checks that the frame count and rate
agree with the trial; :class:`TrialVideo` reads the frames a window at a time (a few tens of
frames decoded per seek, the last window kept) and projects the trial's pose at a frame into
each camera: the body ellipsoid's occluding contour and both wing planforms
(:func:`oidviz.video.draw.body_outline`, :func:`oidviz.video.draw.wing_points`), so that a
user sees where tracking and image disagree. No UI imports.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from oidviz.kinematics import quat_to_matrix
from oidviz.video.draw import body_outline, wing_points
from oidviz.video.recording import Recording, RecordingError, open_recording

if TYPE_CHECKING:
    from oidviz.trials import Trial

__all__ = [
    "OVERLAY_COLORS",
    "TrialVideo",
    "trial_video",
    "video_folder",
    "zoomed_overlay",
]

OVERLAY_COLORS = {"body": (255, 200, 0), "left": (200, 60, 60), "right": (60, 160, 60)}
"""RGB of each drawn part: the colours of the app's 3D fly (body marker, left and right wing)."""

WINDOW_FRAMES = 32
"""Frames decoded per seek (per camera); the window starts a quarter before the asked frame so
that scrubbing either way mostly stays inside it."""


def video_folder(trial: Trial, dataset_path: str | os.PathLike[str] | None) -> Path | None:
    """The recording folder a trial names, or None when it names none.

    Parameters
    ----------
    trial : Trial
        A trial; ``trial.provenance["recording"]`` names the folder.
    dataset_path : path-like, optional
        The dataset file the trial was read from: a relative folder is taken from its folder
        (from the working directory when None).

    Returns
    -------
    Path or None
        The folder (not checked: :func:`trial_video` does that).
    """
    rec = (trial.provenance or {}).get("recording")
    if not isinstance(rec, str) or not rec.strip():
        return None
    path = Path(rec)
    if not path.is_absolute() and dataset_path is not None:
        path = Path(dataset_path).resolve().parent / path
    return path


def trial_video(trial: Trial, dataset_path: str | os.PathLike[str] | None) -> TrialVideo | None:
    """Open the video a trial names (None when it names none).

    Parameters
    ----------
    trial : Trial
        The trial (its provenance names the folder and frames, see the module docstring).
    dataset_path : path-like, optional
        The dataset file the trial was read from.

    Returns
    -------
    TrialVideo or None

    Raises
    ------
    RecordingError
        Naming the folder or file: the folder's own problems (:func:`open_recording`), a
        ``frames`` entry that is not ``[start, stop]`` inside the recording, a frame count that
        differs from the trial's, or a frame rate that differs from the trial's.
    """
    folder = video_folder(trial, dataset_path)
    if folder is None:
        return None
    rec = open_recording(folder)
    frames = (trial.provenance or {}).get("frames", [0, rec.n_frames])
    try:
        start, stop = (int(v) for v in frames)
    except (TypeError, ValueError) as exc:
        raise RecordingError(
            f"trial {trial.trial_id}: provenance frames must be [start, stop], got {frames!r}"
        ) from exc
    if not 0 <= start < stop <= rec.n_frames:
        raise RecordingError(
            f"{folder / 'render.json'}: trial {trial.trial_id} names frames {start}:{stop}, "
            f"the recording has {rec.n_frames}"
        )
    if stop - start != trial.n_frames:
        raise RecordingError(
            f"{folder / 'render.json'}: frames {start}:{stop} are {stop - start} frames, "
            f"trial {trial.trial_id} has {trial.n_frames}"
        )
    fr = float(rec.info["frame_rate_hz"])
    if abs(fr - float(trial.frame_rate)) > 1e-6 * fr:
        raise RecordingError(
            f"{folder / 'render.json'}: frame rate {fr:g} Hz, trial {trial.trial_id} has "
            f"{float(trial.frame_rate):g} Hz"
        )
    return TrialVideo(trial, rec, start)


@dataclass
class _Window:
    start: int
    images: list  # per frame, per camera


class TrialVideo:
    """The frames of a trial's cameras and its pose projected into them.

    Parameters
    ----------
    trial : Trial
        Supplies the pose per frame: position (lab, m), body -> lab and wing -> body
        quaternions.
    recording : Recording
        The opened folder.
    start : int
        Recording frame of the trial's frame 0.
    """

    def __init__(self, trial: Trial, recording: Recording, start: int):
        self.trial = trial
        self.recording = recording
        self.start = int(start)
        self.cameras = [c.name for c in recording.cameras]
        self._window: _Window | None = None
        self._lock = threading.Lock()

    @property
    def folder(self) -> Path:
        """The recording folder."""
        return self.recording.path

    def images(self, k: int) -> list[np.ndarray]:
        """Grey image of each camera at trial frame ``k`` (clipped to the trial's frames).

        Parameters
        ----------
        k : int
            Trial frame index.

        Returns
        -------
        list of ndarray, each shape (height, width), uint8
            In the order of :attr:`cameras`; shared with the window cache (do not modify).
            A frame the camera dropped is black.

        Raises
        ------
        RecordingError
            If a video ends early or a frame has the wrong size (the file is named).
        """
        k = int(np.clip(k, 0, self.trial.n_frames - 1))
        with self._lock:
            w = self._window
            if w is None or not w.start <= k < w.start + len(w.images):
                lo = max(0, k - WINDOW_FRAMES // 4)
                hi = min(self.trial.n_frames, lo + WINDOW_FRAMES)
                got = self.recording.frames(self.start + lo, self.start + hi)
                w = self._window = _Window(lo, [self._filled(imgs) for _, imgs in got])
            return w.images[k - w.start]

    def _filled(self, imgs: list) -> list[np.ndarray]:
        """A camera's dropped frame (None from :meth:`Recording.frames`) as a black image."""
        return [
            np.zeros((c.height, c.width), np.uint8) if im is None else im
            for c, im in zip(self.recording.cameras, imgs, strict=True)
        ]

    def quality(self, k: int) -> dict[str, float]:
        """The tracker's residuals at trial frame ``k``, where the trial records them.

        Parameters
        ----------
        k : int
            Trial frame index (clipped).

        Returns
        -------
        dict of str to float
            ``fit_residual_px`` (wing-fit RMS) and ``body_residual_px`` (triangulation) of
            ``provenance["quality"]`` (:func:`oidviz.video.track.track_recording` records
            them), px; NaN where the frame has none; empty for an untracked trial.
        """
        q = (self.trial.provenance or {}).get("quality")
        if not isinstance(q, dict):
            return {}
        k = int(np.clip(k, 0, self.trial.n_frames - 1))
        out = {}
        for key in ("fit_residual_px", "body_residual_px"):
            seq = q.get(key)
            if isinstance(seq, list) and len(seq) == self.trial.n_frames:
                v = seq[k]
                out[key] = float(v) if isinstance(v, (int, float)) else float("nan")
        return out

    def outlines(self, k: int) -> list[dict[str, np.ndarray]]:
        """The trial's pose at frame ``k`` projected into each camera.

        Parameters
        ----------
        k : int
            Trial frame index (clipped).

        Returns
        -------
        list of dict of str to ndarray
            Per camera, ``"body"`` (the ellipsoid's occluding contour), ``"left"`` and
            ``"right"`` (wing outlines): closed polygons in pixels, shape (n, 2), OpenCV image
            convention. A part whose pose is not finite at ``k`` (an untracked frame) is left
            out, and so is every part behind a camera.
        """
        tr = self.trial
        k = int(np.clip(k, 0, tr.n_frames - 1))
        pos = np.asarray(tr.position, float)[k : k + 1]
        qb = np.asarray(tr.q_body, float)[k : k + 1]
        model = self.recording.model
        out: list[dict[str, np.ndarray]] = [{} for _ in self.recording.cameras]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(qb))):
            return out
        Rb = quat_to_matrix(qb)
        wings = {}
        for j, side in enumerate(("left", "right")):
            q = np.asarray(getattr(tr, f"q_{side}"), float)[k : k + 1]
            if np.all(np.isfinite(q)):
                wings[side] = wing_points(
                    model.outline(side), model.hinge[j], pos, Rb, quat_to_matrix(q)
                )[0]
        for cam_i, cam in enumerate(self.recording.cameras):
            world = {"body": body_outline(pos, Rb, model.body_axes, cam.center)[0], **wings}
            for part, X in world.items():
                if np.all(cam.depth(X) > 0):
                    out[cam_i][part] = cam.project(X)
        return out


def _draw(
    img: np.ndarray,
    outlines: dict[str, np.ndarray],
    scale: float,
    offset=(0.0, 0.0),
    thickness: int = 1,
):
    if scale != 1.0:
        img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    for part, uv in outlines.items():
        uv = (np.asarray(uv, float) - np.asarray(offset, float)) * scale
        pts = np.round(uv * 4).astype(np.int32)  # 2 fractional bits
        cv2.polylines(
            rgb,
            [pts.reshape(-1, 1, 2)],
            True,
            OVERLAY_COLORS[part],
            thickness,
            cv2.LINE_AA,
            shift=2,
        )
    return rgb


def zoomed_overlay(
    image: np.ndarray, outlines: dict[str, np.ndarray], size: int = 240, margin: float = 1.6
) -> tuple[np.ndarray, tuple[int, int, int]]:
    """A square window around the fly, resized to ``size`` px, with the model drawn on it.

    Parameters
    ----------
    image : ndarray, shape (height, width), uint8
        A camera frame.
    outlines : dict of str to ndarray
        :meth:`TrialVideo.outlines` of that camera (pixels); without a body outline (an
        untracked frame) the whole frame is shown.
    size : int, optional
        Side of the returned image, px.
    margin : float, optional
        Half-side of the window over the largest distance of a drawn point from the body's
        centre (at least 32 px).

    Returns
    -------
    rgb : ndarray, shape (size, size, 3), uint8
        The window in RGB, parts in :data:`OVERLAY_COLORS` (lines 2 px wide, so that they
        keep their colour through JPEG's halved chroma resolution).
    window : tuple of int
        ``(u0, v0, side)``: the window's top-left pixel and side in the frame.
    """
    img = np.asarray(image, np.uint8)
    h, w = img.shape
    side = min(h, w)
    u0 = v0 = 0
    if "body" in outlines:
        c = np.asarray(outlines["body"], float).mean(axis=0)
        pts = np.vstack([np.asarray(p, float) for p in outlines.values()])
        half = max(32.0, margin * float(np.max(np.linalg.norm(pts - c, axis=1))))
        side = int(min(min(h, w), 2 * math.ceil(half)))
        u0 = int(np.clip(round(c[0] - side / 2), 0, w - side))
        v0 = int(np.clip(round(c[1] - side / 2), 0, h - side))
    win = img[v0 : v0 + side, u0 : u0 + side]
    return _draw(win, outlines, size / side, (u0, v0), thickness=2), (u0, v0, side)
