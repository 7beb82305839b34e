"""Inverse LQR: the weights (Q̂, R̂) for which a gain K̂ is optimal (paper Sect 3.5, Eq 9–12).

For ``x' = A x + B u`` and ``u = −K x``, K is the LQR gain of (Q, R) exactly when some
``P ⪰ 0`` satisfies

* ``(A − BK)ᵀP + P(A − BK) + KᵀRK + Q = 0`` (Eq 9), which with Eq 10 is the linear
  ``AᵀP + PA − PBK + Q = 0`` (Priess et al. 2015);
* ``BᵀP − RK = 0`` (Eq 10);
* ``Q ⪰ 0``, ``R ≻ 0``, and (A, Q^½) detectable, written as the LMI
  ``AᵀP₁ + P₁A ≺ Q``, ``P₁ ≻ 0`` (Eq 11).

These are linear in (P, Q, R), so the set of weights is a convex cone, and a linear
normalisation picks its scale. Objectives:

``"max_diagonal"`` (paper Eq 12, Aïoun et al. 1994)
    minimise ``σ̄(Q − diag Q) + σ̄(R − diag R)`` subject to ``tr R = p``.
``"condition"`` (Priess et al. 2015)
    minimise α subject to ``I ⪯ diag(Q, R) ⪯ αI``.

Returned weights are normalised so that ``tr R̂ = p`` (for one input: ``R̂ = 1`` and
``Q̂`` is the paper's ``Q̂/R̂``): the gain is invariant to a common scale of (Q, R).

Necessary conditions are checked first, and the first that fails is named:
(A, B) stabilisable; A − BK Hurwitz; the eigenvalues of K B real and non-negative
(``KB = R⁻¹BᵀPB`` is similar to a positive semidefinite matrix for every LQR gain).
When the exact conditions are infeasible, the approximate inverse of Priess et al.
(2015) adds a cross term S, minimises ‖S‖_F, and then refines (Q, R) by
Levenberg–Marquardt steps on ``‖K_lqr(Q, R) − K‖_F`` to the nearest optimal gain
``K_opt``; the status is then ``"approximate"`` with that gain's distance from K.

Each cvxpy problem is built once per (n, p, objective) with ``cp.Parameter``s (DPP)
and re-solved with new data.

The refinement is slow (~0.7 s for the insect: 3 starts, up to 300 LM steps each, and it
usually stops at that budget rather than converging: the cost has long flat valleys). For
interactive use (the app's crop drag, where K changes by ~1% a step) ``warm_start`` runs
it from the previous solution alone for a few steps (~5–10 ms) and falls back to the full
multi-start only when the acceptance bound documented in :func:`inverse_lqr` fails.

References
----------
Faruque et al. 2018, Eq 9–12.
Aïoun, Heniche & Bourlès 1994, maximally-diagonal inverse LQR.
Priess, Conway, Choi, Popovich & Radcliffe 2015, "Solutions to the inverse LQR problem
with application to biological systems analysis", IEEE TCST 23(2):770–777,
doi:10.1109/TCST.2014.2343935.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
from scipy import optimize

from oidviz.control import (
    LQRError,
    check_matrix,
    check_system,
    lqr,
    uncontrollable_unstable_modes,
)

__all__ = [
    "InverseLQRResult",
    "InverseLQRProblem",
    "inverse_lqr",
    "necessary_conditions",
    "normalise_weights",
    "OBJECTIVES",
]

OBJECTIVES = ("max_diagonal", "condition")
_EPS = 1e-6  # margin that turns the strict inequalities of Eq 10–11 into ⪰ constraints


@dataclass(frozen=True, kw_only=True)
class InverseLQRResult:
    """Weights for which a gain is (nearly) LQR-optimal.

    Attributes
    ----------
    status : str
        ``"optimal"`` (K is the LQR gain of Q, R), ``"approximate"`` (no exact weights
        exist; K_opt is the nearest optimal gain found), ``"infeasible"``, or
        ``"cancelled"`` (``should_stop`` ended the approximate inverse; no weights).
    Q : ndarray, shape (n, n) or None
        State weight, normalised so that ``tr R = p``.
    R : ndarray, shape (p, p) or None
        Input weight, ``tr R = p``.
    P : ndarray, shape (n, n) or None
        Riccati matrix of (Q, R).
    K_opt : ndarray, shape (p, n) or None
        The gain that ``lqr(A, B, Q, R)`` actually produces.
    gain_error : float
        ``‖K_opt − K‖_F / ‖K‖_F`` (NaN when there are no weights).
    reason : str
        Plain words whenever the status is not ``"optimal"``.
    objective : str
    conditions : dict
        Necessary conditions checked: name → (holds, detail).
    solver_stats : dict
        Solver name, status, solve and setup times (s), iterations; for the approximate
        inverse also the cross-term norm, the refinement's evaluations and objective, the
        start that won (``"refine_start"``: ``"warm start"``, ``"cross term"``, ...) and,
        when a warm start was given, ``"warm_start"``: whether it was used and why (the
        acceptance bound of :func:`inverse_lqr`).
    S : ndarray, shape (n, p) or None
        Cross term of the approximate inverse before refinement (None when the warm start
        was accepted: that route skips the cross-term SDP).
    """

    status: str
    Q: np.ndarray | None
    R: np.ndarray | None
    P: np.ndarray | None
    K_opt: np.ndarray | None
    gain_error: float
    reason: str
    objective: str
    conditions: dict = field(default_factory=dict)
    solver_stats: dict = field(default_factory=dict)
    S: np.ndarray | None = None


def necessary_conditions(A, B, K) -> dict[str, tuple[bool, str]]:
    """Check the necessary conditions for K to be an LQR gain of (A, B), in order.

    Returns ``{name: (holds, detail)}`` for ``"stabilisable"``, ``"closed_loop_hurwitz"``
    and ``"KB_real_nonnegative"``.
    """
    out: dict[str, tuple[bool, str]] = {}
    bad = uncontrollable_unstable_modes(A, B)
    out["stabilisable"] = (
        not bad,
        "(A, B) stabilisable"
        if not bad
        else f"(A, B) is not stabilisable: uncontrollable mode(s) {bad}",
    )
    eig = np.linalg.eigvals(A - B @ K)
    worst = eig[np.argmax(eig.real)]
    out["closed_loop_hurwitz"] = (
        bool(np.all(eig.real < 0)),
        f"A − BK has eigenvalues with real parts up to {worst.real:.4g}"
        + (
            " (stable)"
            if np.all(eig.real < 0)
            else f": not Hurwitz (eigenvalue {worst:.4g}), so K cannot be an LQR gain"
        ),
    )
    lam = np.linalg.eigvals(K @ B)
    scale = max(np.abs(lam).max(), 1e-300)
    ok = bool(np.all(np.abs(lam.imag) <= 1e-7 * scale) and np.all(lam.real >= -1e-9 * scale))
    out["KB_real_nonnegative"] = (
        ok,
        "eigenvalues of K B are real and non-negative"
        if ok
        else "eigenvalues of K B are "
        + ", ".join(f"{v:.4g}" for v in lam)
        + "; for every LQR gain K B = R⁻¹BᵀPB has real non-negative eigenvalues, so no "
        "Q ⪰ 0, R ≻ 0 makes K optimal",
    )
    return out


def normalise_weights(Q, R):
    """Scale (Q, R) by one factor so that ``tr R = p``; returns (Q, R, factor)."""
    s = float(np.trace(R)) / R.shape[0]
    return Q / s, R / s, s


class InverseLQRProblem:
    """The exact inverse-LQR LMIs for one (n, p, objective), built once and re-solved.

    Parameters are A (n×n), B (n×p), K (p×n) and BK = B K (n×n; a separate parameter
    keeps every product parameter × variable, as DPP requires).
    """

    def __init__(self, n: int, p: int, objective: str = "max_diagonal", detectability: bool = True):
        if objective not in OBJECTIVES:
            raise ValueError(f"objective: unknown '{objective}'; choose one of {OBJECTIVES}")
        self.n, self.p, self.objective = n, p, objective
        self.A = cp.Parameter((n, n), name="A")
        self.B = cp.Parameter((n, p), name="B")
        self.K = cp.Parameter((p, n), name="K")
        self.BK = cp.Parameter((n, n), name="BK")
        self.P = cp.Variable((n, n), symmetric=True, name="P")
        self.Q = cp.Variable((n, n), symmetric=True, name="Q")
        self.R = cp.Variable((p, p), symmetric=True, name="R")
        In, Ip = np.eye(n), np.eye(p)
        cons = [
            self.P >> 0,
            self.Q >> 0,
            self.A.T @ self.P + self.P @ self.A - self.P @ self.BK + self.Q == 0,  # Eq 9 with 10
            self.B.T @ self.P == self.R @ self.K,  # Eq 10
        ]
        if detectability:  # Eq 11
            self.P1 = cp.Variable((n, n), symmetric=True, name="P1")
            cons += [
                self.P1 >> _EPS * In,
                self.A.T @ self.P1 + self.P1 @ self.A - self.Q << -_EPS * In,
            ]
        if objective == "max_diagonal":
            cons += [self.R >> _EPS * Ip, cp.trace(self.R) == p]
            off_q = self.Q - cp.diag(cp.diag(self.Q))
            obj = cp.sigma_max(off_q)
            if p > 1:
                obj = obj + cp.sigma_max(self.R - cp.diag(cp.diag(self.R)))
        else:
            self.alpha = cp.Variable(name="alpha")
            cons += [
                self.Q >> In,
                self.R >> Ip,
                self.Q << self.alpha * In,
                self.R << self.alpha * Ip,
            ]
            obj = self.alpha
        self.problem = cp.Problem(cp.Minimize(obj), cons)
        assert self.problem.is_dpp()
        self.lock = threading.Lock()

    def solve(self, A, B, K) -> tuple[str, dict, tuple | None]:
        """Solve for (A, B, K); returns (cvxpy status, stats, (P, Q, R) or None)."""
        return _solve_dpp(self, A, B, K, (self.P, self.Q, self.R))


class _CrossTermProblem:
    """Priess et al. 2015's relaxation with cross term S, minimising ‖S‖_F."""

    def __init__(self, n: int, p: int):
        self.A = cp.Parameter((n, n), name="A")
        self.B = cp.Parameter((n, p), name="B")
        self.K = cp.Parameter((p, n), name="K")
        self.BK = cp.Parameter((n, n), name="BK")
        self.P = cp.Variable((n, n), symmetric=True)
        self.Q = cp.Variable((n, n), symmetric=True)
        self.R = cp.Variable((p, p), symmetric=True)
        self.S = cp.Variable((n, p))
        W = cp.bmat([[self.Q, self.S], [self.S.T, self.R]])
        cons = [
            self.P >> 0,
            self.B.T @ self.P + self.S.T - self.R @ self.K == 0,
            self.A.T @ self.P + self.P @ self.A - self.P @ self.BK - self.S @ self.K + self.Q == 0,
            W >> _EPS * np.eye(n + p),
            cp.trace(self.R) == p,
        ]
        self.problem = cp.Problem(cp.Minimize(cp.norm(self.S, "fro")), cons)
        assert self.problem.is_dpp()
        self.lock = threading.Lock()

    def solve(self, A, B, K):
        """Solve for (A, B, K); returns (cvxpy status, stats, (Q, R, S) or None)."""
        return _solve_dpp(self, A, B, K, (self.Q, self.R, self.S))


