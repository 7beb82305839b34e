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

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

from oidviz.control import (
    LQRError,
    check_matrix,
    check_system,
    lqr,
)
from oidviz.inverse.approximate import (
    _approximate,
    _balance,
    _check_warm_start,
    _clip_psd,
    _Stopped,
)
from oidviz.inverse.approximate import _lqr_fast as _lqr_fast
from oidviz.inverse.result import (
    OBJECTIVES,
    InverseLQRResult,
    _gain_error,
    _without_weights,
    necessary_conditions,
    normalise_weights,
)
from oidviz.inverse.sdp import PROBLEMS, InverseLQRProblem, ProblemCache, _problem

__all__ = [
    "InverseLQRResult",
    "InverseLQRProblem",
    "inverse_lqr",
    "necessary_conditions",
    "normalise_weights",
    "OBJECTIVES",
    "PROBLEMS",
    "ProblemCache",
]


def inverse_lqr(
    A: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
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
        Open-loop state matrix of the plant model.
    B : array_like, shape (n, p)
        Open-loop input matrix.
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
