"""Structured OID: maximum likelihood over the LQR weights themselves.

The paper's route (identify ``A_cl``, Eq 7, then the inverse-LQR SDP of Eq 9–12) and the
direct regression ``u = −K x`` both estimate a free gain from noisy states first and ask
afterwards whether it is optimal. When the states are mostly tracking noise (a fly's 0.3 s
of straight flight), that free gain is attenuated (errors in variables) and usually not even
stabilising, so no weights exist for it. Here the gain is restricted to the LQR family,

    K(θ) = lqr(A, B, Q(θ), R(θ)),   Q = diag(e^{a}),  R = diag(e^{b}),  Σ b = 0,

and θ is estimated, together with the noise levels, by maximising the exact Gaussian
likelihood of the *raw* measurements (Kalman-filter prediction-error decomposition,
Schweppe 1965; Åström 1980) under the closed loop

    x' = (A − B K(θ)) x + B n + g,    measured inputs  u_m = −K(θ) x + n + e_u,

with ``n`` band-limited motor noise (2nd-order low-pass + 1st-order high-pass), ``g`` gusts
on u', w', q' (2nd-order low-pass), and tracking errors on the measured pose (first-order
Gauss–Markov, correlation time ``tau_track_s``). Every estimate is a stabilising LQR gain
with weights, so "infeasible" cannot occur; a solution that the data do not support (a
high-gain optimum, a weight at its bound) is flagged instead.

Measurements (:class:`Measurements`) are arc length along the track, height, body pitch
and the three inputs, point samples once a wingbeat (at nearly the same wingbeat phase;
averaging the pose channels over a wingbeat first is an option, off by default:
:func:`segment_measurements`). Unknown offsets (initial arc length and height and their
trends, pitch and input trims) are removed exactly by a restricted (REML) likelihood over
the Kalman innovations of the regressors (de Jong 1991, "The diffuse Kalman filter",
Ann. Stat. 19:1073).

The gradient of ``K(θ)`` is exact: differentiating the Riccati equation gives one Lyapunov
equation per parameter (:func:`lqr_gain_gradient`; Kleinman 1968). The likelihood gradient
is the chain rule through it with directional differences, all evaluated as one batch of
Kalman filters (:func:`loglik_batch`; several segments in one pass: :func:`loglik_segments`).

References
----------
Faruque I. A., Muijres F. T., Macfarlane K. M., Kehlenbeck A., Humbert J. S. (2018),
"Identification of optimal feedback control rules from micro-quadrotor and insect flight
trajectories", Biol. Cybern. 112:165–179 (Eq 26 plant, Sect 3.5 LQR).
Van Loan C. F. (1978), "Computing integrals involving the matrix exponential", IEEE TAC 23.
"""

from oidviz.ml_lqr.fit import MLLQRResult, default_noise_theta, fit_ml_lqr
from oidviz.ml_lqr.likelihood import Measurements, loglik_batch, loglik_segments
from oidviz.ml_lqr.measure import segment_measurements
from oidviz.ml_lqr.model import (
    N_WEIGHTS,
    NOISE_NAMES,
    NZ,
    NoiseShape,
    StructuredModel,
    lqr_gain_gradient,
    nearest_lqr_theta,
    weights_from_theta,
)
from oidviz.ml_lqr.pooled import fit_pooled, population_spread, shrink_to_population

__all__ = [
    "NoiseShape",
    "Measurements",
    "MLLQRResult",
    "lqr_gain_gradient",
    "weights_from_theta",
    "StructuredModel",
    "loglik_batch",
    "loglik_segments",
    "fit_ml_lqr",
    "fit_pooled",
    "shrink_to_population",
    "population_spread",
    "nearest_lqr_theta",
    "default_noise_theta",
    "segment_measurements",
    "NOISE_NAMES",
    "N_WEIGHTS",
    "NZ",
]
