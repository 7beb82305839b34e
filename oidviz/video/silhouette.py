"""Per-view silhouettes and the body axis (steps 1 and 2 of :mod:`oidviz.video.track`).

:func:`_silhouettes` thresholds one camera's absorbance image into the largest body blob and
the fly (body and wings) around it, with the blob's centroid, principal axis and elongation,
the distance transform of the fly mask and a sample of wing pixels. :func:`_body_axis`
finds the 3-D body axis from the planes each view's blob axis spans with its camera centre,
and :func:`_body_frame` the body frame from that axis and a roll angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from oidviz.video.camera import Camera

if TYPE_CHECKING:
    from oidviz.video.track import TrackConfig

_Z = np.array([0.0, 0.0, 1.0])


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


#: Margin around the last frame's fly box that the next frame is searched in, pixels.
ROI_MARGIN_PX = 48


def _silhouettes(img, inv_bg, cfg: TrackConfig, rng, near: _View | None = None) -> _View | None:
    """One view's silhouettes (the largest body blob, the fly around it), or None.

    With ``near`` (this camera's view in the previous frame) only a window of
    :data:`ROI_MARGIN_PX` around the fly's last box is thresholded and labelled, at a small
    fraction of the cost of a whole 1024² image. When the fly's box and its 8-px pad lie
    inside the window (checked; otherwise the whole image is used) the result is the whole
    image's, unless a larger body-sized blob lies outside the window: a second animal or
    clutter, which this tracker does not handle either way. Wing pixels are subsampled
    (``cfg.n_wing_pixels``, drawn from ``rng``) after the choice, so both paths draw alike.
    """
    if near is not None:
        h, w = near.dt_out.shape
        wx0, wy0 = max(near.x0 - ROI_MARGIN_PX, 0), max(near.y0 - ROI_MARGIN_PX, 0)
        wx1 = min(near.x0 + w + ROI_MARGIN_PX, img.shape[1])
        wy1 = min(near.y0 + h + ROI_MARGIN_PX, img.shape[0])
        v = _silhouettes_in(img[wy0:wy1, wx0:wx1], inv_bg[wy0:wy1, wx0:wx1], cfg, wx0, wy0)
        if v is not None:
            hv, wv = v.dt_out.shape
            inside = (
                (v.x0 > wx0 or wx0 == 0)
                and (v.y0 > wy0 or wy0 == 0)
                and (v.x0 + wv < wx1 or wx1 == img.shape[1])
                and (v.y0 + hv < wy1 or wy1 == img.shape[0])
            )
            if inside:
                return _sample_wing_px(v, cfg, rng)
    v = _silhouettes_in(img, inv_bg, cfg, 0, 0)
    return None if v is None else _sample_wing_px(v, cfg, rng)


def _sample_wing_px(v: _View, cfg: TrackConfig, rng) -> _View:
    """``v`` with at most ``cfg.n_wing_pixels`` of its wing pixels, drawn without replacement."""
    if v.wing_px.shape[0] > cfg.n_wing_pixels:
        sel = rng.choice(v.wing_px.shape[0], cfg.n_wing_pixels, replace=False)
        v.wing_px = v.wing_px[sel]
    return v


def _silhouettes_in(img, inv_bg, cfg: TrackConfig, ox: int, oy: int) -> _View | None:
    """:func:`_silhouettes` of the window ``img`` whose top-left pixel is ``(ox, oy)``, with
    every wing pixel (sampled by the caller)."""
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
    dt_out = _exact_distance(1 - fly_roi)
    body_d = cv2.dilate(body_roi, np.ones((5, 5), np.uint8)).astype(bool)
    wy, wx = np.nonzero(fly_roi.astype(bool) & ~body_d)
    m = cv2.moments(body_roi, binaryImage=True)
    x0, y0 = x0 + ox, y0 + oy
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


def _exact_distance(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (float64, px) of each nonzero pixel of ``mask`` (uint8) to the
    nearest zero pixel, exact and the same on every call.

    OpenCV's DIST_MASK_PRECISE transform (Felzenszwalb and Huttenlocher 2012, exact) returns
    float32 values that differ by ~1e-6 px from call to call on the same image, and the wing
    fit amplified that into tracked poses differing run to run. Squared distances between
    pixels are integers, so rounding the square and taking the root again gives the exact
    distance, several times faster than scipy's ``distance_transform_edt``.

    References
    ----------
    Felzenszwalb, P. F. and Huttenlocher, D. P. (2012) Distance transforms of sampled
    functions. Theory of Computing 8:415-428.
    """
    d = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    return np.sqrt(np.rint(d * d))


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
