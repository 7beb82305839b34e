"""Recording folders: synchronised videos, their calibration and background frames.

The layout :func:`oidviz.video.render.write_render` writes (``render.json``, the OpenCV YAML
calibration, one video and one empty-arena background image per camera), checked by
:func:`open_recording` and read frame by frame by :meth:`Recording.frames`. A camera
without a background image gets the per-pixel median of its video.

A camera that dropped frames is reconciled by its frames' times: ``render.json``'s optional
``frame_times_s`` (per camera name, the time in s, on the clock of ``t0_s``, of each frame
its video holds), else the container's timestamps where its rate is 1000 frames/s or less
(Matroska keeps whole milliseconds). A frame a video does not hold is None in
:meth:`Recording.frames` and an invalid frame in the tracker; the frames after it keep
their times.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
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

    def frame_index_of(self, camera: int) -> np.ndarray | None:
        """Recording frame index of each frame of a camera's video from ``render.json``'s
        ``frame_times_s`` (None when it lists none for this camera).

        Parameters
        ----------
        camera : int
            Position of the camera in :attr:`cameras`.

        Returns
        -------
        ndarray of int, shape (frames in the video,), or None
            ``round((t - t0_s) * frame_rate_hz)`` of each listed time (checked by
            :func:`open_recording`: on the frame clock, increasing, inside the recording).
        """
        times = (self.info.get("frame_times_s") or {}).get(self.cameras[camera].name)
        if times is None:
            return None
        f = (np.asarray(times, float) - float(self.info.get("t0_s", 0.0))) * self.info[
            "frame_rate_hz"
        ]
        return np.rint(f).astype(int)

    def frames(
        self, start: int = 0, stop: int | None = None
    ) -> Iterator[tuple[int, list[np.ndarray | None]]]:
        """Yield ``(i, [image per camera])`` for frames ``start:stop``, uint8 grey.

        The videos are decoded in step, each camera on its own thread, the next frame while
        the caller works on this one; they are released when the iteration ends or is
        abandoned. Each decoded frame is placed at its recording frame index: the one
        ``render.json``'s ``frame_times_s`` lists for it, else its container timestamp
        (where the container's rate is 1000 frames/s or less, so every frame has its own
        millisecond), else its position in the video. A frame index a camera's video does
        not hold (a dropped frame) gets None for that camera, and the later frames stay at
        their times.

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
        images : list of ndarray or None, each shape (height, width), uint8
            Grey image of each camera, in the order of :attr:`cameras`, pixels indexed
            ``[v, u]`` (row down, column right; OpenCV image convention); None where the
            camera's video holds no frame ``i``.

        Raises
        ------
        RecordingError
            If a video ends before its ``frame_times_s`` list or before ``n_frames`` (no
            list), has more frames than either, holds two frames at one index (timestamps
            that repeat or go back), or a frame's size differs from its camera's
            calibration.
        """
        stop = self.n_frames if stop is None else stop
        readers = [
            _Reader(v, cam, self.frame_index_of(c), self)
            for c, (v, cam) in enumerate(zip(self.videos, self.cameras, strict=True))
        ]
        pool = ThreadPoolExecutor(max_workers=len(readers))
        pending = []
        try:
            pending = [pool.submit(r.open_at, start) for r in readers]
            heads = [f.result() for f in pending]
            for i in range(start, stop):
                imgs: list[np.ndarray | None] = [None] * len(readers)
                pending = [None] * len(readers)
                for c, (r, head) in enumerate(zip(readers, heads, strict=True)):
                    if head is None:
                        r.check_may_end(i)
                    elif head[0] == i:
                        imgs[c] = head[1]
                        if i + 1 < stop or stop == self.n_frames:
                            pending[c] = pool.submit(r.advance)
                    elif head[0] < i:
                        raise RecordingError(f"{r.path}: two frames at recording frame {head[0]}")
                yield i, imgs
                heads = [
                    h if f is None else f.result() for h, f in zip(heads, pending, strict=True)
                ]
            if stop == self.n_frames:
                for r, head in zip(readers, heads, strict=True):
                    if head is not None:
                        raise RecordingError(r.too_many())
        finally:
            for f in pending:
                if f is not None:
                    f.exception()  # wait: a capture is not released while it decodes
            pool.shutdown(wait=True)
            for r in readers:
                r.cap.release()


class _Reader:
    """One camera's video, decoded frame by frame with each frame's recording index."""

    def __init__(self, path: Path, cam, index: np.ndarray | None, rec: Recording):
        self.path, self.cam, self.index, self.rec = path, cam, index, rec
        self.cap = cv2.VideoCapture(str(path))
        self.cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        self.k = 0  # frames of the video passed

    def _index(self) -> int:
        if self.index is not None:
            return int(self.index[self.k - 1])
        if self.rec.exact_seek:
            ms = self.cap.get(cv2.CAP_PROP_POS_MSEC)
            return int(round(ms * self.rec.container_fps / 1000.0))
        return self.k - 1

    def open_at(self, start: int):
        """Seek to the first frame at recording index ``start`` or later; its
        ``(index, image)``, or None if the video holds none.

        OpenCV seeks to a frame position, not a timestamp: after a dropped frame the
        position lands past ``start``, so it steps back by the excess and decodes forward.
        """
        if start and self.rec.exact_seek:
            k0 = start if self.index is None else int(np.searchsorted(self.index, start))
            while k0 > 0:
                self.cap.set(cv2.CAP_PROP_POS_FRAMES, k0)
                self.k = k0
                if self.index is not None or not self.cap.grab():
                    break
                self.k += 1
                i = self._index()
                if i <= start:
                    if i == start:
                        return i, self._retrieve()
                    break
                k0 = max(k0 - (i - start), 0)
            else:
                self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self.k = 0
        while True:  # (decode forward: from the first frame where a seek could land off)
            if (self.index is not None and self.k >= self.index.size) or not self.cap.grab():
                return None
            self.k += 1
            i = self._index()
            if i >= start:
                return i, self._retrieve()

    def advance(self):
        """The next frame's ``(index, image)``, or None at the end of the video."""
        if self.index is not None and self.k >= self.index.size:
            if self.cap.grab():
                raise RecordingError(
                    f"{self.path}: has more frames than the {self.index.size} times "
                    "render.json's frame_times_s lists for it"
                )
            return None
        if not self.cap.grab():
            return None
        self.k += 1
        return self._index(), self._retrieve()

    def _retrieve(self) -> np.ndarray:
        ok, img = self.cap.retrieve()
        if not ok:
            raise RecordingError(f"{self.path}: OpenCV cannot decode frame {self.k - 1}")
        if img.ndim == 3:
            img = img[..., 0] if img.shape[2] == 1 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        cam = self.cam
        if img.shape != (cam.height, cam.width):
            raise RecordingError(
                f"{self.path}: frame size {img.shape[1]}x{img.shape[0]} differs from the "
                f"calibration's {cam.width}x{cam.height} for {cam.name}"
            )
        return img

    def check_may_end(self, i: int) -> None:
        """The video has ended before recording frame ``i``: fine when its time list says
        so, an error otherwise."""
        if self.index is not None and self.k >= self.index.size:
            return
        if self.index is not None:
            raise RecordingError(
                f"{self.path}: ends after {self.k} frames, render.json's frame_times_s "
                f"lists {self.index.size}"
            )
        raise RecordingError(
            f"{self.path}: ends after {self.k} frames, render.json says {self.rec.n_frames}"
        )

    def too_many(self) -> str:
        return f"{self.path}: has more frames than the {self.rec.n_frames} render.json says"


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
        disagrees with ``render.json``; a ``frame_times_s`` that names another camera, or
        whose times are off the frame clock, do not increase or fall outside the recording.
        A frame count or frame size that disagrees is reported by :meth:`Recording.frames`
        when it reads that far.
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
    _check_frame_times(meta, info, names)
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


