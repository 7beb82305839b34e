"""Body and wing kinematics: raw orientations and positions -> model states and inputs.

The package is split along its stages; every public name but the smoother's is re-exported
here, so ``from oidviz.kinematics import X`` works for them:

:mod:`oidviz.kinematics.conventions`
    The one owner of the frames and angle orders: quaternions (scalar-first), the body,
    stroke-plane and wing frames, the (3-1-2) wing angles, the left/right mirroring, units.
    Every other module composes or decomposes wing quaternions only through
    :func:`wing_angles_to_quat` and :func:`quat_to_wing_angles`.
:mod:`oidviz.kinematics.series`
    Validity masks, gap filling and run-by-run smoothing of per-frame series.
:mod:`oidviz.kinematics.body`
    :func:`body_kinematics`: the longitudinal states.
:mod:`oidviz.kinematics.wingbeats`
    Wingbeat detection: :func:`wingbeat_frequency` and the half-strokes (:func:`half_strokes`).
:mod:`oidviz.kinematics.stroke_plane`
    The moving-window stroke-plane fit (:func:`fit_stroke_plane`).
:mod:`oidviz.kinematics.wings`
    Wing angles and inputs: :func:`wing_kinematics`.
:mod:`oidviz.kinematics.pose_channels`
    :func:`pose_channels`: arc length along the track, height and pitch from the raw
    tracked pose (the measurements of :mod:`oidviz.ml_lqr` and of the smoother).
:mod:`oidviz.kinematics.smoother`
    ``smooth_body_states``: body states from a Kalman/RTS smoother over the Eq 26 plant
    driven by the measured inputs, an alternative to differentiating positions. The one
    module not re-exported here: it builds on :mod:`oidviz.noise_model` and the
    aerodynamics, which import this package, so import it from
    ``oidviz.kinematics.smoother``.

Equation, figure and section numbers refer to Faruque, Muijres, Macfarlane, Kehlenbeck &
Humbert 2018, "Identifying optimal feedback control rules from flying insect trajectories",
Biological Cybernetics 112:165-179.

Body kinematics (:func:`body_kinematics`)
-----------------------------------------
States of Eq 26 in the stability axes of Fig 4 (``x_s`` horizontal along the body heading,
``z_s`` down): ``u``, ``w`` (positive down), ``q`` (nose-up), ``theta`` and the heading rate
``r``. Positions and quaternion components are smoothed and differentiated by Savitzky-Golay
filters run by run over the valid frames; short gaps are bridged by interpolation, frames in
long gaps are NaN.

Wing kinematics and control inputs (:func:`wing_kinematics`, Sect 4.2, Eq 1-2, Eq 22)
-------------------------------------------------------------------------------------
1. ``phi, theta_w, alpha`` per wing in the reference stroke plane ``beta_ref``;
2. wingbeat frequency from the spectrum of both stroke angles, refined by the reversal times;
3. the stroke plane per frame: a least-squares plane through the hinge fitted to the wing-tip
   path over a centred one-wingbeat window (O(N) via cumulative sums), ``beta`` from its
   normal;
4. the wing angles in that fitted plane: in-plane ``gamma`` and out-of-plane ``xi`` (the
   exact decomposition in the fitted plane, its pitch and roll; Eq 22's rotation of the
   ``(phi, theta_w)`` pair is the option ``in_plane="eq22"``);
5. amplitude ``Phi`` and bias ``phi_off`` per half-stroke from the extrema of ``gamma``
   between its (hysteresis) zero crossings, linearly interpolated to every frame;
6. collective ``Phi``, ``beta_c``, ``phi_off``, differential ``beta_d``, and their
   perturbations from the trial means (the model inputs).

These are the paper's definitions of the inputs (Eq 1-2 read in the fitted plane, Sect 4.2):
``beta`` is the plane that best contains one wingstroke of the tip path, ``Phi`` and
``phi_off`` the half peak-to-peak and mid-point of the stroke within it. They are not the
angles of the frame in which a wingbeat's (phi, theta_w, alpha) happen to be given: the
measured reference wingbeat (:mod:`oidviz.wingbeat_reference`, given in the -47.5 deg frame)
has its tip higher at the front reversal and lower at mid-stroke, so its least-squares plane is
pitched by +12.2 deg and rolled by -9.4 deg from that frame, and its in-plane amplitude is
65.1 deg against the stroke angle's 64.1 deg
(:data:`oidviz.wingbeat_reference.STROKE_PLANE_PITCH` and its neighbours).
A wingbeat modulated per Eq 1-2 in any other frame moves its fitted plane whenever its
amplitude or offset changes.

Temporal resolution: a wingbeat shows its stroke plane over a whole cycle and its amplitude
and offset only at the reversals, so the inputs are wingbeat-resolution quantities. For a
sinusoidal input of frequency ``f`` the peak-based ``Phi`` and ``phi_off`` have the gain of
the half-stroke pairs and the linear interpolation, ``cos(pi f / 2 f_wb) sinc^2(f / 2 f_wb)``
(0.994 at 10 Hz, 0.91 at 40 Hz for *D. hydei*), and the plane fit that of its one-wingbeat
window, ``sinc(f / f_wb)`` (0.995, 0.93); content above ``f_wb / 2`` cannot be recovered from
the reversals and aliases. Neither mixes the inputs.
"""

from oidviz.kinematics.body import BodyKinematics, body_kinematics
from oidviz.kinematics.conventions import (
    BETA_DEFAULT,
    SPAN_SIGN,
    Side,
    matrix_to_quat,
    quat_conjugate,
    quat_mirror_xz,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    quat_to_wing_angles,
    stroke_plane_angles,
    stroke_plane_normal,
    wing_angles_to_quat,
    wing_axes_body,
    wing_span_body,
    wing_tip_body,
)
from oidviz.kinematics.pose_channels import pose_channels
from oidviz.kinematics.series import fillable_gaps
from oidviz.kinematics.stroke_plane import StrokePlaneFit, fit_stroke_plane, in_plane_angle
from oidviz.kinematics.wingbeats import (
    HalfStrokes,
    WingbeatFrequency,
    half_strokes,
    wingbeat_frequency,
)
from oidviz.kinematics.wings import WingKinematics, WingSeries, wing_kinematics

__all__ = [
    "BETA_DEFAULT",
    "SPAN_SIGN",
    "Side",
    "quat_normalize",
    "quat_multiply",
    "quat_conjugate",
    "quat_rotate",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_mirror_xz",
    "wing_angles_to_quat",
    "quat_to_wing_angles",
    "wing_span_body",
    "wing_tip_body",
    "wing_axes_body",
    "stroke_plane_normal",
    "stroke_plane_angles",
    "fillable_gaps",
    "BodyKinematics",
    "body_kinematics",
    "WingbeatFrequency",
    "wingbeat_frequency",
    "StrokePlaneFit",
    "fit_stroke_plane",
    "in_plane_angle",
    "HalfStrokes",
    "half_strokes",
    "WingSeries",
    "WingKinematics",
    "wing_kinematics",
    "pose_channels",
]
