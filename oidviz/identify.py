"""Closed-loop system identification (paper Sect 3.3, 5.2).

Fits ``x' = A_cl x + E r`` (or ``+ B_cl u``) to sampled states ``x`` and the loop's
input — the reference ``r`` of a tracking loop, or the measured inputs ``u`` — with a
:class:`Structure` saying which entries of ``[A_cl | E]`` are free and which are fixed.

Methods (recorded in the result's ``method`` and ``derivative`` fields):

``"equation_error"``
    Ordinary least squares of estimated state derivatives on the regressors, row by
    row over the free entries (SIDPAC ``lesq``). Derivatives by ``"central"``
    differences, ``"savgol"`` (Savitzky–Golay) or ``"exact"`` (the caller supplies
    ``xdot``). Unbiased only when the regressors are noise free: with measurement
    noise on ``x`` the estimate is biased towards zero (errors in variables).
``"discrete"``
    Least squares ``x[k+1] = Φ x[k] + Γ r[k]``, converted to continuous time with the
    matrix logarithm of ``[[Φ, Γ], [0, I]]``; exact for zero-order-hold data. The
    structure is imposed afterwards by setting the fixed entries (``structure_imposed =
    "projected"``).
``"output_error"`` (default)
    Simulate the structured model and fit its free parameters and each segment's
    initial state to the measured states by nonlinear least squares, starting from the
    equation-error estimate (SIDPAC ``oe``); the residual weights are re-estimated once
    (maximum likelihood for an unknown diagonal noise covariance).

Several segments may be stacked: derivatives and one-step pairs are formed within a
segment only, and output error simulates each segment from its own initial state, so
nothing is differenced across a join.

References
----------
Klein & Morelli 2006, *Aircraft System Identification* (SIDPAC), ch. 5 (equation error,
coloured-residual covariance correction) and ch. 6 (output error).
Faruque et al. 2018, Sect 3.3, 5.2.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from scipy import optimize, signal

from oidviz.control import discretize, simulate

__all__ = [
    "Structure",
    "IdentificationResult",
    "ValidationResult",
    "identify",
    "validate",
    "fit_percent",
    "microquad_closed_loop_structure",
    "eq3_structure",
    "METHODS",
    "DERIVATIVES",
]

METHODS = ("output_error", "equation_error", "discrete")
DERIVATIVES = ("savgol", "central", "exact")


@dataclass(frozen=True)
class Structure:
    """Which entries of ``[A_cl | E]`` are estimated and the values of the others.

    Attributes
    ----------
    free : ndarray of bool, shape (n, n + m)
        True where the entry is a free parameter.
    value : ndarray, shape (n, n + m)
        Values of the fixed entries (entries under ``free`` are starting values only).
    names : ndarray of str, shape (n, n + m)
        A name per entry (e.g. ``"M_q"``); free parameters are reported under these names.
    """

    free: np.ndarray
    value: np.ndarray
    names: np.ndarray

    def __post_init__(self) -> None:
        free = np.asarray(self.free, bool)
        value = np.asarray(self.value, float)
        if free.ndim != 2 or free.shape != value.shape or free.shape[1] <= free.shape[0] - 1:
            raise ValueError(
                f"structure: free {free.shape} and value {value.shape} must be the "
                "same (n, n + m) shape"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError("structure: value contains NaN or Inf")
        names = np.asarray(self.names, dtype=object) if self.names is not None else None
        if names is None or names.shape != free.shape:
            n = free.shape[0]
            names = np.array(
                [
                    [f"a[{i},{j}]" if j < n else f"e[{i},{j - n}]" for j in range(free.shape[1])]
                    for i in range(n)
                ],
                dtype=object,
            )
        object.__setattr__(self, "free", free)
        object.__setattr__(self, "value", value)
        object.__setattr__(self, "names", names)

    @property
    def n(self) -> int:
        return self.free.shape[0]

    @property
    def m(self) -> int:
        return self.free.shape[1] - self.free.shape[0]

    @property
    def n_free(self) -> int:
        return int(self.free.sum())

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the free parameters in row-major order."""
        return tuple(str(s) for s in self.names[self.free])

    @classmethod
    def full(cls, n: int, m: int) -> Structure:
        """Every entry of ``[A_cl | E]`` free."""
        return cls(np.ones((n, n + m), bool), np.zeros((n, n + m)), None)

    def matrix(self, theta: np.ndarray) -> np.ndarray:
        """``[A_cl | E]`` with the free entries set to ``theta`` (row-major order)."""
        M = self.value.copy()
        M[self.free] = theta
        return M


