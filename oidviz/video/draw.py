"""One synthetic backlit frame: the drawn fly, its poses, silhouettes and image formation.

The fly is drawn as the silhouette a backlit rig records (Muijres et al. 2014: three
orthogonal cameras, infrared back-lighting, 7500 frames/s): a dark body ellipsoid and two
semi-transparent wing planforms on a bright, slightly vignetted background. Each frame
(:func:`render_frame`) integrates ``n_sub`` poses over the exposure (motion blur), is blurred
by the optics (a Gaussian point-spread function) and gets Gaussian sensor noise, then is
quantised to 8 bits. :mod:`oidviz.video.render` renders a whole trial this way to a folder of
videos.

Geometry (:class:`FlyModel`)
----------------------------
* Body: an ellipsoid of revolution centred on the centre of mass, semi-axes
  ``(L/2, w/2, w/2)`` along ``(x_b, y_b, z_b)`` with ``L`` the body length and
  ``w = body_width_ratio * L``. Its silhouette is drawn exactly (under the pinhole model):
  the contour generator of an ellipsoid seen from a point is the ellipse where the tangent
  cone touches it, computed in the frame where the ellipsoid is the unit sphere.
* Wings: flat planforms in the wing frame of :mod:`oidviz.kinematics` (span ``SPAN_SIGN *
  y_w`` from the hinge, chord along ``x_w``), with Ellington's (1984) beta-distributed chord
  ``c(r)`` of :mod:`oidviz.aero.morphology` and a straight span axis a fraction
  ``chord_axis_fraction`` of the local chord behind the leading edge.
* Semi-transparency composes by multiplying transmissions, so where the two wings overlap
  the image is darker than one wing, and the body is darkest.

References
----------
Muijres, F. T., Elzinga, M. J., Melis, J. M. and Dickinson, M. H. (2014) Science 344:172-177.
Ellington, C. P. (1984) Phil Trans R Soc Lond B 305:17-40 (chord distribution).
Hartley, R. and Zisserman, A. (2003) Multiple View Geometry, 2nd ed., Sect 8.3 (the contour
generator of a quadric).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy import stats

from oidviz.aero.morphology import Morphology
from oidviz.kinematics import SPAN_SIGN, quat_to_matrix
from oidviz.video.camera import Camera

if TYPE_CHECKING:
    from collections.abc import Iterable

__all__ = [
    "FlyModel",
    "fly_model",
    "Poses",
    "RenderConfig",
    "body_outline",
    "wing_outlines",
    "backlight",
    "render_frame",
]

_SHIFT = 4  # cv2.fillPoly sub-pixel bits: vertices at 1/16 of a supersampled pixel
_SS = 4  # supersampling per axis: coverage is the mean of 4 x 4 binary samples per pixel


@dataclass(frozen=True)
class FlyModel:
    """The drawn fly (SI units, body frame; see the module docstring).

    Attributes
    ----------
    body_axes : ndarray, shape (3,)
        Ellipsoid semi-axes along ``x_b, y_b, z_b``, m.
    hinge : ndarray, shape (2, 3)
        Left and right hinge positions in the body frame, m.
    wing_outline : ndarray, shape (P, 3)
        Left-wing planform outline in the wing frame, m (closed polygon, leading edge from
        root to tip then trailing edge back); the right wing uses ``y -> -y``.
    wing_grid : ndarray, shape (Q, 3)
        Points filling the left-wing planform (wing frame, m), for the tracker's fit.
    """

    body_axes: np.ndarray
    hinge: np.ndarray
    wing_outline: np.ndarray
    wing_grid: np.ndarray

    def outline(self, side: str) -> np.ndarray:
        """Planform outline of one wing in its wing frame.

        Parameters
        ----------
        side : {"left", "right"}
            Which wing; the right wing's outline is the left one with ``y_w -> -y_w``
            (:data:`oidviz.kinematics.SPAN_SIGN`), so its span is ``-y_w``.

        Returns
        -------
        ndarray, shape (P, 3)
            Closed polygon in the wing frame, m (relative to the hinge).
        """
        return self.wing_outline * np.array([1.0, SPAN_SIGN[side], 1.0])

    def grid(self, side: str) -> np.ndarray:
        """Points filling one wing's planform in its wing frame (the tracker fits them).

        Parameters
        ----------
        side : {"left", "right"}
            Which wing; the right wing's points are the left ones with ``y_w -> -y_w``.

        Returns
        -------
        ndarray, shape (Q, 3)
            Wing-frame points, m (relative to the hinge).
        """
        return self.wing_grid * np.array([1.0, SPAN_SIGN[side], 1.0])


def fly_model(
    morphology: Morphology | None = None,
    *,
    body_width_ratio: float = 0.33,
    chord_axis_fraction: float = 0.25,
    n_stations: int = 16,
) -> FlyModel:
    """Build the drawn fly from a morphology.

    Parameters
    ----------
    morphology : Morphology, optional
        Default *D. hydei* (:class:`oidviz.aero.Morphology`).
    body_width_ratio : float
        Body width over body length (ASSUMPTION, 0.33: no measured value for *D. hydei* here).
    chord_axis_fraction : float
        Fraction of the local chord ahead of the span (rotation) axis (ASSUMPTION, 0.25).
    n_stations : int
        Spanwise stations of the outline, root to tip inclusive (>= 3); the interior ones
        also carry 5 chordwise grid points each.

    Returns
    -------
    FlyModel
        Body semi-axes ``(L/2, w/2, w/2)``, the hinges of the morphology, and the left-wing
        outline and grid in the wing frame (m), with Ellington's (1984) beta-distributed
        chord matching the morphology's wing length, area and radii of the first and second
        moments of area.

    Raises
    ------
    ValueError
        If ``body_width_ratio`` is outside [0.05, 1], ``chord_axis_fraction`` outside [0, 1],
        or ``n_stations < 3``.
    """
    m = Morphology() if morphology is None else morphology
    if not 0.05 <= body_width_ratio <= 1.0:
        raise ValueError(f"body_width_ratio: must lie in [0.05, 1], got {body_width_ratio}")
    if not 0.0 <= chord_axis_fraction <= 1.0:
        raise ValueError(f"chord_axis_fraction: must lie in [0, 1], got {chord_axis_fraction}")
    if n_stations < 3:
        raise ValueError(f"n_stations: must be >= 3, got {n_stations}")
    R, S = m.wing_length, m.wing_area
    r1, r2 = m.r1_hat_value, m.r2_hat
    nu = r1 * (1 - r1) / (r2**2 - r1**2) - 1.0  # Ellington 1984 beta parameters
    p, q = r1 * nu, (1 - r1) * nu
    r_hat = np.linspace(0.0, 1.0, n_stations)
    chord = S / R * stats.beta.pdf(r_hat, p, q)
    r = r_hat * R
    lead = np.column_stack([chord_axis_fraction * chord, r, np.zeros_like(r)])
    trail = np.column_stack([-(1 - chord_axis_fraction) * chord, r, np.zeros_like(r)])
    outline = np.concatenate([lead, trail[::-1]])
    # interior grid for fitting: 5 chordwise points at each interior station
    f = np.array([0.1, 0.3, 0.5, 0.7, 0.9])
    ri, ci = r[1:-1], chord[1:-1]
    xg = (chord_axis_fraction * ci)[:, None] - f[None, :] * ci[:, None]
    grid = np.column_stack([xg.ravel(), np.repeat(ri, f.size), np.zeros(xg.size)])
    L = m.body_length
    axes = np.array([L / 2, body_width_ratio * L / 2, body_width_ratio * L / 2])
    hinge = np.stack([m.hinge_position(+1), m.hinge_position(-1)])
    return FlyModel(body_axes=axes, hinge=hinge, wing_outline=outline, wing_grid=grid)


@dataclass(frozen=True)
class Poses:
    """True poses to render, one row per frame.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Frame times, s.
    frame_rate : float
        Hz.
    position : ndarray, shape (N, 3)
        Centre of mass, lab frame, m.
    q_body, q_left, q_right : ndarray, shape (N, 4)
        Body -> lab and wing -> body quaternions (scalar first), :mod:`oidviz.trials`.
    """

    t: np.ndarray
    frame_rate: float
    position: np.ndarray
    q_body: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True)
class RenderConfig:
    """Image formation settings (8-bit grey levels unless stated).

    Attributes
    ----------
    background : float
        Backlight level at the image centre.
    vignette : float
        Fractional drop of the backlight at the image corners (quadratic profile).
    body_transmission, wing_transmission : float
        Fraction of the backlight passing the body and one wing.
    blur_sigma_px : float
        Standard deviation of the Gaussian point-spread function, pixels.
    noise_sd : float
        Standard deviation of the Gaussian sensor noise, grey levels.
    exposure_s : float
        Exposure time, s (ASSUMPTION 50 us; the frame interval at 7500 frames/s is 133 us).
    n_sub : int
        Poses integrated over the exposure (1 = no motion blur).
    """

    background: float = 210.0
    vignette: float = 0.15
    body_transmission: float = 0.08
    wing_transmission: float = 0.55
    blur_sigma_px: float = 0.8
    noise_sd: float = 2.0
    exposure_s: float = 50e-6
    n_sub: int = 3

    def __post_init__(self) -> None:
        if not 0 < self.background <= 255:
            raise ValueError(f"background: must lie in (0, 255], got {self.background}")
        for name in ("body_transmission", "wing_transmission", "vignette"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}: must lie in [0, 1], got {v}")
        for name in ("blur_sigma_px", "noise_sd", "exposure_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be finite and >= 0, got {v}")
        if int(self.n_sub) != self.n_sub or self.n_sub < 1:
            raise ValueError(f"n_sub: must be an integer >= 1, got {self.n_sub}")


# ---------------------------------------------------------------------------------- geometry
def body_outline(
    center: np.ndarray, R_body: np.ndarray, axes: np.ndarray, eye: np.ndarray, n: int = 48
) -> np.ndarray:
    """World points of an ellipsoid's occluding contour seen from ``eye``.

    Parameters
    ----------
    center : ndarray, shape (F, 3)
        Ellipsoid centre (the centre of mass) per pose, lab frame, m.
    R_body : ndarray, shape (F, 3, 3)
        Body -> lab rotation matrices per pose.
    axes : ndarray, shape (3,)
        Semi-axes along ``x_b, y_b, z_b``, m (:attr:`FlyModel.body_axes`).
    eye : ndarray, shape (3,)
        Viewpoint (the camera centre, :attr:`Camera.center`), lab frame, m.
    n : int
        Number of contour points per pose.

    Returns
    -------
    ndarray, shape (F, n, 3)
        Lab-frame contour points, m, in order around the contour (a closed polygon once
        projected). An eye inside the ellipsoid gives a degenerate (zero-radius) contour.

    Notes
    -----
    With ``X = c + R_b diag(axes) s``, the ellipsoid is the unit sphere in ``s`` and the eye
    is at ``o = diag(axes)^-1 R_b^T (eye - c)``. The tangent cone from ``o`` touches the
    sphere on the circle ``s . o = 1``: centre ``o / |o|^2``, radius ``sqrt(1 - 1/|o|^2)``
    (the contour generator, Hartley & Zisserman 2003, Sect 8.3).
    """
    o = np.einsum("fji,fj->fi", R_body, eye - center) / axes
    oo = np.einsum("fi,fi->f", o, o)
    oo = np.maximum(oo, 1.0 + 1e-12)  # an eye inside the body sees no contour
    u = o / np.sqrt(oo)[:, None]
    a = np.where(np.abs(u[:, :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    rho = np.sqrt(1 - 1 / oo)
    s = (o / oo[:, None])[:, None, :] + rho[:, None, None] * (
        np.cos(th)[None, :, None] * e1[:, None, :] + np.sin(th)[None, :, None] * e2[:, None, :]
    )
    return center[:, None, :] + np.einsum("fij,fnj->fni", R_body, s * axes)


def wing_points(
    points_wing: np.ndarray,
    hinge: np.ndarray,
    position: np.ndarray,
    R_body: np.ndarray,
    R_wing: np.ndarray,
) -> np.ndarray:
    """Wing-frame points -> world; ``points_wing`` (P, 3), hinge (3,), position (F, 3),
    R_body (F, 3, 3) body -> lab, R_wing (F, 3, 3) wing -> body; returns (F, P, 3)."""
    pb = hinge + np.einsum("fij,pj->fpi", R_wing, points_wing)
    return position[:, None, :] + np.einsum("fij,fpj->fpi", R_body, pb)


def wing_outlines(
    model: FlyModel,
    position: np.ndarray,
    R_body: np.ndarray,
    R_left: np.ndarray,
    R_right: np.ndarray,
) -> dict[str, np.ndarray]:
    """World outlines of both wings, ``{"left": (F, P, 3), "right": (F, P, 3)}``.

    Parameters
    ----------
    model : FlyModel
        Supplies the wing outlines (wing frame) and the hinge positions (body frame).
    position : ndarray, shape (F, 3)
        Centre of mass per pose, lab frame, m.
    R_body : ndarray, shape (F, 3, 3)
        Body -> lab rotation matrices.
    R_left, R_right : ndarray, shape (F, 3, 3)
        Wing -> body rotation matrices of the left and right wing
        (:func:`oidviz.kinematics.quat_to_matrix` of ``q_left`` / ``q_right``).

    Returns
    -------
    dict of str to ndarray
        ``"left"`` and ``"right"``: lab-frame outline points, shape (F, P, 3), m.
    """
    return {
        "left": wing_points(model.outline("left"), model.hinge[0], position, R_body, R_left),
        "right": wing_points(model.outline("right"), model.hinge[1], position, R_body, R_right),
    }


def _nlerp(q0: np.ndarray, q1: np.ndarray, w: float) -> np.ndarray:
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    q = (1 - w) * q0 + w * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _sub_poses(poses: Poses, i: int, cfg: RenderConfig):
    """Poses at the ``n_sub`` instants of frame ``i``'s exposure (centred on ``t[i]``),
    interpolated linearly (position) and by normalised linear interpolation (quaternions)
    towards the neighbouring frame."""
    N = poses.n_frames
    offs = (np.arange(cfg.n_sub) + 0.5) / cfg.n_sub - 0.5 if cfg.n_sub > 1 else np.zeros(1)
    offs = offs * cfg.exposure_s * poses.frame_rate  # in frames
    out = []
    for d in offs:
        j = min(max(i + (1 if d >= 0 else -1), 0), N - 1)
        w = abs(d) if j != i else 0.0
        out.append(
            (
                (1 - w) * poses.position[i] + w * poses.position[j],
                _nlerp(poses.q_body[i], poses.q_body[j], w),
                _nlerp(poses.q_left[i], poses.q_left[j], w),
                _nlerp(poses.q_right[i], poses.q_right[j], w),
            )
        )
    return [np.stack(a) for a in zip(*out, strict=True)]


def backlight(camera: Camera, cfg: RenderConfig) -> np.ndarray:
    """Noise-free background of a camera, float32 (height, width).

    A quadratic vignette: ``background * (1 - vignette * r^2)`` with ``r^2`` the squared
    distance from the image centre over twice the squared half-width (1 at the corners of a
    square image).

    Parameters
    ----------
    camera : Camera
        Gives the image size, pixels.
    cfg : RenderConfig
        Backlight level (grey levels) and vignette fraction.

    Returns
    -------
    ndarray, shape (height, width), float32
        Grey levels (0-255 scale, not quantised), indexed ``[v, u]``.
    """
    h, w = camera.height, camera.width
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 * 2 + 1e-9)
    return (cfg.background * (1 - cfg.vignette * r2)).astype(np.float32)


def _coverage(uv: np.ndarray, x0: int, y0: int, shape: tuple[int, int], edge: bool):
    """Fraction of each pixel of the ROI covered by the polygon ``uv`` (N, 2), float32.

    Binary fill of a 4x supersampled grid, averaged over each pixel's 4 x 4 samples
    (``cv2.fillPoly`` with ``LINE_AA`` draws its anti-aliased edge outside the polygon and
    enlarges a shape by about 0.7 pixel, which biases silhouette sizes).
    """
    h, w = shape
    mask = np.zeros((h * _SS, w * _SS), np.uint8)
    # sample centres of the fine grid sit at (i + 0.5) / SS - 0.5 original pixels
    fine = ((uv - [x0, y0]) + 0.5) * _SS - 0.5
    pts = np.round(fine * (1 << _SHIFT)).astype(np.int32)
    cv2.fillPoly(mask, [pts], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    if edge:
        # a wing seen edge-on still shows its (veined) edge: a line half a pixel wide
        cv2.polylines(mask, [pts], True, 1, thickness=_SS // 2, lineType=cv2.LINE_8, shift=_SHIFT)
    return cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)


def render_frame(
    cameras: Iterable[Camera],
    poses: Poses,
    i: int,
    model: FlyModel,
    cfg: RenderConfig,
    bgs: Iterable[np.ndarray],
) -> list[np.ndarray]:
    """Frame ``i`` of every camera, uint8 images (height, width).

    ``bgs`` are the cameras' :func:`backlight` images. The sensor noise comes from OpenCV's
    global generator (``cv2.randn``; seeded by :func:`oidviz.video.render.write_render`). A
    frame with a non-finite pose renders the empty arena.

    Parameters
    ----------
    cameras : iterable of Camera
        The views to render.
    poses : Poses
        All frames' poses; the neighbours of frame ``i`` are used for motion blur.
    i : int
        Frame index into ``poses`` (0-based).
    model : FlyModel
        The drawn fly.
    cfg : RenderConfig
        Transmissions, blur, noise and exposure.
    bgs : iterable of ndarray, each shape (height, width), float32
        Noise-free backlight of each camera, same order as ``cameras``; not modified.

    Returns
    -------
    list of ndarray, each shape (height, width), uint8
        One grey image per camera, indexed ``[v, u]``. The fly is drawn only where its whole
        silhouette lies in front of the camera.
    """
    out = []
    pos, qb, ql, qr = _sub_poses(poses, i, cfg)
    finite = all(np.all(np.isfinite(a)) for a in (pos, qb, ql, qr))
    if finite:
        Rb = quat_to_matrix(qb)
        wings = wing_outlines(model, pos, Rb, quat_to_matrix(ql), quat_to_matrix(qr))
    pad = int(math.ceil(4 * cfg.blur_sigma_px)) + 3
    for cam, bg in zip(cameras, bgs, strict=True):
        img = bg.copy()
        if finite:
            shapes = [
                (body_outline(pos, Rb, model.body_axes, cam.center), cfg.body_transmission),
                (wings["left"], cfg.wing_transmission),
                (wings["right"], cfg.wing_transmission),
            ]
            uvs = [(cam.project(X), tau) for X, tau in shapes]
            allp = np.concatenate([uv.reshape(-1, 2) for uv, _ in uvs])
            x0 = max(int(np.floor(allp[:, 0].min())) - pad, 0)
            y0 = max(int(np.floor(allp[:, 1].min())) - pad, 0)
            x1 = min(int(np.ceil(allp[:, 0].max())) + pad + 1, cam.width)
            y1 = min(int(np.ceil(allp[:, 1].max())) + pad + 1, cam.height)
            in_front = all(np.all(cam.depth(X) > 0) for X, _ in shapes)
            if x1 > x0 and y1 > y0 and in_front:
                T = np.zeros((y1 - y0, x1 - x0), np.float32)
                for k in range(cfg.n_sub):
                    Tk = np.ones_like(T)
                    for j, (uv, tau) in enumerate(uvs):
                        cov = _coverage(uv[k], x0, y0, T.shape, edge=j > 0)
                        Tk *= 1 - (1 - tau) * cov
                    T += Tk
                T /= cfg.n_sub
                if cfg.blur_sigma_px > 0:
                    T = cv2.GaussianBlur(
                        T, (0, 0), cfg.blur_sigma_px, borderType=cv2.BORDER_REPLICATE
                    )
                img[y0:y1, x0:x1] *= T
        if cfg.noise_sd > 0:
            noise = np.empty_like(img)
            cv2.randn(noise, 0.0, cfg.noise_sd)
            img += noise
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out
