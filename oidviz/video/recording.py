"""Recording folders: synchronised videos, their calibration and background frames.

The layout :func:`oidviz.video.render.write_render` writes (``render.json``, the OpenCV YAML
calibration, one video and one empty-arena background image per camera), checked by
:func:`open_recording` and read frame by frame by :meth:`Recording.frames`. A camera
without a background image gets the per-pixel median of its video.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from oidviz.video.calibration import read_opencv_yaml
from oidviz.video.draw import FlyModel
from oidviz.video.render import model_from_info

if TYPE_CHECKING:
    import os
    from collections.abc import Iterator

__all__ = ["RecordingError", "Recording", "open_recording"]


class RecordingError(ValueError):
    """A recording folder is incomplete or inconsistent; the message names the file."""


@dataclass(frozen=True)
class Recording:
    """A folder of synchronised videos with their calibration (``oidviz render`` layout)."""

    path: Path
    cameras: list
    videos: list
    backgrounds: list
    info: dict
    model: FlyModel

    @property
    def n_frames(self) -> int:
        return int(self.info["n_frames"])

    @property
    def container_fps(self) -> float:
        """Frame rate the video files declare (``container_frame_rate_hz`` of
        ``render.json``; the true rate ``frame_rate_hz`` when it names none)."""
        return float(self.info.get("container_frame_rate_hz", self.info["frame_rate_hz"]))

    @property
    def exact_seek(self) -> bool:
        """Whether a seek by frame index is exact: Matroska timestamps are whole
        milliseconds, so above 1000 frames/s (container rate) frames share them and OpenCV's
        seek lands off; :meth:`frames` then decodes from the first frame instead."""
        return self.container_fps <= 1000.0

    def frames(
        self, start: int = 0, stop: int | None = None
    ) -> Iterator[tuple[int, list[np.ndarray]]]:
        """Yield ``(i, [image per camera])`` for frames ``start:stop``, uint8 grey.

        The videos are decoded in step, one frame of each camera per iteration; they are
        released when the iteration ends or is abandoned.

        Parameters
        ----------
        start : int
            First frame index to yield (0-based; the videos are seeked there).
        stop : int, optional
            One past the last frame index; default ``n_frames`` (then the videos are also
            checked to hold no extra frame).

        Yields
        ------
        i : int
            Frame index, ``start <= i < stop``.
        images : list of ndarray, each shape (height, width), uint8
            Grey image of each camera, in the order of :attr:`cameras`, pixels indexed
            ``[v, u]`` (row down, column right; OpenCV image convention).

        Raises
        ------
        RecordingError
            If a video ends early, has more frames than ``render.json`` says, or a frame's
            size differs from its camera's calibration.
        """
        stop = self.n_frames if stop is None else stop
        caps = []
        try:
            for v in self.videos:
                cap = cv2.VideoCapture(str(v))
                cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
                caps.append(cap)
                if start and self.exact_seek:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
                elif start:  # decode from the first frame: a seek could land off
                    for i in range(start):
                        if not cap.grab():
                            raise RecordingError(
                                f"{v}: ends after {i} frames, render.json says {self.n_frames}"
                            )
            for i in range(start, stop):
                imgs = []
                for cap, v, cam in zip(caps, self.videos, self.cameras, strict=True):
                    ok, img = cap.read()
                    if not ok:
                        raise RecordingError(
                            f"{v}: ends after {i} frames, render.json says {self.n_frames}"
                        )
                    if img.ndim == 3:
                        img = (
                            img[..., 0]
                            if img.shape[2] == 1
                            else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                        )
                    if img.shape != (cam.height, cam.width):
                        raise RecordingError(
                            f"{v}: frame size {img.shape[1]}x{img.shape[0]} differs from the "
                            f"calibration's {cam.width}x{cam.height} for {cam.name}"
                        )
                    imgs.append(img)
                yield i, imgs
            if stop == self.n_frames:
                # (the container's frame count is an estimate in Matroska: check by reading)
                for cap, v in zip(caps, self.videos, strict=True):
                    if cap.grab():
                        raise RecordingError(
                            f"{v}: has more frames than the {self.n_frames} render.json says"
                        )
        finally:
            for cap in caps:
                cap.release()


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open and check a folder written by :func:`oidviz.video.render.write_render`.

    Parameters
    ----------
    path : path-like
        The recording folder (holding ``render.json``, the calibration, videos and
        backgrounds).

    Returns
    -------
    Recording
        Cameras in ``render.json`` order with their video paths, grey uint8 background
        images (the per-pixel median of 25 frames spread over the video for a camera
        without one), the ``render.json`` contents and the fly model it describes.

    Raises
    ------
    RecordingError
        Naming the file: missing ``render.json``, calibration or video; a camera of the
        calibration without a video; a video OpenCV cannot decode; a frame rate that
        disagrees with ``render.json``. A frame count or frame size that disagrees is
        reported by :meth:`Recording.frames` when it reads that far.
    """
    root = Path(path)
    if not root.is_dir():
        raise RecordingError(f"{root}: not a folder")
    meta = root / "render.json"
    if not meta.is_file():
        raise RecordingError(f"{meta}: missing (the folder oidviz render writes has one)")
    try:
        info = json.loads(meta.read_text())
        if int(info["n_frames"]) < 1:
            raise ValueError("n_frames < 1")
        fr = float(info["frame_rate_hz"])
        names = list(info["cameras"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RecordingError(f"{meta}: unreadable ({exc})") from exc
    cams = read_opencv_yaml(root / info.get("calibration", "rig.yaml"))
    by_name = {c.name: c for c in cams}
    missing = [nm for nm in names if nm not in by_name]
    if missing:
        raise RecordingError(f"{root / 'rig.yaml'}: no calibration for camera(s) {missing}")
    cameras, videos, bgs = [], [], []
    for nm, vid, bg in zip(names, info["videos"], info["backgrounds"], strict=True):
        v = root / vid
        if not v.is_file():
            raise RecordingError(f"{v}: missing video of camera {nm}")
        cap = cv2.VideoCapture(str(v))
        if not cap.isOpened():
            raise RecordingError(f"{v}: OpenCV cannot open or decode this video")
        ok, first = cap.read()
        vfps = float(cap.get(cv2.CAP_PROP_FPS))
        cap.release()
        if not ok:
            raise RecordingError(f"{v}: OpenCV cannot decode a frame of this video")
        cfr = float(info.get("container_frame_rate_hz", fr))
        if vfps > 0 and abs(vfps - cfr) > 1e-3 * cfr:
            key = (
                "container_frame_rate_hz" if "container_frame_rate_hz" in info else "frame_rate_hz"
            )
            raise RecordingError(f"{v}: frame rate {vfps:g} Hz, render.json {key} is {cfr:g} Hz")
        b = root / bg
        img = cv2.imread(str(b), cv2.IMREAD_GRAYSCALE) if b.is_file() else None
        cam = by_name[nm]
        if img is not None and img.shape != (cam.height, cam.width):
            raise RecordingError(f"{b}: size {img.shape[::-1]} differs from camera {nm}")
        cameras.append(cam)
        videos.append(v)
        bgs.append(img)
    rec = Recording(root, cameras, videos, bgs, info, model_from_info(info))
    if any(b is None for b in bgs):
        med = _median_backgrounds(rec)
        bgs = [m if b is None else b for b, m in zip(bgs, med, strict=True)]
        rec = Recording(root, cameras, videos, bgs, info, rec.model)
    return rec


def _median_backgrounds(rec: Recording, n: int = 25) -> list[np.ndarray]:
    idx = set(np.linspace(0, rec.n_frames - 1, min(n, rec.n_frames)).astype(int).tolist())
    stacks = [[] for _ in rec.cameras]
    for i, imgs in rec.frames():
        if i in idx:
            for s, im in zip(stacks, imgs, strict=True):
                s.append(im)
    return [np.median(np.stack(s), axis=0).astype(np.uint8) for s in stacks]
