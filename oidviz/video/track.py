"""Silhouette tracker: backlit multi-camera video -> a :class:`~oidviz.trials.Trial`.

Per frame and camera the image is turned into an absorbance ``a = 1 - I / B`` against the
background ``B`` (the recorded empty-arena frame, or the per-pixel median of the video), and
thresholded twice: ``a > fly_threshold`` is the fly (body and wings), ``a > body_threshold``
the body (the body transmits much less of the backlight than a wing, and less than two
overlapping wings). Then:

1. **Position**: the centroid of each view's largest body blob, triangulated across the
   views (:func:`oidviz.video.camera.triangulate`; a centrally projected ellipsoid's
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
   checked against its mirror image (:func:`_resolve_rotation_mirror`).
4. **Quality**: the fit's RMS residual (pixels) and the centroid triangulation's
   reprojection error are kept per frame. A frame is invalid when fewer than 2 views see the
   body, when either wing is hidden by the body in more than one view (its pose would be a
   guess), or when the fit residual exceeds ``max_residual_px``.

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

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy import optimize
from scipy.spatial import cKDTree

from oidviz.kinematics import BETA_DEFAULT, matrix_to_quat, wing_angles_to_quat
from oidviz.trials import Trial
from oidviz.video.camera import Camera, read_opencv_yaml, triangulate
from oidviz.video.render import FlyModel, model_from_info

__all__ = [
    "RecordingError",
    "TrackConfig",
    "TrackResult",
    "Recording",
    "open_recording",
    "track_recording",
    "tracking_errors",
]

_Z = np.array([0.0, 0.0, 1.0])
_DEG = math.pi / 180


class RecordingError(ValueError):
    """A recording folder is incomplete or inconsistent; the message names the file."""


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
        Residual evaluations per frame fit.
    model_spacing_px : float
        Distance from a wing pixel to the nearest projected model point that counts as on
        the wing (about half the spacing of the model's planform points), pixels.
    diff_step : float
        Forward-difference step of the fit's Jacobian, rad.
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
    diff_step: float = 1e-3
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
    seconds: float
    cpu_seconds: float


# ---------------------------------------------------------------------------------- input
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

    def frames(self, start: int = 0, stop: int | None = None):
        """Yield ``(i, [image per camera])`` for frames ``start:stop``, uint8 grey."""
        stop = self.n_frames if stop is None else stop
        caps = []
        for v in self.videos:
            cap = cv2.VideoCapture(str(v))
            cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
            if start:
                cap.set(cv2.CAP_PROP_POS_FRAMES, start)
            caps.append(cap)
        try:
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


def open_recording(path) -> Recording:
    """Open and check a folder written by :func:`oidviz.video.render.write_render`.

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
        if vfps > 0 and abs(vfps - fr) > 1e-3 * fr:
            raise RecordingError(f"{v}: frame rate {vfps:g} Hz, render.json says {fr:g} Hz")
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


# ---------------------------------------------------------------------------------- geometry
def _body_frame(axis: np.ndarray, roll: float) -> np.ndarray:
    """Body -> lab rotation with ``x_b = axis`` and roll about it from the level frame
    (``y_b`` horizontal at roll 0: the ZYX bank angle)."""
    y0 = np.cross(_Z, axis)
    y0 /= np.linalg.norm(y0)
    z0 = np.cross(axis, y0)
    c, s = math.cos(roll), math.sin(roll)
    return np.column_stack([axis, c * y0 + s * z0, -s * y0 + c * z0])


def _roll_of(R: np.ndarray) -> float:
    axis = R[:, 0]
    y0 = np.cross(_Z, axis)
    y0 /= np.linalg.norm(y0)
    z0 = np.cross(axis, y0)
    return math.atan2(R[:, 1] @ z0, R[:, 1] @ y0)


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


_MIRROR = np.diag([1.0, -1.0, 1.0])
_R_BETA = _ry(-BETA_DEFAULT)


