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
    return loglik_segments(models, [meas], innovations=innovations)[0]


def loglik_segments(
    models: list[tuple] | list[list[tuple]],
    meas_list: list[Measurements],
    innovations: bool = False,
) -> list:
    """:func:`loglik_batch` for several segments in one pass of the filters.

    Parameters
    ----------
    models : list of tuple, or list of lists of tuple
        One list of models ``(F, Qd, H, Rm, P0)`` for every segment, or one list per segment
        (all of one length; e.g. each segment with its own noise levels).
    meas_list : list of Measurements
    innovations : bool
        As for :func:`loglik_batch`.

    Returns
    -------
    list
        Per segment, what :func:`loglik_batch` returns for it.

    Notes
    -----
    The covariance recursion of a Kalman filter does not depend on the data. With one model
    list for all segments, the segments without missing samples share it (their data
    columns are filtered side by side, each accumulated up to its own length); the others,
    and every segment with models of its own, are filtered as separate members of one
    batch, a missing sample being a prediction without update for that member.
    """
    nseg = len(meas_list)
    shared = bool(models) and isinstance(models[0], tuple)
    out: list = [None] * nseg
    if shared:
        full = [j for j, m in enumerate(meas_list) if np.all(np.isfinite(m.y))]
        if len(full) > 1:
            for j, res in zip(
                full,
                _shared_riccati(models, [meas_list[j] for j in full], innovations),
                strict=True,
            ):
                out[j] = res
        rest = [j for j in range(nseg) if out[j] is None]
        per_seg = [models] * len(rest)
    else:
        if len(models) != nseg:
            raise ValueError(f"models: one list per segment, got {len(models)} for {nseg}")
        rest = list(range(nseg))
        per_seg = list(models)
    if rest:
        res = _own_riccati(per_seg, [meas_list[j] for j in rest], innovations)
        for j, r in zip(rest, res, strict=True):
            out[j] = r
    return out


def _stack(models: list[tuple]) -> list[np.ndarray]:
    return [np.stack([m[i] for m in models]) for i in range(5)]


def _data(meas: Measurements) -> np.ndarray:
    """``[y, regressors]`` of one segment, shape (M, p, 1 + nβ)."""
    return np.concatenate([meas.centred[:, :, None], meas.regressors], axis=2)


def _restricted(acc, logdet, m_used, r: int) -> np.ndarray:
    """The restricted log-likelihood from the accumulated ``Σ E_kᵀ S_k⁻¹ E_k`` (…, c, c)."""
    a_yy = acc[..., 0, 0]
    a_yd = acc[..., 0, 1:]
    A_dd = acc[..., 1:, 1:]
    Ld = np.linalg.cholesky(A_dd)
    z = np.linalg.solve(Ld, a_yd[..., None])[..., 0]
    quad = a_yy - np.sum(z * z, axis=-1)
    logdet_d = 2.0 * np.sum(np.log(np.diagonal(Ld, axis1=-2, axis2=-1)), axis=-1)
    return -0.5 * (logdet + quad + logdet_d + (m_used - r) * math.log(2 * math.pi))


def _with_innovations(ll, acc0, E, S, ok):
    """``(ll, e*, S, E_D)`` of one segment: innovations less the first model's GLS offsets."""
    beta0 = np.linalg.solve(acc0[1:, 1:], acc0[0, 1:])
    e_star = E[..., 0] - E[..., 1:] @ beta0
    e_star[:, ~ok] = 0.0
    return ll, e_star, S, E[0, :, :, 1:]


#: The covariance part of the filter state is symmetrised every this many samples (its
#: asymmetry is rounding that the stable recursion does not amplify; symmetrising at every
#: sample cost ~10 % of the filter).
_SYM_EVERY = 4


def _update(Z, F, Qd, H, Ht, Ft, Rm, Yk, nc, k, w=None):
    """One measurement update and prediction of the stacked filter state ``Z = [X̂ | P]``.

    ``X̂`` (nb, NZ, nc) are the predicted states of the ``nc`` data columns, ``P`` (nb, NZ,
    NZ) their covariance. With ``G = H Z − [Y_k | 0] = [−E | H P]`` and ``S = L Lᵀ``, the
    gain ``P Hᵀ L⁻ᵀ`` is ``(L⁻¹ H P)ᵀ``, so the updates of ``X̂`` (``+ P Hᵀ S⁻¹ E``) and of
    ``P`` (``− P Hᵀ S⁻¹ H P``) are one product, ``Z − (L⁻¹HP)ᵀ L⁻¹G``, and both predictions
    one more: the same arithmetic as the textbook recursion in fewer, larger products.
    ``w`` (nb,) of 0/1: members with 0 only predict (a missing sample).
    Returns ``(G, −L⁻¹E, L, S, Z_next)`` (the sign does not matter to ``Σ Eᵀ S⁻¹ E``).
    """
    G = H @ Z
    S = G[:, :, nc:] @ Ht + Rm
    L = np.linalg.cholesky(S)
    Li = np.linalg.inv(L)
    G[:, :, :nc] -= Yk
    LiG = Li @ G
    Kt = np.swapaxes(LiG[:, :, nc:], 1, 2)  # P Hᵀ L⁻ᵀ
    if w is not None:
        Kt = Kt * w[:, None, None]
    Z = F @ (Z - Kt @ LiG)
    P = Z[:, :, nc:] @ Ft + Qd
    if k % _SYM_EVERY == 0:
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
    Z[:, :, nc:] = P
    return G, LiG[:, :, :nc], L, S, Z


