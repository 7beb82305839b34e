"""Measurements and the batched restricted Kalman-filter likelihood (de Jong 1991)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from oidviz.ml_lqr.model import NZ


@dataclass(frozen=True)
class Measurements:
    """One segment's raw measurements for the structured estimator.

    Attributes
    ----------
    t : ndarray, shape (M,)
        Sample times from the segment start, s.
    y : ndarray, shape (M, 6)
        ``[s, h, θ, Φ, β_c, φ_off]``: arc length along the track (m), height (m, up), body
        pitch (rad), inputs (rad, Eq 26 sense); NaN where missing.
    dt : float
        Sample interval, s.
    source : dict
        How they were made (decimation, smoothing).
    """

    t: np.ndarray
    y: np.ndarray
    dt: float
    source: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        y = np.asarray(self.y, float)
        if y.ndim != 2 or y.shape[1] != 6:
            raise ValueError(f"y: expected shape (M, 6), got {y.shape}")
        if np.asarray(self.t).shape != (y.shape[0],):
            raise ValueError("t: expected one time per row of y")
        if y.shape[0] < 8:
            raise ValueError(f"y: {y.shape[0]} samples; at least 8 are needed")
        if not (self.dt > 0):
            raise ValueError(f"dt: must be > 0, got {self.dt!r}")

    @property
    def regressors(self) -> np.ndarray:
        """Offsets removed by the restricted likelihood, shape (M, 6, 8).

        Columns: arc length 1 and t, height 1 and t, pitch trim, three input trims.
        """
        M = self.t.size
        D = np.zeros((M, 6, 8))
        D[:, 0, 0] = 1.0
        D[:, 0, 1] = self.t
        D[:, 1, 2] = 1.0
        D[:, 1, 3] = self.t
        D[:, 2, 4] = 1.0
        for j in range(3):
            D[:, 3 + j, 5 + j] = 1.0
        return D

    @cached_property
    def centred(self) -> np.ndarray:
        """``y`` less its ordinary least-squares fit on :attr:`regressors`, shape (M, 6).

        The restricted likelihood does not change when ``y`` moves along the regressors
        (the offsets are profiled out exactly), but its quadratic form is a difference of
        two large terms when ``y`` carries a large trend (arc length grows by centimetres
        against a micrometre measurement noise): the difference then loses ~3e-4 units of
        log-likelihood to rounding, noise that stalls the scoring steps. Removing the trend
        first keeps both terms small. NaN rows stay NaN.
        """
        ok = np.all(np.isfinite(self.y), axis=1)
        D = self.regressors[ok].reshape(-1, 8)
        beta = np.linalg.lstsq(D, self.y[ok].reshape(-1), rcond=None)[0]
        return self.y - self.regressors @ beta


def loglik_batch(
    models: list[tuple], meas: Measurements, innovations: bool = False
) -> np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Restricted log-likelihood of ``meas`` under each model ``(F, Qd, H, Rm, P0)``.

    All models are filtered together (stacked arrays), so a finite-difference gradient costs
    about one filter pass, not one per parameter.

    Parameters
    ----------
    models : list of tuple
        ``(F, Qd, H, Rm, P0)`` each (:meth:`StructuredModel.discrete`).
    meas : Measurements
    innovations : bool
        Also return each model's innovations after removing the first model's GLS offsets,
        shape (nb, M, 6), and innovation covariances, shape (nb, M, 6, 6) (for Fisher
        scoring).

    Returns
    -------
    ndarray, shape (len(models),)
        ``−½ [Σ log|S_k| + e*ᵀ S⁻¹ e* + log|Σ E_kᵀ S_k⁻¹ E_k|] − ½ (m − r) log 2π``, with ``e*``
        the innovations after the offsets (:attr:`Measurements.regressors`) are removed by
        generalised least squares (de Jong 1991).
    """
    F = np.stack([m[0] for m in models])
    Qd = np.stack([m[1] for m in models])
    H = np.stack([m[2] for m in models])
    Rm = np.stack([m[3] for m in models])
    P = np.stack([m[4] for m in models])
    nb = F.shape[0]
    y = meas.centred
    D = meas.regressors
    Y = np.concatenate([y[:, :, None], D], axis=2)  # (M, p, 1 + nβ)
    c = Y.shape[2]
    M, p = y.shape
    Xh = np.zeros((nb, NZ, c))
    acc = np.zeros((nb, c, c))
    logdet = np.zeros(nb)
    Ht = np.swapaxes(H, 1, 2)
    Ft = np.swapaxes(F, 1, 2)
    ok = np.all(np.isfinite(y), axis=1)
    if innovations:
        E_all = np.zeros((nb, M, p, c))
        S_all = np.zeros((nb, M, p, p))
    for k in range(M):
        if ok[k]:
            PHt = P @ Ht
            S = H @ PHt + Rm
            L = np.linalg.cholesky(S)
            Li = np.linalg.inv(L)
            E = Y[k][None] - H @ Xh
            LiE = Li @ E
            acc += np.swapaxes(LiE, 1, 2) @ LiE
            logdet += 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
            Kt = PHt @ np.swapaxes(Li, 1, 2)  # P Hᵀ L⁻ᵀ
            Xh = F @ (Xh + Kt @ LiE)
            P = F @ (P - Kt @ np.swapaxes(Kt, 1, 2)) @ Ft + Qd
            P = 0.5 * (P + np.swapaxes(P, 1, 2))
            if innovations:
                E_all[:, k] = E
                S_all[:, k] = S
        else:
            Xh = F @ Xh
            P = F @ P @ Ft + Qd
    a_yy = acc[:, 0, 0]
    a_yd = acc[:, 0, 1:]
    A_dd = acc[:, 1:, 1:]
    Ld = np.linalg.cholesky(A_dd)
    z = np.linalg.solve(Ld, a_yd[:, :, None])[:, :, 0]
    quad = a_yy - np.sum(z * z, axis=1)
    logdet_d = 2.0 * np.sum(np.log(np.diagonal(Ld, axis1=1, axis2=2)), axis=1)
    r = D.shape[2]
    m_used = int(np.count_nonzero(ok)) * p
    ll = -0.5 * (logdet + quad + logdet_d + (m_used - r) * math.log(2 * math.pi))
    if not innovations:
        return ll
    beta0 = np.linalg.solve(A_dd[0], a_yd[0])
    e_star = E_all[..., 0] - E_all[..., 1:] @ beta0
    e_star[:, ~ok] = 0.0
    return ll, e_star, S_all, E_all[0, :, :, 1:]