def _wing_R(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wing -> body matrices of :func:`oidviz.kinematics.wing_angles_to_quat` (reference
    stroke plane, no roll): ``R_y(-beta) R_z(-phi) R_x(theta) R_y(-alpha)`` for the left wing
    and its x-z mirror image for the right."""
    ph, th, al = angles[0:3]
    Rl = _R_BETA @ _rz(-ph) @ _rx(th) @ _ry(-al)
    ph, th, al = angles[3:6]
    Rr = _MIRROR @ (_R_BETA @ _rz(-ph) @ _rx(th) @ _ry(-al)) @ _MIRROR
    return Rl, Rr


@dataclass
class _View:
    """One camera's silhouettes in a frame (region of interest around the fly)."""

    centroid: np.ndarray  # (2,) px
    axis2d: np.ndarray  # (2,) unit
    elong: float
    x0: int
    y0: int
    dt_out: np.ndarray  # distance to the fly mask, ROI
    body: np.ndarray  # body mask (dilated), ROI, bool
    wing_px: np.ndarray  # (M, 2) sampled wing pixel coordinates (full image)


def _silhouettes(img, inv_bg, cfg: TrackConfig, rng) -> _View | None:
    a = 1.0 - img.astype(np.float32) * inv_bg
    body = (a > cfg.body_threshold).astype(np.uint8)
    n, lab, stats, cents = cv2.connectedComponentsWithStats(body, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < cfg.min_body_px:
        return None
    fly = (a > cfg.fly_threshold).astype(np.uint8)
    nf, flab, fstats, _ = cv2.connectedComponentsWithStats(fly, connectivity=8)
    ys, xs = np.nonzero(lab == k)
    fk = int(flab[ys[0], xs[0]])
    bx, by, bw, bh = (int(v) for v in fstats[fk, :4])
    pad = 8
    x0, y0 = max(bx - pad, 0), max(by - pad, 0)
    x1, y1 = min(bx + bw + pad, img.shape[1]), min(by + bh + pad, img.shape[0])
    fly_roi = (flab[y0:y1, x0:x1] == fk).astype(np.uint8)
    body_roi = (lab[y0:y1, x0:x1] == k).astype(np.uint8)
    dt_out = cv2.distanceTransform(1 - fly_roi, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    body_d = cv2.dilate(body_roi, np.ones((5, 5), np.uint8)).astype(bool)
    wy, wx = np.nonzero(fly_roi.astype(bool) & ~body_d)
    if wy.size > cfg.n_wing_pixels:
        sel = rng.choice(wy.size, cfg.n_wing_pixels, replace=False)
        wy, wx = wy[sel], wx[sel]
    m = cv2.moments(body_roi, binaryImage=True)
    c = np.array([m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0])
    cov = np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]
    w, v = np.linalg.eigh(cov)
    elong = float((w[1] - w[0]) / max(w[1] + w[0], 1e-12))
    return _View(
        centroid=c,
        axis2d=v[:, 1],
        elong=elong,
        x0=x0,
        y0=y0,
        dt_out=dt_out,
        body=body_d,
        wing_px=np.column_stack([wx + x0, wy + y0]).astype(float),
    )


def _body_axis(cams: list[Camera], views: list[_View | None]) -> np.ndarray | None:
    rows = []
    for cam, v in zip(cams, views, strict=True):
        if v is None or v.elong < 0.05:
            continue
        p0 = cam.normalize(v.centroid)
        p1 = cam.normalize(v.centroid + 10.0 * v.axis2d)
        n_c = np.cross(np.append(p0, 1.0), np.append(p1, 1.0))
        n_w = cam.R.T @ n_c
        rows.append(v.elong * n_w / np.linalg.norm(n_w))
    if len(rows) < 2:
        return None
    _, _, vt = np.linalg.svd(np.array(rows))
    ax = vt[-1]
    return ax if ax[2] >= 0 else -ax  # head up (body pitch > 0)


def _sample(dt: np.ndarray, uv: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """Bilinear distance-transform lookup; outside the ROI adds the distance to it."""
    h, w = dt.shape
    x = uv[:, 0] - x0
    y = uv[:, 1] - y0
    xc = np.clip(x, 0.0, w - 1.001)
    yc = np.clip(y, 0.0, h - 1.001)
    ix = xc.astype(np.intp)
    iy = yc.astype(np.intp)
    fx = xc - ix
    fy = yc - iy
    d = (
        dt[iy, ix] * (1 - fx) * (1 - fy)
        + dt[iy, ix + 1] * fx * (1 - fy)
        + dt[iy + 1, ix] * (1 - fx) * fy
        + dt[iy + 1, ix + 1] * fx * fy
    )
    return d + np.hypot(x - xc, y - yc)


class _WingFit:
    """Residuals of roll and the six wing angles against one frame's silhouettes."""

    def __init__(self, cams, views, model: FlyModel, pos, axis, cfg: TrackConfig):
        self.cams = [c for c, v in zip(cams, views, strict=True) if v is not None]
        self.views = [v for v in views if v is not None]
        self.model = model
        self.pos = pos
        self.axis = axis
        self.ng = model.wing_grid.shape[0]
        self.no = model.wing_outline.shape[0]
        self.local = (
            np.concatenate([model.grid("left"), model.outline("left")]),
            np.concatenate([model.grid("right"), model.outline("right")]),
        )
        self.cfg = cfg
        self.prior_p = None
        self.prior_sd = np.array([cfg.prior_sd_roll_deg] + [cfg.prior_sd_wing_deg] * 6) * _DEG
        # distortion-free cameras are projected here directly (P); others through cv2
        self.P = [None if c.has_distortion else c.P for c in self.cams]
        R0 = _body_frame(axis, 0.0)
        self.y0, self.z0 = R0[:, 1].copy(), R0[:, 2].copy()

    def points(self, P) -> np.ndarray:
        """World points (B, 2, Q + O, 3) of parameter sets ``P`` (B, 7): each wing's grid,
        then its outline."""
        B = P.shape[0]
        c, sn = np.cos(P[:, 0])[:, None], np.sin(P[:, 0])[:, None]
        Rb = np.stack(
            [np.broadcast_to(self.axis, (B, 3)), c * self.y0 + sn * self.z0,
             c * self.z0 - sn * self.y0],
            axis=2,
        )  # fmt: skip
        out = np.empty((B, 2) + self.local[0].shape)
        for b in range(B):
            for k, Rw in enumerate(_wing_R(P[b, 1:7])):
                out[b, k] = self.pos + (self.model.hinge[k] + self.local[k] @ Rw.T) @ Rb[b].T
        return out

    def _project(self, j, X):
        P = self.P[j]
        if P is None:
            return self.cams[j].project(X)
        h = X @ P[:, :3].T + P[:, 3]
        return h[..., :2] / h[..., 2:3]

    def data_residuals(self, P) -> np.ndarray:
        """Image residuals (B, R) of parameter sets ``P`` (B, 7), pixels."""
        W = self.points(P)
        B, ng = P.shape[0], self.ng
        r = []
        for j, v in enumerate(self.views):
            uv = self._project(j, W)  # (B, 2, Q + O, 2)
            r.append(_sample(v.dt_out, uv[:, :, :ng].reshape(-1, 2), v.x0, v.y0).reshape(B, -1))
            if v.wing_px.shape[0]:
                # wing pixels must lie on a wing: distance to the nearest projected model
                # point, less the half-spacing of the model's points
                m = uv.reshape(B, -1, 2)
                d = np.stack([cKDTree(m[b]).query(v.wing_px)[0] for b in range(B)])
                r.append(np.maximum(d - self.cfg.model_spacing_px, 0.0))
        return np.concatenate(r, axis=1)

    def hidden(self, p) -> np.ndarray:
        """Fraction of each wing's grid points (projected) on the body blob, (views, 2)."""
        W = self.points(p[None])[0]
        out = []
        for j, v in enumerate(self.views):
            uv = self._project(j, W)
            h = []
            for g in uv[:, : self.ng]:
                x = np.round(g[:, 0] - v.x0).astype(int)
                y = np.round(g[:, 1] - v.y0).astype(int)
                inside = (x >= 0) & (x < v.body.shape[1]) & (y >= 0) & (y < v.body.shape[0])
                hit = np.zeros(x.size, bool)
                hit[inside] = v.body[y[inside], x[inside]]
                h.append(float(hit.mean()))
            out.append(h)
        return np.array(out)

    def residuals(self, p):
        r = self.data_residuals(p[None])[0]
        if self.prior_p is None:
            return r
        d = p - self.prior_p
        d[1:] = (d[1:] + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([r, d / self.prior_sd])

    def jacobian(self, p):
        """Forward differences of :meth:`residuals`, all 7 steps in one batch."""
        h = self.cfg.diff_step
        P = np.vstack([p, p + h * np.eye(7)])
        R = self.data_residuals(P)
        J = ((R[1:] - R[0]) / h).T
        if self.prior_p is None:
            return J
        return np.vstack([J, np.diag(1.0 / self.prior_sd)])

    def rms(self, p) -> float:
        r = self.data_residuals(p[None])[0]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    def solve(self, p0):
        res = optimize.least_squares(
            self.residuals,
            p0,
            jac=self.jacobian,
            loss="soft_l1",
            f_scale=2.0,
            x_scale=np.full(7, 0.1),
            max_nfev=self.cfg.max_nfev,
        )
        return res.x


def _grid_start(fit: _WingFit) -> np.ndarray:
    best, best_c = None, np.inf
    for roll in np.deg2rad([-30.0, 0.0, 30.0]):
        for phi in np.deg2rad([-45.0, -15.0, 15.0, 45.0, 75.0]):
            for al in np.deg2rad(np.arange(0.0, 360.0, 30.0)):
                p = np.array([roll, phi, 0.0, al, phi, 0.0, al])
                c = np.sum(fit.residuals(p) ** 2)
                if c < best_c:
                    best, best_c = p, c
    return best


def _check_wing_branches(fit: _WingFit, p, prev, prev_rms: float, cfg: TrackConfig):
    """Refit from a wing's other mirror branches when the fit looks like it jumped.

    A flat wing's silhouettes are unchanged, or nearly, under reflections of its chord about
    the stroke plane (``alpha -> -alpha``), about the plane normal to the stroke direction
    (``pi - alpha``) and both (``alpha + pi``) when the views are symmetric about those
    planes. When the residual grew by more than ``branch_residual_ratio`` over the previous
    frame's, or a wing's rotation jumped by more than ``branch_jump_deg``, each wing's
    three other branches (and the previous rotation) are refitted and the best fit kept.
    """
    rms = fit.rms(p)
    jump = [abs(_wrap(p[k + 2] - prev[k + 2])) > cfg.branch_jump_deg * _DEG for k in (1, 4)]
    grew = np.isfinite(prev_rms) and rms > cfg.branch_residual_ratio * prev_rms + 0.05
    if not (grew or any(jump)):
        return p
    for k, jumped in zip((1, 4), jump, strict=True):
        if not (grew or jumped):
            continue
        al = p[k + 2]
        for cand in (-al, np.pi - al, al + np.pi, prev[k + 2]):
            q0 = p.copy()
            q0[k + 2] = _wrap(cand)
            q0[k + 1] = prev[k + 1]  # deviation from the previous frame
            q = fit.solve(q0)
            rq = fit.rms(q)
            if rq < rms:
                p, rms = q, rq
    return p


def _resolve_rotation_mirror(fit: _WingFit, p, prev, cfg: TrackConfig) -> np.ndarray:
    """Pick between a wing's rotation ``alpha`` and its mirror ``pi - alpha``.

    A flat wing at ``alpha`` and at ``pi - alpha`` are mirror images in the plane through
    the span normal to the stroke direction; when the cameras' viewing directions are
    symmetric about that plane (a fly heading along a camera axis of an orthogonal rig) the
    silhouettes are identical. Where the fit lands on the branch that would put the trailing
    edge first (``alpha > 90 deg`` while the wing sweeps forward, or ``< 90 deg`` backward:
    a negative angle of attack), the mirror is refitted and kept unless it fits clearly worse.
    """
    margin = cfg.mirror_margin_deg * _DEG
    rms = fit.rms(p)
    for k in (1, 4):  # phi index of the left, right wing; alpha at k + 2
        dphi = _wrap(p[k] - prev[k])
        al = _wrap(p[k + 2])
        wrong = (dphi > 0.5 * _DEG and al > np.pi / 2 + margin) or (
            dphi < -0.5 * _DEG and 0 <= al < np.pi / 2 - margin
        )
        if not wrong:
            continue
        q0 = p.copy()
        q0[k + 2] = _wrap(np.pi - al)
        q = fit.solve(q0)
        rq = fit.rms(q)
        if rq <= 1.25 * rms + 0.2:
            p, rms = q, rq
    return p


# ---------------------------------------------------------------------------------- tracking
def track_recording(
    rec: Recording,
    config: TrackConfig | None = None,
    *,
    frames: tuple[int, int] | None = None,
    seed: int = 0,
    progress=None,
) -> TrackResult:
    """Track every frame of a recording (see the module docstring).

    Parameters
    ----------
    rec : Recording
        From :func:`open_recording`.
    frames : (start, stop), optional
        Frame range (default all).
    seed : int
        Seed of the wing-pixel subsampling.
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
    history: list[np.ndarray] = []
    prev_rms = np.nan
    t0 = time.perf_counter()
    c0 = time.process_time()
    for i, imgs in rec.frames(start, stop):
        k = i - start
        views = [_silhouettes(im, ib, cfg, rng) for im, ib in zip(imgs, inv_bg, strict=True)]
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
    trial = _to_trial(rec, start, stop, pos, R_body, wings, valid, fit_res, body_res, cfg)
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
        seconds=seconds,
        cpu_seconds=cpu,
    )


def _nan_list(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.ravel(a)]


def _to_trial(rec, start, stop, pos, R_body, wings, valid, fit_res, body_res, cfg) -> Trial:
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
                "fit_residual_px": _nan_list(fit_res),
                "body_residual_px": _nan_list(body_res),
            },
            "render_source": info.get("source", {}),
        },
        notes=f"tracked from {len(rec.cameras)} camera video(s) by oidviz track",
        ground_truth=gt,
    )


# ---------------------------------------------------------------------------------- scoring
def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _correlation_time(e: np.ndarray, fs: float) -> float:
    """Lag (s) at which the error's autocorrelation first falls below 1/e (longest finite
    run; NaN if shorter than 8 frames)."""
    ok = np.isfinite(e)
    best = (0, 0)
    i = 0
    while i < ok.size:
        if ok[i]:
            j = i
            while j < ok.size and ok[j]:
                j += 1
            if j - i > best[1] - best[0]:
                best = (i, j)
            i = j
        else:
            i += 1
    x = e[best[0] : best[1]]
    if x.size < 8:
        return float("nan")
    x = x - x.mean()
    den = float(x @ x)
    if den == 0:
        return 0.0
    for lag in range(1, x.size // 2):
        if float(x[:-lag] @ x[lag:]) / den < math.exp(-1):
            return lag / fs
    return float("nan")


def tracking_errors(result: TrackResult) -> dict:
    """Errors of a tracking result against the true poses its trial carries (rendered trials).

    Returns RMS of: the 3-D position error (mm, and in body lengths of 3.14 mm) and body yaw,
    pitch and roll (ZYX Euler angles: heading, nose-up pitch, bank; deg) over the frames
    where the body was measured; each wing's stroke, deviation and rotation in the reference
    stroke plane (deg) over the valid frames; each with the error's correlation time (s, the
    lag where its autocorrelation falls below 1/e), and the valid fractions.

    Raises
    ------
    ValueError
        The trial carries no true poses (``ground_truth.series["true_position"]``...).
    """
    from scipy.spatial.transform import Rotation

    from oidviz.kinematics import quat_to_wing_angles

    trial = result.trial
    gt = trial.ground_truth
    if gt is None or "true_position" not in gt.series:
        raise ValueError(f"trial {trial.trial_id}: carries no true poses to score against")
    s = gt.series
    fs = trial.frame_rate
    vb = result.body_measured
    vw = trial.valid
    out: dict = {
        "n_frames": int(vw.size),
        "body_measured_fraction": float(vb.mean()),
        "valid_fraction": float(vw.mean()),
    }

    def put(name, err, mask, scale):
        e = np.where(mask, err, np.nan) * scale
        rms = float(np.sqrt(np.nanmean(e**2))) if np.any(mask) else float("nan")
        out[name] = {"rms": rms, "tau_s": _correlation_time(e, fs)}

    dp = result.position - s["true_position"]
    put("position_mm", np.linalg.norm(dp, axis=1), vb, 1e3)
    out["position_body_lengths"] = out["position_mm"]["rms"] / 3.14
    eul_t = Rotation.from_quat(s["true_q_body"], scalar_first=True).as_euler("ZYX")
    eul = np.full_like(eul_t, np.nan)
    if np.any(vb):
        eul[vb] = Rotation.from_quat(result.q_body[vb], scalar_first=True).as_euler("ZYX")
    d = _wrap(eul - eul_t)
    put("yaw_deg", d[:, 0], vb, 1 / _DEG)
    put("pitch_deg", -d[:, 1], vb, 1 / _DEG)
    put("roll_deg", d[:, 2], vb, 1 / _DEG)
    for side in ("left", "right"):
        q = getattr(trial, f"q_{side}")
        tru = np.stack(quat_to_wing_angles(s[f"true_q_{side}"], side))
        est = np.full_like(tru, np.nan)
        if np.any(vw):
            est[:, vw] = np.stack(quat_to_wing_angles(q[vw], side))
        d = _wrap(est - tru)
        for j, name in enumerate(("stroke", "deviation", "rotation")):
            put(f"{side}_{name}_deg", d[j], vw, 1 / _DEG)
    return out
