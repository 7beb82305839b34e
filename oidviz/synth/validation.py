"""Measured against true wing inputs on synthetic trials: the input cross-talk regressions.

Each measured input ``[Phi, beta_c, phi_off]`` (:func:`oidviz.kinematics.wing_kinematics`,
beta_c in Eq 26's sense) is regressed by least squares on the three true inputs
(``ground_truth.u_ref + u_true``) plus a constant, both sides averaged over one wingbeat (the
matched filter of Sect 5.2.2, :func:`oidviz.filters.moving_average`) and taken over the same
frames: those where both averages are defined, before the escape (the first ``|r| > 650°/s``
of the true yaw rate, less half a wingbeat so no window reaches into it). A measurement that
equals the truth has the identity matrix as coefficients; an off-diagonal entry is cross-talk
(rad of the measured input per rad of another true input).

:func:`input_regression` judges the trial as stored: its true inputs vary within a wingbeat,
which a wingbeat cannot show (:mod:`oidviz.kinematics`, "Temporal resolution"), so its
coefficients hold both the geometry (cross-talk) and the temporal resolution.
:func:`steady_input_regression` separates the geometry: at frames spread over the trial it
composes steady wingbeats with that frame's true inputs (the generator's composition, held
for several wingbeats) and regresses their measured inputs on the true ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.conventions import INPUT_NAMES
from oidviz.filters import moving_average
from oidviz.synth.criteria import first_escape_index

if TYPE_CHECKING:
    from oidviz.kinematics import WingKinematics
    from oidviz.trials import Trial

__all__ = ["INPUT_NAMES", "InputRegression", "input_regression", "steady_input_regression"]


@dataclass(frozen=True)
class InputRegression:
    """Least-squares fit ``measured ~ coef @ true + intercept`` over one trial's frames.

    Attributes
    ----------
    trial_id : str
    coef : ndarray, shape (3, 3)
        Row i: measured input i on the true ``[Phi, beta_c, phi_off]`` (rad per rad).
    intercept : ndarray, shape (3,)
        rad.
    offset : ndarray, shape (3,)
        Mean of measured minus true over the frames, rad (the definitions' agreement in level,
        not only in perturbation).
    residual_rms : ndarray, shape (3,)
        RMS of the regression residual, rad.
    true_rms : ndarray, shape (3,)
        RMS of the one-wingbeat-mean true inputs about their mean over the frames, rad.
    n_frames : int
        Frames used.
    window_s : float
        Averaging window (one wingbeat at the trial's true wingbeat frequency), s.
    status : str
        "ok", or "failed" (too few frames, no ground truth).
    reason : str
    """

    trial_id: str
    coef: np.ndarray = field(repr=False)
    intercept: np.ndarray = field(repr=False)
    offset: np.ndarray = field(repr=False)
    residual_rms: np.ndarray = field(repr=False)
    true_rms: np.ndarray = field(repr=False)
    n_frames: int
    window_s: float
    status: str
    reason: str

    @property
    def own_error(self) -> np.ndarray:
        """``|coef_ii - 1|`` per input, shape (3,)."""
        return np.abs(np.diag(self.coef) - 1.0)

    @property
    def cross_max(self) -> float:
        """Largest ``|coef_ij|``, i != j."""
        return float(np.max(np.abs(self.coef[~np.eye(3, dtype=bool)])))


def input_regression(trial: Trial, wings: WingKinematics | None = None) -> InputRegression:
    """Regress the measured wing inputs of a synthetic trial on its true inputs.

    Parameters
    ----------
    trial : oidviz.trials.Trial
        With ``ground_truth`` (a synthetic trial; noise-free when cross-talk is the question).
    wings : oidviz.kinematics.WingKinematics, optional
        The measurement to judge; default ``wing_kinematics`` with its defaults.

    Returns
    -------
    InputRegression
        Coefficients (3, 3) of the measured ``[Phi, beta_c, phi_off]`` (Eq 26 sense, rad)
        on the true ones, intercept, offset and residual RMS (rad), frames used and window
        (s); ``status="failed"`` (NaN coefficients) without ground truth or with fewer than
        10 wingbeats of usable frames before the escape.
    """
    from oidviz.kinematics import wing_kinematics

    gt = trial.ground_truth
    nan3 = np.full(3, np.nan)
    if gt is None:
        return InputRegression(
            trial.trial_id, np.full((3, 3), np.nan), nan3, nan3, nan3, nan3, 0, np.nan,
            "failed", "no ground truth",
        )  # fmt: skip
    fs = float(trial.frame_rate)
    if wings is None:
        wings = wing_kinematics(fs, trial.q_body, trial.q_left, trial.q_right, trial.valid)
    f_wb = float(gt.params["wingbeat_hz"])
    window = 1.0 / f_wb
    # model beta_c (Eq 26 sense, forward tilt positive) = -kinematic beta_c (nose-up positive)
    meas = np.column_stack([wings.Phi, -wings.beta_c, wings.phi_off])
    true = np.asarray(gt.u_ref) + np.asarray(gt.u_true)
    m_f = moving_average(meas, fs, window, edges="nan")
    t_f = moving_average(true, fs, window, edges="nan")
    use = np.all(np.isfinite(m_f), axis=1) & np.all(np.isfinite(t_f), axis=1)
    stop = first_escape_index(gt.series["r"]) - int(np.ceil(0.5 * window * fs))
    use[max(stop, 0) :] = False
    n = int(np.count_nonzero(use))
    if n < 10 * int(round(window * fs)):
        return InputRegression(
            trial.trial_id, np.full((3, 3), np.nan), nan3, nan3, nan3, nan3, n, window,
            "failed", f"only {n} frames before the escape with both averages defined",
        )  # fmt: skip
    X = np.column_stack([t_f[use], np.ones(n)])
    sol, *_ = np.linalg.lstsq(X, m_f[use], rcond=None)
    resid = m_f[use] - X @ sol
    return InputRegression(
        trial_id=trial.trial_id,
        coef=sol[:3].T,
        intercept=sol[3],
        offset=np.mean(m_f[use] - t_f[use], axis=0),
        residual_rms=np.sqrt(np.mean(resid**2, axis=0)),
        true_rms=np.std(t_f[use], axis=0),
        n_frames=n,
        window_s=window,
        status="ok",
        reason=f"{n} frames, one-wingbeat means ({window * 1e3:.2f} ms)",
    )


def steady_input_regression(
    trial: Trial, n_points: int = 8, n_wingbeats: float = 8.0, seed: int = 0
) -> InputRegression:
    """Regress the measured inputs of steady wingbeats on this trial's true inputs.

    Parameters
    ----------
    trial : oidviz.trials.Trial
        A synthetic trial of :mod:`oidviz.synth.dhydei` (its ground truth and wingbeat
        frequency are used; its stored wings are not).
    n_points : int
        Operating points: frames drawn uniformly (``numpy.random.default_rng(seed)``) before
        the escape; each gives one steady wingbeat with the frame's true collective and
        differential inputs.
    n_wingbeats : float
        Length of each steady record (the measurement needs about 3.5 wingbeats of edges).
    seed : int
        Seed of the draw of the operating frames.

    Returns
    -------
    InputRegression
        ``n_frames`` is the number of operating points; the regression is over their means of
        the measured inputs (constant inside each record, to peak-picking accuracy).
    """
    from oidviz.kinematics import wing_kinematics
    from oidviz.synth.wings import _compose_wing
    from oidviz.wingbeat_reference import reference_wingbeat_in_stroke_plane

    gt = trial.ground_truth
    fs = float(trial.frame_rate)
    f_wb = float(gt.params["wingbeat_hz"])
    true = np.asarray(gt.u_ref) + np.asarray(gt.u_true)
    stop = max(first_escape_index(gt.series["r"]), 1)
    frames = np.sort(np.random.default_rng(seed).integers(0, stop, int(n_points)))
    n = int(np.ceil(n_wingbeats * fs / f_wb))
    ref = reference_wingbeat_in_stroke_plane(np.mod(np.arange(n) * f_wb / fs, 1.0))
    one = np.ones(n)
    meas = []
    for k in frames:
        Phi, beta_c, phi_off = true[k]
        Phi_d, beta_d = gt.series["Phi_d"][k], gt.series["beta_d"][k]
        q = {
            side: _compose_wing(
                ref, (Phi + sgn * Phi_d) * one, (-beta_c + sgn * beta_d) * one, phi_off * one, side
            )
            for side, sgn in (("left", -1.0), ("right", 1.0))
        }
        wk = wing_kinematics(fs, None, q["left"], q["right"], f_wingbeat=f_wb)
        d = wk.defined
        meas.append([np.mean(wk.Phi[d]), -np.mean(wk.beta_c[d]), np.mean(wk.phi_off[d])])
    meas, t_k = np.asarray(meas), true[frames]
    X = np.column_stack([t_k, np.ones(len(frames))])
    sol, *_ = np.linalg.lstsq(X, meas, rcond=None)
    resid = meas - X @ sol
    return InputRegression(
        trial_id=trial.trial_id,
        coef=sol[:3].T,
        intercept=sol[3],
        offset=np.mean(meas - t_k, axis=0),
        residual_rms=np.sqrt(np.mean(resid**2, axis=0)),
        true_rms=np.std(t_k, axis=0),
        n_frames=len(frames),
        window_s=n / fs,
        status="ok",
        reason=f"{len(frames)} steady wingbeats of {n_wingbeats:g} wingbeats",
    )
