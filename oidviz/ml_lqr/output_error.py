"""Structured OID for a tracking loop measured with white noise: LQR weights by output error.

For a loop ``x' = (A − B K) x + E r`` with a known reference ``r`` and states measured with
independent white Gaussian noise (no process noise), the Kalman filter of the structured
model predicts the simulated trajectory, so its exact likelihood is the output-error
likelihood. Restricting ``K`` to the LQR family,

    K(θ) = lqr(A, B, diag(e^{θ_1..n}), R),   R = diag(e^{θ_{n+1..}}) with Σ log R = 0,

the weights are estimated by maximising the likelihood of the measured states over θ, the
initial state and the per-state noise variances (concentrated out: each variance is the mean
squared residual of its state; Ljung 1999, Sect 7.4). This is the micro-quadrotor's version
of :func:`oidviz.ml_lqr.fit_ml_lqr` (the insect's segments need the full Kalman filter for
their process noise). The paper's route (identify ``A_cl``, extract ``K̂`` by Eq 7, invert by
the SDP of Eq 9–12) estimates a free gain first; here every estimate is an LQR gain.

References
----------
Faruque I. A. et al. (2018), Biol. Cybern. 112:165–179 (Eq 14 plant, Eq 16 E, Eq 19–21).
Ljung L. (1999), *System Identification: Theory for the User*, 2nd ed., Prentice Hall.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize

from oidviz.control import LQRError, simulate
from oidviz.ml_lqr.model import lqr_gain

__all__ = ["OutputErrorLQRResult", "fit_lqr_output_error"]

_Z90 = 1.6448536269514722  # two-sided 90 % normal quantile


@dataclass(frozen=True, kw_only=True)
class OutputErrorLQRResult:
    """Weights of an LQR tracking loop estimated by output error over the LQR family.

    Attributes
    ----------
    status : {"ok", "failed"}
    reason : str
    K : ndarray, shape (p, n)
        The LQR gain of the estimated weights.
    Q, R : ndarray, shapes (n, n) and (p, p)
        Diagonal weights, scaled so that ``prod(diag R) = 1`` (for one input, R = 1).
    QR_rel : ndarray, shape (n,)
        ``diag(Q) / R`` for one input (else ``diag(Q)`` with the scale above).
    QR_lo, QR_hi : ndarray, shape (n,)
        90 % Wald intervals of ``QR_rel`` (log scale, Gauss–Newton covariance).
    noise_sd : ndarray, shape (n,)
        Estimated measurement-noise SD per state (the residual RMS), state units.
    x0 : ndarray, shape (n,)
        Estimated initial state.
    theta, theta_cov : ndarray
        Log-weights and their covariance (Gauss–Newton, whitened residuals).
    fit_pct : ndarray, shape (n,)
        ``100 (1 − ‖x − x̂‖ / ‖x − mean x‖)`` per state.
    n_sim : int
        Simulations run (residual evaluations, finite-difference Jacobians included).
    timings : dict
    """

    status: str
    reason: str
    K: np.ndarray | None = None
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    QR_rel: np.ndarray | None = None
    QR_lo: np.ndarray | None = None
    QR_hi: np.ndarray | None = None
    noise_sd: np.ndarray | None = None
    x0: np.ndarray | None = None
    theta: np.ndarray | None = None
    theta_cov: np.ndarray | None = None
    fit_pct: np.ndarray | None = None
    n_sim: int = 0
    timings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready summary of the fit.

        Returns
        -------
        dict
            Status, reason, K̂, Q̂, R̂ and their intervals as nested lists, the initial
            state, the per-state noise SDs, the residual RMS and timings.
        """

        def lst(a):
            return None if a is None else np.asarray(a).tolist()

        return {
            "status": self.status,
            "reason": self.reason,
            "K_hat": lst(None if self.K is None else self.K[0] if self.K.shape[0] == 1 else self.K),
            "QR_hat": lst(self.QR_rel),
            "QR_lo": lst(self.QR_lo),
            "QR_hi": lst(self.QR_hi),
            "interval": "90 % Wald (Gauss–Newton covariance, log scale)",
            "noise_sd": lst(self.noise_sd),
            "fit_pct": lst(self.fit_pct),
            "n_sim": self.n_sim,
            "timings": dict(self.timings),
        }


def _weights(theta, n: int, p: int):
    a = np.asarray(theta[:n], float)
    b = np.zeros(p)
    if p > 1:
        b[:-1] = theta[n : n + p - 1]
        b[-1] = -b[:-1].sum()
    return np.diag(np.exp(a)), np.diag(np.exp(b))


