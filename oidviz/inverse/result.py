"""What an inverse-LQR solve returns, the necessary conditions it checks first, and the
weights' normalisation (Faruque et al. 2018, Eq 9–12)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oidviz.control import (
    uncontrollable_unstable_modes,
)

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


def necessary_conditions(
    A: np.ndarray, B: np.ndarray, K: np.ndarray
) -> dict[str, tuple[bool, str]]:
    """Check the necessary conditions for K to be an LQR gain of (A, B), in order.

    Returns ``{name: (holds, detail)}`` for ``"stabilisable"``, ``"closed_loop_hurwitz"``
    and ``"KB_real_nonnegative"``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Open-loop state matrix.
    B : ndarray, shape (n, p)
        Input matrix.
    K : ndarray, shape (p, n)
        The gain of ``u = −K x`` to test.

    Returns
    -------
    dict of str to (bool, str)
        In order: ``"stabilisable"`` ((A, B) passes the PBH test), ``"closed_loop_hurwitz"``
        (every eigenvalue of A − BK has a negative real part) and
        ``"KB_real_nonnegative"`` (the eigenvalues of K B are real and ≥ 0, as
        ``K B = R⁻¹BᵀPB`` requires of any LQR gain); each with a sentence saying why.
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


def normalise_weights(Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Scale (Q, R) by one factor so that ``tr R = p``; returns (Q, R, factor).

    LQR weights are defined up to a common positive factor (the gain is unchanged), so
    this fixes the scale.

    Parameters
    ----------
    Q : ndarray, shape (n, n)
        State weight.
    R : ndarray, shape (p, p)
        Input weight, with a positive trace.

    Returns
    -------
    Q : ndarray, shape (n, n)
        ``Q / s``.
    R : ndarray, shape (p, p)
        ``R / s``, with trace p.
    s : float
        The factor divided out, ``tr R / p``.
    """
    s = float(np.trace(R)) / R.shape[0]
    return Q / s, R / s, s


def _gain_error(K_opt, K) -> float:
    return float(np.linalg.norm(K_opt - K) / max(np.linalg.norm(K), 1e-300))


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