def _shared_riccati(models, meas_list, innovations):
    """Segments without missing samples under one list of models: one covariance
    recursion, the segments' data side by side."""
    F, Qd, H, Rm, P = _stack(models)
    nb = F.shape[0]
    ys = [_data(m) for m in meas_list]
    c = ys[0].shape[2]
    ns = len(ys)
    lens = np.array([y.shape[0] for y in ys])
    M = int(lens.max())
    p = ys[0].shape[1]
    Y = np.zeros((M, p, ns, c))
    for j, y in enumerate(ys):
        Y[: y.shape[0], :, j] = y
    Y = Y.reshape(M, p, ns * c)
    live = np.arange(M)[:, None] < lens[None, :]  # (M, ns): step k inside segment j
    Z = np.zeros((nb, NZ, ns * c + NZ))  # [state estimates of every data column | P]
    Z[:, :, ns * c :] = P
    acc = np.zeros((nb, ns, c, c))
    ld = np.zeros((M, nb))
    if innovations:
        E_all = np.zeros((nb, M, p, ns * c))
        S_all = np.zeros((nb, M, p, p))
    Ht = np.swapaxes(H, 1, 2)
    Ft = np.swapaxes(F, 1, 2)
    for k in range(M):
        G, LiE, L, S, Z = _update(Z, F, Qd, H, Ht, Ft, Rm, Y[k], ns * c, k)
        X = LiE.reshape(nb, p, ns, c).transpose(0, 2, 1, 3)  # (nb, ns, p, c)
        step = np.swapaxes(X, 2, 3) @ X
        if live[k].all():
            acc += step
        else:
            acc += step * live[k][None, :, None, None]
        ld[k] = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        if innovations:
            E_all[:, k] = -G[:, :, : ns * c]
            S_all[:, k] = S
    cum = np.cumsum(ld, axis=0)
    logdet = cum[lens - 1].T  # (nb, ns)
    r = meas_list[0].regressors.shape[2]
    ll = _restricted(acc, logdet, lens[None, :] * p, r)
    if not innovations:
        return [ll[:, j] for j in range(ns)]
    out = []
    for j in range(ns):
        Mj = lens[j]
        E = E_all[:, :Mj, :, j * c : (j + 1) * c]
        ok = np.ones(Mj, bool)
        out.append(_with_innovations(ll[:, j], acc[0, j], E, S_all[:, :Mj], ok))
    return out


def _own_riccati(per_seg, meas_list, innovations):
    """Each segment with its own list of models, all filtered as one batch; a sample with a
    missing channel is a prediction without update for its segment's models."""
    ns = len(meas_list)
    nb = len(per_seg[0])
    if any(len(m) != nb for m in per_seg):
        raise ValueError("models: every segment needs the same number of models")
    F, Qd, H, Rm, P = _stack([m for mods in per_seg for m in mods])
    ys = [_data(m) for m in meas_list]
    oks = [np.all(np.isfinite(m.y), axis=1) for m in meas_list]
    lens = np.array([y.shape[0] for y in ys])
    M = int(lens.max())
    _, p, c = ys[0].shape
    nt = nb * ns
    if ns == 1:
        Y = np.where(oks[0][:, None, None], ys[0], 0.0)[:, None]  # (M, 1, p, c)
    else:
        Y = np.zeros((M, ns, p, c))
        for j, (y, ok) in enumerate(zip(ys, oks, strict=True)):
            Y[: y.shape[0], j] = np.where(ok[:, None, None], y, 0.0)
        Y = np.repeat(Y, nb, axis=1)  # (M, nt, p, c), segment-major like the models
    upd = np.zeros((M, ns), bool)
    for j, ok in enumerate(oks):
        upd[: ok.size, j] = ok
    w_all = np.repeat(upd, nb, axis=1).astype(float)  # (M, nt)
    Z = np.zeros((nt, NZ, c + NZ))  # [state estimates of the data columns | P]
    Z[:, :, c:] = P
    acc = np.zeros((nt, c, c))
    logdet = np.zeros(nt)
    Ht = np.swapaxes(H, 1, 2)
    Ft = np.swapaxes(F, 1, 2)
    if innovations:
        E_all = np.zeros((nt, M, p, c))
        S_all = np.zeros((nt, M, p, p))
    for k in range(M):
        if not upd[k].any():
            Z = F @ Z
            Z[:, :, c:] = Z[:, :, c:] @ Ft + Qd
            continue
        w = None if upd[k].all() else w_all[k]  # some segments ended or miss this sample
        G, LiE, L, S, Z = _update(Z, F, Qd, H, Ht, Ft, Rm, Y[k], c, k, w)
        ldk = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        if w is None:
            acc += np.swapaxes(LiE, 1, 2) @ LiE
            logdet += ldk
        else:
            acc += (np.swapaxes(LiE, 1, 2) @ LiE) * w[:, None, None]
            logdet += ldk * w
        if innovations:
            E_all[:, k] = -G[:, :, :c]
            S_all[:, k] = S
    r = meas_list[0].regressors.shape[2]
    m_used = np.repeat(np.array([int(np.count_nonzero(ok)) for ok in oks]) * p, nb)
    ll = _restricted(acc, logdet, m_used, r)
    out = []
    for j in range(ns):
        sl = slice(j * nb, (j + 1) * nb)
        if not innovations:
            out.append(ll[sl])
            continue
        Mj, ok = lens[j], oks[j]
        E, Sj = E_all[sl, :Mj], S_all[sl, :Mj]
        E[:, ~ok] = 0.0
        Sj[:, ~ok] = 0.0
        out.append(_with_innovations(ll[sl], acc[j * nb], E, Sj, ok))
    return out
