"""The estimators behind :func:`oidviz.identify.identify`: equation error, discrete, output error.

Input checks and segment splitting, state-derivative estimates, row-wise least squares
with the coloured-residual covariance (Klein & Morelli 2006, Eq 5.65), the discrete fit
with its matrix logarithm, and the output-error simulation and residual (Klein & Morelli
2006, ch. 6). The functions are private to :mod:`oidviz.identify`; the method and
derivative names are public.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy import optimize, signal

from oidviz.control import discretize, simulate
from oidviz.identify.structures import Structure

__all__ = ["METHODS", "DERIVATIVES"]

#: Identification methods accepted by :func:`oidviz.identify.identify`.
METHODS = ("output_error", "equation_error", "discrete")
#: State-derivative estimates for equation error (and the output-error start).
DERIVATIVES = ("savgol", "central", "exact")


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