def _solve_dpp(prob, A, B, K, outputs) -> tuple[str, dict, tuple | None]:
    """Set the parameters of a built problem, re-solve it with Clarabel, copy ``outputs``."""
    with prob.lock:
        prob.A.value, prob.B.value, prob.K.value = A, B, K
        prob.BK.value = B @ K
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": the status says so and every
                # candidate is verified by a forward LQR solve.
                warnings.simplefilter("ignore", UserWarning)
                # warm_start=False: otherwise cvxpy (≥ 1.6) updates the Clarabel solver it
                # built on the first solve in place with the new data, and the answer then
                # depends on which (A, B, K) the problem was first solved for (weights
                # moved by up to 0.3 of 1 on an insect crop, tests/test_inverse.py); an
                # analysis must not depend on history.
                prob.problem.solve(solver=cp.CLARABEL, warm_start=False)
            status = prob.problem.status
        except cp.error.SolverError as exc:
            status = f"solver_error: {exc}"
        stats = _stats(prob.problem, time.perf_counter() - t0, status)
        ok = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and outputs[0].value is not None
        return status, stats, (tuple(v.value.copy() for v in outputs) if ok else None)


def _stats(problem: cp.Problem, wall: float, status: str) -> dict:
    st = problem.solver_stats
    return {
        "solver": getattr(st, "solver_name", "CLARABEL") if st else "CLARABEL",
        "status": status,
        "wall_time_s": wall,
        "solve_time_s": getattr(st, "solve_time", None) if st else None,
        "setup_time_s": getattr(st, "setup_time", None) if st else None,
        "iterations": getattr(st, "num_iters", None) if st else None,
    }


