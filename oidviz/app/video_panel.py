"""The Trials tab's "camera frames" folder: each camera's frame at the scrubber time, the tracked
model drawn on it, and the same frame logged to rerun.

A trial has video when its provenance names a recording folder
(:mod:`oidviz.video.overlay`). The frames are decoded on the app's worker thread (a window of
frames per seek), never on viser's threads; each frame a user scrubs to is logged to rerun once
(:func:`oidviz.app.rr_log.log_video_frame`), on the ``time`` timeline.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from oidviz.app.rr_log import log_video_frame
from oidviz.video.overlay import zoomed_overlay

if TYPE_CHECKING:
    from oidviz.app.client import ClientUI
    from oidviz.app.compute import TrialData

__all__ = ["VideoPanel", "PANEL_PX"]

PANEL_PX = 240
"""Side of each camera's image in the panel, px (a window around the fly, resized)."""


class VideoPanel:
    """Camera frames of the open trial in a viser GUI folder.

    Parameters
    ----------
    ui : ClientUI
        The browser tab (its app, worker submission and error display).
    gui : viser GuiApi
        The tab's GUI.
    folder : viser GuiFolderHandle
        The folder the images go into.
    """

    def __init__(self, ui: ClientUI, gui, folder):
        self.ui = ui
        self.gui = gui
        self.folder = folder
        with folder:
            self.msg = gui.add_markdown("pick a trial")
        self.video = None
        self.trial_id: str | None = None
        self.images: list = []
        self.shown: int | None = None  # frame on screen

    def open(self, data: TrialData) -> None:
        """Show the video of a newly picked trial, or say why there is none (worker thread).

        Parameters
        ----------
        data : TrialData
            The picked trial.
        """
        for h in self.images:
            h.remove()
        self.images = []
        self.shown = None
        self.trial_id = data.trial.trial_id
        self.video, problem = self.ui.app.video(data)
        if self.video is None:
            self.msg.content = problem or (
                "no video: the trial's provenance names no recording folder "
                "(`oidviz track` writes one)"
            )
            return
        blank = np.full((PANEL_PX, PANEL_PX, 3), 255, np.uint8)
        with self.folder:
            self.images = [
                self.gui.add_image(blank, label=cam, format="jpeg", jpeg_quality=90)
                for cam in self.video.cameras
            ]
        self.msg.content = f"`{self.video.folder.name}`: {len(self.images)} cameras"

    def request(self, k: int) -> None:
        """Ask for frame ``k`` (viser thread: the decoding runs on the worker).

        Parameters
        ----------
        k : int
            Trial frame index.
        """
        video, tid = self.video, self.trial_id
        if video is None or tid is None:
            return
        self.ui._submit("video", lambda: self._show(video, tid, int(k)), f"video frame {k}")

    def _show(self, video, tid: str, k: int) -> None:
        if video is not self.video or k == self.shown:
            return  # another trial was picked meanwhile, or the frame is on screen
        imgs = video.images(k)
        parts = video.outlines(k)
        for h, img, p in zip(self.images, imgs, parts, strict=True):
            h.image = zoomed_overlay(img, p, PANEL_PX)[0]
        t = float(video.trial.t[k])
        n_parts = sum(len(p) for p in parts)
        q = video.quality(k)
        fit = "".join(
            f"; {label} {q[key]:.2f} px" if np.isfinite(q[key]) else f"; {label} none"
            for key, label in (("fit_residual_px", "wing fit residual"),
                               ("body_residual_px", "body triangulation residual"))
            if key in q
        )  # fmt: skip
        self.msg.content = (
            f"`{video.folder.name}`: frame {k} (recording frame {video.start + k}), "
            f"t = {t:.4f} s; "
            + (
                "tracked model drawn (body yellow, left wing red, right wing green)"
                if n_parts
                else "**untracked frame** (no pose to draw)"
            )
            + fit
        )
        self.shown = k
        session = self.ui.app.session
        if session.claim_video_frame(tid, k):
            log_video_frame(session, tid, t, video.cameras, imgs, parts)
