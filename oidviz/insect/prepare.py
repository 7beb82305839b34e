"""The settings-independent work, once per trial: kinematics, model states and inputs."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from oidviz.blas import single_threaded
from oidviz.kinematics import body_kinematics, wing_kinematics
from oidviz.segments import Segmentation, SegmentCriteria, straight_segments_from_body


@dataclass(frozen=True)
class PreparedTrial:
    """Settings-independent per-trial work (cache one per trial).

    Attributes
    ----------
    trial : Trial
    body : BodyKinematics
    wings : WingKinematics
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


def model_inputs(wings) -> np.ndarray:
    """Model inputs ``[Φ, β_c, φ_off]`` (Eq 26 order and sign) from wing kinematics, (N, 3), rad.

    :attr:`oidviz.kinematics.WingKinematics.inputs` (β_c sign:
    :data:`oidviz.conventions.BETA_C_SIGN`).
    """
    return wings.inputs


@single_threaded
def prepare_trial(trial) -> PreparedTrial:
    """Body and wing kinematics, model states and inputs, default segmentation."""
    t0 = time.perf_counter()
    fs = float(trial.frame_rate)
    body = body_kinematics(trial.position, trial.q_body, fs, trial.valid)
    wings = wing_kinematics(fs, trial.q_body, trial.q_left, trial.q_right, trial.valid)
    x = body.states
    u = model_inputs(wings)
    seg = straight_segments_from_body(body, wings.f_wingbeat, SegmentCriteria())
    return PreparedTrial(
        trial, body, wings, x, u, float(wings.f_wingbeat), seg, time.perf_counter() - t0
    )
