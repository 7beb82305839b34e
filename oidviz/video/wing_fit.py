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

import numpy as np
from scipy import optimize
from scipy.spatial import cKDTree

from oidviz.kinematics import BETA_DEFAULT
from oidviz.video.draw import FlyModel
from oidviz.video.silhouette import _body_frame

if TYPE_CHECKING:
    from oidviz.video.track import TrackConfig

_DEG = math.pi / 180


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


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
