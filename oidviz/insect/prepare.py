"""The settings-independent work, once per trial: kinematics, model states and inputs."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.blas import single_threaded
from oidviz.kinematics import body_kinematics, wing_kinematics
from oidviz.kinematics.wingbeats import MIN_FRAMES
from oidviz.segments import Segmentation, SegmentCriteria, straight_segments_from_body

if TYPE_CHECKING:
    from oidviz.kinematics import WingKinematics
    from oidviz.trials import Trial


@dataclass(frozen=True)
class PreparedTrial:
    """Settings-independent per-trial work (cache one per trial).

    Attributes
    ----------
    trial : Trial
        The tracked trial itself (raw pose, ``trial_id``, ground truth when synthetic).
    body : BodyKinematics
        Body kinematics of the whole trial (:func:`oidviz.kinematics.body_kinematics`).
    wings : WingKinematics
        Wing kinematics of the whole trial (:func:`oidviz.kinematics.wing_kinematics`).
    x : ndarray, shape (N, 4)
        ``[u, w, q, θ]`` absolute (m/s, m/s, rad/s, rad); de-meaned later per segment.
    u : ndarray, shape (N, 3)
        Model inputs ``[Φ, β_c, φ_off]`` perturbations (rad), Eq 26 sign convention.
    f_wingbeat : float
        Detected wingbeat frequency, Hz.
    default_segmentation : Segmentation
        With the paper's criteria.
    prepare_s : float
        Time spent, s.
    """

    trial: Any
    body: Any
    wings: Any
    x: np.ndarray
    u: np.ndarray
    f_wingbeat: float
    default_segmentation: Segmentation
    prepare_s: float

    @property
    def t(self) -> np.ndarray:
        return self.body.t

    @property
    def fs(self) -> float:
        return float(self.body.fs)


def model_inputs(wings: WingKinematics) -> np.ndarray:
    """Model inputs ``[Φ, β_c, φ_off]`` (Eq 26 order and sign) from wing kinematics, (N, 3), rad.

    :attr:`oidviz.kinematics.WingKinematics.inputs` (β_c sign:
    :data:`oidviz.conventions.BETA_C_SIGN`).

    Parameters
    ----------
    wings : WingKinematics
        Wing kinematics of a trial (:func:`oidviz.kinematics.wing_kinematics`).

    Returns
    -------
    ndarray, shape (N, 3)
        Collective stroke amplitude Φ, stroke-plane angle β_c (Eq 26 sense: positive tilted
        forward) and stroke offset φ_off, rad, as perturbations from the trial's means; one
        row per frame, NaN where the wing kinematics are undefined.
    """
    return wings.inputs


@single_threaded
def prepare_trial(trial: Trial) -> PreparedTrial:
    """Body and wing kinematics, model states and inputs, default segmentation.

    The part of an analysis that no :class:`~oidviz.insect.AnalysisSettings` changes, so
    it runs once per trial (single-threaded BLAS, :func:`oidviz.blas.single_threaded`) and
    every :func:`~oidviz.insect.analyze` of the trial reuses it.

    Parameters
    ----------
    trial : Trial
        One tracked flight (:class:`oidviz.trials.Trial`): body position (m) and body and
        wing orientations at ``trial.frame_rate`` (Hz).

    Returns
    -------
    PreparedTrial
        The kinematics, the states ``x`` (N, 4) ``[u, w, q, θ]`` and inputs ``u`` (N, 3)
        ``[Φ, β_c, φ_off]`` per frame, the detected wingbeat frequency (Hz), the
        segmentation under the default :class:`~oidviz.segments.SegmentCriteria` (Sect 4.2)
        and the time this took (s).

    Raises
    ------
    ValueError
        When the trial has fewer than 8 frames or no wingbeat frequency is detected in it
        (the message names the trial, its frames and duration, and why); from the
        kinematics, on arrays of the wrong shape or a valid frame with a non-finite
        or zero quaternion (:func:`~oidviz.insect.analyze_trial` reports it as a status).
    """
    t0 = time.perf_counter()
    fs = float(trial.frame_rate)
    n = int(trial.position.shape[0])
    length = f"{n} frames, {1e3 * n / fs:.1f} ms at {fs:g} frames/s"
    if n < MIN_FRAMES:
        raise ValueError(
            f"trial {trial.trial_id!r} ({length}): too few frames for a wingbeat frequency "
            f"(at least {MIN_FRAMES}; a D. hydei wingbeat is ~5 ms)"
        )
    body = body_kinematics(trial.position, trial.q_body, fs, trial.valid)
    wings = wing_kinematics(fs, trial.q_body, trial.q_left, trial.q_right, trial.valid)
    if not np.isfinite(wings.f_wingbeat):
        short = n / fs < 0.02  # two wingbeats at the 100 Hz bottom of the search band
        hint = "; the trial is shorter than two wingbeats" if short else ""
        raise ValueError(f"trial {trial.trial_id!r} ({length}): {wings.reason}{hint}")
    x = body.states
    u = model_inputs(wings)
    seg = straight_segments_from_body(body, wings.f_wingbeat, SegmentCriteria())
    return PreparedTrial(
        trial, body, wings, x, u, float(wings.f_wingbeat), seg, time.perf_counter() - t0
    )
