"""The approximate inverse LQR of Priess et al. (2015): a cross term S of minimum norm,
then Levenberg–Marquardt on ``‖K_lqr(Q, R) − K‖`` to the nearest optimal gain."""

from __future__ import annotations

import time

import numpy as np
from scipy import optimize

from oidviz.control import (
    LQRError,
    lqr,
)
from oidviz.inverse.result import (
    InverseLQRResult,
    _gain_error,
    _without_weights,
    normalise_weights,
)
from oidviz.inverse.sdp import _problem


def _balance(A, B, K) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal state and input scalings ``x = dx·x̃``, ``u = du·ũ`` that bring the
    entries of Ã = Dx⁻¹ A Dx, B̃ = Dx⁻¹ B Du and K̃ = Du⁻¹ K Dx near one in magnitude.

    Least squares on the logarithms of the non-zero entries (matrix equilibration).
    Feasibility of the inverse problem is invariant under such scaling; only the
    numerics change (the insect's B spans 1e-2 to 6e4).
    """
    n, p = B.shape
    rows, rhs = [], []
    tiny = 1e-12 * max(np.abs(A).max(), np.abs(B).max(), np.abs(K).max())

    def add(i_pos, i_neg, val):
        row = np.zeros(n + p)
        row[i_pos] += 1.0
        row[i_neg] -= 1.0
        rows.append(row)
        rhs.append(-np.log(abs(val)))

    for i in range(n):
        for k in range(n):
            if i != k and abs(A[i, k]) > tiny:
                add(k, i, A[i, k])  # a_k − a_i
        for j in range(p):
            if abs(B[i, j]) > tiny:
                add(n + j, i, B[i, j])  # b_j − a_i
    for j in range(p):
        for k in range(n):
            if abs(K[j, k]) > tiny:
                add(k, n + j, K[j, k])  # a_k − b_j
    if not rows:
        return np.ones(n), np.ones(p)
    z, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    z -= z[:n].mean()
    return np.exp(z[:n]), np.exp(z[n:])


def _clip_psd(M, rtol: float = 1e-4):
    """Symmetrise and remove negative eigenvalues within the solver's tolerance.

    Interior-point solutions of ``M ⪰ 0`` sit slightly outside the cone (by up to
    ~1e-5 of ‖M‖ on ill-conditioned problems); an eigenvalue more negative than
    ``rtol·‖M‖`` is left alone so that a genuinely indefinite result is reported as
    such. Every projected candidate is then verified by a forward LQR solve.
    """
    M = 0.5 * (M + M.T)
    w, V = np.linalg.eigh(M)
    tol = rtol * max(np.abs(w).max(), 1e-300)
    if w.min() < 0 and w.min() >= -tol:
        w = np.clip(w, 0.0, None)
        M = (V * w) @ V.T
        M = 0.5 * (M + M.T)
    return M


def _chol_params(M):
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    M = (V * np.clip(w, 1e-9 * max(w.max(), 1e-12), None)) @ V.T
    L = np.linalg.cholesky(M)
    return L[np.tril_indices(M.shape[0])]


_TRIL: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _tril(n: int) -> tuple[np.ndarray, np.ndarray]:
    # np.tril_indices costs ~15 µs a call, a sizeable part of one residual evaluation.
    idx = _TRIL.get(n)
    if idx is None:
        idx = _TRIL[n] = np.tril_indices(n)
    return idx


def _from_chol(v, n):
    L = np.zeros((n, n))
    L[_tril(n)] = v
    return L @ L.T


def _lqr_fast(A, B, Q, R):
    """Riccati gain without the user-facing checks of :func:`oidviz.control.lqr` (hot loop)."""
    # Stable invariant subspace of the Hamiltonian by an eigendecomposition: ~50× faster
    # than scipy's QZ-based solver for n ≤ 10, which matters in the refinement loop.
    # H is filled in place rather than with np.block (same values, a third of the cost).
    n = A.shape[0]
    H = np.empty((2 * n, 2 * n))
    H[:n, :n] = A
    H[:n, n:] = -(B @ np.linalg.solve(R, B.T))
    H[n:, :n] = -Q
    H[n:, n:] = -A.T
    w, V = np.linalg.eig(H)
    stable = w.real < 0
    if stable.sum() != n:
        raise np.linalg.LinAlgError("Hamiltonian has eigenvalues on the imaginary axis")
    U = V[:, stable]
    P = np.linalg.solve(U[:n].T, U[n:].T).T.real
    return np.linalg.solve(R, B.T @ (0.5 * (P + P.T)))


class _Stopped(Exception):
    """``should_stop()`` returned True: the approximate inverse is abandoned."""


def _refine(A, B, K, starts, max_nfev: int = 300, should_stop=None):
    """Levenberg–Marquardt on ``K_lqr(Q, R) − K`` over Cholesky factors of Q and R.

    The problem is not convex: run from each ``(Q0, R0)`` in ``starts`` and keep the best.
    Returns (Q, R, evaluations, index of the winning start, objective), where the objective
    is the relative residual ``‖K_lqr(Q, R) − K‖_F / ‖K‖_F`` in these coordinates and the
    evaluations exclude those of the finite-difference Jacobian (scipy's ``nfev``).
    """
    n, p = A.shape[0], B.shape[1]
    nq = n * (n + 1) // 2
    kscale = max(np.linalg.norm(K), 1e-300)

    def res(v):
        if should_stop is not None and should_stop():
            raise _Stopped
        try:
            with np.errstate(all="ignore"):
                Kq = _lqr_fast(A, B, _from_chol(v[:nq], n), _from_chol(v[nq:], p))
        except (ValueError, np.linalg.LinAlgError):
            return np.full(K.size, 1e3)
        r = ((Kq - K) / kscale).ravel()
        return r if np.all(np.isfinite(r)) else np.full(K.size, 1e3)

    best, nfev = None, 0
    for i, (Q0, R0) in enumerate(starts):
        v0 = np.concatenate([_chol_params(Q0), _chol_params(R0)])
        sol = optimize.least_squares(res, v0, method="trf", x_scale="jac", max_nfev=max_nfev)
        nfev += sol.nfev
        if best is None or sol.cost < best[0].cost:
            best = (sol, i)
    sol, i = best
    objective = float(np.sqrt(2.0 * sol.cost))  # cost = ½‖r‖²
    return _from_chol(sol.x[:nq], n), _from_chol(sol.x[nq:], p), int(nfev), i, objective


def _check_warm_start(warm_start, n: int, p: int):
    """Validate ``warm_start = (Q, R, K_ref)``; returns float copies or raises ValueError."""
    if not isinstance(warm_start, (tuple, list)) or len(warm_start) != 3:
        raise ValueError(
            "warm_start: expected a tuple (Q, R, K_ref) from a previous approximate inverse, "
            f"got {type(warm_start).__name__}"
            + (f" of length {len(warm_start)}" if isinstance(warm_start, (tuple, list)) else "")
        )
    out = []
    for name, M, shape in zip(
        ("Q", "R", "K_ref"), warm_start, ((n, n), (p, p), (p, n)), strict=True
    ):
        try:
            M = np.array(M, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"warm_start: {name} is not a numeric array ({exc})") from None
        if M.shape != shape:
            raise ValueError(f"warm_start: {name} has shape {M.shape}, expected {shape}")
        if not np.all(np.isfinite(M)):
            raise ValueError(f"warm_start: {name} contains NaN or Inf")
        out.append(M)
    Q, R, K_ref = out
    for name, M, strict in (("Q", Q, False), ("R", R, True)):
        scale = max(np.abs(M).max(), 1e-300)
        if np.abs(M - M.T).max() > 1e-8 * scale:
            raise ValueError(f"warm_start: {name} is not symmetric")
        lo = np.linalg.eigvalsh(0.5 * (M + M.T)).min()
        if (lo <= 0) if strict else (lo < -1e-8 * scale):
            kind = "positive definite" if strict else "positive semidefinite"
            raise ValueError(f"warm_start: {name} is not {kind} (smallest eigenvalue {lo:.3g})")
    if not np.any(K_ref):
        raise ValueError("warm_start: K_ref is zero")
    return Q, R, K_ref


def _analytic_cross_term(A, B, K):
    """A feasible point of the cross-term relaxation for a stabilising K.

    With ``R = ρI`` and ``P`` from ``(A − BK)ᵀP + P(A − BK) = −I``, take ``S = KᵀR − PB``
    and ``Q = KᵀRK − AᵀP − PA``; then ``Q − SR⁻¹Sᵀ = I − PBBᵀP/ρ``, positive definite for
    ``ρ > λ_max(PBBᵀP)``, so ``[Q S; Sᵀ R] ≻ 0`` and K is optimal for the cost with cross
    term S (Priess et al. 2015, Sect IV).
    """
    import scipy.linalg as sla

    n, p = B.shape
    Acl = A - B @ K
    P = sla.solve_continuous_lyapunov(Acl.T, -np.eye(n))
    P = 0.5 * (P + P.T)
    PB = P @ B
    rho = 2.0 * max(np.linalg.eigvalsh(PB @ PB.T).max(), 1e-12)
    R = rho * np.eye(p)
    S = K.T @ R - PB
    Q = K.T @ R @ K - A.T @ P - P @ A
    Q = 0.5 * (Q + Q.T)
    # Drop the cross term for the refinement start: Q − SR⁻¹Sᵀ ⪰ 0 keeps (Q, R) valid.
    Qs = Q - S @ np.linalg.solve(R, S.T)
    return 0.5 * (Qs + Qs.T), R, S


def _warm_refine(
    As, Bs, Ks, warm, dx, du, warm_tol, max_nfev, should_stop=None
) -> tuple[dict, tuple | None]:
    """Refine from a validated warm start (in the balanced coordinates of ``As, Bs, Ks``).

    Returns (record for ``solver_stats["warm_start"]``, (Q̃, R̃, nfev, objective) when the
    acceptance bound of :func:`inverse_lqr` holds, else None).
    """
    Qw, Rw, K_ref = warm
    Qws = Qw * np.outer(dx, dx)  # Q̃ = Dx Q Dx
    Rws = Rw * np.outer(du, du)
    Krs = K_ref * dx[None, :] / du[:, None]
    kn = max(np.linalg.norm(Ks), 1e-300)
    rec: dict = {"used": False, "max_nfev": max_nfev, "tol": warm_tol}
    try:
        with np.errstate(all="ignore"):
            K0 = _lqr_fast(As, Bs, Qws, Rws)
        if not np.all(np.isfinite(K0)):
            raise np.linalg.LinAlgError("non-finite gain")
    except (ValueError, np.linalg.LinAlgError) as exc:
        rec["reason"] = f"the warm-start weights have no stabilising LQR gain ({exc})"
        return rec, None
    e_ref = float(np.linalg.norm(K0 - Krs) / kn)
    delta = float(np.linalg.norm(Ks - Krs) / kn)
    Qs, Rs, nfev, _, e_w = _refine(
        As, Bs, Ks, [(Qws, Rws)], max_nfev=max_nfev, should_stop=should_stop
    )
    bound = e_w - e_ref + delta
    rec.update(
        objective=e_w,
        objective_ref=e_ref,
        delta=delta,
        bound=bound,
        nfev=nfev,
        objective_start=float(np.linalg.norm(K0 - Ks) / kn),
    )
    if bound <= warm_tol:
        rec["used"] = True
        rec["reason"] = f"accepted: e_w − e_ref + δ = {bound:.3g} ≤ warm_tol = {warm_tol:g}"
        return rec, (Qs, Rs, nfev, e_w)
    rec["reason"] = (
        f"rejected: e_w − e_ref + δ = {bound:.3g} > warm_tol = {warm_tol:g}; full multi-start"
    )
    return rec, None


def _approximate(
    A, B, K, objective, cond, reason, stats_exact, warm=None, warm_tol=0.1, warm_max_nfev=15,
    should_stop=None,
) -> InverseLQRResult:  # fmt: skip
    n, p = A.shape[0], B.shape[1]
    dx, du = _balance(A, B, np.zeros_like(K))
    As = A * dx[None, :] / dx[:, None]
    Bs = B * du[None, :] / dx[:, None]
    Ks = K * dx[None, :] / du[:, None]
    stats: dict = {"exact": stats_exact}
    t0 = time.perf_counter()
    warm_sol = None
    if warm is not None:
        stats["warm_start"], warm_sol = _warm_refine(
            As, Bs, Ks, warm, dx, du, warm_tol, warm_max_nfev, should_stop
        )
        stats["warm_start"]["time_s"] = time.perf_counter() - t0
    if warm_sol is not None:
        Qs, Rs, nfev, obj = warm_sol
        S = None  # the cross-term SDP is skipped on this route
        stats["start"] = "warm start (previous approximate solution)"
        stats["refine_start"] = "warm start"
    else:
        status, st_cross, sol = _problem("cross", n, p).solve(As, Bs, Ks)
        stats["cross_term"] = st_cross
        if sol is not None:
            Q0, R0, S = sol
            stats["start"] = "minimum-norm cross term (SDP)"
        else:
            # The SDP is feasible in exact arithmetic but can fail numerically (the insect
            # loop's eigenvalues span 1e5); fall back to an explicit feasible point.
            Q0, R0, S = _analytic_cross_term(As, Bs, Ks)
            stats["start"] = f"explicit cross-term point (SDP failed: {status})"
        stats["cross_term_norm"] = float(np.linalg.norm(S))
        starts = [(Q0, R0), (np.eye(n), np.eye(p)), (100.0 * np.eye(n), np.eye(p))]
        Qs, Rs, nfev_cold, i_start, obj = _refine(As, Bs, Ks, starts, should_stop=should_stop)
        nfev = nfev_cold + (stats["warm_start"].get("nfev", 0) if warm is not None else 0)
        stats["refine_start"] = ("cross term", "identity (scaled)", "100·identity (scaled)")[
            i_start
        ]
    stats["refine_objective"] = obj
    # Back to the original coordinates: Q = Dx⁻¹ Q̃ Dx⁻¹, R = Du⁻¹ R̃ Du⁻¹.
    Q = Qs / np.outer(dx, dx)
    R = Rs / np.outer(du, du)
    stats["scaling"] = {"dx": dx.tolist(), "du": du.tolist()}
    stats["refine_nfev"] = nfev
    stats["approximate_time_s"] = time.perf_counter() - t0  # warm attempt, SDP, refinement
    Qn, Rn, _ = normalise_weights(Q, R)
    try:
        K_opt, P = lqr(A, B, Qn, Rn)
    except LQRError as exc:
        return _without_weights(
            "infeasible",
            reason + f"; the refined weights are not valid ({exc})",
            objective,
            cond,
            solver_stats=stats,
            S=S,
        )
    err = _gain_error(K_opt, K)
    return InverseLQRResult(
        status="approximate",
        Q=Qn,
        R=Rn,
        P=P,
        K_opt=K_opt,
        gain_error=err,
        reason=reason
        + f". Approximate inverse (Priess et al. 2015): the nearest optimal gain found "
        f"differs from K by {100 * err:.3g}% (relative Frobenius, SI units); 'nearest' is "
        f"measured in balanced units (states and inputs scaled to comparable size), where "
        f"it is {100 * obj:.3g}% off",
        objective=objective,
        conditions=cond,
        solver_stats=stats,
        S=S,
    )
