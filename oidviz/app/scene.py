"""The viser 3D scene of one trial: the fly's body and both wings, stroke plane, wing-tip paths.

Scene units are millimetres. The fly sits at the scene origin (a body-following view); its
orientation is the trial's ``q_body`` (body -> lab; viser frames take ``wxyz``, scalar-first
like oidviz). Under the body frame, each wing hangs from a hinge frame at the D. hydei hinge
position (``[0.2021, ±0.1055, −0.1477]`` body lengths in the z-down body model of the
Dickinson lab's analysis code, unpublished, i.e. ``+0.1477`` dorsal here, as
:mod:`oidviz.aero.morphology`) with the wing -> body
quaternion ``q_left`` / ``q_right``; the wing is a thin box whose span lies along ``+y_w``
(left) / ``-y_w`` (right) and chord along ``x_w`` (the :mod:`oidviz.kinematics` convention,
applied through :func:`~oidviz.kinematics.wing_tip_body`). The stroke plane is drawn as a
translucent square at ``R_y(-beta_c[k])``, the collective stroke-plane angle fitted at the
current frame (moving one-wingbeat plane fit of :mod:`oidviz.kinematics`), the wing-tip
paths over the two wingbeats around the current frame as line segments, and the lab flight
path (1 m -> 20 mm, shifted below the fly) with a marker at the current position.

Per client: each browser tab has its own :class:`FlyScene` on its own ``client.scene``.
"""

from __future__ import annotations

import math

import numpy as np

from oidviz.kinematics import wing_tip_body

__all__ = ["FlyScene", "BODY_LENGTH_MM", "WING_LENGTH_MM", "HINGE_BL"]

BODY_LENGTH_MM = 3.14  # D. hydei morphology, as oidviz.aero.morphology (Dickinson lab, unpublished)
WING_LENGTH_MM = 2.99
CHORD_MM = 0.947
# body lengths, left wing (+y), z dorsal: the lab's z-down body model gives −0.1477, i.e.
# above the centre of mass (oidviz.aero.morphology documents the source and the evidence)
HINGE_BL = np.array([0.2021, 0.1055, 0.1477])
PATH_SCALE = 20.0  # scene mm per lab metre for the flight-path inset
PATH_OFFSET = np.array([0.0, 0.0, -6.0])