_PROBLEMS: dict[tuple, object] = {}
_PROBLEMS_LOCK = threading.Lock()


def _problem(kind: str, n: int, p: int, objective: str = "", detectability: bool = True):
    key = (kind, n, p, objective, detectability)
    with _PROBLEMS_LOCK:
        prob = _PROBLEMS.get(key)
        if prob is None:
            prob = (
                InverseLQRProblem(n, p, objective, detectability)
                if kind == "exact"
                else _CrossTermProblem(n, p)
            )
            _PROBLEMS[key] = prob
    return prob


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


def _gain_error(K_opt, K) -> float:
    return float(np.linalg.norm(K_opt - K) / max(np.linalg.norm(K), 1e-300))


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


def _without_weights(
    status: str, reason: str, objective: str, cond: dict, solver_stats=None, S=None
) -> InverseLQRResult:
    """A result that has no weights (``"infeasible"``, ``"cancelled"``): the reason says why."""
    return InverseLQRResult(
        status=status,
        Q=None,
        R=None,
        P=None,
        K_opt=None,
        gain_error=float("nan"),
        reason=reason,
        objective=objective,
        conditions=cond,
        solver_stats={} if solver_stats is None else solver_stats,
        S=S,
    )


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


def inverse_lqr(
    A,
    B,
    K,
    objective: str = "max_diagonal",
    detectability: bool = True,
    gain_tol: float = 1e-3,
    approximate: bool = True,
    warm_start: tuple | None = None,
    warm_tol: float = 0.1,
    warm_max_nfev: int = 15,
    should_stop: Callable[[], bool] | None = None,
) -> InverseLQRResult:
    """Find (Q̂, R̂) for which ``u = −K x`` is the LQR law of ``x' = A x + B u``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, p)
    K : array_like, shape (p, n)
        Gain, ``u = −K x``.
    objective : {"max_diagonal", "condition"}
        Eq 12 (Aïoun et al. 1994) or Priess et al. 2015's condition number.
    detectability : bool
        Include Eq 11 ((A, Q^½) detectable) in the exact problem.
    gain_tol : float
        An exact solution is accepted as ``"optimal"`` only when ``lqr(Q̂, R̂)``
        reproduces K within this relative Frobenius error.
    approximate : bool
        Run the approximate inverse when the exact conditions are infeasible.
    warm_start : tuple (Q, R, K_ref) or None
        Weights of a previous approximate solution (shapes (n, n) and (p, p), Q ⪰ 0,
        R ≻ 0, any common scale) and the gain ``K_ref`` (p, n) they were fitted to, e.g.
        the previous crop of the same trial, plant and objective. Used only by the
        approximate inverse (ignored, with a note in ``solver_stats["warm_start"]``,
        when the exact weights exist). The refinement then runs from these weights
        alone, for at most ``warm_max_nfev`` evaluations and without the cross-term SDP,
        and its result is accepted when the bound below is at most ``warm_tol``;
        otherwise the full multi-start runs as without a warm start. A malformed warm
        start raises ``ValueError`` (it is a caller's bug, never silently ignored).
    warm_tol : float
        Acceptance bound for the warm-started result. With e(K) the relative residual
        ``‖K_lqr(Q, R) − K‖_F / ‖K‖_F`` (in the balanced coordinates the refinement
        minimises), e_w the warm result's for K, e_ref the warm start's for K_ref and
        ``δ = ‖K − K_ref‖_F / ‖K‖_F``: by the triangle inequality no optimal gain is
        closer to K than ``e_ref − δ`` if none was closer to K_ref than e_ref, so
        ``e_w − e_ref + δ`` bounds how much worse the warm result can be than the best
        attainable, on the premise that the previous solve found the best for K_ref
        (only approximately true: the cold multi-start itself usually stops at its
        budget). Since the refinement only descends from a start within δ of K_ref's
        solution, ``e_w ≤ e_ref + δ`` and the bound never exceeds 2δ: in practice it caps
        how far a warm result drifts per step, not its quality, and warm results depend
        on the path of previous crops. The app therefore shows them as provisional and
        re-solves cold when the crop rests and before saving. In crop drags K̂ moves by
        0.2–6% a 1 ms step, so the default 0.1 takes steps up to δ ≈ 0.05 warm and sends
        larger jumps to the full multi-start.
    warm_max_nfev : int
        Evaluation budget of the warm-started refinement (the cold one has 300 a start).
    should_stop : callable, optional
        Called at every residual evaluation of the approximate inverse (~0.1 ms apart);
        when it returns True the refinement is abandoned and the result has status
        ``"cancelled"`` (the app passes its tab's "a newer request came" test).

    Returns
    -------
    InverseLQRResult
        Never raises for a failed solve: the status and reason say what failed.

    Raises
    ------
    ValueError
        Wrong shapes or NaN/Inf in A, B, K, an unknown objective, or a malformed
        ``warm_start`` (wrong length or shapes, NaN/Inf, Q not symmetric positive
        semidefinite, R not symmetric positive definite, K_ref zero); the message
        names the argument.

    References
    ----------
    Faruque et al. 2018, Eq 9–12; Priess et al. 2015.

    Examples
    --------
    Forward LQR with the micro-quadrotor's Eq 19 design, then back: the maximally-diagonal
    weights are Eq 19's Q/R (R̂ is normalised to ``tr R̂ = p``, here 1).

    >>> import numpy as np
    >>> import oidviz as oid
    >>> plant = oid.microquad_position()
    >>> K, _ = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> res = oid.inverse_lqr(plant.A, plant.B, K)
    >>> res.status
    'optimal'
    >>> np.diag(res.Q).round(4).tolist(), res.R.tolist()
    ([0.5, 0.5, 0.25, 0.05, 0.05], [[1.0]])
    >>> bool(res.gain_error < 1e-6)
    True

    The insect gain extracted from Eq 26/27 is not the LQR gain of any ``Q ⪰ 0, R ≻ 0``;
    the result says which necessary condition fails (``approximate=True``, the default,
    would go on to the nearest optimal gain).

    >>> from oidviz.plants import EQ27_A_CL
    >>> insect = oid.drosophila_hydei()
    >>> K_hat = oid.extract_gain(insect.A, insect.B, EQ27_A_CL).K
    >>> res = oid.inverse_lqr(insect.A, insect.B, K_hat, approximate=False)
    >>> res.status, res.Q is None
    ('infeasible', True)
    >>> res.reason.startswith("necessary condition 'KB_real_nonnegative' fails")
    True
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: unknown '{objective}'; choose one of {OBJECTIVES}")
    A, B = check_system(A, B)
    n, p = B.shape
    K = check_matrix("K", K, (p, n))
    warm = None if warm_start is None else _check_warm_start(warm_start, n, p)
    if not (np.isfinite(warm_tol) and warm_tol >= 0):
        raise ValueError(f"warm_tol: expected a finite number ≥ 0, got {warm_tol}")
    if int(warm_max_nfev) < 1:
        raise ValueError(f"warm_max_nfev: expected a positive integer, got {warm_max_nfev}")

    cond = necessary_conditions(A, B, K)
    for name in ("stabilisable", "closed_loop_hurwitz"):
        if not cond[name][0]:
            return _without_weights(
                "infeasible",
                f"necessary condition '{name}' fails: {cond[name][1]}",
                objective,
                cond,
            )
    reason = ""
    stats: dict = {}
    if cond["KB_real_nonnegative"][0]:
        # Interior-point solvers can fail on badly scaled data although the LMIs are
        # feasible; retry in balanced coordinates (feasibility is scaling invariant),
        # then without the Eq 11 LMI (whose margin can be numerically tight), then with
        # the other objective. Every candidate is verified by a forward LQR
        # solve in the original coordinates.
        other = "condition" if objective == "max_diagonal" else "max_diagonal"
        attempts = [
            ("original", objective, detectability),
            ("balanced", objective, detectability),
            ("balanced", objective, False),
            ("balanced", other, detectability),
        ]
        stats = {"attempts": []}
        dx, du = _balance(A, B, K)
        for coords, obj, det in attempts:
            if coords == "original":
                Aa, Ba, Ka = A, B, K
            else:
                Aa = A * dx[None, :] / dx[:, None]
                Ba = B * du[None, :] / dx[:, None]
                Ka = K * dx[None, :] / du[:, None]
            status, st, sol = _problem("exact", n, p, obj, det).solve(Aa, Ba, Ka)
            st = {**st, "coordinates": coords, "objective": obj, "detectability_lmi": det}
            stats["attempts"].append(st)
            if sol is None:
                reason = f"the exact inverse-LQR LMIs (Eq 9–11) are infeasible (solver: {status})"
                continue
            Q, R = _clip_psd(sol[1]), _clip_psd(sol[2])
            if coords != "original":
                Q = Q / np.outer(dx, dx)
                R = R / np.outer(du, du)
            Qn, Rn, _ = normalise_weights(_clip_psd(Q), _clip_psd(R))
            try:
                K_opt, P_opt = lqr(A, B, Qn, Rn)
            except LQRError as exc:
                reason = f"LMI solution is not a valid LQR weight pair ({exc})"
                continue
            err = _gain_error(K_opt, K)
            if err <= gain_tol:
                stats.update(st)
                if warm is not None:
                    stats["warm_start"] = {
                        "used": False,
                        "reason": "exact weights exist; the warm start is for the approximate "
                        "inverse only",
                    }
                note = (
                    ""
                    if obj == objective
                    else (f"solved with objective '{obj}' after '{objective}' failed numerically")
                )
                return InverseLQRResult(
                    status="optimal",
                    Q=Qn,
                    R=Rn,
                    P=P_opt,
                    K_opt=K_opt,
                    gain_error=err,
                    reason=note,
                    objective=obj,
                    conditions=cond,
                    solver_stats=stats,
                )
            reason = (
                f"the LMI solver returned weights whose LQR gain differs from K by "
                f"{err:.3g} (relative), more than gain_tol={gain_tol:g}"
            )
    else:
        reason = (
            f"necessary condition 'KB_real_nonnegative' fails: {cond['KB_real_nonnegative'][1]}"
        )
    if not approximate:
        return _without_weights(
            "infeasible",
            reason,
            objective,
            cond,
            solver_stats=stats,
        )
    try:
        return _approximate(
            A, B, K, objective, cond, reason, stats, warm, float(warm_tol), int(warm_max_nfev),
            should_stop,
        )  # fmt: skip
    except _Stopped:
        return _without_weights(
            "cancelled",
            reason + "; the approximate inverse was stopped (should_stop) before it ended",
            objective,
            cond,
            solver_stats=stats,
        )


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