def microquad_closed_loop_structure() -> Structure:
    """Structure of the micro-quadrotor tracking loop (Eq 21) with Sect 3.3's free parameters.

    Rows x_i and x are kinematic (x_i' = x − r, x' = u) and θ' = q; in the u row X_u
    and X_q are free (X_θ = −g fixed); the whole q row (M_xi, M_x, M_u, M_q, M_θ) is free
    because the feedback acts there. E = [−1, 0, 0, 0, 0]ᵀ (Eq 16) is fixed. (The paper
    also lists Z_u, which has no row in this 5-state model.)
    """
    value = np.zeros((5, 6))
    value[0, 1] = 1.0
    value[0, 5] = -1.0
    value[1, 2] = 1.0
    value[2, 4] = -9.81
    value[4, 3] = 1.0
    free = np.zeros((5, 6), bool)
    free[2, 2] = free[2, 3] = True
    free[3, :5] = True
    names = np.array([[f"a[{i},{j}]" for j in range(6)] for i in range(5)], dtype=object)
    names[2, 2], names[2, 3] = "X_u", "X_q"
    for j, s in enumerate(("M_xi", "M_x", "M_u", "M_q", "M_theta")):
        names[3, j] = s
    return Structure(free, value, names)


def eq3_structure(g: float = 9.81) -> Structure:
    """The insect's Eq 3 pattern for ``[A | B]``, states [u, w, q, θ], inputs [Φ, β_c, φ_off].

    13 free parameters (X_u, Z_u, Z_w, M_u, M_w, M_q, X_φ, X_φoff, M_β, Z_φ, Z_φoff,
    M_φ, M_φoff as printed in Sect 3.3); A[0,3] = −g and the θ' = q row fixed.

    Eq 3 pairs X_φ with column β_c in row u and M_β with column Φ in row q; we read the
    pattern by parameter name — X_φ in the Φ column, M_β in the β_c column — and keep
    exactly the 13 printed parameters.
    """
    names = np.array([["" for _ in range(7)] for _ in range(4)], dtype=object)
    free = np.zeros((4, 7), bool)
    value = np.zeros((4, 7))
    entries = {
        (0, 0): "X_u",
        (1, 0): "Z_u",
        (1, 1): "Z_w",
        (2, 0): "M_u",
        (2, 1): "M_w",
        (2, 2): "M_q",
        (0, 4): "X_phi",
        (0, 6): "X_phi_off",
        (2, 5): "M_beta",
        (1, 4): "Z_phi",
        (1, 6): "Z_phi_off",
        (2, 4): "M_phi",
        (2, 6): "M_phi_off",
    }
    for (i, j), s in entries.items():
        free[i, j] = True
        names[i, j] = s
    value[0, 3] = -g
    value[3, 2] = 1.0
    for i in range(4):
        for j in range(7):
            if not names[i, j]:
                names[i, j] = f"a[{i},{j}]" if j < 4 else f"b[{i},{j - 4}]"
    return Structure(free, value, names)


