"""Roll and wing-angle fit to one frame's silhouettes (step 3 of :mod:`oidviz.video.track`).

:class:`_WingFit` gives the residuals of body roll and the six wing angles (stroke,
deviation and rotation of each wing in the reference stroke plane, as
:func:`oidviz.kinematics.wing_angles_to_quat`): the projected wing-planform points must lie
on the fly and the wing pixels on a projected wing, with an optional prior on the change
from a predicted pose. :func:`_grid_start` starts a first frame (or one after a loss);
:func:`_check_wing_branches` and :func:`_resolve_rotation_mirror` refit a wing from its
mirror branches.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
from scipy import optimize

from oidviz.kinematics import BETA_DEFAULT
from oidviz.video.draw import FlyModel
from oidviz.video.silhouette import _body_frame

if TYPE_CHECKING:
    from oidviz.video.track import TrackConfig

_DEG = math.pi / 180


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _rot(a: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Rotations by angles ``a`` (B,) about coordinate ``axis`` and their derivatives in
    ``a``, each (B, 3, 3)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    dR = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]  # the plane rotated: x -> (y, z), y -> (z, x), ...
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    dR[..., i, i] = -s
    dR[..., j, j] = -s
    dR[..., i, j] = -c
    dR[..., j, i] = c
    return R, dR


_MIRROR = np.diag([1.0, -1.0, 1.0])
_R_BETA = _rot(np.array(-BETA_DEFAULT), 1)[0]


def _wing_R(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wing -> body matrices of :func:`oidviz.kinematics.wing_angles_to_quat` (reference
    stroke plane, no roll): ``R_y(-beta) R_z(-phi) R_x(theta) R_y(-alpha)`` for the left wing
    and its x-z mirror image for the right."""
    Rw, _ = _wing_R_batch(np.asarray(angles, dtype=float)[None, :6])
    return Rw[0, 0], Rw[0, 1]


