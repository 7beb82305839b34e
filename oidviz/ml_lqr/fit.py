"""The estimator: Fisher scoring over the log-weights and noise levels, and its result."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from oidviz.blas import one_blas_thread
from oidviz.control import LQRError
from oidviz.ml_lqr.likelihood import Measurements, loglik_segments
from oidviz.ml_lqr.model import (
    CORNER_NAMES,
    N_NOISE,
    N_WEIGHTS,
    NOISE_NAMES,
    NoiseShape,
    StructuredModel,
    lqr_gain,
    lqr_gain_gradient,
    lqr_gains_batch,
    weights_from_theta,
)


@dataclass(frozen=True, kw_only=True)
class MLLQRResult:
    """Maximum-likelihood LQR weights for one segment (or a pool of segments).

    Attributes
    ----------
    status : str
        "ok", "flagged" (an estimate the data do not support well: see ``reason``),
        "failed" (no estimate; ``K`` etc. are None) or "cancelled" (``should_stop`` ended
        the fit; no estimate).
    reason : str
    K : ndarray, shape (3, 4) or None
        ``lqr(A, B, Q, R)``, rad per (m/s, m/s, rad/s, rad).
    Q, R : ndarray or None
        Diagonal weights normalised to tr R = 3 (SI units).
    theta : ndarray, shape (17,) or (20,), or None
        Log-weights (6), log noise SDs (11, :data:`NOISE_NAMES`), then the log corners
        (3, Hz) when fitted.
    noise_sd : dict
        The fitted noise SDs by name (rad, m/s², rad/s², m).
    spectrum_hz : dict
        The motor-noise and gust corners used (fitted when ``fit_spectrum``), Hz.
    loglik : float
        Restricted log-likelihood at the estimate.
    theta_cov : ndarray, shape (17, 17) or None
        Inverse Fisher information of the likelihood (Cramér–Rao bound under the fitted
        model; a prior's curvature is not in it).
    K_sd : ndarray, shape (3, 4) or None
        Delta-method SD of ``K`` from ``theta_cov``.
    K_rel_sd : float
        ``sqrt(Σ var K_ij) / ‖K‖_F``: the relative error this segment determines K to.
    intervals : dict
        90 % intervals (``K_lo/hi``, ``Q_rel_lo/hi``, ``R_rel_lo/hi``).
    n_starts, n_evals : int
    warm_started : bool
        Refined from a previous solution alone (the result then depends on it).
    starts : list of dict
        Log-likelihood reached from each start.
    timings : dict
        Wall-clock seconds of the fit (``fit_s``) and of the intervals (``uncertainty_s``).
    segment_noise_sd : list of dict
        Pooled fits with per-segment noise (:func:`oidviz.ml_lqr.pooled.fit_pooled`): each
        segment's fitted noise SDs by name; empty otherwise.
    """

    status: str
    reason: str
    K: np.ndarray | None = None
    Q: np.ndarray | None = None
    R: np.ndarray | None = None
    theta: np.ndarray | None = None
    noise_sd: dict = field(default_factory=dict)
    spectrum_hz: dict = field(default_factory=dict)
    loglik: float = float("nan")
    theta_cov: np.ndarray | None = None
    K_sd: np.ndarray | None = None
    K_rel_sd: float = float("nan")
    intervals: dict = field(default_factory=dict)
    n_starts: int = 0
    warm_started: bool = False
    n_evals: int = 0
    starts: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    segment_noise_sd: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-able summary of the fit.

        Returns
        -------
        dict
            Status, reason, noise SDs, corners, log-likelihood, K's SDs, θ (lists for
            arrays), starts and timings; ``segment_noise_sd`` for per-segment pooled fits.
        """
        extra = {"segment_noise_sd": self.segment_noise_sd} if self.segment_noise_sd else {}
        return {
            **extra,
            "status": self.status,
            "reason": self.reason,
            "noise_sd": self.noise_sd,
            "spectrum_hz": self.spectrum_hz,
            "loglik": self.loglik,
            "K_sd": None if self.K_sd is None else self.K_sd.tolist(),
            "K_rel_sd": self.K_rel_sd,
            "theta": None if self.theta is None else self.theta.tolist(),
            "n_starts": self.n_starts,
            "n_evals": self.n_evals,
            "starts": self.starts,
            "timings": self.timings,
        }

    def relative_weights(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Relative weights ``diag Q / Σ diag Q`` and ``diag R / Σ diag R``.

        Returns
        -------
        tuple of ndarray, shapes (4,) and (3,), or None
            None when the fit has no estimate.
        """
        if self.Q is None or self.R is None:
            return None
        q, r = np.diag(self.Q), np.diag(self.R)
        return q / q.sum(), r / r.sum()


_LEVEL = 0.90
#: Draws of θ behind each interval (:func:`_uncertainty_from_cov`), and their seed.
N_INTERVAL_DRAWS = 500
_INTERVAL_SEED = 20180101


class _Objective:
    """Negative restricted log-likelihood, its gradient and Fisher information over θ.

    θ = six log-weights then the log noise SDs. Derivatives come from one batch of Kalman
    filters: the weight directions along the exact ``dK/dθ`` of :func:`lqr_gain_gradient`
    (central differences, step ``h_w``), the noise directions by scaling one SD (forward,
    step ``h_n``; these reuse the base model's modal basis).
    """

    def __init__(
        self,
        model: StructuredModel,
        meas_list: list[Measurements],
        h_w: float = 1e-3,
        h_n: float = 1e-5,
        prior: tuple[np.ndarray, float] | None = None,
        should_stop: Callable[[], bool] | None = None,
        segment_sd: list[np.ndarray] | None = None,
    ):
        self.model = model
        self.meas_list = meas_list
        self.h_w, self.h_n = h_w, h_n
        self.prior = prior
        self.should_stop = should_stop
        self.n_evals = 0
        if segment_sd is not None and len(segment_sd) != len(meas_list):
            raise ValueError(
                f"segment_sd: one noise vector per segment, got {len(segment_sd)} for "
                f"{len(meas_list)} segments"
            )
        # per-segment noise SDs (pooled fits): θ's noise entries are then ignored
        self.segment_sd = None if segment_sd is None else [np.asarray(s, float) for s in segment_sd]

    def _check_stop(self) -> None:
        if self.should_stop is not None and self.should_stop():
            raise _Stopped

    def _penalty(self, th: np.ndarray) -> float:
        if self.prior is None:
            return 0.0
        mu, sd = self.prior
        return 0.5 * float(np.sum(((th[:N_WEIGHTS] - mu) / sd) ** 2))

    def _model(self, th: np.ndarray) -> StructuredModel:
        if th.size == N_WEIGHTS + N_NOISE:
            return self.model
        return self.model.with_corners(np.exp(th[N_WEIGHTS + N_NOISE :]))

    def _batch(self, th: np.ndarray, free: np.ndarray):
        """``(entries, plus, minus, span)``: ``(model, basis, noise SDs)`` of the base
        point and of the steps along each free direction, and for each direction the entry
        indices to difference and the distance between them. The base point's basis is per
        unit noise channel (:meth:`StructuredModel.balanced`), as the noise steps combine it
        with other levels; a step's is its sampled model when all segments share the noise
        levels (:meth:`StructuredModel.sampled`, cheaper), else per channel too.

        Noise directions take a forward step (they reuse the base model's modal basis, so
        the difference is smooth). Weight and corner directions change the modal basis,
        whose eigendecomposition carries rounding of ~1e-8 of the likelihood; they take
        central differences with a step of ``h_w``, which keep that rounding and the
        truncation error both far below the gradient (forward differences at 1e-4 left
        errors of ~0.2 in the gradient, enough to stall the scoring short of the maximum).
        """
        th_w, th_n = th[:N_WEIGHTS], th[N_WEIGHTS : N_WEIGHTS + N_NOISE]
        K, dK = lqr_gain_gradient(self.model.A, self.model.B, th_w)
        sd = np.exp(th_n)
        model = self._model(th)
        base = model.balanced(model.basis(K))
        entries = [(model, base, sd)]
        plus, minus, span = [], [], []

        def add(entry) -> int:
            entries.append(entry)
            return len(entries) - 1

        for i in np.flatnonzero(free):
            if i < N_WEIGHTS:
                h = self.h_w
                plus.append(add((model, self._sampled(model, K + h * dK[i], sd), sd)))
                minus.append(add((model, self._sampled(model, K - h * dK[i], sd), sd)))
                span.append(2.0 * h)
            elif i < N_WEIGHTS + N_NOISE:
                if self.segment_sd is not None:
                    raise ValueError("free: the noise levels are per segment here, not in θ")
                sd_i = sd.copy()
                sd_i[i - N_WEIGHTS] = sd[i - N_WEIGHTS] * math.exp(self.h_n)
                plus.append(add((model, base, sd_i)))
                minus.append(0)
                span.append(self.h_n)
            else:  # a spectral corner: other models' bases
                h = self.h_w
                for sign, out in ((1.0, plus), (-1.0, minus)):
                    th_c = th.copy()
                    th_c[i] += sign * h
                    model_c = self._model(th_c)
                    out.append(add((model_c, self._sampled(model_c, K, sd), sd)))
                span.append(2.0 * h)
        return entries, np.array(plus, int), np.array(minus, int), np.array(span)

    def _sampled(self, model: StructuredModel, K: np.ndarray, sd: np.ndarray):
        """An entry's model: sampled at ``sd`` when all segments share the noise levels,
        else its basis per unit noise channel (combined with each segment's levels)."""
        if self.segment_sd is None:
            return model.sampled(K, sd)
        return model.balanced(model.basis(K))

    def _all_models(self, entries) -> list:
        """The sampled models of ``entries``: one list for all segments, or (pooled, each
        segment with its own noise levels) one list per segment."""
        if self.segment_sd is None:
            return [b if isinstance(b, tuple) else m.combine(b, sd) for m, b, sd in entries]
        return [[m.combine(b, sd_j) for m, b, _ in entries] for sd_j in self.segment_sd]

    def score(self, th: np.ndarray, free=None) -> tuple[float, np.ndarray, np.ndarray]:
        """``(f, g, I)``: −log-likelihood, its gradient and the Fisher information.

        The information is the Gupta–Mehra (1974) form from the innovation sensitivities,
        ``Σ_k ∂eᵀ S⁻¹ ∂e + ½ tr(S⁻¹ ∂S S⁻¹ ∂S)``, the expected Hessian of ``f``.
        """
        self._check_stop()
        self.n_evals += 1
        free = np.ones(th.size, bool) if free is None else np.asarray(free, bool)
        entries, plus, minus, span = self._batch(th, free)
        nf = int(free.sum())
        f, g = 0.0, np.zeros(nf)
        info = np.zeros((nf, nf))
        per_seg = loglik_segments(self._all_models(entries), self.meas_list, innovations=True)
        for meas, (ll, e, S, ED) in zip(self.meas_list, per_seg, strict=True):
            f -= float(ll[0])
            g -= (ll[plus] - ll[minus]) / span
            de = (e[plus] - e[minus]) / span[:, None, None]  # (n, M, p)
            dS = (S[plus] - S[minus]) / span[:, None, None, None]  # (n, M, p, p)
            ok = np.all(np.isfinite(meas.y), axis=1)
            Si = np.linalg.inv(S[0][ok])  # (M', p, p)
            de, dS, ED = de[:, ok], dS[:, ok], ED[ok]
            # the offsets are profiled out: keep the part of de that they cannot absorb
            # (the sums over samples and channels as matrix products: S⁻¹ is symmetric)
            n, m_ok, p = de.shape
            r = ED.shape[2]
            SiED = (Si @ ED).reshape(-1, r)  # (M' p, r)
            Add = ED.reshape(-1, r).T @ SiED
            c = np.linalg.solve(Add, SiED.T @ de.reshape(n, -1).T)  # (r, n)
            de = de - (ED.reshape(-1, r) @ c).T.reshape(n, m_ok, p)
            Sde = (de[:, :, None, :] @ Si)[:, :, 0, :]  # (n, M', p)
            info += de.reshape(n, -1) @ Sde.reshape(n, -1).T
            SdS = Si @ dS  # (n, M', p, p)
            info += 0.5 * (SdS.reshape(n, -1) @ np.swapaxes(SdS, 2, 3).reshape(n, -1).T)
        if not (np.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(info))):
            raise np.linalg.LinAlgError("non-finite likelihood")
        if self.prior is not None:
            mu, sd = self.prior
            f += self._penalty(th)
            wi = np.flatnonzero(free[:N_WEIGHTS])
            pos = np.cumsum(free) - 1  # index of each free entry in g
            g[pos[wi]] += (th[wi] - mu[wi]) / sd**2
            info[pos[wi], pos[wi]] += 1.0 / sd**2
        return f, g, 0.5 * (info + info.T)

    def value(self, th_list) -> np.ndarray:
        """−log-likelihood at several θ in one batch (inf where no LQR gain exists)."""
        self._check_stop()
        entries, okmask = [], []
        for th in th_list:
            try:
                K = lqr_gain(self.model.A, self.model.B, *weights_from_theta(th[:N_WEIGHTS]))
                sd = np.exp(th[N_WEIGHTS : N_WEIGHTS + N_NOISE])
                model = self._model(th)
                entries.append((model, self._sampled(model, K, sd), sd))
                okmask.append(True)
            except (LQRError, np.linalg.LinAlgError, ValueError):
                okmask.append(False)
        out = np.full(len(th_list), np.inf)
        if entries:
            try:
                ll = sum(loglik_segments(self._all_models(entries), self.meas_list))
            except np.linalg.LinAlgError:
                return out
            pen = [self._penalty(th) for th, k in zip(th_list, okmask, strict=True) if k]
            vals = np.where(np.isfinite(ll), -ll + np.array(pen), np.inf)
            out[np.flatnonzero(okmask)] = vals
        return out


#: A start refined after another is abandoned when, at the pace of its last three
#: iterations, it would need more than this many to draw level (:func:`_scoring`).
_CATCH_UP = 20.0


class _Stopped(Exception):
    """``should_stop()`` returned True: the fit is abandoned (status ``"cancelled"``)."""


def _scoring(
    obj: _Objective,
    th0,
    lo,
    hi,
    maxiter: int,
    tol: float = 0.02,
    free=None,
    max_step: float = 5.0,
    rival: float | None = None,
):
    """Levenberg–Marquardt-damped Fisher scoring inside box bounds, over ``free`` entries.

    Stops when the Newton decrement ``½ gᵀ I⁻¹ g`` (the log-likelihood a full step would
    still gain) is below ``tol``: 0.02 is far below the 1.35 that separates a 90 %
    likelihood-ratio interval's ends. No entry moves more than ``max_step`` (natural-log
    units) in one step; 5 rather than 2 took a fit from ~20 to ~12 iterations on the
    benchmark's noise-free segments (the noise levels often travel several log units).

    ``rival``: the ``f`` another start already reached. The refinement is abandoned once it
    is behind by more than :data:`_CATCH_UP` iterations at the pace of its last three
    (it cannot end better; ``g`` and ``I`` are then those of the point before the last).
    Returns ``(θ, f, g, I, n_iter, message)`` (``g`` and ``I`` over the free entries).
    """
    th = np.clip(np.asarray(th0, float), lo, hi)
    free = np.ones(th.size, bool) if free is None else np.asarray(free, bool)
    f, g, info = obj.score(th, free)
    lam = 1e-3
    message = "maximum iterations"
    it = 0
    idx = np.flatnonzero(free)
    gains: list[float] = []
    while it < maxiter:
        it += 1
        # active set: entries at a bound whose gradient pushes outward stay put
        at_lo = (th[idx] <= lo[idx] + 1e-9) & (g > 0)
        at_hi = (th[idx] >= hi[idx] - 1e-9) & (g < 0)
        # a parameter the data say (almost) nothing about, e.g. a noise level near zero, is
        # held for the step: Marquardt's scaling by 1/√I would give it a huge step that the
        # trust region then charges to every other parameter
        info_d = np.diag(info)
        idle = info_d < 1e-6 * max(info_d.max(), 1e-300)
        act = ~(at_lo | at_hi | idle)
        if not np.any(act):
            message = "every free parameter at a bound"
            break
        gi, Ii = g[act], info[np.ix_(act, act)]
        dg = np.diag(Ii)
        try:  # Newton decrement: the log-likelihood a full scoring step would still gain
            decrement = 0.5 * float(gi @ np.linalg.lstsq(Ii, gi, rcond=1e-12)[0])
        except np.linalg.LinAlgError:
            decrement = np.inf
        if decrement < tol:
            message = "converged"
            break
        # Marquardt scaling, floored so that a parameter the data say nothing about (zero
        # information, e.g. a noise level at its bound) cannot take a huge step
        d = np.sqrt(np.maximum(dg, 1e-8 * max(dg.max(), 1e-300)))
        improved = False
        evals = 0
        for _ in range(60):
            A_ = Ii / np.outer(d, d) + lam * np.eye(d.size)
            step = np.zeros(idx.size)
            step[act] = -np.linalg.solve(A_, gi / d) / d
            if np.max(np.abs(step)) > max_step:
                # trust region in log units, kept by more damping: scaling the step down
                # instead would keep its direction, which a nearly unidentified parameter
                # (information ~0) dominates, and the fit would crawl along it
                lam *= 4.0
                continue
            cand = th.copy()
            cand[idx] = np.clip(th[idx] + step, lo[idx], hi[idx])
            fc = obj.value([cand])[0]
            evals += 1
            if fc < f:
                improved = True
                break
            lam *= 8.0
            if evals >= 10:
                break
        if not improved:
            message = "no further decrease"
            break
        df = f - fc
        th = cand
        gains.append(df)
        if rival is not None and len(gains) >= 3 and fc - rival > _CATCH_UP * np.mean(gains[-3:]):
            f = fc
            message = (
                f"abandoned: {fc - rival:.1f} log-likelihood units behind another start, "
                f"gaining {np.mean(gains[-3:]):.2f} an iteration"
            )
            break
        try:
            f, g, info = obj.score(th, free)
        except np.linalg.LinAlgError:
            message = "likelihood failed at the new point"
            break
        lam = max(lam / 10.0, 1e-6)
        if df < 1e-3 * tol:
            message = "no further decrease"
            break
    return th, f, g, info, it, message


def _bryson_theta(meas: Measurements, x_var: np.ndarray) -> np.ndarray:
    """Bryson's rule: Q_ii = 1/var(x_i), R_jj = 1/var(u_j), scale fixed (Σ log R = 0)."""
    u_var = np.nanvar(meas.y[:, 3:], axis=0)
    a = -np.log(np.maximum(x_var, 1e-30))
    b = -np.log(np.maximum(u_var, 1e-30))
    shift = b.mean()
    return np.concatenate([a - shift, (b - shift)[:2]])


def default_noise_theta(
    meas: Measurements, track_pos_m: float, track_theta_rad: float
) -> np.ndarray:
    """Start values of the log noise SDs from the measurements and the tracker's spec.

    Parameters
    ----------
    meas : Measurements
        The segment; the SDs of its three input channels (rad) scale the motor-noise and
        input-error starts (half and 0.3 of them, at least 1e-4 rad).
    track_pos_m : float
        Position-tracking error SD per axis, m (e.g. Fontaine et al. 2009's RMS / √3).
    track_theta_rad : float
        Pitch-tracking error SD, rad.

    Returns
    -------
    ndarray, shape (11,)
        Natural logs of the noise SDs in :data:`NOISE_NAMES` order (gusts start at
        0.2 m/s², 1.5 m/s², 1000 rad/s²: orders of magnitude only).
    """
    u_sd = np.nanstd(meas.y[:, 3:], axis=0)
    motor = np.maximum(0.5 * u_sd, 1e-4)
    gust = np.array([0.2, 1.5, 1000.0])  # m/s², m/s², rad/s²: order of magnitude only
    inp = np.maximum(0.3 * u_sd, 1e-4)
    return np.log(np.concatenate([motor, gust, [track_pos_m, track_theta_rad], inp]))


def fit_ml_lqr(
    A: ArrayLike,
    B: ArrayLike,
    meas: Measurements | list[Measurements],
    *,
    starts: list[np.ndarray] | None = None,
    noise_start: np.ndarray | None = None,
    shape: NoiseShape | None = None,
    maxiter: int = 60,
    warm: np.ndarray | list[np.ndarray] | None = None,
    gain_ratio_flag: float = 20.0,
    sd_flag: float = 0.5,
    weight_box: float = 10.0,
    prior_mean: np.ndarray | None = None,
    prior_sd: float | None = 3.0,
    tol: float = 0.1,
    rival_gap: float = float("inf"),
    fit_spectrum: bool = True,
    noise_iter: int = 3,
    K_reference: np.ndarray | None = None,
    uncertainty: bool = True,
    should_stop: Callable[[], bool] | None = None,
) -> MLLQRResult:
    """Maximum-likelihood LQR weights from raw measurements (see the module docstring).

    Parameters
    ----------
    A, B : array_like
        Open-loop plant, shapes (4, 4) and (4, 3).
    meas : Measurements or list of Measurements
        One segment, or several sharing one controller (pooled).
    starts : list of ndarray, shape (6,) each
        Starting log-weights (e.g. Bryson's rule, the LQR gain nearest a regression).
    noise_start : ndarray, shape (11,)
        Starting log noise SDs.
    shape : NoiseShape, optional
        Spectral shapes of motor noise and gusts and the tracking-error correlation time
        (default :class:`NoiseShape`); the corners are the start when ``fit_spectrum``.
    maxiter : int
        Fisher-scoring iterations of the joint refinement from each refined start (a
        warm-started crop drag passes a few).
    warm : ndarray, shape (17,) or (20,), or list of them, optional
        A previous solution (e.g. the previous crop's): refined from there alone. Several
        (e.g. the individual fits of a pool's segments): the two with the highest
        likelihood at the start are refined and the better end is kept (a pooled
        likelihood has several optima; on eight ×0.5 synthetic segments the median of the
        individual fits ended 3.7 log-likelihood units below the best of nine such
        starts, K̂ error 0.055 against 0.021).
    prior_mean, prior_sd : ndarray, shape (6,), and float
        A weak Gaussian prior on the log-weights (e.g. centred on Bryson's rule; SD in
        natural-log units): it keeps the weights the data do not determine (the gain
        hardly depends on them) at the prior instead of drifting along flat ridges, and
        removes the high-gain optima a short segment can prefer. The estimate is then the
        posterior mode, and its intervals come from the likelihood alone; weights whose
        likelihood SD exceeds 0.7 × ``prior_sd`` are named in ``reason`` as set by the
        prior. None = pure maximum likelihood.
    noise_iter : int
        Scoring iterations of the noise levels alone at each start, before the joint fit.
    fit_spectrum : bool
        Also estimate the motor-noise and gust corners (log Hz, started from ``shape``):
        on noise-free synthetic trials fixed corners alone tripled the K̂ error on some.
    tol : float
        Convergence: the Newton decrement (log-likelihood still to gain) below this.
    rival_gap : float
        Refine the second-best start too when, after its noise stage, its log-likelihood
        is within this of the best's. Default: always. After the short noise stage the
        runner-up is typically hundreds of log-likelihood units behind and still ends on
        the better optimum in some segments (``benchmarks/bench_ml_lqr.py``: 1 of 12
        noise-free segments, K̂ error 0.27 → 0.05); a finite gap trades that for time.
        The runner-up's refinement is abandoned once it cannot catch up at its pace
        (:func:`_scoring`'s ``rival``): on 42 synthetic trials (seed 3, tracking noise
        ×0, ×0.5, ×1) the same ends to 0.04 log-likelihood units with 5–16 % fewer
        likelihood evaluations.
    weight_box : float
        How far (natural-log units) each log-weight may move from its start.
    sd_flag : float
        Flag an estimate whose Cramér–Rao relative SD of K exceeds this (the segment does
        not determine the controller).
    gain_ratio_flag : float
        Flag an estimate whose ‖K‖ exceeds ``gain_ratio_flag`` × ‖K_reference‖.
    K_reference : ndarray, shape (3, 4), optional
        A free-gain estimate of the same segment (the direct regression's K̂): an estimate
        whose ‖K‖ exceeds ``gain_ratio_flag`` times its norm is flagged.
    uncertainty : bool
        Compute the observed information, the Cramér–Rao SDs and the 90 % intervals.
    should_stop : callable, optional
        Called before every likelihood evaluation (a few ms apart); when it returns True the
        fit is abandoned and the result has status ``"cancelled"`` (the app passes its
        tab's "a newer request came" test).

    Returns
    -------
    MLLQRResult
    """
    # The filter runs many tiny matrix products: BLAS threads only contend (oidviz.blas).
    with one_blas_thread():
        try:
            return _fit(**locals())
        except _Stopped:
            return MLLQRResult(
                status="cancelled", reason="stopped by should_stop() before the fit ended"
            )


def _fit(
    A, B, meas, starts, noise_start, shape, maxiter, warm, gain_ratio_flag, sd_flag,
    weight_box, prior_mean, prior_sd, tol, rival_gap, fit_spectrum, noise_iter, K_reference,
    uncertainty, should_stop,
) -> MLLQRResult:  # fmt: skip
    tic = time.perf_counter()
    meas_list = [meas] if isinstance(meas, Measurements) else list(meas)
    if not meas_list:
        return MLLQRResult(status="failed", reason="no segment to fit")
    dts = {round(m.dt, 12) for m in meas_list}
    if len(dts) != 1:
        raise ValueError(f"meas: all segments need one sample interval, got {sorted(dts)}")
    model = StructuredModel(A, B, meas_list[0].dt, shape)
    prior = None
    if prior_mean is not None and prior_sd is not None:
        prior = (np.asarray(prior_mean, float).reshape(N_WEIGHTS), float(prior_sd))
    obj = _Objective(model, meas_list, prior=prior, should_stop=should_stop)
    if warm is not None:
        cand = [np.asarray(w, float) for w in (warm if isinstance(warm, list) else [warm])]
    else:
        if not starts or noise_start is None:
            raise ValueError("starts and noise_start are needed without a warm start")
        cand = [np.concatenate([np.asarray(s, float), noise_start]) for s in starts]
    c0 = np.log(model.corners_hz)
    if fit_spectrum:
        cand = [c if c.size > N_WEIGHTS + N_NOISE else np.concatenate([c, c0]) for c in cand]
    else:
        cand = [c[: N_WEIGHTS + N_NOISE] for c in cand]
    lo, hi = _bounds(meas_list, fit_spectrum)
    # Noise levels first at each start's weights (cheap: one modal basis per start), then
    # the joint refinement from the best start and from the runner-up unless its
    # likelihood is more than `rival_gap` behind (by default it is always refined).
    cand = [np.clip(c, lo + 1e-6, hi - 1e-6) for c in cand]
    staged, records = [], []
    # warm starts are only ranked: their likelihoods in one batch of filters
    f_warm = obj.value(cand) if warm is not None else None
    for j, th0 in enumerate(cand):
        lo_j, hi_j = lo.copy(), hi.copy()
        # weights may move ±weight_box (log units) from their start; hitting it is flagged
        lo_j[:N_WEIGHTS] = th0[:N_WEIGHTS] - weight_box
        hi_j[:N_WEIGHTS] = th0[:N_WEIGHTS] + weight_box
        try:
            if warm is None:
                noise_only = np.arange(th0.size) >= N_WEIGHTS
                th1, f1 = _scoring(obj, th0, lo_j, hi_j, noise_iter, tol=1.0, free=noise_only)[:2]
            else:
                th1, f1 = th0, f_warm[j]
        except np.linalg.LinAlgError as exc:
            records.append({"start": j, "message": f"failed: {exc}"})
            continue
        if np.isfinite(f1):
            staged.append((f1, j, th1, lo_j, hi_j))
    staged.sort(key=lambda r: r[0])
    best = None
    for rank, (f1, j, th1, lo_j, hi_j) in enumerate(staged[:2]):
        if rank == 1 and f1 > staged[0][0] + rival_gap:
            records.append({"start": j, "loglik": -f1, "message": "not refined (far behind)"})
            continue
        try:
            rival = None if best is None else best[1]
            th, f, g, info, nit, msg = _scoring(obj, th1, lo_j, hi_j, maxiter, tol=tol, rival=rival)
        except np.linalg.LinAlgError as exc:
            records.append({"start": j, "message": f"failed: {exc}"})
            continue
        box_hit = np.any(np.abs(th[:N_WEIGHTS] - cand[j][:N_WEIGHTS]) > weight_box - 1e-3)
        records.append(
            {"start": j, "loglik": -float(f), "nit": nit, "message": msg, "box_hit": bool(box_hit)}
        )
        if best is None or f < best[1]:
            best = (th, f, g, info, box_hit)
    if best is None:
        return MLLQRResult(
            status="failed", reason="the likelihood could not be evaluated at any start"
        )
    th = best[0]
    try:
        K, _ = lqr_gain_gradient(model.A, model.B, th[:N_WEIGHTS])
    except (LQRError, np.linalg.LinAlgError, ValueError) as exc:
        return MLLQRResult(status="failed", reason=f"no stabilising LQR gain at the optimum: {exc}")
    Q, R = weights_from_theta(th[:N_WEIGHTS])
    scale = 3.0 / np.trace(R)
    Q, R = Q * scale, R * scale
    timings = {"fit_s": time.perf_counter() - tic}
    flags, notes = [], []
    nn = slice(N_WEIGHTS, N_WEIGHTS + N_NOISE)
    th_n, lo_n, hi_n = th[nn], lo[nn], hi[nn]
    at_bound = [
        name
        for name, v, a, b in zip(NOISE_NAMES, th_n, lo_n, hi_n, strict=True)
        if v <= a + 1e-3 or v >= b - 1e-3
    ]
    if best[4]:
        flags.append(
            f"a weight moved {weight_box:g} log units from its start (the limit): the data "
            "do not determine it"
        )
    if K_reference is not None:
        ratio = np.linalg.norm(K) / max(np.linalg.norm(K_reference), 1e-30)
        if ratio > gain_ratio_flag:
            flags.append(
                f"‖K̂‖ is {ratio:.1f}× the direct regression's: a high-gain optimum, "
                "likely a misfit rather than the fly's controller"
            )
    intervals, cov, K_sd, K_rel = {}, None, None, float("nan")
    if uncertainty:
        tic2 = time.perf_counter()
        # Intervals from the likelihood's information alone: the prior only steadies the
        # point estimate. With the prior's curvature in them they were credible intervals
        # about Bryson's rule, and where the data say little (Q_θ) they missed the truth:
        # 14 synthetic segments (seed 3, ×1 tracking noise) covered it in 84 % of the
        # 90 % intervals with the prior's curvature, 93 % without (×0: 72 %, 74 %).
        info = best[3]
        if prior is not None:
            info = info.copy()
            info[:N_WEIGHTS, :N_WEIGHTS] -= np.eye(N_WEIGHTS) / prior[1] ** 2
        cov, K_sd, K_rel, intervals = _uncertainty(info, model, th, K)
        timings["uncertainty_s"] = time.perf_counter() - tic2
    if cov is not None and prior is not None:
        post_sd = np.sqrt(np.diag(cov)[:N_WEIGHTS])
        names = ["Q_u", "Q_w", "Q_q", "Q_theta", "R_Phi/R_phi_off", "R_beta_c/R_phi_off"]
        weak = [n for n, v in zip(names, post_sd, strict=True) if v > 0.7 * prior[1]]
        if weak:
            notes.append("set by the prior, not the data: " + ", ".join(weak))
    if np.isfinite(K_rel) and K_rel > sd_flag:
        flags.append(
            f"the segment does not determine K (Cramér–Rao relative SD {K_rel:.2f} > {sd_flag:g})"
        )
    status = "flagged" if flags else "ok"
    what = "posterior-mode" if prior is not None else "maximum-likelihood"
    reason = "; ".join([f"{what} LQR weights"] + flags + notes)
    if at_bound:
        reason += f"; noise level(s) at their bound: {', '.join(at_bound)}"
    return MLLQRResult(
        status=status,
        reason=reason,
        K=K,
        Q=Q,
        R=R,
        theta=th,
        noise_sd=dict(zip(NOISE_NAMES, np.exp(th[nn]).tolist(), strict=True)),
        spectrum_hz=dict(zip(CORNER_NAMES, np.exp(th[N_WEIGHTS + N_NOISE :]).tolist(), strict=True))
        if fit_spectrum
        else dict(zip(CORNER_NAMES, model.corners_hz.tolist(), strict=True)),
        loglik=-float(best[1]) + obj._penalty(th),
        theta_cov=cov,
        K_sd=K_sd,
        K_rel_sd=K_rel,
        intervals=intervals,
        n_starts=len(cand),
        warm_started=warm is not None,
        n_evals=obj.n_evals,
        starts=records,
        timings=timings,
    )


_NOISE_LO = np.array([1e-5] * 3 + [1e-4, 1e-4, 1e-2] + [1e-7, 1e-5] + [1e-5] * 3)
_NOISE_HI = np.array([0.5] * 3 + [1e2, 1e3, 1e6] + [1e-2, 0.5] + [0.5] * 3)
_CORNER_LO = np.array([25.0, 2.0, 1.0])  # Hz: motor low-pass, motor high-pass, gust low-pass
_CORNER_HI = np.array([120.0, 25.0, 20.0])


def _bounds(meas_list: list[Measurements], fit_spectrum: bool) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds ``(lo, hi)`` of θ (log-weights, log noise SDs, log corners if fitted)."""
    lo = np.concatenate([np.full(N_WEIGHTS, -40.0), np.log(_NOISE_LO)])
    hi = np.concatenate([np.full(N_WEIGHTS, 40.0), np.log(_NOISE_HI)])
    # Motor noise and input error cannot exceed (twice) what the inputs vary by: larger ones
    # are optima of a misfit in which high-gain feedback hides them (found on a noise-free
    # trial: 0.32 rad of motor noise on an input of 0.054 rad SD).
    u_sd = np.max([np.nanstd(m.y[:, 3:], axis=0) for m in meas_list], axis=0)
    hi[N_WEIGHTS : N_WEIGHTS + 3] = np.log(np.clip(2.0 * u_sd, 2e-5, _NOISE_HI[:3]))
    hi[N_WEIGHTS + 8 : N_WEIGHTS + 11] = np.log(np.clip(u_sd, 2e-5, _NOISE_HI[8:]))
    if fit_spectrum:
        lo, hi = np.concatenate([lo, np.log(_CORNER_LO)]), np.concatenate([hi, np.log(_CORNER_HI)])
    return lo, hi


def _inverse_information(info: np.ndarray) -> np.ndarray:
    """Inverse of a Fisher information, its tiny eigenvalues floored (unidentified
    directions get a huge, finite variance)."""
    w, V = np.linalg.eigh(0.5 * (info + info.T))
    w = np.maximum(w, 1e-12 * max(w.max(), 1e-30))
    return (V / w) @ V.T


def _uncertainty(info: np.ndarray, model: StructuredModel, th: np.ndarray, K: np.ndarray):
    """Cramér–Rao covariance from the Fisher information; delta-method K and weights."""
    return _uncertainty_from_cov(_inverse_information(info), model, th, K)


def _uncertainty_from_cov(
    cov: np.ndarray, model: StructuredModel, th: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """SDs and 90 % intervals of K and the relative weights from the covariance ``cov`` of θ.

    The log-weights' estimate is asymptotically normal, ``N(θ̂, cov)`` (its leading 6 × 6
    block); K(θ) and the relative weights are strongly nonlinear in θ where a segment
    determines them poorly, so the intervals are the 5th and 95th percentiles of
    :data:`N_INTERVAL_DRAWS` draws of θ pushed through K(θ) (:func:`lqr_gains_batch`)
    and the normalisation, with a fixed seed (the same θ̂ and ``cov`` give the same
    intervals). The delta-method SD of K (``K_sd``, ``K_rel``) states the floor. Their
    coverage on synthetic trials is measured by ``benchmarks/bench_ml_lqr.py``.
    """
    _, dK = lqr_gain_gradient(model.A, model.B, th[:N_WEIGHTS])
    J = dK.reshape(N_WEIGHTS, -1).T  # (12, 6)
    cov_w = cov[:N_WEIGHTS, :N_WEIGHTS]
    varK = np.einsum("ij,jk,ik->i", J, cov_w, J).reshape(K.shape)
    K_sd = np.sqrt(np.maximum(varK, 0))
    K_rel = float(np.sqrt(np.sum(varK)) / np.linalg.norm(K))
    w, V = np.linalg.eigh(0.5 * (cov_w + cov_w.T))
    root = V * np.sqrt(np.maximum(w, 0.0))
    z = np.random.default_rng(_INTERVAL_SEED).standard_normal((N_INTERVAL_DRAWS, N_WEIGHTS))
    # within the fit's box (±40 natural-log units): an undetermined weight's huge variance
    # piles its draws at the bounds, where its relative weight is 0 or 1
    draws = np.clip(th[:N_WEIGHTS] + z @ root.T, -40.0, 40.0)
    Ks, ok = lqr_gains_batch(model.A, model.B, draws)
    draws, Ks = draws[ok], Ks[ok]
    q = np.exp(draws[:, :4])
    r = np.exp(np.column_stack([draws[:, 4], draws[:, 5], -draws[:, 4] - draws[:, 5]]))
    qrel, rrel = q / q.sum(1, keepdims=True), r / r.sum(1, keepdims=True)
    pct = (50.0 * (1 - _LEVEL), 50.0 * (1 + _LEVEL))
    K_lo, K_hi = np.percentile(Ks, pct, axis=0) if len(Ks) else (K, K)
    q_lo, q_hi = np.percentile(qrel, pct, axis=0)
    r_lo, r_hi = np.percentile(rrel, pct, axis=0)
    intervals = {
        "level": _LEVEL,
        "method": "θ̂ ~ N(θ, inverse Fisher information) (Gupta–Mehra form; Cramér–Rao under "
        f"the fitted model): percentiles of {len(Ks)} draws pushed through K(θ) and the "
        "relative weights",
        "K_lo": np.minimum(K_lo, K).tolist(),
        "K_hi": np.maximum(K_hi, K).tolist(),
        "Q_rel_lo": q_lo.tolist(),
        "Q_rel_hi": q_hi.tolist(),
        "R_rel_lo": r_lo.tolist(),
        "R_rel_hi": r_hi.tolist(),
    }
    if not np.all(ok):
        intervals["draws_without_gain"] = int(np.count_nonzero(~ok))
    return cov, K_sd, K_rel, intervals
