"""Render -> track: a synthetic trial whose tracked poses come from tracking its own video.

The generator (:mod:`oidviz.synth.dhydei`) gives a trial its tracked poses by adding an
assumed tracking-error model to the truth (first-order Gauss–Markov errors with the RMS
magnitudes of Fontaine et al. 2009 and a correlation time ``tracking_tau_body_s``). Here the
measurement process is simulated instead: the trial's true poses are rendered as backlit
video of the default three-camera rig (:func:`oidviz.video.render.write_render`) and the
videos are tracked (:func:`oidviz.video.track.track_recording`), so the errors that reach the
analysis are whatever the tracker makes of the images: their size, correlation time and
frames it cannot measure are measured, not assumed.

References
----------
Fontaine E. I., Zabala F., Dickinson M. H., Burdick J. W. (2009), "Wing and body motion
during flight initiation in Drosophila revealed by automated visual tracking", J. Exp. Biol.
212:1307–1323.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from oidviz.trials import Trial

if TYPE_CHECKING:
    from oidviz.video.track import TrackConfig

__all__ = ["RenderTrackResult", "render_track_trial", "window_frames"]


@dataclass(frozen=True)
class RenderTrackResult:
    """Output of :func:`render_track_trial`.

    Attributes
    ----------
    trial : Trial
        The tracked trial (frames of the window only; ground truth, true poses and the
        tracker's quality channels attached). Its ``provenance["tracking_model"]`` says how
        its poses were measured.
    frames : (int, int)
        The window, frames ``start:stop`` of the generated trial.
    errors : dict
        :func:`oidviz.video.score.tracking_errors` of the tracking against the true poses:
        RMS and correlation time (s) per channel.
    render_s, track_s : float
        Wall-clock time of rendering and of tracking, s.
    recording : pathlib.Path or None
        The rendered folder when it was kept (``keep_dir``), else None (it was deleted).
    """

    trial: Trial
    frames: tuple[int, int]
    errors: dict
    render_s: float
    track_s: float
    recording: Path | None


def window_frames(
    trial: Trial, window: str | tuple[int, int] = "straight", margin_s: float = 0.02
) -> tuple[int, int]:
    """Frames ``start:stop`` to render and track.

    Parameters
    ----------
    trial : Trial
        A synthetic trial (``ground_truth.straight_segments`` in s).
    window : {"straight", "all"} or (int, int)
        The first true straight-flight segment widened by ``margin_s`` on each side, every
        frame, or frames ``start:stop`` as given.
    margin_s : float
        Margin around the straight segment, s (>= 0).

    Returns
    -------
    (int, int)
        ``0 <= start < stop <= n_frames``.

    Raises
    ------
    ValueError
        An unknown ``window``, a negative ``margin_s``, or ``"straight"`` for a trial with no
        straight segment.
    """
    n = trial.n_frames
    if isinstance(window, tuple):
        start, stop = (int(w) for w in window)
        if not 0 <= start < stop <= n:
            raise ValueError(f"window: need 0 <= start < stop <= {n}, got {start}:{stop}")
        return start, stop
    if window == "all":
        return 0, n
    if window != "straight":
        raise ValueError(f"window: expected 'straight' or 'all', got {window!r}")
    if not (np.isfinite(margin_s) and margin_s >= 0):
        raise ValueError(f"margin_s: must be >= 0, got {margin_s!r}")
    gt = trial.ground_truth
    if gt is None or gt.straight_segments.shape[0] == 0:
        raise ValueError(f"trial {trial.trial_id}: has no true straight segment to track")
    t0, t1 = gt.straight_segments[0]
    start = int(np.searchsorted(trial.t, t0 - margin_s, side="left"))
    stop = int(np.searchsorted(trial.t, t1 + margin_s, side="right"))
    return max(0, start), min(n, max(stop, start + 1))


def render_track_trial(
    trial: Trial,
    *,
    window: str | tuple[int, int] = "straight",
    margin_s: float = 0.02,
    size: int = 1024,
    fov: float = 0.04,
    track_config: TrackConfig | None = None,
    seed: int = 0,
    keep_dir: str | Path | None = None,
) -> RenderTrackResult:
    """Render a synthetic trial's true poses, track the video, return the tracked trial.

    Parameters
    ----------
    trial : Trial
        A trial of :func:`oidviz.synth.generate_dataset` (its true poses are regenerated
        from its provenance: :func:`oidviz.video.render.true_poses`).
    window : {"straight", "all"} or (int, int)
        Which frames (:func:`window_frames`).
    margin_s : float
        Margin around the straight segment, s.
    size : int
        Image width and height of the default rig, pixels.
    fov : float
        Field of view of the default rig at the fly, m.
    track_config : oidviz.video.track.TrackConfig, optional
        Tracker settings (default ``TrackConfig()``: body and wings).
    seed : int
        Seed of the sensor noise and of the tracker's pixel subsampling.
    keep_dir : path-like, optional
        Render into this folder and keep it (the tracked trial then names it as its
        recording, so the app shows its frames); default a temporary folder, deleted.

    Returns
    -------
    RenderTrackResult
        The tracked trial and its errors against the truth.

    Raises
    ------
    ValueError
        A bad ``window`` or ``margin_s`` (:func:`window_frames`), or a trial whose true poses
        cannot be recovered (:func:`oidviz.video.render.true_poses`).
    """
    from oidviz.video.recording import open_recording
    from oidviz.video.render import true_poses, write_render
    from oidviz.video.score import tracking_errors
    from oidviz.video.track import TrackConfig, track_recording

    frames = window_frames(trial, window, margin_s)
    clean, source = true_poses(trial)
    out = Path(keep_dir) if keep_dir is not None else Path(tempfile.mkdtemp(prefix="oidviz-rt-"))
    try:
        info = write_render(
            out, clean, frames=frames, size=size, fov=fov, seed=seed,
            source={"trial_id": trial.trial_id, "truth": source},
        )  # fmt: skip
        res = track_recording(open_recording(out), track_config or TrackConfig(), seed=seed)
        errors = tracking_errors(res)
    finally:
        if keep_dir is None:
            shutil.rmtree(out, ignore_errors=True)
    prov = dict(res.trial.provenance)
    prov["tracking_model"] = (
        f"render -> track: frames {frames[0]}:{frames[1]} of {trial.trial_id} rendered "
        f"({len(info['cameras'])} cameras, {size} px, {fov * 1e3:g} mm field of view) and "
        "tracked by oidviz.video.track"
    )
    prov["generated"] = {k: trial.provenance[k] for k in ("seed", "index") if k in trial.provenance}
    if keep_dir is None:
        prov.pop("recording", None)  # the folder is gone
    tracked = replace(res.trial, trial_id=f"{trial.trial_id}-rt", provenance=prov)
    return RenderTrackResult(
        trial=tracked,
        frames=frames,
        errors=errors,
        render_s=float(info["seconds"]),
        track_s=float(res.seconds),
        recording=out if keep_dir is not None else None,
    )
