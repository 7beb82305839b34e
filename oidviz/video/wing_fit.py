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


_MIRROR_SIGNS = np.outer([1.0, -1.0, 1.0], [1.0, -1.0, 1.0])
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
    R[:, 1] *= _MIRROR_SIGNS  # M R M with M = diag(1, -1, 1)
    dR[:, 1] *= _MIRROR_SIGNS[..., None]
    return R, dR


class _WingFit:
    """Residuals of roll and the six wing angles against one frame's silhouettes, and their
    Jacobian (analytic: chain rule through the wing rotations, the projection and the
    bilinear distance lookup).

    The views are evaluated together: their distance transforms are laid end to end in one
    flat array and their wing pixels padded to one length (the padding masked out), so that
    each evaluation is a few array operations whatever the number of views.
    """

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
        self._jac_at = None  # (p bytes, data Jacobian) of the last residuals() call
        self.prior_sd = np.array([cfg.prior_sd_roll_deg] + [cfg.prior_sd_wing_deg] * 6) * _DEG
        self._prior_J = np.diag(1.0 / self.prior_sd)
        R0 = _body_frame(axis, 0.0)
        self.y0, self.z0 = R0[:, 1].copy(), R0[:, 2].copy()
        vs = self.views
        # distortion-free cameras are projected here directly (P); others through cv2
        self.P = None if any(c.has_distortion for c in self.cams) else np.stack(
            [c.P for c in self.cams]
        )  # fmt: skip
        self.dt = np.concatenate([v.dt_out.ravel() for v in vs]) if vs else np.zeros(0)
        sizes = [v.dt_out.size for v in vs]
        self.dt_off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
        self.dt_w = np.array([v.dt_out.shape[1] for v in vs], dtype=np.intp)
        self.dt_h = np.array([v.dt_out.shape[0] for v in vs], dtype=np.intp)
        self.org = np.array([[v.x0, v.y0] for v in vs], dtype=float).reshape(-1, 2)
        K = max([v.wing_px.shape[0] for v in vs], default=0)
        self.px_mask = np.zeros((len(vs), K), dtype=bool)
        self.px = np.zeros((len(vs), K, 2))  # about each view's pixel mean (padding: 0)
        self.px_c = np.zeros((len(vs), 2))
        for j, v in enumerate(vs):
            k = v.wing_px.shape[0]
            if k:
                self.px_c[j] = v.wing_px.mean(axis=0)
                self.px[j, :k] = v.wing_px - self.px_c[j]
                self.px_mask[j, :k] = True
        p = self.px
        self.px_A = np.concatenate(
            [p, np.sum(p * p, axis=2)[..., None], np.ones_like(p[..., :1])], 2
        )

    # ------------------------------------------------------------------ geometry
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
        body = self.model.hinge[None, :, None, :] + self.local[None] @ Rw.transpose(0, 1, 3, 2)
        return self.pos + body @ Rb.transpose(0, 2, 1)[:, None]

    def _point_jacobian(self, p):
        """World points (2, Q + O, 3) of ``p`` (7,) and their derivatives in ``p``,
        (2, Q + O, 3, 7)."""
        Rb, dRb, Rw, dRw = (a[0] for a in self._frames(p[None]))
        body = self.model.hinge[:, None, :] + self.local @ Rw.transpose(0, 2, 1)
        X = self.pos + body @ Rb.T
        dX = np.zeros(X.shape + (7,))
        dX[..., 0] = body @ dRb.T
        for k in (0, 1):
            RdR = Rb @ dRw[k].transpose(2, 0, 1)  # (angle, 3, 3)
            dX[k, :, :, 1 + 3 * k : 4 + 3 * k] = (self.local[k] @ RdR.transpose(0, 2, 1)).transpose(
                1, 2, 0
            )
        return X, dX

    def _project(self, X, jac: bool = False):
        """Pixels (V, N, 2) of world points ``X`` (N, 3) in every view; with ``jac`` also
        their derivatives in ``X``, (V, N, 2, 3)."""
        P = self.P
        if P is not None:
            h = X @ P[:, :, :3].transpose(0, 2, 1) + P[:, None, :, 3]
            uv = h[..., :2] / h[..., 2:3]
            if not jac:
                return uv
            J = (P[:, None, :2, :3] - uv[..., None] * P[:, None, 2:3, :3]) / h[..., 2, None, None]
            return uv, J
        if not jac:
            return np.stack([c.project(X) for c in self.cams])
        uvs, Js = [], []
        for cam in self.cams:
            # cv2.projectPoints' derivative in the translation is the one in the camera-frame
            # point; times R it is the one in the world point (K applied after)
            xn, d = cv2.projectPoints(
                np.ascontiguousarray(X.reshape(-1, 1, 3)), cam.rvec,
                np.ascontiguousarray(cam.t), np.eye(3), cam.dist,
            )  # fmt: skip
            K2 = cam.K[:2, :2]
            uvs.append(xn.reshape(-1, 2) @ K2.T + cam.K[:2, 2])
            Js.append(np.einsum("ij,njk,kl->nil", K2, d[:, 3:6].reshape(-1, 2, 3), cam.R))
        return np.stack(uvs), np.stack(Js)

    # ------------------------------------------------------------------ image terms
    def _lookup(self, uv, grad: bool = False):
        """Bilinear lookup of each view's distance to the fly at pixels ``uv`` (V, ..., 2);
        outside a view's ROI the distance to the ROI is added. With ``grad`` also the
        gradient in ``(u, v)``, shape of ``uv`` (the bilinear interpolant's inside the ROI,
        plus the unit vector away from it outside)."""
        sh = (-1,) + (1,) * (uv.ndim - 2)
        w = self.dt_w.reshape(sh)
        x = uv[..., 0] - self.org[:, 0].reshape(sh)
        y = uv[..., 1] - self.org[:, 1].reshape(sh)
        xc = np.clip(x, 0.0, w - 1.001)
        yc = np.clip(y, 0.0, self.dt_h.reshape(sh) - 1.001)
        ix = xc.astype(np.intp)
        iy = yc.astype(np.intp)
        fx = xc - ix
        fy = yc - iy
        i00 = self.dt_off.reshape(sh) + iy * w + ix
        d00, d01 = self.dt[i00], self.dt[i00 + 1]
        d10, d11 = self.dt[i00 + w], self.dt[i00 + w + 1]
        d = d00 * (1 - fx) * (1 - fy) + d01 * fx * (1 - fy) + d10 * (1 - fx) * fy + d11 * fx * fy
        ex, ey = x - xc, y - yc
        out = np.hypot(ex, ey)
        if not grad:
            return d + out
        g = np.empty(uv.shape)
        g[..., 0] = np.where(ex == 0, (d01 - d00) * (1 - fy) + (d11 - d10) * fy, 0.0)
        g[..., 1] = np.where(ey == 0, (d10 - d00) * (1 - fx) + (d11 - d01) * fx, 0.0)
        far = out > 0
        g[far, 0] += ex[far] / out[far]
        g[far, 1] += ey[far] / out[far]
        return d + out, g

    def _nearest(self, m):
        """Distance from each view's wing pixels to the nearest of its projected model
        points ``m`` (V, B, M, 2), and the point's index, each (V, B, K).

        Brute force (M is a few hundred): all pairs' squared distances as one matrix product
        ``|p|^2 - 2 p.m + |m|^2`` about the pixels' mean (terms of ~1e4 px^2, rounding
        ~1e-11 px^2) pick the nearest; its distance is then computed directly.
        """
        q = m - self.px_c[:, None, None, :]
        Bq = np.concatenate([-2.0 * q, np.ones_like(q[..., :1]), np.sum(q * q, -1)[..., None]], -1)
        idx = np.argmin(self.px_A[:, None] @ Bq.transpose(0, 1, 3, 2), axis=3)  # (V, B, K)
        V, B, M = q.shape[:3]
        rows = (np.arange(V * B) * M).reshape(V, B, 1)
        near = q.reshape(-1, 2)[rows + idx]  # (V, B, K, 2)
        p = self.px[:, None]
        return np.hypot(near[..., 0] - p[..., 0], near[..., 1] - p[..., 1]), idx

    def data_residuals(self, P) -> np.ndarray:
        """Image residuals (B, R) of parameter sets ``P`` (B, 7), pixels: the distance
        lookups of each view's wing grid points, then each view's wing pixels' distance to
        the nearest projected model point less ``model_spacing_px`` (at least 0)."""
        out = []
        V, ng = len(self.views), self.ng
        for b0 in range(0, P.shape[0], 16):  # bounded temporaries for the start grid
            W = self.points(P[b0 : b0 + 16])
            B, n = W.shape[0], W.shape[2]
            uv = self._project(W.reshape(-1, 3)).reshape(V, B, 2, n, 2)
            r = [self._lookup(uv[:, :, :, :ng]).transpose(1, 0, 2, 3).reshape(B, -1)]
            if self.px_mask.any():
                d, _ = self._nearest(uv.reshape(V, B, 2 * n, 2))
                rw = np.maximum(d - self.cfg.model_spacing_px, 0.0).transpose(1, 0, 2)
                r.append(rw[:, self.px_mask])
            out.append(np.concatenate(r, axis=1))
        return np.concatenate(out, axis=0)

    def data_jacobian(self, p) -> np.ndarray:
        """Derivative (R, 7) of :meth:`data_residuals` of ``p`` (7,) in ``p`` (where the
        nearest model point of a wing pixel changes, that of the nearest one)."""
        return self._residuals_and_jacobian(p)[1]

    def _residuals_and_jacobian(self, p) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`data_residuals` (R,) of ``p`` (7,) and :meth:`data_jacobian` (R, 7) in one
        pass (to rounding the same residuals)."""
        X, dX = self._point_jacobian(p)
        V, n, ng = len(self.views), X.shape[1], self.ng
        uv, Ju = self._project(X.reshape(-1, 3), jac=True)
        duv = Ju @ dX.reshape(-1, 3, 7)  # (V, 2n, 2, 7)
        r, g = self._lookup(uv.reshape(V, 2, n, 2)[:, :, :ng], grad=True)
        res = [r.ravel()]
        dg = duv.reshape(V, 2, n, 2, 7)[:, :, :ng]
        rows = [(g[..., 0, None] * dg[..., 0, :] + g[..., 1, None] * dg[..., 1, :]).reshape(-1, 7)]
        if self.px_mask.any():
            d, idx = self._nearest(uv[:, None])
            d, idx = d[:, 0], idx[:, 0]  # (V, K)
            res.append(np.maximum(d - self.cfg.model_spacing_px, 0.0)[self.px_mask])
            flat = idx + (np.arange(V) * 2 * n)[:, None]  # into (V * 2n)
            diff = uv.reshape(-1, 2)[flat] - self.px_c[:, None] - self.px
            on = d > self.cfg.model_spacing_px
            unit = np.where(on[..., None], diff / np.where(on, d, 1.0)[..., None], 0.0)
            dm = duv.reshape(-1, 2, 7)[flat]  # (V, K, 2, 7)
            Jw = unit[..., 0, None] * dm[..., 0, :] + unit[..., 1, None] * dm[..., 1, :]
            rows.append(Jw[self.px_mask])
        return np.concatenate(res), np.concatenate(rows, axis=0)

    def hidden(self, p) -> np.ndarray:
        """Fraction of each wing's grid points (projected) on the body blob, (views, 2)."""
        W = self.points(p[None])[0]
        uv_all = self._project(W.reshape(-1, 3)).reshape(len(self.views), 2, -1, 2)
        out = []
        for v, uv in zip(self.views, uv_all, strict=True):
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
        """Data residuals of ``p`` (7,), then the prior's ``(p - prior_p) / prior_sd``
        (wing angles wrapped). The Jacobian at ``p`` is computed in the same pass and kept
        for :meth:`jacobian` (the least-squares solver asks for it at the last point it
        evaluated, nearly always)."""
        r, J = self._residuals_and_jacobian(p)
        self._jac_at = (p.tobytes(), J)
        if self.prior_p is None:
            return r
        d = p - self.prior_p
        d[1:] = (d[1:] + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([r, d / self.prior_sd])

    def jacobian(self, p):
        """Derivative of :meth:`residuals` (:meth:`data_jacobian`, then the prior's)."""
        at = self._jac_at
        J = at[1] if at is not None and at[0] == p.tobytes() else self.data_jacobian(p)
        if self.prior_p is None:
            return J
        return np.concatenate([J, self._prior_J])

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
    """The best (least squared data residual; the first of equals) of 180 symmetric poses:
    roll -30, 0, 30 deg, both strokes at -45 to 75 deg, both rotations at 0 to 330 deg,
    deviation 0."""
    roll, phi, al = np.meshgrid(
        np.deg2rad([-30.0, 0.0, 30.0]),
        np.deg2rad([-45.0, -15.0, 15.0, 45.0, 75.0]),
        np.deg2rad(np.arange(0.0, 360.0, 30.0)),
        indexing="ij",
    )
    roll, phi, al = roll.ravel(), phi.ravel(), al.ravel()
    zero = np.zeros_like(roll)
    P = np.column_stack([roll, phi, zero, al, phi, zero, al])
    return P[int(np.argmin(np.sum(fit.data_residuals(P) ** 2, axis=1)))].copy()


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
