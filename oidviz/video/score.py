"""Errors of a tracking result against the true poses a rendered trial carries.

:func:`tracking_errors` gives each pose channel's RMS error and the error's correlation
time (:func:`_correlation_time`); ``oidviz track`` and the video benchmark report it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from oidviz.video.wing_fit import _DEG, _wrap

if TYPE_CHECKING:
    from oidviz.video.track import TrackResult

__all__ = ["tracking_errors"]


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

    Parameters
    ----------
    result : TrackResult
        Output of :func:`oidviz.video.track.track_recording` on a rendered recording, whose
        trial's ``ground_truth.series`` holds ``true_position`` (N, 3), ``true_q_body``,
        ``true_q_left`` and ``true_q_right`` (N, 4).

    Returns
    -------
    dict
        ``n_frames``; ``body_measured_fraction`` and ``valid_fraction`` (0-1);
        ``position_body_lengths`` (float); and, each a dict ``{"rms": float, "tau_s": float}``,
        ``position_mm``, ``yaw_deg``, ``pitch_deg`` (nose-up positive), ``roll_deg`` and
        ``{left,right}_{stroke,deviation,rotation}_deg`` (wing angles in the default
        reference stroke plane, :data:`oidviz.kinematics.BETA_DEFAULT`). ``rms`` is NaN when
        no frame was scored, ``tau_s`` NaN when the longest finite error run is shorter than
        8 frames or never decorrelates.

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
