"""Linear triangulation of image points seen by two or more calibrated cameras.

References
----------
Hartley, R. and Zisserman, A. (2003) Multiple View Geometry in Computer Vision, 2nd ed.,
Sect 12.2 (linear triangulation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from oidviz.video.camera import Camera

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike

__all__ = ["Triangulation", "triangulate"]


@dataclass(frozen=True)
class Triangulation:
    """Points triangulated from several views.

    Attributes
    ----------
    X : ndarray, shape (N, 3)
        World points, m (NaN where fewer than 2 views saw the point).
    residual : ndarray, shape (V, N)
        Reprojection distance per view, pixels (NaN where the view did not see the point).
    reprojection_error : ndarray, shape (N,)
        RMS of ``residual`` over the views used, pixels.
    n_views : ndarray of int, shape (N,)
        Number of views used.
    """

    X: np.ndarray
    residual: np.ndarray
    reprojection_error: np.ndarray
    n_views: np.ndarray


def triangulate(cameras: Sequence[Camera], uv: ArrayLike) -> Triangulation:
    """Linear (homogeneous DLT) triangulation from 2 or more views, vectorised over points.

    Each view's pixels are undistorted to normalised coordinates ``(x, y)``; the point ``X``
    satisfies ``x (r3 . X~) - r1 . X~ = 0`` and ``y (r3 . X~) - r2 . X~ = 0`` with
    ``[r1; r2; r3] = [R | t]``; the rows, scaled to unit norm, are stacked over the views and
    ``X~`` is the right singular vector of the smallest singular value (Hartley & Zisserman
    2003, Sect 12.2). Exact for noise-free projections.

    Parameters
    ----------
    cameras : sequence of Camera
        The V >= 2 views, in the order of the first axis of ``uv``.
    uv : array_like, shape (V, N, 2)
        Pixel coordinates per view (OpenCV image convention); NaN for a view that did not see
        a point.

    Returns
    -------
    Triangulation
        World points ``X`` (N, 3) in m (NaN where fewer than 2 views saw the point), the
        per-view reprojection distance (V, N) and its RMS (N,) in pixels, and the number of
        views used per point.

    Raises
    ------
    ValueError
        If fewer than 2 cameras are given or ``uv`` is not of shape (V, N, 2).
    """
    cams = list(cameras)
    uv = np.asarray(uv, dtype=float)
    V = len(cams)
    if V < 2:
        raise ValueError(f"cameras: need at least 2, got {V}")
    if uv.ndim != 3 or uv.shape[0] != V or uv.shape[2] != 2:
        raise ValueError(f"uv: expected shape ({V}, N, 2), got {uv.shape}")
    N = uv.shape[1]
    seen = np.all(np.isfinite(uv), axis=2)  # (V, N)
    A = np.zeros((N, 2 * V, 4))
    for i, cam in enumerate(cams):
        xy = cam.normalize(np.where(seen[i, :, None], uv[i], 0.0))
        Rt = np.column_stack([cam.R, cam.t])
        rows = np.stack(
            [xy[:, :1] * Rt[2] - Rt[0], xy[:, 1:2] * Rt[2] - Rt[1]], axis=1
        )  # (N, 2, 4)
        rows /= np.linalg.norm(rows, axis=2, keepdims=True)
        rows[~seen[i]] = 0.0
        A[:, 2 * i : 2 * i + 2] = rows
    n_views = seen.sum(axis=0)
    X = np.full((N, 3), np.nan)
    ok = n_views >= 2
    if np.any(ok):
        _, _, vt = np.linalg.svd(A[ok])
        h = vt[:, -1, :]
        X[ok] = h[:, :3] / h[:, 3:4]
    residual = np.full((V, N), np.nan)
    for i, cam in enumerate(cams):
        m = ok & seen[i]
        if np.any(m):
            residual[i, m] = np.linalg.norm(cam.project(X[m]) - uv[i, m], axis=1)
    sq = np.where(np.isfinite(residual), residual**2, 0.0).sum(axis=0)
    cnt = np.isfinite(residual).sum(axis=0)
    rms = np.full(N, np.nan)
    rms[cnt > 0] = np.sqrt(sq[cnt > 0] / cnt[cnt > 0])
    return Triangulation(X=X, residual=residual, reprojection_error=rms, n_views=n_views)
