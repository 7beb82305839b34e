"""Pooled and hierarchical ML-LQR fits: one controller over many segments.

Two estimators on top of :func:`oidviz.ml_lqr.fit_ml_lqr`:

* :func:`fit_pooled` — one set of LQR weights (and motor-noise/gust spectral corners) shared
  by all segments, while every segment keeps its own noise levels (motor noise, gusts,
  tracking and input errors: different flies, cameras and lighting) and its own initial
  state and offsets (each segment is filtered on its own; restricted likelihood). Fitted by
  block-coordinate sweeps: the segments' noise levels one segment at a time with the weights
  fixed, then the shared parameters with the noise levels fixed, until the summed
  log-likelihood stops rising. The Cramér–Rao covariance of the shared parameters is the
  Schur complement of the block-arrow Fisher information (each segment's noise block
  eliminated), so the intervals account for the noise levels being estimated.
* :func:`shrink_to_population` — the hierarchical (empirical Bayes) mode: each fly's
  log-weights are drawn from ``N(θ_pop, τ² I)`` around the pooled estimate; ``τ`` is the
  method-of-moments estimate from the individual estimates and their Cramér–Rao variances
  (DerSimonian & Laird 1986, "Meta-analysis in clinical trials", Control. Clin. Trials
  7:177), and each fly is refitted with that prior (its posterior mode and posterior
  intervals). Flies whose own data determine their controller keep it; poorly determined
  ones borrow strength from the population.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from oidviz.blas import one_blas_thread
from oidviz.control import LQRError
from oidviz.ml_lqr.fit import (
    MLLQRResult,
    _bounds,
    _inverse_information,
    _Objective,
    _scoring,
    _Stopped,
    _uncertainty_from_cov,
    fit_ml_lqr,
)
from oidviz.ml_lqr.likelihood import Measurements
from oidviz.ml_lqr.model import (
    CORNER_NAMES,
    N_NOISE,
    N_WEIGHTS,
    NOISE_NAMES,
    NoiseShape,
    StructuredModel,
    lqr_gain_gradient,
    weights_from_theta,
)

__all__ = ["fit_pooled", "shrink_to_population", "population_spread"]

_NN = slice(N_WEIGHTS, N_WEIGHTS + N_NOISE)


def fit_pooled(
    A: np.ndarray,
    B: np.ndarray,
    meas_list: list[Measurements],
    *,
    warm: np.ndarray,
    shape: NoiseShape | None = None,
    prior_mean: np.ndarray | None = None,
    prior_sd: float | None = 3.0,
    sweeps: int = 6,
    noise_iter: int = 3,
    shared_iter: int = 6,
    tol: float = 0.1,
    sd_flag: float = 0.5,
    should_stop: Callable[[], bool] | None = None,
) -> MLLQRResult:
    """One LQR controller for all segments, each segment with its own noise levels.

    Parameters
    ----------
    A, B : ndarray, shapes (4, 4) and (4, 3)
        Open-loop plant (Eq 26 layout: states u, w, q, θ; inputs Φ, β_c, φ_off), SI units.
    meas_list : list of Measurements
        The segments (:func:`oidviz.ml_lqr.segment_measurements`), all with one sample
        interval.
    warm : ndarray, shape (17,) or (20,)
        Start: log-weights (6), log noise SDs (11, the start of every segment's levels)
        and, with 20 entries, the log spectral corners (3, Hz), which are then fitted too.
    shape : NoiseShape, optional
        Spectral shapes and tracking-error correlation time (default :class:`NoiseShape`).
    prior_mean : ndarray, shape (6,), optional
        Centre of the weak Gaussian prior on the log-weights (e.g. the segments' mean
        Bryson-rule weights); None for pure maximum likelihood.
    prior_sd : float or None
        SD of that prior, natural-log units.
    sweeps : int
        Maximum number of block-coordinate sweeps (noise levels, then shared parameters).
    noise_iter, shared_iter : int
        Fisher-scoring iterations per sweep for each segment's noise levels and for the
        shared parameters.
    tol : float
        Stop when a sweep raises the summed log-likelihood by less than this.
    sd_flag : float
        Flag the estimate when the Cramér–Rao relative SD of K exceeds this.
    should_stop : callable, optional
        Polled before every likelihood evaluation; True abandons the fit (status
        ``"cancelled"``).

    Returns
    -------
    MLLQRResult
        ``theta`` holds the shared log-weights, the segments' median log noise SDs and the
        corners; ``segment_noise_sd`` each segment's fitted noise SDs by name; intervals
        are 90 % Wald intervals from the Schur-complement covariance.

    Raises
    ------
    ValueError
        No segment, segments with different sample intervals, or ``warm`` of the wrong
        length.
    """
    with one_blas_thread():
        try:
            return _fit_pooled(
                A, B, meas_list, warm, shape, prior_mean, prior_sd, sweeps, noise_iter,
                shared_iter, tol, sd_flag, should_stop,
            )  # fmt: skip
        except _Stopped:
            return MLLQRResult(
                status="cancelled", reason="stopped by should_stop() before the fit ended"
            )


def _fit_pooled(
    A, B, meas_list, warm, shape, prior_mean, prior_sd, sweeps, noise_iter, shared_iter, tol,
    sd_flag, should_stop,
) -> MLLQRResult:  # fmt: skip
    tic = time.perf_counter()
    meas_list = list(meas_list)
    if not meas_list:
        raise ValueError("meas_list: no segment to fit")
    dts = {round(m.dt, 12) for m in meas_list}
    if len(dts) != 1:
        raise ValueError(f"meas_list: all segments need one sample interval, got {sorted(dts)}")
    warm = np.asarray(warm, float)
    if warm.shape not in ((N_WEIGHTS + N_NOISE,), (N_WEIGHTS + N_NOISE + len(CORNER_NAMES),)):
        raise ValueError(f"warm: expected 17 or 20 entries, got shape {warm.shape}")
    fit_spectrum = warm.size > N_WEIGHTS + N_NOISE
    model = StructuredModel(A, B, meas_list[0].dt, shape)
    prior = None
    if prior_mean is not None and prior_sd is not None:
        prior = (np.asarray(prior_mean, float).reshape(N_WEIGHTS), float(prior_sd))
    lo, hi = _bounds(meas_list, fit_spectrum)
    seg_bounds = [_bounds([m], fit_spectrum) for m in meas_list]
    th = np.clip(warm, lo + 1e-6, hi - 1e-6)
    noise = [np.clip(th[_NN], b[0][_NN] + 1e-6, b[1][_NN] - 1e-6) for b in seg_bounds]
    singles = [_Objective(model, [m], should_stop=should_stop) for m in meas_list]
    is_noise = (np.arange(th.size) >= N_WEIGHTS) & (np.arange(th.size) < N_WEIGHTS + N_NOISE)
    f_prev, f, n_sweeps, message = np.inf, np.inf, 0, "maximum sweeps"
    for n_sweeps in range(1, sweeps + 1):  # noqa: B007 - reported below
        for j, obj_j in enumerate(singles):
            th_j = _segment_theta(th, noise[j])
            lo_j, hi_j = seg_bounds[j]
            th_j = _scoring(obj_j, th_j, lo_j, hi_j, noise_iter, tol=tol, free=is_noise)[0]
            noise[j] = th_j[_NN]
        shared = _Objective(
            model, meas_list, prior=prior, should_stop=should_stop,
            segment_sd=[np.exp(n) for n in noise],
        )  # fmt: skip
        th, f = _scoring(shared, th, lo, hi, shared_iter, tol=tol, free=~is_noise)[:2]
        if f_prev - f < tol:
            message = "converged"
            break
        f_prev = f
    try:
        K, _ = lqr_gain_gradient(model.A, model.B, th[:N_WEIGHTS])
    except (LQRError, np.linalg.LinAlgError, ValueError) as exc:
        return MLLQRResult(status="failed", reason=f"no stabilising LQR gain at the optimum: {exc}")
    cov = _shared_covariance(singles, th, noise, prior)
    cov_full = np.zeros((th.size, th.size))
    sh = np.flatnonzero(~is_noise)
    cov_full[np.ix_(sh, sh)] = cov
    cov_full, K_sd, K_rel, intervals = _uncertainty_from_cov(cov_full, model, th, K)
    intervals = {
        **intervals,
        "method": intervals["method"] + "; shared weights, each segment's noise levels "
        "estimated (Schur complement of the block-arrow information)",
    }
    Q, R = weights_from_theta(th[:N_WEIGHTS])
    scale = 3.0 / np.trace(R)
    flags = []
    if np.isfinite(K_rel) and K_rel > sd_flag:
        flags.append(
            f"the segments do not determine K (Cramér–Rao relative SD {K_rel:.2f} > {sd_flag:g})"
        )
    what = "posterior-mode" if prior is not None else "maximum-likelihood"
    reason = "; ".join(
        [f"pooled {what} LQR weights over {len(meas_list)} segments, each with its own noise "
         f"levels ({n_sweeps} block sweeps, {message})"] + flags
    )  # fmt: skip
    th_out = th.copy()
    th_out[_NN] = np.median(np.stack(noise), axis=0)
    return MLLQRResult(
        status="flagged" if flags else "ok",
        reason=reason,
        K=K,
        Q=Q * scale,
        R=R * scale,
        theta=th_out,
        noise_sd=dict(zip(NOISE_NAMES, np.exp(th_out[_NN]).tolist(), strict=True)),
        segment_noise_sd=[dict(zip(NOISE_NAMES, np.exp(n).tolist(), strict=True)) for n in noise],
        spectrum_hz=dict(zip(CORNER_NAMES, np.exp(th[N_WEIGHTS + N_NOISE :]).tolist(), strict=True))
        if fit_spectrum
        else dict(zip(CORNER_NAMES, model.corners_hz.tolist(), strict=True)),
        loglik=-float(f) + shared._penalty(th),
        theta_cov=cov_full,
        K_sd=K_sd,
        K_rel_sd=K_rel,
        intervals=intervals,
        n_starts=1,
        warm_started=True,
        n_evals=shared.n_evals + sum(o.n_evals for o in singles),
        starts=[{"start": 0, "loglik": -float(f), "nit": n_sweeps, "message": message}],
        timings={"fit_s": time.perf_counter() - tic},
    )


def _segment_theta(th: np.ndarray, noise: np.ndarray) -> np.ndarray:
    out = th.copy()
    out[_NN] = noise
    return out


def _shared_covariance(singles, th, noise, prior) -> np.ndarray:
    """Covariance of the shared parameters (weights, corners) with every segment's noise
    levels eliminated: ``(Σ_j I_ss^j − I_sn^j (I_nn^j)⁻¹ I_ns^j + prior)⁻¹``."""
    idx = np.arange(th.size)
    sh = np.flatnonzero((idx < N_WEIGHTS) | (idx >= N_WEIGHTS + N_NOISE))
    nz = np.flatnonzero((idx >= N_WEIGHTS) & (idx < N_WEIGHTS + N_NOISE))
    eff = np.zeros((sh.size, sh.size))
    for obj_j, n_j in zip(singles, noise, strict=True):
        info = obj_j.score(_segment_theta(th, n_j))[2]
        I_ss, I_sn, I_nn = info[np.ix_(sh, sh)], info[np.ix_(sh, nz)], info[np.ix_(nz, nz)]
        eff += I_ss - I_sn @ _inverse_information(I_nn) @ I_sn.T
    if prior is not None:
        eff[np.arange(N_WEIGHTS), np.arange(N_WEIGHTS)] += 1.0 / prior[1] ** 2
    return _inverse_information(eff)


def population_spread(
    theta_pop: np.ndarray, individual: list[MLLQRResult], floor: float = 0.05
) -> float:
    """Between-fly SD ``τ`` of the log-weights around the population (method of moments).

    Parameters
    ----------
    theta_pop : ndarray, shape (6,) or longer
        The pooled log-weights (only the first 6 entries are used).
    individual : list of MLLQRResult
        Per-fly fits; those without ``theta`` and ``theta_cov`` are skipped.
    floor : float
        Smallest ``τ`` returned (natural-log units): the prior is never a point mass.

    Returns
    -------
    float
        ``sqrt(max(floor², mean_ij[(θ_ij − θ_pop,i)² − var_ij]))`` over the flies ``j`` and
        the six log-weights ``i``, ``var_ij`` the fly's Cramér–Rao variance (DerSimonian &
        Laird 1986). ``nan`` when no fly has an estimate with a covariance.
    """
    pop = np.asarray(theta_pop, float)[:N_WEIGHTS]
    d2, v = [], []
    for r in individual:
        if r.theta is None or r.theta_cov is None:
            continue
        d2.append((np.asarray(r.theta)[:N_WEIGHTS] - pop) ** 2)
        v.append(np.diag(r.theta_cov)[:N_WEIGHTS])
    if not d2:
        return float("nan")
    excess = float(np.mean(np.stack(d2) - np.stack(v)))
    return float(np.sqrt(max(floor**2, excess)))


def shrink_to_population(
    A: np.ndarray,
    B: np.ndarray,
    meas_list: list[Measurements],
    pooled: MLLQRResult,
    individual: list[MLLQRResult],
    *,
    shape: NoiseShape | None = None,
    tau: float | None = None,
    maxiter: int = 20,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[list[MLLQRResult], float]:
    """Per-fly weights shrunk toward the population (hierarchical, empirical Bayes).

    Parameters
    ----------
    A, B : ndarray, shapes (4, 4) and (4, 3)
        Open-loop plant, SI units.
    meas_list : list of Measurements
        One entry per fly (or segment), in the order of ``individual``.
    pooled : MLLQRResult
        The population fit (:func:`fit_pooled`); its log-weights centre the prior.
    individual : list of MLLQRResult
        Each fly's own fit (:func:`oidviz.ml_lqr.fit_ml_lqr`); its ``theta`` is the start of
        the refit (a fly without one starts from the population).
    shape : NoiseShape, optional
        As for the individual fits.
    tau : float, optional
        Between-fly SD of the log-weights; default :func:`population_spread`.
    maxiter : int
        Fisher-scoring iterations of each refit.
    should_stop : callable, optional
        Polled before every likelihood evaluation.

    Returns
    -------
    list of MLLQRResult, float
        Each fly's posterior-mode fit under the prior ``N(θ_pop, τ² I)`` on its
        log-weights (intervals are posterior intervals), and the ``τ`` used.

    Raises
    ------
    ValueError
        ``meas_list`` and ``individual`` of different lengths, or a pooled fit without an
        estimate.
    """
    if len(meas_list) != len(individual):
        raise ValueError(
            f"individual: one fit per segment, got {len(individual)} for {len(meas_list)}"
        )
    if pooled.theta is None:
        raise ValueError(f"pooled: no estimate to shrink toward ({pooled.status})")
    if tau is None:
        tau = population_spread(pooled.theta, individual)
    if not np.isfinite(tau) or tau <= 0:
        raise ValueError(f"tau: needs a positive between-fly SD, got {tau!r}")
    out = []
    for meas, ind in zip(meas_list, individual, strict=True):
        start = pooled.theta if ind.theta is None else ind.theta
        res = fit_ml_lqr(
            A, B, meas, warm=start, shape=shape, prior_mean=pooled.theta[:N_WEIGHTS],
            prior_sd=tau, maxiter=maxiter, fit_spectrum=start.size > N_WEIGHTS + N_NOISE,
            should_stop=should_stop,
        )  # fmt: skip
        out.append(res)
    return out, float(tau)