def fit_lqr_output_error(
    A: ArrayLike,
    B: ArrayLike,
    E: ArrayLike,
    t: ArrayLike,
    x: ArrayLike,
    r: ArrayLike,
    *,
    starts: list[np.ndarray] | None = None,
    max_nfev: int = 200,
    outer: int = 2,
) -> OutputErrorLQRResult:
    """Maximum-likelihood LQR weights of a tracking loop from its measured states.

    Parameters
    ----------
    A, B : array_like, shapes (n, n), (n, p)
        Open-loop plant.
    E : array_like, shape (n, m)
        How the reference enters the loop, ``x' = (A − BK) x + E r`` (Eq 15).
    t : array_like, shape (N,)
        Uniform sample times, s.
    x : array_like, shape (N, n)
        Measured states (white measurement noise).
    r : array_like, shape (N,) or (N, m)
        The known reference, held between samples.
    starts : list of ndarray, optional
        Starting log-weights (n + p − 1 each). Default: identity weights and Bryson's rule
        from the measured state variances.
    max_nfev : int
        Residual evaluations per least-squares run.
    outer : int
        Alternations between the weighted fit and the noise variances it implies.

    Returns
    -------
    OutputErrorLQRResult
        ``status`` "failed" with the reason when no start gives a stabilising fit.
    """
    tic = time.perf_counter()
    A, B, E = (np.asarray(M, float) for M in (A, B, E))
    x = np.asarray(x, float)
    t = np.asarray(t, float)
    n, p = B.shape
    if x.ndim != 2 or x.shape[1] != n:
        raise ValueError(f"x: expected shape (N, {n}), got {x.shape}")
    if t.shape != (x.shape[0],):
        raise ValueError(f"t: expected shape ({x.shape[0]},), got {t.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("x: contains NaN or Inf")
    E = E.reshape(n, -1)
    r = np.asarray(r, float).reshape(t.size, -1)
    nt = n + p - 1
    sd_x = x.std(0)
    if np.any(sd_x <= 0):
        raise ValueError("x: a state is constant; its weight cannot be estimated")
    if starts is None:
        bryson = -np.log(sd_x**2)
        starts = [np.zeros(nt), np.concatenate([bryson - np.median(bryson), np.zeros(p - 1)])]
    n_sim = 0

    def simulate_theta(v):
        Q, R = _weights(v[:nt], n, p)
        K = lqr_gain(A, B, Q, R)
        return simulate(A - B @ K, E, t, r, v[nt:]).x, K

    def residuals(v, w):
        nonlocal n_sim
        n_sim += 1
        try:
            with np.errstate(all="ignore"):
                xs, _ = simulate_theta(v)
        except (LQRError, np.linalg.LinAlgError, ValueError):
            return np.full(x.size, 1e3)
        e = ((x - xs) * w).ravel()
        return e if np.all(np.isfinite(e)) else np.full(x.size, 1e3)

    # Each start with the measured state SDs as weights; then, from the best, alternate the
    # fit with the noise variances its residuals imply.
    w = 1.0 / sd_x
    best = None
    for s in starts:
        v0 = np.concatenate([np.asarray(s, float).reshape(nt), x[0]])
        sol = optimize.least_squares(
            residuals, v0, args=(w,), method="trf", x_scale="jac", max_nfev=max_nfev
        )
        if np.all(np.isfinite(sol.fun)) and (best is None or sol.cost < best.cost):
            best = sol
    if best is None or best.cost >= 0.5 * x.size * 1e6 - 1:
        return OutputErrorLQRResult(
            status="failed", reason="no start gave a stabilising LQR fit", n_sim=n_sim
        )
    sol, v = best, best.x
    for _ in range(outer - 1):
        try:
            res = x - simulate_theta(v)[0]
        except (LQRError, np.linalg.LinAlgError, ValueError):
            break
        w = 1.0 / np.maximum(np.sqrt(np.mean(res**2, axis=0)), 1e-12 * sd_x)
        sol = optimize.least_squares(
            residuals, v, args=(w,), method="trf", x_scale="jac", max_nfev=max_nfev
        )
        v = sol.x
    best = (None, v, w, sol)
    _, v, w, sol = best
    xs, K = simulate_theta(v)
    Q, R = _weights(v[:nt], n, p)
    res = x - xs
    J = sol.jac  # whitened residuals: Gauss–Newton information JᵀJ (σ at their estimates)
    cov = np.linalg.pinv(J.T @ J)
    sd = np.sqrt(np.maximum(np.diag(cov)[:n], 0.0))
    qr = np.diag(Q) / (R[0, 0] if p == 1 else 1.0)
    fit = 100 * (1 - np.linalg.norm(res, axis=0) / np.linalg.norm(x - x.mean(0), axis=0))
    return OutputErrorLQRResult(
        status="ok",
        reason=f"maximum-likelihood LQR weights (output error over the LQR family, {len(starts)} "
        f"starts; {sol.message})",
        K=K,
        Q=Q,
        R=R,
        QR_rel=qr,
        QR_lo=qr * np.exp(-_Z90 * sd),
        QR_hi=qr * np.exp(_Z90 * sd),
        noise_sd=1.0 / w,
        x0=v[nt:],
        theta=v[:nt],
        theta_cov=cov[:nt, :nt],
        fit_pct=fit,
        n_sim=n_sim,
        timings={"fit_s": time.perf_counter() - tic},
    )