def _ry(angle: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``angle`` about y."""
    return np.array([math.cos(angle / 2), 0.0, math.sin(angle / 2), 0.0])


def _finite_quat(q: np.ndarray) -> np.ndarray:
    return q if np.all(np.isfinite(q)) else np.array([1.0, 0.0, 0.0, 0.0])


class FlyScene:
    """Handles of one trial's fly in a viser scene; :meth:`draw_frame` moves it.

    Parameters
    ----------
    scene : viser SceneApi
        ``client.scene`` (per browser tab) or ``server.scene``.
    data : oidviz.app.compute.TrialData
        The trial: body and wing orientations per frame, positions (m), stroke-plane
        angle β_c (rad) and wingbeat frequency (Hz). The scene is drawn in millimetres.
    root : str, optional
        Scene path under which the fly's nodes are added.
    """

    def __init__(self, scene, data, root: str = "/fly"):
        self.scene = scene
        self.data = data
        self.root = root
        tr = data.trial
        self.n = tr.n_frames
        self.t = np.asarray(tr.t, float)
        self.q_body = np.asarray(tr.q_body, float)
        self.q_left = np.asarray(tr.q_left, float)
        self.q_right = np.asarray(tr.q_right, float)
        self.hinge = {
            "left": BODY_LENGTH_MM * HINGE_BL,
            "right": BODY_LENGTH_MM * HINGE_BL * np.array([1.0, -1.0, 1.0]),
        }
        self.tip = {}
        for side in ("left", "right"):
            q = getattr(tr, f"q_{side}")
            ok = np.all(np.isfinite(q), axis=1)  # tracking dropouts are NaN rows
            tip = np.full((self.n, 3), np.nan)
            if ok.any():
                tip[ok] = self.hinge[side] + WING_LENGTH_MM * wing_tip_body(q[ok], side)
            self.tip[side] = tip
        self.beta_c = np.asarray(data.wings.beta_c, float)  # per frame (moving plane fit)
        beta_c = float(np.nanmean(self.beta_c)) if np.isfinite(self.beta_c).any() else -0.83
        f_wb = float(data.f_wingbeat)
        # one wingbeat in frames; a trial too short for a wingbeat frequency gets a quarter of it
        self.period = (
            max(2, int(round(tr.frame_rate / max(f_wb, 1.0))))
            if math.isfinite(f_wb)
            else max(2, self.n // 4)
        )
        self._handles: list = []
        self._build(beta_c)

    def _build(self, beta_c: float) -> None:
        s, r = self.scene, self.root
        h = self._handles
        h.append(
            s.add_grid(f"{r}_grid", width=20.0, height=20.0, cell_size=1.0, position=(0, 0, -3.0))
        )
        self.body_frame = s.add_frame(r, show_axes=True, axes_length=2.0, axes_radius=0.04)
        h.append(self.body_frame)
        h.append(
            s.add_box(
                f"{r}/body",
                color=(120, 90, 60),
                dimensions=(BODY_LENGTH_MM, 0.9, 0.9),
            )
        )
        self.stroke_plane = s.add_box(
            f"{r}/stroke_plane",
            color=(100, 160, 255),
            dimensions=(2.4 * WING_LENGTH_MM, 2.4 * WING_LENGTH_MM, 0.01),
            opacity=0.25,
            wxyz=_ry(-beta_c),
            position=tuple(self.hinge["left"] * np.array([1.0, 0.0, 1.0])),
        )
        h.append(self.stroke_plane)
        self.wing_frames = {}
        for side, sign, color in (("left", 1.0, (200, 60, 60)), ("right", -1.0, (60, 160, 60))):
            hinge = s.add_frame(
                f"{r}/hinge_{side}", show_axes=False, position=tuple(self.hinge[side])
            )
            wing = s.add_frame(f"{r}/hinge_{side}/wing", show_axes=False)
            h += [hinge, wing]
            h.append(
                s.add_box(
                    f"{r}/hinge_{side}/wing/blade",
                    color=color,
                    dimensions=(CHORD_MM, WING_LENGTH_MM, 0.03),
                    opacity=0.8,
                    position=(0.0, sign * WING_LENGTH_MM / 2, 0.0),
                )
            )
            self.wing_frames[side] = wing
        pos = np.asarray(self.data.trial.position, float)
        ok = np.all(np.isfinite(pos), axis=1)
        self.path_pts = np.zeros_like(pos)
        if ok.any():
            c = pos[ok].mean(axis=0)
            self.path_pts = (pos - c) * PATH_SCALE + PATH_OFFSET
        stride = max(1, self.n // 500)
        pts = self.path_pts[::stride][np.all(np.isfinite(self.path_pts[::stride]), axis=1)]
        if len(pts) >= 2:
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            h.append(s.add_line_segments(f"{r}_path", seg, (90, 90, 90), thickness=0.05))
        self.marker = s.add_icosphere(f"{r}_marker", radius=0.3, color=(255, 200, 0))
        h.append(self.marker)
        self.tip_lines = {}

    def draw_frame(self, k: int) -> None:
        """Pose the fly at frame ``k`` and redraw the tip paths around it.

        The body and both wings take the frame's tracked orientations (an untracked
        orientation is drawn as the identity), the stroke plane its fitted angle β_c, the
        marker its place on the flight-path inset, and each wing tip's path spans one
        wingbeat either side of the frame.

        Parameters
        ----------
        k : int
            Frame index, clipped to ``[0, n_frames - 1]``.
        """
        k = int(np.clip(k, 0, self.n - 1))
        self.body_frame.wxyz = _finite_quat(self.q_body[k])
        self.wing_frames["left"].wxyz = _finite_quat(self.q_left[k])
        self.wing_frames["right"].wxyz = _finite_quat(self.q_right[k])
        if np.isfinite(self.beta_c[k]):  # the fitted stroke plane at this frame
            self.stroke_plane.wxyz = _ry(-float(self.beta_c[k]))
        p = self.path_pts[k]
        if np.all(np.isfinite(p)):
            self.marker.position = tuple(p)
        lo, hi = max(0, k - self.period), min(self.n, k + self.period + 1)
        for side, color in (("left", (200, 60, 60)), ("right", (60, 160, 60))):
            pts = self.tip[side][lo:hi]
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            if len(pts) < 2:
                continue
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            old = self.tip_lines.get(side)
            if old is not None:
                old.remove()
            self.tip_lines[side] = self.scene.add_line_segments(
                f"{self.root}/tip_{side}", seg, color, thickness=0.04
            )

    def frame_at(self, t: float) -> int:
        """The frame shown at time ``t``.

        Parameters
        ----------
        t : float
            Time on the trial's clock, s.

        Returns
        -------
        int
            Index of the first frame at or after ``t``, clipped to the trial's frames.
        """
        return int(np.clip(np.searchsorted(self.t, t), 0, self.n - 1))

    def remove(self) -> None:
        """Remove the fly, the stroke plane, the paths and the grid from the scene."""
        for h in [*self._handles, *self.tip_lines.values()]:
            try:
                h.remove()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._handles.clear()
        self.tip_lines.clear()