@dataclass(frozen=True)
class IdentificationResult:
    """Identified closed-loop model ``x' = A_cl x + E r`` and how well it fits.

    Attributes
    ----------
    A_cl : ndarray, shape (n, n)
    E : ndarray, shape (n, m)
        Input matrix of the loop input (the reference ``r`` or the inputs ``u``).
    theta : ndarray, shape (n_free,)
        Free parameters, in ``param_names`` order.
    std_errors : ndarray, shape (n_free,)
        One-sigma standard errors (coloured-residual corrected for equation error).
    param_names : tuple of str
    r2 : ndarray, shape (n,)
        Coefficient of determination per state (of x' for equation error, of x for
        output error and of x[k+1] for the discrete fit).
    residual_rms : ndarray, shape (n,)
    method, derivative : str
        The method and the derivative estimate used (``derivative`` is ``"none"`` for
        methods that do not difference).
    structure : Structure
    structure_imposed : str
        ``"exact"`` (fit within the structure) or ``"projected"`` (discrete fit).
    n_samples, n_segments : int
    x0 : ndarray, shape (n_segments, n)
        Initial state of each segment (estimated by output error, measured otherwise).
    status : str
        ``"ok"`` or ``"failed"``; ``reason`` says why when not ok.
    details : dict
        Solver statistics (iterations, cost, equation-error start for output error).
    """

    A_cl: np.ndarray
    E: np.ndarray
    theta: np.ndarray
    std_errors: np.ndarray
    param_names: tuple[str, ...]
    r2: np.ndarray
    residual_rms: np.ndarray
    method: str
    derivative: str
    structure: Structure
    structure_imposed: str
    n_samples: int
    n_segments: int
    x0: np.ndarray
    status: str = "ok"
    reason: str = ""
    details: dict = field(default_factory=dict)

    def parameters(self) -> dict[str, tuple[float, float]]:
        """``{name: (value, standard error)}`` of the free parameters."""
        return {
            k: (float(v), float(s))
            for k, v, s in zip(self.param_names, self.theta, self.std_errors, strict=True)
        }


@dataclass(frozen=True)
class ValidationResult:
    """Simulation of an identified model against measured states (Fig 12, 13).

    Attributes
    ----------
    fit_pct : ndarray, shape (n,)
        NRMSE fit per state, % (100 = perfect; MATLAB ``compare``).
    x_sim : ndarray, shape (N, n)
        Simulated states.
    """

    fit_pct: np.ndarray
    x_sim: np.ndarray


# ----------------------------------------------------------------------------- input checks


