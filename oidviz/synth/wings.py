"""What a trial's tracker would record: pose, wing motion, tracking errors, dropouts.

:func:`_pose_and_wings` integrates the true flight to a lab pose, composes each wing's motion
from the reference wingbeat so that its Sect 4.2 measures are the true inputs
(:func:`_compose_wing`), and adds the correlated tracking errors of
:mod:`oidviz.noise_model`; :func:`_dropouts` marks the tracking-loss runs; :func:`_add_instroke`
superposes the loop's response to the within-wingbeat loads (option ``instroke_forces``).
See items 5-7 and the tracking-noise model of :mod:`oidviz.synth.dhydei`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from oidviz.control import simulate
from oidviz.conventions import beta_c_from_stroke_plane
from oidviz.kinematics import quat_to_wing_angles, wing_angles_to_quat
from oidviz.noise_model import (
    TRACK_BODY_RPY_DEG,
    TRACK_POS_RMS_M,
    TRACK_TAU_WING_S,
    TRACK_WHITE_FRACTION,
    TRACK_WING_DEG,
    correlated_error,
)
from oidviz.synth.flight import DEG
from oidviz.synth.loop import TrueLoop
from oidviz.synth.noise import band_limited
from oidviz.wingbeat_reference import (
    IN_PLANE_AMPLITUDE,
    IN_PLANE_OFFSET,
    STROKE_PLANE_PITCH,
    STROKE_PLANE_ROLL,
    reference_wingbeat_in_stroke_plane,
    stroke_modulation,
)

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from oidviz.synth.dhydei import SynthConfig


def _pose_and_wings(rng, cfg: SynthConfig, s: dict):
    t, fs = s["t"], s["fs"]
    N = t.size
    dt = 1.0 / fs
    x = s["x_true"]
    psi = s["heading"]
    speed = s["u0"] + x[:, 0]
    c, sn = np.cos(psi), np.sin(psi)
    vel = np.column_stack([speed * c - s["v_side"] * sn, speed * sn + s["v_side"] * c, -x[:, 1]])
    pos = s["pos0"] + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt, axis=0)]
    )
    pitch = s["theta_ref"] + x[:, 3]
    rot_true = Rotation.from_euler("ZYX", np.column_stack([psi, -pitch, s["bank"]]))

    phase = rng.uniform() + np.cumsum(
        np.full(N, s["f_wb"] * dt) * (1 + 0.005 * band_limited(rng, N, fs, 2.0)[:, 0])
    )
    ref = reference_wingbeat_in_stroke_plane(np.mod(phase, 1.0))
    u_abs = s["u_ref"] + s["u_true"]
    Phi, beta_c, phi_off = u_abs[:, 0], u_abs[:, 1], u_abs[:, 2]

    k = cfg.tracking_noise_scale

    def err(rms, tau):
        # Always draw (then scale), so trials differing only in the noise scale share truth,
        # dropouts and noise realisation.
        return k * correlated_error(rng, N, fs, np.asarray(rms, float), tau, TRACK_WHITE_FRACTION)

    tau_b = cfg.tracking_tau_body_s
    pos_obs = pos + err(np.full(3, TRACK_POS_RMS_M / math.sqrt(3.0)), tau_b)
    e_body = err(np.asarray(TRACK_BODY_RPY_DEG) * DEG, tau_b)
    q_body = (rot_true * Rotation.from_rotvec(e_body)).as_quat(scalar_first=True)
    wings = {}
    for side, sgn in (("left", -1.0), ("right", 1.0)):
        Phi_s = Phi + sgn * s["Phi_d"]
        # Model beta_c is Eq 26's sense (positive = stroke plane tilted forward, X_beta ~ +g);
        # kinematics measures stroke-plane angles nose-up positive (oidviz.conventions.
        # BETA_C_SIGN; WingKinematics.inputs maps them back).
        beta_s = beta_c_from_stroke_plane(beta_c) + sgn * s["beta_d"]
        e_w = err(np.asarray(TRACK_WING_DEG) * DEG, TRACK_TAU_WING_S)
        wings[side] = _compose_wing(ref, Phi_s, beta_s, phi_off, side, e_w)
    return pos_obs, q_body, wings, phase


def _compose_wing(ref, Phi, beta, phi_off, side, angle_error=None) -> np.ndarray:
    """Wing -> body quaternions of the wingbeat whose Sect 4.2 measures are the inputs.

    ``ref`` = (gamma, xi, alpha) of :func:`reference_wingbeat_in_stroke_plane` at each
    frame's phase; ``Phi``, ``phi_off`` the in-plane amplitude and offset and ``beta`` the
    kinematic stroke-plane angle (nose-up positive) to realise, rad, per frame. The in-plane
    stroke is scaled and shifted per Eq 1-2 with the parameters of
    :func:`oidviz.wingbeat_reference.stroke_modulation` and the frame pitched so that the
    least-squares plane sits at ``beta``. ``angle_error`` (N, 3): tracking error added to
    the three angles before composing.
    """
    g_ref, xi, alpha = ref
    Phi_c, off_c, d_pitch = stroke_modulation(Phi, phi_off)
    gamma = off_c + (Phi_c / IN_PLANE_AMPLITUDE) * (g_ref - IN_PLANE_OFFSET)
    if angle_error is not None:
        gamma, xi, alpha = (gamma + angle_error[:, 0], xi + angle_error[:, 1],
                            alpha + angle_error[:, 2])  # fmt: skip
    return wing_angles_to_quat(gamma, xi, alpha, side, beta=beta - d_pitch, roll=STROKE_PLANE_ROLL)


def _add_instroke(s: dict, phase: np.ndarray, loop: TrueLoop) -> None:
    """Superpose the closed loop's response to the within-wingbeat quasi-steady loads.

    The Eq 26 loop carries the stroke-AVERAGED loads; real bodies also feel the load
    oscillation at the wingbeat frequency and its harmonics (paper Fig 13). We evaluate the
    blade-element model (:func:`oidviz.aero.instroke_forces`, Eq 23–25) frame by frame on this
    trial's true wing motion (the same Eq 1–2 modulation as the stored wings) and body state,
    convert (X, Z, M) to accelerations (mass and I_yy of :class:`oidviz.aero.Morphology`),
    remove their one-wingbeat moving average (the part the linear model already holds), and
    add the closed loop's ZOH response to that zero-mean oscillation to ``x_true``; the
    feedback then acts on it too (``u_true -= K_true x_osc``). One pass: the loads are
    computed from the motion before the oscillation is added (the oscillation changes the
    loads by second-order terms).
    """
    from oidviz.aero import QSModel
    from oidviz.aero.instroke import instroke_forces, longitudinal_body_state, longitudinal_loads
    from oidviz.filters import moving_average

    model = QSModel()
    t, x, fs = s["t"], s["x_true"], s["fs"]
    u_abs = s["u_ref"] + s["u_true"]
    ref = reference_wingbeat_in_stroke_plane(np.mod(phase, 1.0))
    Phi, beta_c, phi_off = u_abs[:, 0], u_abs[:, 1], u_abs[:, 2]
    # the aero module's angles have no stroke-plane roll: the same (symmetric) wing motion as
    # the stored wings, decomposed in the frame of the measured wingbeat's angles
    beta_kin = beta_c_from_stroke_plane(beta_c)  # the map is its own inverse
    q = _compose_wing(ref, Phi, beta_kin, phi_off, "left")
    beta_frame = beta_kin - STROKE_PLANE_PITCH
    phi, th, al = quat_to_wing_angles(q, "left", beta=beta_frame)
    al = np.unwrap(al)
    pitch = s["theta_ref"] + x[:, 3]
    v_b, w_b = longitudinal_body_state(s["u0"] + x[:, 0], x[:, 1], x[:, 2], pitch)
    loads = instroke_forces(t, (v_b, w_b), np.stack([phi, th, al]), beta=beta_frame, model=model)
    X, Z, M = longitudinal_loads(loads, pitch)
    m, Iyy = model.morphology.mass, model.morphology.I_yy
    acc = np.column_stack([X / m, Z / m, M / Iyy])
    acc_osc = acc - moving_average(acc, fs, 1.0 / s["f_wb"], edges="shrink")
    x_osc = simulate(loop.A_cl, np.eye(4)[:, :3], t, acc_osc).x
    s["x_true"] = x + x_osc
    s["u_true"] = s["u_true"] - x_osc @ loop.K.T
    s["noise"]["instroke_forces"] = {
        "q_osc_rms_rad_s": float(np.sqrt(np.mean(x_osc[:, 2] ** 2))),
        "accel_osc_rms": np.sqrt(np.mean(acc_osc**2, axis=0)).tolist(),
    }


def _dropouts(rng, cfg: SynthConfig, N: int) -> np.ndarray:
    valid = np.ones(N, dtype=bool)
    n_runs = rng.poisson(cfg.dropout_rate_hz * N / cfg.frame_rate)
    for _ in range(n_runs):
        L = int(rng.integers(3, 41))
        i = int(rng.integers(0, max(N - L, 1)))
        valid[i : i + L] = False
    return valid
