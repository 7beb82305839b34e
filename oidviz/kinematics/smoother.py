"""Body states from the plant model: a Kalman filter and Rauch–Tung–Striebel smoother.

Instead of Savitzky–Golay derivatives of the tracked positions
(:func:`oidviz.kinematics.body_kinematics`), :func:`smooth_body_states` estimates the
longitudinal states ``[u, w, q, θ]`` of a frame range from the raw tracked pose (arc length
along the track, height, body pitch), the measured wing inputs and the Eq 26 plant, with a
Kalman filter (Kalman 1960) and the fixed-interval smoother of Rauch, Tung & Striebel (1965).

Model (continuous time, discretised exactly at the sample interval ``Δ``, inputs held)
-------------------------------------------------------------------------------------
State ``z`` (18): ``x = [u, w, q, θ]`` (perturbations, Eq 26), arc length ``s`` and height
``h`` (m), the constant trims ``U0, W0, Θ0`` (forward speed m/s, vertical speed m/s positive
down, pitch rad), a constant input-trim forcing ``d = [d_u, d_w, d_q]`` on ``u', w', q'``
(m/s², m/s², rad/s²: the inputs are perturbations about an unknown reference), the
tracking errors ``e = [e_s, e_h, e_θ]`` (m, m, rad) and the disturbance accelerations
``g = [g_u, g_w, g_q]`` (m/s², m/s², rad/s²)::

    x' = A x + B u_meas + [d + g + ν; 0]       ν white, intensity σ_in² B₃B₃ᵀ
    s' = U0 + u,   h' = −(W0 + w),   U0' = W0' = Θ0' = 0,   d' = 0
    g' = −g / τ_g + white                       (AR(1), τ_g = 25 ms, stationary RMS σ_g)
    e' = −e / τ + white                         (AR(1), stationary RMS c·σ·√(1 − w))
    y = [s + e_s, h + e_h, Θ0 + θ + e_θ] + white (RMS c·σ·√w)

``ν`` is the error of the measured inputs pushed through the plant (``B₃``: the first
three rows of ``B``; white at the sample rate, ``σ_in/√Δ`` rad RMS per sample); it is
white noise on all three accelerations. ``g`` are gusts and internal disturbances: in
closed loop they are the larger part of the forcing and the feedback cancels most of them.
White disturbances with the tracking noise fixed at the noise model's level give, on a
noise-free synthetic trial, 100× the pitch error of the Savitzky–Golay states; with AR(1)
disturbances and the fitted scale ``c`` the two are comparable there
(``benchmarks/bench_smoother.py``). The tracking errors follow :mod:`oidviz.noise_model` (Fontaine
et al. 2009 magnitudes ``σ``, 25 ms correlation time, white share ``w`` = 2 %) times one
scale ``c``. The trims and ``d`` have wide Gaussian priors around data-driven means; only
trim + perturbation is identified (a constant offset of ``x`` is absorbed by the trims and
``d``), and that sum is what is returned.

Noise intensities ``(σ_gu, σ_gw, σ_gq, σ_in)`` and ``c``: by default their logarithms are
fitted by maximising the exact Gaussian likelihood of the Kalman innovations
(prediction-error decomposition; L-BFGS-B, ≤ 60 iterations, from
:data:`PROCESS_NOISE_START` and ``c = 1``; bounds a factor ``e^±6`` around the start,
``c`` in [1e-3, 10]). Each iteration's likelihood and forward-difference gradient come from
one batched filter pass over the 6 settings (18 states, ``m`` samples, a Python loop over
the samples). Cost measured by ``benchmarks/bench_smoother.py``: 17–42 batched passes,
0.4–4 s per 57–70-wingbeat segment at one sample per wingbeat (one shared core; median
~1 s). Pass ``process_noise`` and ``tracking_scale`` to skip the fit (one pass then).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy import linalg, optimize

from oidviz.blas import single_threaded
from oidviz.kinematics.pose_channels import pose_channels
from oidviz.noise_model import (
    TRACK_BODY_RPY_DEG,
    TRACK_POS_RMS_M,
    TRACK_TAU_BODY_S,
    TRACK_WHITE_FRACTION,
)

__all__ = ["GUST_TAU_S", "PROCESS_NOISE_START", "SmoothedStates", "smooth_body_states"]

#: Start of the noise fit, ``(σ_gu, σ_gw, σ_gq, σ_in)``:
#: stationary RMS of the AR(1) disturbance accelerations on u', w' (m/s²), q' (rad/s²), the
#: magnitudes :mod:`oidviz.synth` documents for gusts (0.1–0.3 m/s², 1–2 m/s², 700–1300
#: rad/s², after Whitehead et al. 2015 for q'), and the input error's white-noise intensity
#: (rad·√s) for ~1° RMS per wingbeat (``0.017·√(1/190 Hz)``).
PROCESS_NOISE_START = (0.2, 1.5, 1000.0, 0.017 * math.sqrt(1.0 / 190.0))

_N = 18  # state dimension
_IX, _IS, _IH, _IT, _ID = slice(0, 4), 4, 5, slice(6, 9), slice(9, 12)
_IE, _IG = slice(12, 15), slice(15, 18)
#: Correlation time of the gust/disturbance accelerations (AR(1)), s: ≈ 1/(2π·6 Hz),
#: disturbances of a few Hz (the synthetic generator uses 2–10 Hz band limits).
GUST_TAU_S = 0.025


@dataclass
class SmoothedStates:
    """Output of :func:`smooth_body_states` (SI units: m/s, m/s, rad/s, rad).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Times of the frames ``[i0, i1)`` from frame ``i0``, s.
    x : ndarray, shape (n, 4)
        Smoothed absolute ``[u, w, q, θ]`` (trims added) at every frame of ``[i0, i1)``
        (fixed-interval smoother between samples; frames after the last sample are its
        model prediction).
    sd : ndarray, shape (n, 4)
        Posterior SDs of ``x``.
    t_samples : ndarray, shape (m,)
        Model sample times from frame ``i0``, s (every ``frames_per_sample`` frames).
    frames : ndarray of int, shape (m,)
        Trial frame index of each sample.
    x_samples, sd_samples : ndarray, shape (m, 4)
        Smoothed absolute states and posterior SDs at the samples.
    sd_filter : ndarray, shape (m, 4)
        Posterior SDs of the forward Kalman filter at the samples (≥ ``sd_samples``).
    trims : dict of str -> float
        Smoothed ``U0`` (m/s), ``W0`` (m/s, down), ``theta0`` (rad) and ``d_u``, ``d_w``
        (m/s²), ``d_q`` (rad/s²).
    process_noise : ndarray, shape (4,)
        ``(σ_gu, σ_gw, σ_gq, σ_in)`` used (fitted or given).
    tracking_noise : dict of str -> float
        ``position_sd_m`` (per axis), ``pitch_sd_rad`` (both times ``scale``), ``tau_s``,
        ``white_fraction`` and ``scale`` (``c``, fitted or given).
    log_likelihood : float
        Innovations log-likelihood at ``process_noise``.
    n_likelihood_evals : int
        Filter passes spent fitting the process noise (0 when given).
    frames_per_sample : int
    elapsed_s : float
        Wall time of the call, s.
    notes : list of str
        Warnings (e.g. a noise fit that stopped at its iteration limit).
    """

    t: np.ndarray
    x: np.ndarray
    sd: np.ndarray
    t_samples: np.ndarray
    frames: np.ndarray
    x_samples: np.ndarray
    sd_samples: np.ndarray
    sd_filter: np.ndarray
    trims: dict[str, float]
    process_noise: np.ndarray
    tracking_noise: dict[str, float]
    log_likelihood: float
    n_likelihood_evals: int
    frames_per_sample: int
    elapsed_s: float
    notes: list[str] = field(default_factory=list)


def _as_array(name: str, value: ArrayLike, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` (None = any), else ValueError naming it."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    bad = a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    )
    if bad:
        want = "×".join("N" if s is None else str(s) for s in shape)
        raise ValueError(f"{name}: expected shape ({want}), got {a.shape}")
    return a


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    return v


def _discrete(F, G, Qc_list, dt):
    """Φ = e^{FΔ}, Γ = ∫e^{Fτ}dτ G and Q_d = ∫e^{Fτ} Qc e^{Fᵀτ}dτ per intensity (Van Loan)."""
    n, p = G.shape
    M = np.zeros((n + p, n + p))
    M[:n, :n], M[:n, n:] = F, G
    E = linalg.expm(M * dt)
    Phi, Gam = E[:n, :n], E[:n, n:]
    Qd = []
    for Qc in Qc_list:
        V = np.zeros((2 * n, 2 * n))
        V[:n, :n], V[:n, n:], V[n:, n:] = -F, Qc, F.T
        EV = linalg.expm(V * dt)
        Qd.append(Phi @ EV[:n, n:])
    return Phi, Gam, [0.5 * (q + q.T) for q in Qd]


def _kalman(Phi, Bu, Qd, H, R, y, m0, P0, keep):
    """Forward filter. Returns log-likelihood and (if keep) filtered/predicted moments."""
    m_s = y.shape[0]
    m, P = m0.copy(), P0.copy()
    ll = 0.0
    if keep:
        mf, Pf = np.empty((m_s, _N)), np.empty((m_s, _N, _N))
        mp, Pp = np.empty((m_s, _N)), np.empty((m_s, _N, _N))
    log2pi = math.log(2.0 * math.pi)
    fin = np.isfinite(y)
    hrows = [np.flatnonzero(h) for h in H]
    for k in range(m_s):
        if keep:
            mp[k], Pp[k] = m, P
        # R is diagonal: the channels are processed one at a time (exact, no inverses)
        for i in np.flatnonzero(fin[k]):
            h = H[i]
            nz = hrows[i]
            PHt = P[:, nz] @ h[nz]
            S = h[nz] @ PHt[nz] + R[i]
            if not S > 0:
                return -np.inf, None
            nu = y[k, i] - h[nz] @ m[nz]
            Kg = PHt / S
            m = m + Kg * nu
            P = P - np.outer(Kg, PHt)
            ll -= 0.5 * (nu * nu / S + math.log(S) + log2pi)
        if keep:
            mf[k], Pf[k] = m, P
        m = Phi @ m + Bu[k]
        P = Phi @ P @ Phi.T + Qd
        P = 0.5 * (P + P.T)
    if not keep:
        return ll, None
    return ll, (mf, Pf, mp, Pp)


def _loglik_batch(Phi, Bu, Qd, H, R, y, m0, P0):
    """Innovations log-likelihood of ``b`` noise settings at once.

    ``Qd`` (b, N, N), ``R`` (b, 3), ``P0`` (b, N, N): the same filter as :func:`_kalman`
    with a leading batch axis, so that a finite-difference gradient costs one pass.
    """
    b = Qd.shape[0]
    m = np.broadcast_to(m0, (b, _N)).copy()
    P = P0.copy()
    ll = np.zeros(b)
    log2pi = math.log(2.0 * math.pi)
    fin = np.isfinite(y)
    hrows = [np.flatnonzero(h) for h in H]
    PhiT = Phi.T
    for k in range(y.shape[0]):
        for i in np.flatnonzero(fin[k]):
            nz = hrows[i]
            hv = H[i, nz]
            PHt = P[:, :, nz] @ hv  # (b, N)
            S = PHt[:, nz] @ hv + R[:, i]
            if not np.all(S > 0):
                return np.full(b, -np.inf)
            nu = y[k, i] - m[:, nz] @ hv
            Kg = PHt / S[:, None]
            m += Kg * nu[:, None]
            P -= Kg[:, :, None] * PHt[:, None, :]
            ll -= 0.5 * (nu * nu / S + np.log(S) + log2pi)
        m = m @ PhiT + Bu[k]
        P = Phi @ P @ PhiT + Qd
        P = 0.5 * (P + P.swapaxes(1, 2))
    return ll


@single_threaded
def smooth_body_states(
    fs: float,
    position: ArrayLike,
    q_body: ArrayLike,
    valid: ArrayLike,
    velocity: ArrayLike,
    inputs: ArrayLike,
    f_wingbeat: float,
    A: ArrayLike,
    B: ArrayLike,
    i0: int,
    i1: int,
    *,
    samples_per_wingbeat: int = 1,
    position_sd: float = TRACK_POS_RMS_M / math.sqrt(3.0),
    pitch_sd: float = math.radians(TRACK_BODY_RPY_DEG[1]),
    tau_track: float = TRACK_TAU_BODY_S,
    white_fraction: float = TRACK_WHITE_FRACTION,
    process_noise: ArrayLike | None = None,
    tracking_scale: float | None = None,
    use_inputs: bool = True,
) -> SmoothedStates:
    """Smoothed ``[u, w, q, θ]`` of frames ``[i0, i1)`` from the plant, inputs and raw pose.

    Kalman filter (Kalman 1960, J Basic Eng 82:35) and fixed-interval Rauch–Tung–Striebel
    smoother (Rauch, Tung & Striebel 1965, AIAA J 3:1445) over the model of the module
    docstring, sampled every ``round(fs / (samples_per_wingbeat · f_wingbeat))`` frames from
    ``i0`` with the inputs held (each sample interval's mean of the per-frame inputs).
    Between samples the smoothed moments at every frame are the exact fixed-interval
    smoother's (filter prediction to the frame, corrected by the smoothed next sample).
    Runs with one BLAS thread (:func:`oidviz.blas.single_threaded`: on 18 × 18 matrices
    threads cost more than they give).

    Parameters
    ----------
    fs : float
        Frame rate, Hz.
    position : array_like, shape (N, 3)
        Raw tracked centre-of-mass position in the lab (z up), m.
    q_body : array_like, shape (N, 4)
        Raw tracked body → lab quaternions, scalar-first.
    valid : array_like of bool, shape (N,)
        Tracked frames; invalid (or non-finite) poses are skipped by the filter update.
        Arc length, height and pitch come from
        :func:`oidviz.kinematics.pose_channels.pose_channels` (increments between
        consecutive valid frames).
    velocity : array_like, shape (N, 3)
        Smoothed lab velocity, m/s: only its horizontal direction is used (the track).
    inputs : array_like, shape (N, 3)
        Measured model inputs ``[Φ, β_c, φ_off]`` (rad, Eq 26 sense); NaN frames are left
        out of each interval's mean (an interval with none holds the previous value).
    f_wingbeat : float
        Wingbeat frequency, Hz.
    A, B : array_like, shapes (4, 4), (4, 3)
        The plant (Eq 26, :func:`oidviz.plants.drosophila_hydei`), SI units.
    i0, i1 : int
        Frame range, ``0 <= i0 < i1 <= N``; at least 3 samples.
    samples_per_wingbeat : int
        Model samples per wingbeat (1: the pose is sampled at nearly one wingbeat phase).
    position_sd : float
        Tracking error of the position per axis (RMS), m; default
        :data:`oidviz.noise_model.TRACK_POS_RMS_M` / √3 (Fontaine et al. 2009).
    pitch_sd : float
        Tracking error of body pitch (RMS), rad; default 3.2°
        (:data:`oidviz.noise_model.TRACK_BODY_RPY_DEG`).
    tau_track : float
        Correlation time of the tracking error, s (default 25 ms).
    white_fraction : float
        Share of the tracking-error variance that is white, in (0, 1) (default 2 %).
    process_noise : array_like, shape (4,), optional
        ``(σ_gu, σ_gw, σ_gq, σ_in)``: stationary RMS of the AR(1) disturbances on ``u'``
        (m/s²), ``w'`` (m/s²), ``q'`` (rad/s²), and the white-noise intensity of the input
        error pushed through ``B`` (rad·√s). None (default): fitted by maximum likelihood
        of the innovations (module docstring: method and cost).
    tracking_scale : float, optional
        Factor ``c`` on all three tracking-error SDs (``position_sd``, ``pitch_sd``).
        None (default): fitted with the process noise; 1: the noise model as given.
    use_inputs : bool
        Drive the model with the measured inputs (default). False: the inputs are replaced
        by zeros (their effect is then left to the process noise), for checking how much
        of x̂ comes from the inputs.

    Returns
    -------
    SmoothedStates
        States and SDs at every frame and at the samples, the filter's SDs, trims, the
        process noise used and its log-likelihood.

    Raises
    ------
    ValueError
        An argument of the wrong shape or value (the message names it), or fewer than 3
        samples in the range.
    """
    tic = time.perf_counter()
    fs = _positive("fs", fs)
    f_wb = _positive("f_wingbeat", f_wingbeat)
    pos = _as_array("position", position, (None, 3))
    n_all = pos.shape[0]
    qb = _as_array("q_body", q_body, (n_all, 4))
    try:
        ok = np.asarray(valid)
    except (TypeError, ValueError):
        raise ValueError("valid: not an array") from None
    if ok.shape != (n_all,):
        raise ValueError(f"valid: expected shape ({n_all},), got {ok.shape}")
    ok = ok.astype(bool)
    vel = _as_array("velocity", velocity, (n_all, 3))
    uin = _as_array("inputs", inputs, (n_all, 3))
    A = _as_array("A", A, (4, 4))
    B = _as_array("B", B, (4, 3))
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("A, B: must be finite")
    if not (isinstance(i0, int | np.integer) and isinstance(i1, int | np.integer)):
        raise ValueError(f"i0, i1: must be integers, got {i0!r}, {i1!r}")
    if not (0 <= i0 < i1 <= n_all):
        raise ValueError(f"i0, i1: need 0 <= i0 < i1 <= {n_all}, got {i0}, {i1}")
    if not (isinstance(samples_per_wingbeat, int | np.integer) and samples_per_wingbeat >= 1):
        raise ValueError(
            f"samples_per_wingbeat: must be an integer >= 1, got {samples_per_wingbeat!r}"
        )
    sig_p = _positive("position_sd", position_sd)
    sig_t = _positive("pitch_sd", pitch_sd)
    tau = _positive("tau_track", tau_track)
    wf = float(white_fraction)
    if not (0.0 < wf < 1.0):
        raise ValueError(f"white_fraction: must be in (0, 1), got {white_fraction!r}")
    if process_noise is not None:
        pn = _as_array("process_noise", process_noise, (4,))
        if not (np.all(np.isfinite(pn)) and np.all(pn >= 0)):
            raise ValueError(f"process_noise: must be finite and >= 0, got {pn}")

    dec = max(1, int(round(fs / (samples_per_wingbeat * f_wb))))
    n = i1 - i0
    idx = np.arange(0, n, dec)
    m_s = idx.size
    if m_s < 3:
        raise ValueError(
            f"i0, i1: {n} frames give {m_s} samples at {dec} frames per sample; need >= 3"
        )
    dt = dec / fs
    pose = pose_channels(fs, pos, qb, ok, vel, f_wb, i0, i1)
    y = pose[idx]
    if np.sum(np.all(np.isfinite(y), axis=1)) < 2:
        raise ValueError("valid: fewer than 2 valid samples in the frame range")
    # held inputs: the mean over each sample interval (the last one to i1)
    u_frames = uin[i0:i1] if use_inputs else np.zeros((n, 3))
    edges = np.append(idx, n)
    with np.errstate(invalid="ignore"):
        csum = np.vstack([np.zeros(3), np.cumsum(np.nan_to_num(u_frames), axis=0)])
        cnt = np.concatenate([[0], np.cumsum(np.all(np.isfinite(u_frames), axis=1))])
        nk = (cnt[edges[1:]] - cnt[edges[:-1]])[:, None]
        u_hold = (csum[edges[1:]] - csum[edges[:-1]]) / np.where(nk > 0, nk, 1)
    u_hold[nk[:, 0] == 0] = np.nan
    for k in range(m_s):  # hold the previous value over an interval without inputs
        if not np.all(np.isfinite(u_hold[k])):
            u_hold[k] = u_hold[k - 1] if k else np.nan
    if not np.all(np.isfinite(u_hold)):
        first = np.flatnonzero(np.all(np.isfinite(u_hold), axis=1))
        if first.size == 0:
            raise ValueError("inputs: no finite inputs in the frame range")
        u_hold[: first[0]] = u_hold[first[0]]

    # continuous model
    F = np.zeros((_N, _N))
    F[_IX, _IX] = A
    F[0:3, _ID] = np.eye(3)
    F[0:3, _IG] = np.eye(3)
    F[_IS, 0] = F[_IS, 6] = 1.0
    F[_IH, 1] = F[_IH, 7] = -1.0
    F[_IE, _IE] = -np.eye(3) / tau
    F[_IG, _IG] = -np.eye(3) / GUST_TAU_S
    G = np.zeros((_N, 3))
    G[_IX] = B
    B3 = B[:3]
    Qc_basis = []
    for i in range(3):  # gusts on u', w', q': AR(1) of unit stationary SD
        Q = np.zeros((_N, _N))
        Q[12 + 3 + i, 12 + 3 + i] = 2.0 / GUST_TAU_S
        Qc_basis.append(Q)
    Q = np.zeros((_N, _N))
    Q[0:3, 0:3] = B3 @ B3.T  # input error of unit intensity, through B
    Qc_basis.append(Q)
    sig_e = np.array([sig_p, sig_p, sig_t])
    Q = np.zeros((_N, _N))
    Q[_IE, _IE] = np.diag(2.0 * (1.0 - wf) * sig_e**2 / tau)  # tracking errors, scale 1
    Qc_basis.append(Q)
    H = np.zeros((3, _N))
    H[0, _IS] = H[1, _IH] = 1.0
    H[2, 3] = H[2, 8] = 1.0
    H[0, 12] = H[1, 13] = H[2, 14] = 1.0
    R0 = wf * sig_e**2

    # priors: perturbations and trims wide, the trims centred on the data
    ts = idx / fs
    fin = np.isfinite(y)
    U0 = np.polyfit(ts[fin[:, 0]], y[fin[:, 0], 0], 1)[0] if fin[:, 0].sum() >= 2 else 0.0
    W0 = -np.polyfit(ts[fin[:, 1]], y[fin[:, 1], 1], 1)[0] if fin[:, 1].sum() >= 2 else 0.0
    Th0 = float(np.nanmean(y[:, 2])) if fin[:, 2].any() else 0.0
    m0 = np.zeros(_N)
    m0[6], m0[7], m0[8] = U0, W0, Th0
    m0[4] = y[0, 0] if fin[0, 0] else 0.0
    m0[5] = y[0, 1] if fin[0, 1] else 0.0
    d_sd = np.abs(B3) @ np.full(3, 0.2) + np.abs(A[:3]) @ np.array([0.05, 0.05, 10.0, 0.2])
    sd0 = np.concatenate([
        [0.05, 0.05, 10.0, 0.2],  # u, w (m/s), q (rad/s), θ (rad) perturbations
        [10.0 * sig_p, 10.0 * sig_p],  # s, h at the first sample (m)
        [0.1, 0.1, 0.2],  # U0, W0 (m/s), Θ0 (rad)
        d_sd,  # d (m/s², m/s², rad/s²)
        np.sqrt(1.0 - wf) * sig_e,  # stationary tracking errors at scale 1
        PROCESS_NOISE_START[:3],  # gusts (scaled below by their SDs)
    ])  # fmt: skip
    # work in states scaled by their prior SDs (P0 ~ I): the raw scales span 1e-4 m to
    # 1e4 rad/s², which would leave the covariances numerically singular
    Dg = sd0
    F = F / Dg[:, None] * Dg[None, :]
    G = G / Dg[:, None]
    Qc_basis = [Q / np.outer(Dg, Dg) for Q in Qc_basis]
    H = H * Dg[None, :]
    m0 = m0 / Dg
    Phi, Gam, Qd_basis = _discrete(F, G, Qc_basis, dt)
    Bu = u_hold @ Gam.T
    start = np.log(np.concatenate([PROCESS_NOISE_START, [1.0]]))

    def model_of(th):
        """Q_d, R, P0 for θ = (σ_gu, σ_gw, σ_gq, σ_in, tracking scale c)."""
        Qd = sum(th[i] ** 2 * Qd_basis[i] for i in range(5))
        P0 = np.ones(_N)
        P0[_IE] = th[4] ** 2
        P0[_IG] = (th[:3] / np.asarray(PROCESS_NOISE_START[:3])) ** 2
        return Qd, R0 * th[4] ** 2, np.diag(P0)

    theta = np.exp(start)
    free = np.zeros(5, bool)
    if process_noise is None:
        free[:4] = True
    else:
        theta[:4] = pn
    if tracking_scale is None:
        free[4] = True
    else:
        theta[4] = _positive("tracking_scale", tracking_scale)
    n_eval = 0
    notes: list[str] = []
    if np.any(free):
        nf = int(free.sum())
        step = 1e-4

        def nll(lg):
            """−log-likelihood and its forward-difference gradient, in one batched pass."""
            nonlocal n_eval
            n_eval += 1
            pts = np.vstack([lg, lg + step * np.eye(nf)])
            mods = []
            for q in pts:
                th = theta.copy()
                th[free] = np.exp(q)
                mods.append(model_of(th))
            Qd, R, P0 = (np.array(v) for v in zip(*mods, strict=True))
            ll = _loglik_batch(Phi, Bu, Qd, H, R, y, m0, P0)
            if not np.all(np.isfinite(ll)):
                return 1e300, np.zeros(nf)
            return -ll[0], -(ll[1:] - ll[0]) / step

        lo = np.concatenate([start[:4] - 6.0, [math.log(1e-3)]])[free]
        hi = np.concatenate([start[:4] + 6.0, [math.log(10.0)]])[free]
        opt = optimize.minimize(
            nll, np.log(theta[free]), jac=True, method="L-BFGS-B",
            bounds=list(zip(lo, hi, strict=True)), options={"maxiter": 60},
        )  # fmt: skip
        theta[free] = np.exp(opt.x)
        if not opt.success:
            notes.append(f"noise fit: {opt.message}")
    pn = theta[:4]
    Qd, R, P0 = model_of(theta)
    ll, mom = _kalman(Phi, Bu, Qd, H, R, y, m0, P0, keep=True)
    if mom is None:
        raise ValueError("process_noise: the filter's innovation covariance is singular")
    mf, Pf, mp, Pp = mom
    # RTS backward pass
    ms, Ps = mf.copy(), Pf.copy()
    Jk = np.empty((m_s, _N, _N))
    for k in range(m_s - 2, -1, -1):
        C = Pf[k] @ Phi.T
        J = np.linalg.solve(Pp[k + 1], C.T).T
        Jk[k] = J
        ms[k] = mf[k] + J @ (ms[k + 1] - mp[k + 1])
        Ps[k] = Pf[k] + J @ (Ps[k + 1] - Pp[k + 1]) @ J.T
        Ps[k] = 0.5 * (Ps[k] + Ps[k].T)

    # absolute states: [u + U0, w + W0, q, θ + Θ0]
    M = np.zeros((4, _N))
    M[:, _IX] = np.eye(4)
    M[0, 6] = M[1, 7] = M[3, 8] = 1.0
    M = M * Dg[None, :]

    def absolute(mm, PP):
        var = np.sum((M @ PP) * M, axis=-1)  # diag(M P Mᵀ)
        return mm @ M.T, np.sqrt(np.maximum(var, 0.0))

    xs, sds = absolute(ms, Ps)
    _, sdf = absolute(mf, Pf)

    # every frame: propagate over j = 0..dec-1 frames (Φ_j, Γ_j, Q_j by recursion)
    Qc = sum(theta[i] ** 2 * Qc_basis[i] for i in range(5))
    Phi1, Gam1, Q1 = _discrete(F, G, [Qc], 1.0 / fs)
    Q1 = Q1[0]
    Phis, Gams, Qs = [np.eye(_N)], [np.zeros((_N, 3))], [np.zeros((_N, _N))]
    for _ in range(1, dec + 1):
        Phis.append(Phi1 @ Phis[-1])
        Gams.append(Phi1 @ Gams[-1] + Gam1)
        Qs.append(Phi1 @ Qs[-1] @ Phi1.T + Q1)
    Phis, Gams, Qs = np.array(Phis), np.array(Gams), np.array(Qs)
    x_fr = np.empty((n, 4))
    sd_fr = np.empty((n, 4))
    k_of = np.arange(n) // dec
    j_of = np.arange(n) % dec
    inner = k_of < m_s - 1
    kk, jj = k_of[inner], j_of[inner]
    Ph = Phis[jj]
    mt = (Ph @ mf[kk][..., None] + Gams[jj] @ u_hold[kk][..., None])[..., 0]
    Pt = Ph @ Pf[kk] @ Ph.swapaxes(1, 2) + Qs[jj]
    Cn = Pt @ Phis[dec - jj].swapaxes(1, 2)  # Cov(z_t, z_{k+1}) under the filter
    Jt = np.linalg.solve(Pp[kk + 1], Cn.swapaxes(1, 2)).swapaxes(1, 2)
    mst = mt + (Jt @ (ms[kk + 1] - mp[kk + 1])[..., None])[..., 0]
    Pst = Pt + Jt @ (Ps[kk + 1] - Pp[kk + 1]) @ Jt.swapaxes(1, 2)
    x_fr[inner], sd_fr[inner] = absolute(mst, Pst)
    last = ~inner  # from the last sample on: the model's prediction from it
    jj = j_of[last]
    mt = Phis[jj] @ ms[-1] + Gams[jj] @ u_hold[-1]
    Pt = Phis[jj] @ Ps[-1] @ Phis[jj].swapaxes(1, 2) + Qs[jj]
    x_fr[last], sd_fr[last] = absolute(mt, Pt)
    x_fr[idx], sd_fr[idx] = xs, sds  # exact at the samples

    trims = dict(zip(["U0", "W0", "theta0", "d_u", "d_w", "d_q"],
                     (float(v) for v in (ms[0] * Dg)[6:12]), strict=True))  # fmt: skip
    return SmoothedStates(
        t=np.arange(n) / fs,
        x=x_fr,
        sd=sd_fr,
        t_samples=ts,
        frames=i0 + idx,
        x_samples=xs,
        sd_samples=sds,
        sd_filter=sdf,
        trims=trims,
        process_noise=np.asarray(pn, float),
        tracking_noise={
            "position_sd_m": sig_p * theta[4],
            "pitch_sd_rad": sig_t * theta[4],
            "scale": float(theta[4]),
            "tau_s": tau,
            "white_fraction": wf,
        },
        log_likelihood=float(ll),
        n_likelihood_evals=n_eval,
        frames_per_sample=dec,
        elapsed_s=time.perf_counter() - tic,
        notes=notes,
    )