def _check_segment(t, x, r, k: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sfx = "" if k is None else f"[{k}]"
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    r = np.asarray(r, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t{sfx}: expected a 1-D array of times, got shape {t.shape}")
    if x.ndim != 2 or x.shape[0] != t.size:
        raise ValueError(f"x{sfx}: expected shape ({t.size}, n), got {x.shape}")
    if r.ndim == 1:
        r = r[:, None]
    if r.ndim != 2 or r.shape[0] != t.size:
        raise ValueError(f"r{sfx}: expected shape ({t.size},) or ({t.size}, m), got {r.shape}")
    for name, a in (("t", t), ("x", x), ("r", r)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}{sfx}: contains NaN or Inf")
    if t.size < 3:
        raise ValueError(f"t{sfx}: needs at least 3 samples, got {t.size}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise ValueError(
            f"t{sfx}: must be strictly increasing (first bad index {int(np.argmax(dt <= 0)) + 1})"
        )
    if np.ptp(dt) > 1e-6 * dt.mean():
        raise ValueError(
            f"t{sfx}: must be uniformly sampled (dt ranges {dt.min():.3g}–{dt.max():.3g} s)"
        )
    return t, x, r


def _segments(t, x, r) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    if isinstance(t, (list, tuple)):
        if not (
            isinstance(x, (list, tuple))
            and isinstance(r, (list, tuple))
            and len(t) == len(x) == len(r)
            and len(t) > 0
        ):
            raise ValueError("t, x, r: for several segments pass three lists of equal length")
        segs = [_check_segment(*s, k) for k, s in enumerate(zip(t, x, r, strict=True))]
    else:
        segs = [_check_segment(t, x, r, None)]
    n, m = segs[0][1].shape[1], segs[0][2].shape[1]
    dt0 = np.diff(segs[0][0]).mean()
    for k, (ts, xs, rs) in enumerate(segs):
        if xs.shape[1] != n or rs.shape[1] != m:
            raise ValueError(f"x[{k}], r[{k}]: every segment needs {n} states and {m} inputs")
        if abs(np.diff(ts).mean() - dt0) > 1e-6 * dt0:
            raise ValueError(f"t[{k}]: every segment must share one sample interval")
    return segs


# ----------------------------------------------------------------------------- derivatives


def _derivative(t, x, how: str, savgol_window: int | None) -> tuple[np.ndarray, slice]:
    dt = float(np.diff(t).mean())
    if how == "central":
        xd = (x[2:] - x[:-2]) / (2 * dt)
        return xd, slice(1, -1)
    if how == "savgol":
        N = x.shape[0]
        w = savgol_window or 7
        w = min(w, N if N % 2 else N - 1)
        if w < 5:
            raise ValueError(f"t: segment of {N} samples too short for a Savitzky–Golay derivative")
        xd = signal.savgol_filter(x, w, 3, deriv=1, delta=dt, axis=0, mode="interp")
        return xd, slice(0, None)
    raise ValueError(f"derivative: unknown method '{how}'; choose one of {DERIVATIVES}")


# ----------------------------------------------------------------------------- least squares


def _coloured_cov(Z: np.ndarray, v: np.ndarray, max_lag: int | None = None) -> np.ndarray:
    """Parameter covariance with SIDPAC's correction for coloured residuals.

    ``Cov = (ZᵀZ)⁻¹ [Σ_i Σ_j z_i R_vv(i−j) z_jᵀ] (ZᵀZ)⁻¹`` with the sample autocorrelation
    ``R_vv`` (Klein & Morelli 2006, Eq 5.65); reduces to σ²(ZᵀZ)⁻¹ for white residuals.
    The double sum is ``Zᵀ T Z`` with the banded Toeplitz ``T_ij = R_vv(|i − j|)``
    (``|i − j| ≤ L``): ``T Z`` is one FFT convolution per column, and ``R_vv`` one FFT
    autocorrelation (equal to the direct sums to rounding; tested).
    """
    N = v.size
    L = min(N - 1, max_lag if max_lag is not None else max(10, min(N // 4, 400)))
    vc = v - v.mean()
    nfft = int(2 ** np.ceil(np.log2(2 * N)))
    fv = np.fft.rfft(vc, nfft)
    R = np.fft.irfft(fv.conj() * fv, nfft)[: L + 1] / N
    R[0] = vc @ vc / N
    R[1:] = np.where(np.abs(R[1:]) < 1e-12 * abs(R[0]), 0.0, R[1:])
    kernel = np.concatenate([R[:0:-1], R])  # R(|k|), k = −L … L
    TZ = signal.fftconvolve(Z, kernel[:, None], mode="same", axes=0)
    middle = Z.T @ TZ
    middle = 0.5 * (middle + middle.T)
    G = np.linalg.pinv(Z.T @ Z)
    cov = G @ middle @ G
    # A truncated autocorrelation sum can go slightly indefinite; fall back to white.
    white = (v @ v) / max(N - Z.shape[1], 1) * G
    d = np.diag(cov)
    return np.where(d > 0, d, np.diag(white))


def _row_lstsq(Z, y, name_row: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if Z.shape[0] <= Z.shape[1]:
        raise ValueError(
            f"x: {Z.shape[0]} samples for {Z.shape[1]} free parameters in row "
            f"{name_row}; need more samples than parameters"
        )
    if Z.shape[1] == 0:
        return np.zeros(0), y, np.zeros(0)
    scale = np.linalg.norm(Z, axis=0)
    if np.any(scale == 0):
        raise ValueError(
            f"x, r: a regressor of row {name_row} is identically zero "
            "(rank-deficient regressors; the data do not excite that parameter)"
        )
    theta_s, _, rank, sv = np.linalg.lstsq(Z / scale, y, rcond=None)
    if rank < Z.shape[1] or sv[-1] < 1e-10 * sv[0]:
        raise ValueError(
            f"x, r: regressors of row {name_row} are rank-deficient (rank {rank} "
            f"of {Z.shape[1]}, condition {sv[0] / max(sv[-1], 1e-300):.2g}); the "
            "data do not excite every free parameter"
        )
    theta = theta_s / scale
    v = y - Z @ theta
    return theta, v, _coloured_cov(Z, v)


def _equation_error(segs, structure: Structure, how: str, xdot, savgol_window):
    n = structure.n
    Y, Zs = [], []
    for k, (ts, xs, rs) in enumerate(segs):
        if how == "exact":
            if xdot is None:
                raise ValueError("xdot: derivative='exact' needs the caller's state derivatives")
            xd = xdot[k] if isinstance(xdot, (list, tuple)) else xdot
            xd = np.asarray(xd, float)
            if xd.shape != xs.shape or not np.all(np.isfinite(xd)):
                raise ValueError(f"xdot: expected finite array of shape {xs.shape}")
            sl = slice(0, None)
        else:
            xd, sl = _derivative(ts, xs, how, savgol_window)
        Y.append(xd)
        Zs.append(np.hstack([xs, rs])[sl])
    Y = np.vstack(Y)
    Z = np.vstack(Zs)
    theta = np.zeros(structure.n_free)
    var = np.zeros(structure.n_free)
    resid = np.zeros_like(Y)
    pos = 0
    for i in range(n):
        fr = structure.free[i]
        y = Y[:, i] - Z[:, ~fr] @ structure.value[i, ~fr]
        th, v, vr = _row_lstsq(Z[:, fr], y, f"'{i}'")
        theta[pos : pos + th.size] = th
        var[pos : pos + th.size] = vr
        resid[:, i] = v
        pos += th.size
    ss_tot = ((Y - Y.mean(0)) ** 2).sum(0)
    r2 = 1 - (resid**2).sum(0) / np.where(ss_tot > 0, ss_tot, np.inf)
    return theta, np.sqrt(var), r2, np.sqrt((resid**2).mean(0)), Z.shape[0]


def _discrete(segs, structure: Structure):
    n, m = structure.n, structure.m
    dt = float(np.diff(segs[0][0]).mean())
    Zs = np.vstack([np.hstack([xs[:-1], rs[:-1]]) for _, xs, rs in segs])
    Ys = np.vstack([xs[1:] for _, xs, _ in segs])
    if Zs.shape[0] <= n + m:
        raise ValueError(
            f"x: {Zs.shape[0]} sample pairs for {n + m} parameters per row; "
            "need more samples than parameters"
        )
    scale = np.linalg.norm(Zs, axis=0)
    if np.any(scale == 0):
        raise ValueError("x, r: a regressor is identically zero (rank-deficient regressors)")
    Th_s, _, rank, sv = np.linalg.lstsq(Zs / scale, Ys, rcond=None)
    if rank < n + m or sv[-1] < 1e-12 * sv[0]:
        raise ValueError(
            f"x, r: regressors are rank-deficient (rank {rank} of {n + m}); the data "
            "do not excite every state and input"
        )
    Th = (Th_s / scale[:, None]).T  # (n, n+m) = [Φ Γ]
    resid = Ys - Zs @ Th.T
    M = np.eye(n + m)
    M[:n] = Th
    L = sla.logm(M)
    err = float(np.linalg.norm(sla.expm(L) - M) / np.linalg.norm(M))
    if np.abs(L.imag).max() > 1e-6 * max(np.abs(L.real).max(), 1.0):
        raise ValueError(
            "x: the identified discrete-time model has no real matrix logarithm "
            "(an eigenvalue on the negative real axis); the sample rate is too low "
            "or the data too noisy for the discrete method"
        )
    C = L.real[:n] / dt
    G = np.linalg.pinv(Zs.T @ Zs)
    s2 = (resid**2).sum(0) / max(Zs.shape[0] - n - m, 1)
    std_disc = np.sqrt(np.outer(s2, np.diag(G)))  # per entry of [Φ Γ]
    C_proj = np.where(structure.free, C, structure.value)
    theta = C_proj[structure.free]
    std = (std_disc / dt)[structure.free]  # first order: σ(A) ≈ σ(Φ)/dt
    ss_tot = ((Ys - Ys.mean(0)) ** 2).sum(0)
    r2 = 1 - (resid**2).sum(0) / np.where(ss_tot > 0, ss_tot, np.inf)
    return theta, std, r2, np.sqrt((resid**2).mean(0)), Zs.shape[0], float(err)


def _simulate_segments(M, n, segs, x0s) -> list[np.ndarray]:
    """:func:`oidviz.control.simulate` of every segment ``(ts, _, rs)`` under one model
    ``M = [A B]``, from initial states ``x0s``.

    The output-error residual simulates the same ``(A, B)`` on every chunk of the data, so
    the ZOH discretisation (:func:`oidviz.control.discretize`) and the modal decomposition
    are made once per sample interval, and chunks of equal length are filtered together
    (one first-order recursion per mode, as ``simulate`` runs it per chunk).
    """
    A, B = M[:, :n], M[:, n:]
    out: list[np.ndarray | None] = [None] * len(segs)
    groups: dict[tuple[float, int], list[int]] = {}
    for k, (ts, _, _) in enumerate(segs):
        dt = float(np.mean(np.diff(ts)))  # chunks of one recording share it to ~1e-16
        groups.setdefault((round(dt, 12), ts.size), []).append(k)
    for (_, N), idx in groups.items():
        dt = float(np.mean(np.diff(segs[idx[0]][0])))
        Phi, Gam = discretize(A, B, dt)
        lam, V = np.linalg.eig(Phi)
        if N < 2 or np.linalg.cond(V) > 1e8:  # near-defective: simulate() per chunk
            for k in idx:
                ts, _, rs = segs[k]
                out[k] = simulate(A, B, ts, rs, x0s[k]).x
            continue
        Vinv = np.linalg.inv(V)
        U = np.stack([np.asarray(segs[k][2], float).reshape(N, -1)[:-1] for k in idx])
        X0 = np.stack([np.asarray(x0s[k], float) for k in idx])  # (S, n)
        wz = (U @ Gam.T) @ Vinv.T  # (S, N-1, n) modal forcing
        z0 = X0 @ Vinv.T  # (S, n)
        z = np.empty((len(idx), N, n), dtype=complex)
        z[:, 0] = z0
        for i, li in enumerate(lam):
            zi, _ = signal.lfilter(
                [1.0], [1.0, -li], wz[:, :, i], axis=1, zi=(li * z0[:, i])[:, None]
            )
            z[:, 1:, i] = zi
        X = (z @ V.T).real
        for j, k in enumerate(idx):
            out[k] = X[j]
    return out


def _chunks(segs, chunk_samples: int | None):
    """Split segments into windows of about ``chunk_samples`` samples (≥ 20)."""
    out = []
    for ts, xs, rs in segs:
        N = ts.size
        L = chunk_samples or max(20, N // 40)
        if N < 2 * L:
            out.append((ts, xs, rs))
            continue
        for a in range(0, N - L // 2, L):
            b = min(N, a + L + 1) if N - (a + L) >= L // 2 else N
            out.append((ts[a:b], xs[a:b], rs[a:b]))
            if b == N:
                break
    return out


def _output_error(
    segs, structure: Structure, theta0, estimate_x0: bool, max_nfev: int, passes: int = 2
):
    n = structure.n
    nseg = len(segs)
    x_all = np.vstack([xs for _, xs, _ in segs])
    w = x_all.std(0)
    w = np.where(w > 0, w, 1.0)
    x0_meas = np.array([xs[0] for _, xs, _ in segs])
    x0_scale = np.where(w > 0, w, 1.0)

    def unpack(p):
        th = p[: structure.n_free]
        if estimate_x0:
            x0 = x0_meas + p[structure.n_free :].reshape(nseg, n) * x0_scale
        else:
            x0 = x0_meas
        return th, x0

    def residual(p, weights):
        th, x0 = unpack(p)
        M = structure.matrix(th)
        sims = _simulate_segments(M, n, segs, x0)
        out = [((xh - xs) / weights).ravel() for xh, (_, xs, _) in zip(sims, segs, strict=True)]
        res = np.concatenate(out)
        if not np.all(np.isfinite(res)):
            return np.full(res.shape, 1e6)
        return res

    p = np.concatenate([theta0, np.zeros(nseg * n if estimate_x0 else 0)])
    nfev = 0
    weights = w
    sol = None
    for _ in range(passes):
        sol = optimize.least_squares(
            residual,
            p,
            args=(weights,),
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-12,
        )
        nfev += sol.nfev
        p = sol.x
        rr = sol.fun.reshape(-1, n) * weights
        new_w = np.sqrt((rr**2).mean(0))
        weights = np.where(new_w > 1e-12 * w, new_w, 1e-12 * w)
    th, x0 = unpack(p)
    J = sol.jac
    dof = max(J.shape[0] - J.shape[1], 1)
    s2 = (sol.fun @ sol.fun) / dof
    try:
        cov = s2 * np.linalg.pinv(J.T @ J)
        std = np.sqrt(np.clip(np.diag(cov)[: structure.n_free], 0, None))
    except np.linalg.LinAlgError:
        std = np.full(structure.n_free, np.nan)
    rr = sol.fun.reshape(-1, n) * weights
    ss_tot = ((x_all - x_all.mean(0)) ** 2).sum(0)
    r2 = 1 - (rr**2).sum(0) / np.where(ss_tot > 0, ss_tot, np.inf)
    det = {
        "nfev": int(nfev),
        "cost": float(sol.cost),
        "optimizer_status": int(sol.status),
        "optimizer_message": str(sol.message),
    }
    ok = sol.status > 0
    return th, std, r2, np.sqrt((rr**2).mean(0)), x0, det, ok


def identify(
    t,
    x,
    r,
    structure: Structure | None = None,
    method: str = "output_error",
    derivative: str = "savgol",
    xdot=None,
    savgol_window: int | None = None,
    estimate_x0: bool = True,
    max_nfev: int = 200,
    chunk_samples: int | None = None,
) -> IdentificationResult:
    """Identify ``x' = A_cl x + E r`` from sampled data.

    Parameters
    ----------
    t : array_like, shape (N,), or list of such arrays (segments)
        Uniform sample times, s.
    x : array_like, shape (N, n), or list
        Measured states.
    r : array_like, shape (N,) or (N, m), or list
        Loop input (reference or measured inputs), held between samples.
    structure : Structure, optional
        Free and fixed entries of ``[A_cl | E]``; all free by default.
    method : {"output_error", "equation_error", "discrete"}
    derivative : {"savgol", "central", "exact"}
        Derivative estimate for equation error (and for the output-error start).
    xdot : array_like, optional
        Caller's state derivatives for ``derivative="exact"``.
    savgol_window : int, optional
        Savitzky–Golay window in samples (odd; default 7).
    estimate_x0 : bool
        Output error: estimate each segment's initial state (else use the measured one).
    max_nfev : int
        Output error: limit on residual evaluations per pass.
    chunk_samples : int, optional
        Output error: window length of the short-horizon first stage (default N/40,
        at least 20 samples).

    Returns
    -------
    IdentificationResult

    Raises
    ------
    ValueError
        Wrong shapes, NaN/Inf, non-monotonic or non-uniform ``t``, fewer samples than
        parameters, rank-deficient regressors, or an unknown method; the message names
        the argument.

    References
    ----------
    Faruque et al. 2018, Sect 3.3, 5.2.1; Klein & Morelli 2006, ch. 5–6.

    Examples
    --------
    The micro-quadrotor loop (Eq 21) under the Eq 19 LQR gain, driven by the Fig 7 square
    wave at 100 Hz and sampled without noise: the discrete fit is exact for such
    zero-order-hold data.

    >>> import numpy as np
    >>> import oidviz as oid
    >>> plant = oid.microquad_position()
    >>> K, _ = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> t = oid.time_vector(40.0)
    >>> r = oid.square_wave_reference(t)
    >>> x = oid.simulate_closed_loop(plant.A, plant.B, K, t, r).x
    >>> res = oid.identify(
    ...     t, x, r, structure=oid.microquad_closed_loop_structure(), method="discrete"
    ... )
    >>> res.status, res.method
    ('ok', 'discrete')
    >>> A_cl = oid.closed_loop(plant.A, plant.B, K)
    >>> bool(np.allclose(res.A_cl, A_cl, atol=1e-8)), res.E.ravel().tolist()
    (True, [-1.0, 0.0, 0.0, 0.0, 0.0])
    >>> res.A_cl[3].round(2).tolist()  # the q row, where the feedback acts
    [35.67, 73.33, 37.74, -18.96, -143.91]

    (Eq 21 prints 35.67, 73.33, 37.68, −18.95, −143.7, from the rounded Eq 20 gain.)
    """
    if method not in METHODS:
        raise ValueError(f"method: unknown '{method}'; choose one of {METHODS}")
    if derivative not in DERIVATIVES:
        raise ValueError(f"derivative: unknown '{derivative}'; choose one of {DERIVATIVES}")
    segs = _segments(t, x, r)
    n, m = segs[0][1].shape[1], segs[0][2].shape[1]
    if structure is None:
        structure = Structure.full(n, m)
    if (structure.n, structure.m) != (n, m):
        raise ValueError(
            f"structure: built for n={structure.n}, m={structure.m} but the data "
            f"have n={n} states and m={m} inputs"
        )
    n_samples = sum(s[0].size for s in segs)
    x0_meas = np.array([xs[0] for _, xs, _ in segs])
    details: dict = {}
    status, reason = "ok", ""
    if method == "discrete":
        theta, std, r2, rms, _, logm_err = _discrete(segs, structure)
        deriv_used, imposed, x0 = "none", "projected", x0_meas
        details["logm_error_estimate"] = logm_err
    else:
        theta, std, r2, rms, _ = _equation_error(segs, structure, derivative, xdot, savgol_window)
        deriv_used, imposed, x0 = derivative, "exact", x0_meas
        if method == "output_error":
            details["equation_error_start"] = theta.copy()
            # Stage 1, short horizons: the equation-error start is biased and may be
            # unstable, and a long simulation of an unstable model overflows, leaving the
            # optimiser no gradient. Windows that restart from the measured state bound
            # the divergence (multiple shooting); stage 2 fits the full horizon from there.
            chunks = _chunks(segs, chunk_samples)
            if len(chunks) > len(segs):
                theta, *_rest, det1, _ = _output_error(
                    chunks, structure, theta, False, max_nfev, passes=1
                )
                details["short_horizon_stage"] = {"windows": len(chunks), "nfev": det1["nfev"]}
            theta, std, r2, rms, x0, det, ok = _output_error(
                segs, structure, theta, estimate_x0, max_nfev
            )
            details.update(det)
            if not ok:
                status = "failed"
                reason = f"output-error optimiser did not converge: {det['optimizer_message']}"
    M = structure.matrix(theta)
    return IdentificationResult(
        A_cl=M[:, :n],
        E=M[:, n:],
        theta=theta,
        std_errors=std,
        param_names=structure.param_names,
        r2=r2,
        residual_rms=rms,
        method=method,
        derivative=deriv_used,
        structure=structure,
        structure_imposed=imposed,
        n_samples=n_samples,
        n_segments=len(segs),
        x0=x0,
        status=status,
        reason=reason,
        details=details,
    )


def fit_percent(x: np.ndarray, x_sim: np.ndarray) -> np.ndarray:
    """NRMSE fit per column, %: ``100 (1 − ‖x − x̂‖ / ‖x − mean(x)‖)`` (MATLAB ``compare``)."""
    x = np.asarray(x, float)
    x_sim = np.asarray(x_sim, float)
    den = np.linalg.norm(x - x.mean(0), axis=0)
    num = np.linalg.norm(x - x_sim, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, 100.0 * (1.0 - num / den), np.nan)


def validate(A_cl, E, t, x, r, x0=None) -> ValidationResult:
    """Simulate an identified model against measured states (paper Fig 12).

    Parameters
    ----------
    A_cl : array_like, shape (n, n)
    E : array_like, shape (n, m)
        The identified closed-loop model ``x' = A_cl x + E r``.
    t : array_like, shape (N,)
        Uniform sample times, s.
    x : array_like, shape (N, n)
        Measured states, best from another experiment than the fit (Fig 12 uses a noisy
        chirp where the fit used a square wave).
    r : array_like, shape (N,) or (N, m)
        Loop input, held between samples.
    x0 : array_like, shape (n,), optional
        Initial state of the simulation; default the measured ``x[0]``.

    Returns
    -------
    ValidationResult
        NRMSE fit per state (:func:`fit_percent`) and the simulated states.

    Examples
    --------
    The exact micro-quadrotor loop (Eq 21) checked on the Fig 12 noisy chirp:

    >>> import numpy as np
    >>> import oidviz as oid
    >>> from oidviz.control import noisy_chirp_reference
    >>> plant = oid.microquad_position()
    >>> K, _ = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> A_cl, E = oid.closed_loop(plant.A, plant.B, K), oid.position_tracking_E()
    >>> t = oid.time_vector(30.0)
    >>> r = noisy_chirp_reference(t, seed=1)
    >>> x = oid.simulate_closed_loop(plant.A, plant.B, K, t, r).x
    >>> oid.validate(A_cl, E, t, x, r).fit_pct.round(6).tolist()
    [100.0, 100.0, 100.0, 100.0, 100.0]
    """
    t, x, r = _check_segment(t, x, r, None)
    x0 = x[0] if x0 is None else np.asarray(x0, float)
    x_sim = simulate(A_cl, E, t, r, x0).x
    return ValidationResult(fit_pct=fit_percent(x, x_sim), x_sim=x_sim)
