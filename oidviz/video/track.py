"""Silhouette tracker: backlit multi-camera video -> a :class:`~oidviz.trials.Trial`.

Per frame and camera the image is turned into an absorbance ``a = 1 - I / B`` against the
background ``B`` (the recorded empty-arena frame, or the per-pixel median of the video), and
thresholded twice: ``a > fly_threshold`` is the fly (body and wings), ``a > body_threshold``
the body (the body transmits much less of the backlight than a wing, and less than two
overlapping wings). Then:

1. **Position**: the centroid of each view's largest body blob, triangulated across the
   views (:func:`oidviz.video.triangulation.triangulate`; a centrally projected ellipsoid's
   silhouette centroid is the projection of its centre to within (size / distance)^2).
2. **Body axis**: each view's blob principal axis spans, with the camera centre, a plane
   that contains the 3-D body axis; the axis is the direction closest to lying in all of
   them (smallest right singular vector of the stacked plane normals, each weighted by the
   blob's elongation). Head and tail are told apart by assuming the head is up (body pitch
   > 0; 16-83 deg in the synthetic trials, about 47 deg in free flight).
3. **Roll and wings**: body roll about that axis and stroke, deviation and rotation of each
   wing (:func:`oidviz.kinematics.wing_angles_to_quat`, reference stroke plane) are fitted
   together to the silhouettes by robust least squares: the projected wing-planform points
   must lie on the fly (distance transform of the fly mask) and the wing pixels must lie on a
   projected wing (within ``model_spacing_px`` of a projected planform point). The fit starts
   from the previous two frames' constant-velocity extrapolation with a weak prior on it;
   the first frame (and a frame after a loss) starts from the best of a small grid of
   symmetric wing poses. A wing rotation on the branch of negative angle of attack is
   checked against its mirror image
   (:func:`~oidviz.video.wing_fit._resolve_rotation_mirror`).
4. **Quality**: the fit's RMS residual (pixels) and the centroid triangulation's
   reprojection error are kept per frame. A frame is invalid when fewer than 2 views see the
   body, when either wing is hidden by the body in more than one view (its pose would be a
   guess), when the fit residual exceeds ``max_residual_px``, or when a camera dropped the
   frame (:meth:`Recording.frames` places each video frame at its timestamp; a frame a
   video does not hold is not tracked, and the frames after it keep their times).

Steps 1 and 2 are in :mod:`oidviz.video.silhouette`, step 3 in :mod:`oidviz.video.wing_fit`;
this module runs them frame by frame (:func:`track_recording`) and re-exports the recording
folder (:mod:`oidviz.video.recording`: :func:`open_recording`, :class:`Recording`,
:class:`RecordingError`) and the scoring against true poses (:mod:`oidviz.video.score`:
:func:`tracking_errors`).

Not done here, unlike a lab tracker (e.g. Fontaine et al. 2009): no asymmetric body template
(head and tail are told apart by the head-up assumption; roll is seen only through the
wings, where it trades against a left-right stroke asymmetry because the stroke-plane
normal lies close to the body axis), no wing hinge or wing-edge model beyond a flat
planform, no legs, no handling of a second animal or of clutter, no smoothing across
frames, the rotation mirror resolved only by the angle-of-attack rule, and one fixed pair
of thresholds instead of adaptive segmentation.

References
----------
Fontaine, E. I., Zabala, F., Dickinson, M. H. and Burdick, J. W. (2009) Wing and body motion
during flight initiation in Drosophila revealed by automated visual tracking. J. Exp. Biol.
212:1307-1323 (model-based multi-view fly tracking).
Hartley, R. and Zisserman, A. (2003) Multiple View Geometry, 2nd ed., Sect 12.2.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from oidviz.kinematics import matrix_to_quat, wing_angles_to_quat
from oidviz.trials import Trial
from oidviz.video.recording import Recording, RecordingError, open_recording
from oidviz.video.score import _correlation_time as _correlation_time
from oidviz.video.score import tracking_errors
from oidviz.video.silhouette import _body_axis, _body_frame, _silhouettes
from oidviz.video.triangulation import triangulate
from oidviz.video.wing_fit import (
    _check_wing_branches,
    _grid_start,
    _resolve_rotation_mirror,
    _WingFit,
)

if TYPE_CHECKING:
    from collections.abc import Callable

__all__ = [
    "RecordingError",
    "TrackConfig",
    "TrackResult",
    "Recording",
    "open_recording",
    "track_recording",
    "tracking_errors",
]


@dataclass(frozen=True)
class TrackConfig:
    """Tracker settings.

    Attributes
    ----------
    fly_threshold, body_threshold : float
        Absorbance ``1 - I / B`` above which a pixel is fly / body.
    min_body_px : int
        Smallest body blob accepted, pixels.
    fit_wings : bool
        Fit roll and wing angles (False: body position and axis only, roll 0, wings NaN).
    n_wing_pixels : int
        Wing pixels sampled per view for the fit.
    prior_sd_roll_deg, prior_sd_wing_deg : float
        Standard deviation of the prior on the change from the predicted pose, deg.
    max_residual_px : float
        Frames whose fit RMS residual exceeds this are invalid.
    max_nfev : int
        Residual (and Jacobian) evaluations per wing fit.
    model_spacing_px : float
        Distance from a wing pixel to the nearest projected model point that counts as on
        the wing (about half the spacing of the model's planform points), pixels.
    mirror_margin_deg : float
        How far past 90 deg a wing's rotation must be, on the side that gives a negative
        angle of attack, before its mirror ``180 deg - alpha`` is tried.
    branch_residual_ratio, branch_jump_deg : float
        Growth of the fit residual over the previous frame's, or jump of a wing rotation,
        that triggers a refit from the wing's other mirror branches.
    """

    fly_threshold: float = 0.15
    body_threshold: float = 0.75
    min_body_px: int = 12
    fit_wings: bool = True
    n_wing_pixels: int = 150
    prior_sd_roll_deg: float = 3.0
    prior_sd_wing_deg: float = 30.0
    max_residual_px: float = 2.5
    max_nfev: int = 15
    model_spacing_px: float = 1.0
    mirror_margin_deg: float = 10.0
    branch_residual_ratio: float = 1.3
    branch_jump_deg: float = 40.0


@dataclass(frozen=True)
class TrackResult:
    """Output of :func:`track_recording`.

    Attributes
    ----------
    trial : Trial
        Tracked poses, valid only where body and both wings were measured (the data model
        needs every pose); carries the truth of a rendered trial when the folder has one.
        The quality channels are also in ``trial.provenance["quality"]``.
    position : ndarray, shape (N, 3)
        Body position wherever the body was measured (also on frames invalid in ``trial``,
        e.g. with ``fit_wings=False``), m.
    q_body : ndarray, shape (N, 4)
        Body orientation wherever measured (roll 0 without the wing fit).
    body_measured : ndarray of bool, shape (N,)
        The body was seen in 2 or more views and its axis determined.
    fit_residual_px : ndarray, shape (N,)
        RMS residual of the wing/roll fit, pixels (NaN where not fitted).
    body_residual_px : ndarray, shape (N,)
        Reprojection error of the triangulated body centroid, pixels.
    wing_visible_views : ndarray of int, shape (N, 2)
        Views in which the left / right wing is not hidden by the body.
    dropped : ndarray of bool, shape (N,)
        A camera's video holds no image of the frame (a dropped frame: its timestamp, or
        ``render.json``'s ``frame_times_s``, skips it); the frame is invalid and unmeasured.
    seconds, cpu_seconds : float
        Wall-clock and process CPU time of the tracking loop (video decoding included).
    """

    trial: Trial
    position: np.ndarray
    q_body: np.ndarray
    body_measured: np.ndarray
    fit_residual_px: np.ndarray
    body_residual_px: np.ndarray
    wing_visible_views: np.ndarray
    dropped: np.ndarray
    seconds: float
    cpu_seconds: float


def track_recording(
    rec: Recording,
    config: TrackConfig | None = None,
    *,
    frames: tuple[int, int] | None = None,
    seed: int = 0,
    progress: Callable[[int, int], object] | None = None,
) -> TrackResult:
    """Track every frame of a recording (see the module docstring).

    Parameters
    ----------
    rec : Recording
        From :func:`open_recording`.
    config : TrackConfig, optional
        Thresholds, fit and validity settings; default :class:`TrackConfig`.
    frames : (int, int), optional
        Frame range ``start:stop`` (``stop`` excluded; default all).
    seed : int
        Seed of the wing-pixel subsampling.
    progress : callable, optional
        Called as ``progress(frames_done, n_frames)`` after each frame.

    Returns
    -------
    TrackResult
        The tracked :class:`~oidviz.trials.Trial` (lab-frame position in m, body -> lab and
        wing -> body quaternions; ``valid`` where the body and both wings were measured,
        ground truth of a rendered trial attached), the body position and orientation
        wherever the body alone was measured, per-frame fit and triangulation residuals
        (pixels), wing visibility per view, and the wall-clock and CPU time (s).

    Raises
    ------
    ValueError
        If ``frames`` is not ``0 <= start < stop <= n_frames``.
    RecordingError
        If a video is shorter, longer or of another frame size than the recording says, or
        the ``truth.h5`` that ``render.json`` names is missing or of another length.
    """
    cfg = TrackConfig() if config is None else config
    N = rec.n_frames
    start, stop = (0, N) if frames is None else (int(frames[0]), int(frames[1]))
    if not (0 <= start < stop <= N):
        raise ValueError(f"frames: need 0 <= start < stop <= {N}, got {start}:{stop}")
    n = stop - start
    rng = np.random.default_rng(seed)
    inv_bg = [1.0 / np.maximum(b.astype(np.float32), 1.0) for b in rec.backgrounds]
    pos = np.full((n, 3), np.nan)
    R_body = np.full((n, 3, 3), np.nan)
    wings = np.full((n, 6), np.nan)
    fit_res = np.full(n, np.nan)
    body_res = np.full(n, np.nan)
    visible = np.zeros((n, 2), dtype=int)
    valid = np.zeros(n, dtype=bool)
    dropped = np.zeros(n, dtype=bool)
    history: list[np.ndarray] = []
    last_views: list = [None] * len(rec.cameras)  # each view's search window comes from here
    prev_rms = np.nan
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i, imgs in rec.frames(start, stop):
        k = i - start
        if any(im is None for im in imgs):  # a camera dropped this frame: invalid, no guess
            dropped[k] = True
            history = []
            if progress is not None:
                progress(k + 1, n)
            continue
        views = [
            _silhouettes(im, ib, cfg, rng, near)
            for im, ib, near in zip(imgs, inv_bg, last_views, strict=True)
        ]
        last_views = views
        uv = np.array([[v.centroid] if v is not None else [[np.nan, np.nan]] for v in views])
        tri = triangulate(rec.cameras, uv)
        if tri.n_views[0] < 2:
            history = []
            if progress is not None:
                progress(k + 1, n)
            continue
        X = tri.X[0]
        body_res[k] = tri.reprojection_error[0]
        axis = _body_axis(rec.cameras, views)
        if axis is None:
            history = []
            if progress is not None:
                progress(k + 1, n)
            continue
        pos[k] = X
        if not cfg.fit_wings:
            R_body[k] = _body_frame(axis, 0.0)
            valid[k] = True
            if progress is not None:
                progress(k + 1, n)
            continue
        fit = _WingFit(rec.cameras, views, rec.model, X, axis, cfg)
        if len(history) >= 2:
            p0 = 2 * history[-1] - history[-2]
        elif history:
            p0 = history[-1].copy()
        else:
            p0 = _grid_start(fit)
        fit.prior_p = p0.copy() if history else None
        p = fit.solve(p0)
        if history:
            p = _check_wing_branches(fit, p, history[-1], prev_rms, cfg)
            p = _resolve_rotation_mirror(fit, p, history[-1], cfg)
        hidden = fit.hidden(p)
        vis = (hidden < 0.5).sum(axis=0)
        visible[k] = vis
        fit_res[k] = fit.rms(p)
        R_body[k] = _body_frame(axis, p[0])
        wings[k] = p[1:7]
        ok = bool(np.all(vis >= 2) and fit_res[k] <= cfg.max_residual_px)
        valid[k] = ok
        history = (history + [p])[-2:] if ok else []
        prev_rms = fit_res[k]
        if progress is not None:
            progress(k + 1, n)
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    quality = {"fit_residual_px": fit_res, "body_residual_px": body_res, "dropped": dropped}
    trial = _to_trial(rec, start, stop, pos, R_body, wings, valid, quality, cfg)
    measured = np.all(np.isfinite(R_body.reshape(n, 9)), axis=1)
    q_body = np.full((n, 4), np.nan)
    if np.any(measured):
        q_body[measured] = matrix_to_quat(R_body[measured])
    return TrackResult(
        trial=trial,
        position=np.where(measured[:, None], pos, np.nan),
        q_body=q_body,
        body_measured=measured,
        fit_residual_px=fit_res,
        body_residual_px=body_res,
        wing_visible_views=visible,
        dropped=dropped,
        seconds=seconds,
        cpu_seconds=cpu,
    )


def _nan_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]


def _to_trial(rec, start, stop, pos, R_body, wings, valid, quality, cfg) -> Trial:
    from oidviz.io import load_dataset
    from oidviz.video.render import slice_trial

    info = rec.info
    n = stop - start
    fr = float(info["frame_rate_hz"])
    t = float(info["t0_s"]) + (np.arange(start, stop)) / fr
    ok = np.all(np.isfinite(R_body.reshape(n, 9)), axis=1)
    q_body = np.full((n, 4), np.nan)
    if np.any(ok):
        q_body[ok] = matrix_to_quat(R_body[ok])
    q_left = np.full((n, 4), np.nan)
    q_right = np.full((n, 4), np.nan)
    okw = np.all(np.isfinite(wings), axis=1)
    if np.any(okw):
        w = wings[okw]
        q_left[okw] = wing_angles_to_quat(w[:, 0], w[:, 1], w[:, 2], "left")
        q_right[okw] = wing_angles_to_quat(w[:, 3], w[:, 4], w[:, 5], "right")
    gt = None
    truth_name = info.get("truth")
    if truth_name:
        path = rec.path / truth_name
        if not path.is_file():
            raise RecordingError(f"{path}: named in render.json but missing")
        (truth,) = load_dataset(path)
        if truth.n_frames != rec.n_frames:
            raise RecordingError(
                f"{path}: has {truth.n_frames} frames, render.json says {rec.n_frames}"
            )
        gt = slice_trial(truth, start, stop).ground_truth
    return Trial(
        t=t,
        frame_rate=fr,
        position=pos,
        q_body=q_body,
        q_left=q_left,
        q_right=q_right,
        valid=valid,
        trial_id=f"{info['trial_id']}-tracked",
        species="Drosophila hydei" if gt is not None else "",
        provenance={
            "tracker": "oidviz.video.track",
            "recording": str(rec.path),
            "frames": [int(start), int(stop)],
            "config": asdict(cfg),
            "quality": {
                "fit_residual_px": _nan_list(quality["fit_residual_px"]),
                "body_residual_px": _nan_list(quality["body_residual_px"]),
                "dropped_frames": np.flatnonzero(quality["dropped"]).tolist(),
            },
            "render_source": info.get("source", {}),
        },
        notes=f"tracked from {len(rec.cameras)} camera video(s) by oidviz track",
        ground_truth=gt,
    )
