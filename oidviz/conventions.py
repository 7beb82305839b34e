"""The project's conventions, each declared once: names, units, signs, routes, filters, defaults.

Every module that names the insect model's states or inputs, checks a route or a filter kind,
maps a measured stroke-plane angle to the model input, or needs the paper's straight-flight
thresholds reads them from here (this module imports nothing from :mod:`oidviz`). Frames and
wing-angle orders are owned by :mod:`oidviz.kinematics.conventions`; the tracking-noise model
by :mod:`oidviz.noise_model`.

States and inputs (Faruque et al. 2018, Biol Cybern 112:165, Sect 5.1.2 and Eq 26)
    ``x = [u, w, q, θ]``: forward and downward speed perturbations in the stability axes
    (Fig 4; m/s, w positive down), pitch rate (rad/s, nose-up positive) and pitch angle (rad,
    nose-up positive: Eq 26's ``A[0, 3] = -g``). ``u = [Φ, β_c, φ_off]``: collective stroke
    amplitude, stroke-plane angle and stroke offset (rad), perturbations from the trial's
    means (Sect 4.2). Arrays are ordered so; SI units inside, degrees only at the edges
    (CLI, GUI, plots).

Sign of β_c (:data:`BETA_C_SIGN`)
    Eq 26's β_c is positive when the stroke plane, and with it the wingbeat-mean aerodynamic
    force (≈ the weight, along the stroke-plane normal), tilts *forward*: its column is
    ``X_β = +10.01`` m/s² per rad ≈ +g (a forward tilt of the weight-supporting force by dβ
    gives ``g dβ`` of forward acceleration) and ``M_β = -14399`` (that forward force acts at
    the wing hinges, above the centre of mass: nose-down). :mod:`oidviz.kinematics` measures
    the stroke-plane angle ``beta`` like body pitch, positive when the plane's forward axis is
    raised (the plane tilted *back*; its normal is ``(-sin β, 0, cos β)`` in the body frame).
    So ``β_c (Eq 26) = BETA_C_SIGN * (beta - mean beta)`` with ``BETA_C_SIGN = -1``.
    :attr:`oidviz.kinematics.WingKinematics.inputs` applies it to measured wings; the
    synthetic generator and the quasi-steady model use it to go from a model input back to a
    stroke-plane angle.

Straight-flight criteria (Sect 4.2)
    A segment is accepted when its pitch deviates by less than 12° from the mean pitch and its
    forward speed by no more than 10 % from the mean ``u0``; the trial ends at the first yaw
    rate above 650°/s. The paper gives no minimum length; 20 wingbeats is this project's
    default (see :class:`oidviz.segments.SegmentCriteria`). :class:`~oidviz.segments.
    SegmentCriteria` takes its defaults from these constants.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "STATE_NAMES",
    "STATE_LABELS",
    "STATE_UNITS",
    "INPUT_NAMES",
    "INPUT_LABELS",
    "INPUT_UNITS",
    "BETA_C_SIGN",
    "beta_c_from_stroke_plane",
    "ROUTES",
    "FILTER_KINDS",
    "PITCH_TOL_DEG",
    "SPEED_TOL_FRAC",
    "YAW_RATE_MAX_DEG_S",
    "MIN_WINGBEATS",
]

#: Insect model states, Eq 26 order: identifiers, plot labels and SI units.
STATE_NAMES = ("u", "w", "q", "theta")
STATE_LABELS = ("u", "w", "q", "θ")
STATE_UNITS = ("m/s", "m/s", "rad/s", "rad")

#: Insect model inputs, Eq 26 column order: identifiers, plot labels and SI units.
INPUT_NAMES = ("Phi", "beta_c", "phi_off")
INPUT_LABELS = ("Φ", "β_c", "φ_off")
INPUT_UNITS = ("rad", "rad", "rad")

#: Eq 26's β_c per unit of the kinematic stroke-plane angle (module docstring).
BETA_C_SIGN = -1.0


def beta_c_from_stroke_plane(dbeta: float | np.ndarray) -> float | np.ndarray:
    """Eq 26's β_c from a kinematic stroke-plane angle perturbation (and back: the map is its
    own inverse), rad. ``dbeta`` is nose-up positive (:mod:`oidviz.kinematics`).

    Parameters
    ----------
    dbeta : float or ndarray
        Stroke-plane angle perturbation from the kinematics, rad, nose-up positive; any
        shape.

    Returns
    -------
    float or ndarray
        ``BETA_C_SIGN * dbeta``: the Eq 26 input β_c, rad, same shape.
    """
    return BETA_C_SIGN * dbeta


#: Routes to K̂ (:mod:`oidviz.insect`); the first is the default.
ROUTES = ("ml_lqr", "direct", "closed_loop")

#: Filter kinds of :class:`oidviz.filters.FilterSpec`; the first is the default (the matched
#: wingbeat moving average of Sect 5.2.2).
FILTER_KINDS = ("matched", "butterworth", "none")

#: Sect 4.2 acceptance thresholds (degrees and fractions, as the paper states them).
PITCH_TOL_DEG = 12.0
SPEED_TOL_FRAC = 0.10
YAW_RATE_MAX_DEG_S = 650.0
#: Shortest accepted segment in wingbeats: this project's choice, not the paper's.
MIN_WINGBEATS = 20.0
