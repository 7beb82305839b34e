"""The ``ml_lqr`` route's slow stage: the structured ML-LQR fit on one segment
(:mod:`oidviz.ml_lqr`)."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from oidviz.insect.result import TrialResult
from oidviz.inverse import inverse_lqr
from oidviz.ml_lqr import (
    MLLQRResult,
    NoiseShape,
    default_noise_theta,
    fit_ml_lqr,
    nearest_lqr_theta,
    segment_measurements,
)
from oidviz.noise_budget import TrackingNoise

if TYPE_CHECKING:
    from collections.abc import Callable

    from oidviz.insect.prepare import PreparedTrial
    from oidviz.insect.settings import AnalysisSettings
    from oidviz.ml_lqr import Measurements
    from oidviz.plants import LinearPlant

#: Scoring iterations of a warm-started ML-LQR fit (from the previous crop's estimate).
ML_WARM_MAXITER = 3


def ml_inputs(
    prep: PreparedTrial,
    i0: int,
    i1: int,
    xs: np.ndarray,
    sample_hz: float | None = None,
) -> tuple[Measurements, np.ndarray, np.ndarray, NoiseShape]:
    """``(measurements, Bryson log-weights, noise start, noise shape)`` for frames
    ``[i0, i1)`` of a prepared trial, for :func:`oidviz.ml_lqr.fit_ml_lqr`.

    Sampled once a wingbeat of this trial, or at ``sample_hz`` (pooled segments share
    one sample interval).

    Parameters
    ----------
    prep : PreparedTrial
        The trial: its raw tracked pose (``prep.trial``), smoothed velocity and model inputs.
    i0, i1 : int
        First and one-past-last frame of the segment, indices into the trial's frames.
    xs : ndarray, shape (n, 4)
        The segment's filtered, de-meaned states u, w (m/s), q (rad/s), θ (rad); only
        their variances are used (the Q of Bryson's rule).
    sample_hz : float, optional
        Sample rate of the measurements, Hz: one sample every ``round(fs / sample_hz)``
        frames, counted from the trial's frame 0. None = the trial's wingbeat frequency.

    Returns
    -------
    meas : Measurements
        Arc length (m), height (m), pitch (rad) and the inputs Φ, β_c, φ_off (rad) at the
        sample times (:func:`oidviz.ml_lqr.segment_measurements`).
    bryson : ndarray, shape (6,)
        Bryson's-rule log-weights, the start and prior mean of the fit: ``log Q_ii =
        −log var(x_i)`` for the four states and ``log R_jj = −log var(u_j)`` for Φ and β_c
        (the sampled raw inputs' variances), all shifted so that ``Σ log R = 0`` (φ_off's
        weight follows).
    noise0 : ndarray, shape (11,)
        Starting natural-log noise SDs (:func:`oidviz.ml_lqr.default_noise_theta`), with
        the default :class:`~oidviz.noise_budget.TrackingNoise` position error per axis
        (3-D RMS / √3, m) and pitch error (rad).
    shape : NoiseShape
        Default spectral shapes with the tracking-error correlation time of that model
        (``tau_body_s``, s).
    """
    track = TrackingNoise()
    t = prep.trial
    meas = segment_measurements(
        prep.fs, t.position, t.q_body, t.valid, prep.body.velocity, prep.u,
        sample_hz or prep.f_wingbeat, i0, i1,
    )  # fmt: skip
    a = -np.log(np.maximum(np.var(xs, axis=0), 1e-30))
    b = -np.log(np.maximum(np.nanvar(meas.y[:, 3:], axis=0), 1e-30))
    bryson = np.concatenate([a - b.mean(), (b - b.mean())[:2]])  # Σ log R = 0
    pos_sd, pitch_sd = track.position_rms_m / math.sqrt(3.0), math.radians(track.body_rpy_deg[1])
    noise0 = default_noise_theta(meas, pos_sd, pitch_sd)
    return meas, bryson, noise0, NoiseShape(tau_track_s=track.tau_body_s)


def ml_estimate(
    prep: PreparedTrial,
    plant: LinearPlant,
    i0: int,
    i1: int,
    xs: np.ndarray,
    K_direct: np.ndarray | None,
    warm: np.ndarray | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> MLLQRResult:
    """The ``ml_lqr`` stage on frames ``[i0, i1)`` (:func:`oidviz.ml_lqr.fit_ml_lqr`).

    Parameters
    ----------
    prep : PreparedTrial
        The trial's kinematics and inputs.
    plant : LinearPlant
        Open-loop plant (Eq 26 layout).
    i0, i1 : int
        Frame range of the analysed segment.
    xs : ndarray, shape (i1 − i0, 4)
        The segment's filtered states (their variances give Bryson's-rule start weights).
    K_direct : ndarray, shape (3, 4), or None
        The direct regression's K̂: the nearest LQR gain to it is a start (cold fits), and
        an estimate 20× its norm is flagged.
    warm : ndarray, optional
        The previous crop's θ (a crop drag): refined from there for
        :data:`ML_WARM_MAXITER` scoring steps, a provisional answer.
    should_stop : callable, optional
        Polled before every likelihood evaluation; True abandons the fit.

    Returns
    -------
    MLLQRResult
        The fit (status ``"cancelled"`` when stopped).
    """
    meas, bryson, noise0, shape = ml_inputs(prep, i0, i1, xs)
    starts = [bryson]
    if warm is None:
        try:
            starts.insert(0, nearest_lqr_theta(plant.A, plant.B, K_direct, bryson))
        except (ValueError, np.linalg.LinAlgError):
            pass
    # Warm-started (a crop drag): a few scoring steps from the previous crop's optimum, a
    # provisional answer the app replaces by the cold fit once the crop rests.
    return fit_ml_lqr(
        plant.A, plant.B, meas, starts=starts, noise_start=noise0, shape=shape, warm=warm,
        K_reference=K_direct, prior_mean=bryson,
        maxiter=60 if warm is None else ML_WARM_MAXITER, should_stop=should_stop,
    )  # fmt: skip


def ml_trial_result(
    tid: str,
    prep: PreparedTrial,
    plant: LinearPlant,
    settings: AnalysisSettings,
    ml: MLLQRResult,
    K_direct: np.ndarray | None,
    K_cl: np.ndarray | None,
    fast: dict,
    timings: dict,
    notes: tuple[str, ...],
) -> TrialResult:
    """The final TrialResult of the ``ml_lqr`` route, with the SDP verdict on the others.

    Parameters
    ----------
    tid : str
        Trial id.
    prep : PreparedTrial
        The trial (its wingbeat frequency turns the Cramér–Rao SD into wingbeats needed).
    plant : LinearPlant
        Open-loop plant.
    settings : AnalysisSettings
        The analysis settings (the inverse-LQR objective of the route checks).
    ml : MLLQRResult
        The fit, with an estimate.
    K_direct, K_cl : ndarray, shape (3, 4), or None
        The direct regression's and the paper's route's (Eq 7) K̂: each gets the exact
        inverse-LQR SDP's verdict (``route_checks``).
    fast : dict
        The fast stages' TrialResult fields (segment, filtered signals, K̂ fit).
    timings : dict
        Stage timings so far, s (the route checks' time is added).
    notes : tuple of str
        Crop warning, shrink note, noise-budget note, closed-loop error: appended to the
        reason when not empty.

    Returns
    -------
    TrialResult
        Status ``"ok"`` or ``"flagged"`` (any ML flag), Q̂/R̂ and their intervals from the
        fit, and a reason saying how well the segment determines K.
    """
    tic = time.perf_counter()
    checks = {}
    for name, K in (("direct", K_direct), ("closed_loop", K_cl)):
        if K is None:
            continue
        inv = inverse_lqr(plant.A, plant.B, K, objective=settings.objective, approximate=False)
        checks[name] = {"inverse_status": inv.status, "inverse_reason": inv.reason}
    timings["route_checks_s"] = time.perf_counter() - tic
    n_wb = (fast["t_seg"][-1] - fast["t_seg"][0]) * prep.f_wingbeat
    floor = ""
    if np.isfinite(ml.K_rel_sd):
        need = n_wb * (ml.K_rel_sd / 0.10) ** 2
        floor = (
            f"this segment ({n_wb:.0f} wingbeats) determines K to ±{100 * ml.K_rel_sd:.0f} % "
            f"(1 SD, Cramér–Rao under the fitted model); ±10 % needs ≈ {need:.0f} wingbeats "
            "at this noise"
        )
    verdict = ", ".join(f"{k} K̂ {v['inverse_status']}" for k, v in checks.items())
    parts = (ml.reason, floor, f"SDP on the free gains: {verdict}" if verdict else "") + notes
    status = "ok" if ml.status == "ok" else "flagged"
    return TrialResult(
        trial_id=tid,
        status=status,
        reason="; ".join(p for p in parts if p),
        Q_hat=ml.Q,
        R_hat=ml.R,
        ci=dict(ml.intervals),
        ml=ml,
        route_checks=checks,
        **fast,
    )