def _wing_R_batch(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_wing_R` of parameter rows ``angles`` (B, 6), shape (B, 2, 3, 3), and the
    derivatives in each wing's (phi, theta, alpha), shape (B, 2, 3, 3, 3) (last axis the
    angle)."""
    a = angles.reshape(-1, 2, 3)
    Rz, dRz = _rot(-a[..., 0], 2)
    Rx, dRx = _rot(a[..., 1], 0)
    Ry, dRy = _rot(-a[..., 2], 1)
    BZ = _R_BETA @ Rz
    XY = Rx @ Ry
    R = BZ @ XY
    dR = np.stack([-(_R_BETA @ dRz) @ XY, BZ @ (dRx @ Ry), -(BZ @ Rx) @ dRy], axis=-1)
    R[:, 1] = _MIRROR @ R[:, 1] @ _MIRROR
    dR[:, 1] = np.einsum("ij,bjka,kl->bila", _MIRROR, dR[:, 1], _MIRROR)
    return R, dR


def _sample(dt: np.ndarray, uv: np.ndarray, x0: int, y0: int, grad: bool = False):
    """Bilinear distance-transform lookup; outside the ROI adds the distance to it.

    With ``grad`` also returns the lookup's gradient in ``(u, v)``, shape (M, 2): the
    bilinear interpolant's inside the ROI, plus the unit vector away from the ROI outside.
    """
    h, w = dt.shape
    x = uv[:, 0] - x0
    y = uv[:, 1] - y0
    xc = np.clip(x, 0.0, w - 1.001)
    yc = np.clip(y, 0.0, h - 1.001)
    ix = xc.astype(np.intp)
    iy = yc.astype(np.intp)
    fx = xc - ix
    fy = yc - iy
    d00, d01 = dt[iy, ix], dt[iy, ix + 1]
    d10, d11 = dt[iy + 1, ix], dt[iy + 1, ix + 1]
    d = d00 * (1 - fx) * (1 - fy) + d01 * fx * (1 - fy) + d10 * (1 - fx) * fy + d11 * fx * fy
    ex, ey = x - xc, y - yc
    out = np.hypot(ex, ey)
    if not grad:
        return d + out
    g = np.empty(uv.shape)
    g[:, 0] = np.where(ex == 0, (d01 - d00) * (1 - fy) + (d11 - d10) * fy, 0.0)
    g[:, 1] = np.where(ey == 0, (d10 - d00) * (1 - fx) + (d11 - d01) * fx, 0.0)
    far = out > 0
    g[far, 0] += ex[far] / out[far]
    g[far, 1] += ey[far] / out[far]
    return d + out, g


def _nearest(px: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each of ``px`` (K, 2) to the nearest of ``m`` (B, M, 2), and its index,
    each (B, K).

    Brute force (M is a few hundred): the squared distances of all pairs as one matrix
    product ``|p|^2 - 2 p.m + |m|^2``, about the pixels' mean so that the terms stay small
    (rounding ~1e-11 px^2), pick the nearest; its distance is then computed directly.
    """
    c = px.mean(axis=0)
    p = px - c
    q = m - c
    A = np.column_stack([p, np.einsum("kc,kc->k", p, p), np.ones(p.shape[0])])
    Bq = np.concatenate([-2.0 * q, np.ones(q.shape[:2] + (1,)), np.sum(q * q, axis=2)[..., None]], axis=2)
    idx = np.argmin(A @ Bq.transpose(0, 2, 1), axis=2)  # (B, K)
    near = np.take_along_axis(q, idx[..., None], axis=1)  # (B, K, 2)
    return np.hypot(near[..., 0] - p[:, 0], near[..., 1] - p[:, 1]), idx


class _WingFit:
    """Residuals of roll and the six wing angles against one frame's silhouettes, and their
    Jacobian (analytic: chain rule through the wing rotations, the projection and the
    bilinear distance lookup)."""

    def __init__(self, cams, views, model: FlyModel, pos, axis, cfg: TrackConfig):
        self.cams = [c for c, v in zip(cams, views, strict=True) if v is not None]
        self.views = [v for v in views if v is not None]
        self.model = model
        self.pos = pos
        self.axis = axis
        self.ng = model.wing_grid.shape[0]
        self.no = model.wing_outline.shape[0]
        self.local = np.stack(
            [
                np.concatenate([model.grid("left"), model.outline("left")]),
                np.concatenate([model.grid("right"), model.outline("right")]),
            ]
        )  # (2, Q + O, 3)
        self.cfg = cfg
        self.prior_p = None
        self.prior_sd = np.array([cfg.prior_sd_roll_deg] + [cfg.prior_sd_wing_deg] * 6) * _DEG
        # distortion-free cameras are projected here directly (P); others through cv2
        self.P = [None if c.has_distortion else c.P for c in self.cams]
        R0 = _body_frame(axis, 0.0)
        self.y0, self.z0 = R0[:, 1].copy(), R0[:, 2].copy()

    def _frames(self, P):
        """Body frames (B, 3, 3) of the rolls ``P[:, 0]``, their roll derivatives, and the
        wing -> body matrices and derivatives of :func:`_wing_R_batch`."""
        c, sn = np.cos(P[:, 0])[:, None], np.sin(P[:, 0])[:, None]
        ax = np.broadcast_to(self.axis, c.shape[:1] + (3,))
        Rb = np.stack([ax, c * self.y0 + sn * self.z0, c * self.z0 - sn * self.y0], axis=2)
        dRb = np.stack([0 * ax, c * self.z0 - sn * self.y0, -c * self.y0 - sn * self.z0], axis=2)
        return (Rb, dRb, *_wing_R_batch(P[:, 1:7]))

    def points(self, P) -> np.ndarray:
        """World points (B, 2, Q + O, 3) of parameter sets ``P`` (B, 7): each wing's grid,
        then its outline."""
        Rb, _, Rw, _ = self._frames(P)
        body = self.model.hinge[None, :, None, :] + np.einsum("bkij,knj->bkni", Rw, self.local)
        return self.pos + np.einsum("bij,bknj->bkni", Rb, body)

    def _point_jacobian(self, p):
        """World points (2, Q + O, 3) of ``p`` (7,) and their derivatives in ``p``,
        (2, Q + O, 3, 7)."""
        Rb, dRb, Rw, dRw = (a[0] for a in self._frames(p[None]))
        body = self.model.hinge[:, None, :] + np.einsum("kij,knj->kni", Rw, self.local)
        X = self.pos + body @ Rb.T
        dX = np.zeros(X.shape + (7,))
        dX[..., 0] = body @ dRb.T
        for k in (0, 1):
            dX[k, :, :, 1 + 3 * k : 4 + 3 * k] = np.einsum(
                "ij,jla,nl->nia", Rb, dRw[k], self.local[k]
            )
        return X, dX

    def _project(self, j, X):
        P = self.P[j]
        if P is None:
            return self.cams[j].project(X)
        h = X @ P[:, :3].T + P[:, 3]
        return h[..., :2] / h[..., 2:3]

    def _project_jacobian(self, j, X):
        """Pixels (N, 2) of world points ``X`` (N, 3) and their derivatives in ``X``,
        (N, 2, 3)."""
        P = self.P[j]
        if P is not None:
            h = X @ P[:, :3].T + P[:, 3]
            uv = h[:, :2] / h[:, 2:3]
            J = (P[None, :2, :3] - uv[:, :, None] * P[None, 2:3, :3]) / h[:, 2, None, None]
            return uv, J
        # distorted: cv2.projectPoints' derivative in the translation is the one in the
        # camera-frame point; times R it is the one in the world point (K applied after)
        cam = self.cams[j]
        xn, jac = cv2.projectPoints(
            np.ascontiguousarray(X.reshape(-1, 1, 3)), cam.rvec,
            np.ascontiguousarray(cam.t), np.eye(3), cam.dist,
        )  # fmt: skip
        K2 = cam.K[:2, :2]
        uv = xn.reshape(-1, 2) @ K2.T + cam.K[:2, 2]
        dxn = jac[:, 3:6].reshape(-1, 2, 3)
        return uv, np.einsum("ij,njk,kl->nil", K2, dxn, cam.R)

    def data_residuals(self, P) -> np.ndarray:
        """Image residuals (B, R) of parameter sets ``P`` (B, 7), pixels: per view the
        distance lookups of each wing's grid points, then each wing pixel's distance to the
        nearest projected model point less ``model_spacing_px`` (at least 0)."""
        W = self.points(P)
        B, ng = P.shape[0], self.ng
        r = []
        for j, v in enumerate(self.views):
            uv = self._project(j, W)  # (B, 2, Q + O, 2)
            r.append(_sample(v.dt_out, uv[:, :, :ng].reshape(-1, 2), v.x0, v.y0).reshape(B, -1))
            if v.wing_px.shape[0]:
                d, _ = _nearest(v.wing_px, uv.reshape(B, -1, 2))
                r.append(np.maximum(d - self.cfg.model_spacing_px, 0.0))
        return np.concatenate(r, axis=1)

    def data_jacobian(self, p) -> np.ndarray:
        """Derivative (R, 7) of :meth:`data_residuals` of ``p`` (7,) in ``p`` (where the
        nearest model point of a wing pixel changes, that of the nearest one)."""
        X, dX = self._point_jacobian(p)
        n = X.shape[1]
        ng = self.ng
        rows = []
        for j, v in enumerate(self.views):
            uv, Ju = self._project_jacobian(j, X.reshape(-1, 3))
            duv = np.einsum("mcx,mxp->mcp", Ju, dX.reshape(-1, 3, 7)).reshape(2, n, 2, 7)
            g_uv = uv.reshape(2, n, 2)[:, :ng].reshape(-1, 2)
            _, g = _sample(v.dt_out, g_uv, v.x0, v.y0, grad=True)
            rows.append(np.einsum("mc,mcp->mp", g, duv[:, :ng].reshape(-1, 2, 7)))
            if v.wing_px.shape[0]:
                d, idx = _nearest(v.wing_px, uv[None])
                d, idx = d[0], idx[0]
                diff = uv[idx] - v.wing_px
                on = d > self.cfg.model_spacing_px
                unit = np.where(on[:, None], diff / np.where(on, d, 1.0)[:, None], 0.0)
                rows.append(np.einsum("kc,kcp->kp", unit, duv.reshape(-1, 2, 7)[idx]))
        return np.concatenate(rows, axis=0) if rows else np.zeros((0, 7))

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
        """Derivative of :meth:`residuals` (:meth:`data_jacobian`, then the prior's)."""
        J = self.data_jacobian(p)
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
