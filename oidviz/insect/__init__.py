"""Per-trial insect OID: raw kinematics → segment → filter → K̂ → Q̂/R̂ (Sect 4.2, 5.2.2–5.4.2).

:func:`prepare_trial` does the expensive, settings-independent work once per trial (body
and wing kinematics, model states and inputs, the wingbeat frequency); :func:`analyze`
does the rest for given :class:`AnalysisSettings` and never raises for a failed stage:
the :class:`TrialResult` carries a ``status`` and a ``reason``.

Three routes to K̂; the two free-gain routes are always computed and reported, with the
inverse-LQR SDP's verdict on their K̂:

``"ml_lqr"`` (default; structured OID, :mod:`oidviz.ml_lqr`)
    Estimate the LQR weights themselves: ``K = lqr(A, B, Q, R)`` with diagonal Q, R, by
    maximising the likelihood of the raw tracked pose (arc length, height, pitch) and the
    measured inputs under the closed loop with motor noise, gusts and tracking errors.
    Every estimate is a stabilising LQR gain with weights, with Cramér–Rao intervals.
``"direct"``
    The insect's inputs are measured, so regress the filtered inputs on the filtered
    states, ``u = −K x + c``, by least squares over the segment. Not in the paper; it is
    also a consistency check of the open-loop model (``K_distance``).
``"closed_loop"`` (the paper's route)
    Identify ``x' = A_cl x + c`` from the filtered states by equation error
    (Savitzky–Golay derivatives; θ' = q fixed), then Eq 7: ``K̂ = B†(A − A_cl)``.
    The regressors are noisy filtered states, so the estimate is biased (errors in
    variables, see :mod:`oidviz.identify`); output error does not apply because the loop
    is driven by unmeasured process noise. Measured on the synthetic set this route is
    far off (see the README); the result says which route gave ``K_hat``.

Sign of β_c: the model input β_c is the Eq 26 sense, positive when the stroke plane tilts
*forward* (Eq 26: X_β ≈ +g, M_β < 0), the opposite of the kinematic stroke-plane angle
(:data:`oidviz.conventions.BETA_C_SIGN`); :attr:`oidviz.kinematics.WingKinematics.inputs`
applies it, and :func:`model_inputs` returns those inputs.

States are de-meaned over the analysed segment (perturbations about the segment's mean
flight condition; an intercept in the direct regression). Inputs likewise.
"""

from oidviz.conventions import INPUT_NAMES, ROUTES, STATE_NAMES
from oidviz.extract import block_bootstrap, direct_gain
from oidviz.insect.budget import trial_noise_sd
from oidviz.insect.ml_stage import ML_WARM_MAXITER, ml_inputs
from oidviz.insect.prepare import PreparedTrial, model_inputs, prepare_trial
from oidviz.insect.result import TrialResult
from oidviz.insect.settings import METHODS, AnalysisSettings, resolve_plant
from oidviz.insect.stages import FastStages, analyze, analyze_trial, fast_stages
from oidviz.insect.stages import _rel_err as _rel_err
from oidviz.population import population_summary

__all__ = [
    "AnalysisSettings",
    "PreparedTrial",
    "TrialResult",
    "prepare_trial",
    "analyze",
    "fast_stages",
    "FastStages",
    "analyze_trial",
    "model_inputs",
    "resolve_plant",
    "trial_noise_sd",
    "ml_inputs",
    "ML_WARM_MAXITER",
    "METHODS",
    "population_summary",
    "ROUTES",
    "STATE_NAMES",
    "INPUT_NAMES",
]

# the direct route's helpers, under the names the benchmarks use
_direct_gain = direct_gain
_bootstrap_direct = block_bootstrap