def _check_frame_times(meta: Path, info: dict, names: list) -> None:
    """``render.json``'s optional ``frame_times_s``: per camera, the time (s, the clock of
    ``t0_s``) of each frame its video holds; a frame the camera dropped is not listed."""
    ft = info.get("frame_times_s")
    if ft is None:
        return
    if not isinstance(ft, dict):
        raise RecordingError(f"{meta}: frame_times_s must map camera names to lists of times")
    fr, t0, n = float(info["frame_rate_hz"]), float(info.get("t0_s", 0.0)), int(info["n_frames"])
    for name, times in ft.items():
        if name not in names:
            raise RecordingError(f"{meta}: frame_times_s names camera {name!r}, not in cameras")
        try:
            f = (np.asarray(times, dtype=float).reshape(-1) - t0) * fr
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{meta}: frame_times_s[{name!r}]: not numbers ({exc})") from exc
        idx = np.rint(f)
        bad = np.flatnonzero(~(np.abs(f - idx) <= 0.25))
        if bad.size:
            k = int(bad[0])
            raise RecordingError(
                f"{meta}: frame_times_s[{name!r}][{k}] = {times[k]} s is not on the "
                f"{fr:g} Hz frame clock from t0_s"
            )
        if np.any(np.diff(idx) <= 0) or (idx.size and (idx[0] < 0 or idx[-1] >= n)):
            raise RecordingError(
                f"{meta}: frame_times_s[{name!r}] must increase by whole frames inside the "
                f"{n} frames from t0_s"
            )


def _median_backgrounds(rec: Recording, n: int = 25) -> list[np.ndarray]:
    idx = set(np.linspace(0, rec.n_frames - 1, min(n, rec.n_frames)).astype(int).tolist())
    stacks = [[] for _ in rec.cameras]
    for i, imgs in rec.frames():
        if i in idx:
            for s, im in zip(stacks, imgs, strict=True):
                if im is not None:
                    s.append(im)
    return [np.median(np.stack(s), axis=0).astype(np.uint8) for s in stacks]
