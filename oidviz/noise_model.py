"""The tracking-noise model, declared once: read by the simulator and by the noise budget.

Magnitudes: the RMS errors of the automated fly tracker of Fontaine et al. 2009 (J Exp Biol
212:1307) against a human digitizer: position 4.4 % of the body length, body roll / pitch /
yaw 6.5° / 3.2° / 3.4°, wing stroke / deviation / rotation 3.3° / 2.1° / 8.8°.

Time structure (assumptions, stated as such): each error is 98 % (of variance) a stationary
first-order low-pass process and 2 % white frame-to-frame jitter, because the figures are
errors against ground truth, not jitter. Body position and orientation errors are correlated
over 25 ms (about 5 wingbeats; the Fontaine et al. 2009 tracker's output on Dickinson-lab
recordings changes its body angles by only 0.2-0.8° RMS from frame to frame, so its 3-6°
errors vary slowly); wing-angle errors over 2 ms (~0.4 wingbeat: the wing's appearance
changes within a stroke). :mod:`oidviz.synth.dhydei` draws its tracking errors from this
model and :mod:`oidviz.noise_budget` propagates it through the pipeline.

Units: SI, except the ``_DEG`` angles (degrees, as published).
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from oidviz.aero.morphology import Morphology

__all__ = [
    "TRACK_POS_RMS_BODY_LENGTHS",
    "TRACK_POS_RMS_M",
    "TRACK_BODY_RPY_DEG",
    "TRACK_WING_DEG",
    "TRACK_TAU_BODY_S",
    "TRACK_TAU_WING_S",
    "TRACK_WHITE_FRACTION",
    "correlated_error",
]

#: 3-D RMS position error in body lengths (Fontaine et al. 2009).
TRACK_POS_RMS_BODY_LENGTHS = 0.044
#: The same for *D. hydei* (body length of :class:`oidviz.aero.morphology.Morphology`), m.
TRACK_POS_RMS_M = TRACK_POS_RMS_BODY_LENGTHS * Morphology().body_length
#: Body roll, pitch, yaw RMS errors, degrees (Fontaine et al. 2009).
TRACK_BODY_RPY_DEG = (6.5, 3.2, 3.4)
#: Wing stroke, deviation, rotation RMS errors, degrees (Fontaine et al. 2009).
TRACK_WING_DEG = (3.3, 2.1, 8.8)
#: Correlation time of the body position/orientation error, s (assumed, see above).
TRACK_TAU_BODY_S = 0.025
#: Correlation time of the wing-angle error, s (assumed, ~0.4 wingbeat).
TRACK_TAU_WING_S = 0.002
#: Share of each error's variance that is white frame-to-frame jitter (assumed).
TRACK_WHITE_FRACTION = 0.02


def correlated_error(
    rng: np.random.Generator,
    n: int,
    fs: float,
    rms: np.ndarray,
    tau: float,
    white_fraction: float,
) -> np.ndarray:
    """Tracking error: stationary AR(1) (first-order low-pass, time constant ``tau`` s) plus white.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the draws (a trial is reproducible from its seed).
    n : int
        Number of frames.
    fs : float
        Frame rate, Hz.
    rms : array_like, shape (k,)
        Total RMS per column (expected value; the realisation varies around it).
    tau : float
        Correlation time of the correlated part, s.
    white_fraction : float
        Share of the variance that is white (frame-to-frame jitter), in [0, 1].

    Returns
    -------
    ndarray, shape (n, k)
        The error per frame and column, in the units of ``rms`` (zero mean; the
        correlated part carries ``1 − white_fraction`` of the variance).
    """
    rms = np.atleast_1d(np.asarray(rms, float))
    k = rms.size
    a = np.exp(-1.0 / (tau * fs))
    e = rng.standard_normal((n, k))
    e[0] /= np.sqrt(1.0 - a * a)  # stationary start
    corr = signal.lfilter([1.0], [1.0, -a], e, axis=0) * np.sqrt(1.0 - a * a)
    white = rng.standard_normal((n, k))
    return rms * (np.sqrt(1.0 - white_fraction) * corr + np.sqrt(white_fraction) * white)
