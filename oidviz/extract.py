"""Feedback-gain extraction (paper Sect 3.4, Eq 4–8).

Given the open-loop model (A, B) and an identified closed-loop matrix A_cl, the gain
is the least-squares solution of ``B K = A − A_cl`` (Eq 5): ``K̂ = B†(A − A_cl)`` (Eq 7),
which minimises the Frobenius residual of Eq 8. We solve it with ``numpy.linalg.lstsq``
(an SVD) rather than forming ``(BᵀB)⁻¹Bᵀ``: the insect's B has entries from 1e-2 to
6e4, and the normal equations would square that conditioning.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from oidviz.control import check_matrix, check_system
from oidviz.inverse import inverse_lqr

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from oidviz.plants import LinearPlant

__all__ = ["GainResult", "extract_gain", "direct_gain", "block_bootstrap"]


@dataclass(frozen=True)
class GainResult:
    """Extracted static feedback gain ``u = −K̂ x``.

    Attributes
    ----------
    K : ndarray, shape (p, n)
        Least-squares gain, Eq 7.
    residual : float
        ``‖B K̂ − (A − A_cl)‖_F`` (Eq 8): the part of the closed-loop change no static
        gain through B can explain.
    relative_residual : float
        ``residual / ‖A − A_cl‖_F`` (0 when A_cl is exactly reachable).
    closed_loop_stable : bool
        Whether ``A − B K̂`` is Hurwitz.
    closed_loop_eigenvalues : ndarray, shape (n,)
        Eigenvalues of ``A − B K̂``.
    rank_B : int
        Numerical rank of B (K̂ is unique only when it equals p).
    """

    K: np.ndarray
    residual: float
    relative_residual: float
    closed_loop_stable: bool
    closed_loop_eigenvalues: np.ndarray
    rank_B: int


def extract_gain(A: ArrayLike, B: ArrayLike, A_cl: ArrayLike) -> GainResult:
    """Extract K̂ from ``A_cl = A − B K`` in the least-squares sense (Eq 7–8).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Open-loop state matrix (the model P̂).
    B : array_like, shape (n, p)
        Open-loop input matrix.
    A_cl : array_like, shape (n, n)
        Identified closed-loop state matrix.

    Returns
    -------
    GainResult
        The gain K̂ (p, n) minimising ‖A − A_cl − B K‖_F, its residual, the rank of
        ``B`` and whether ``A − B K̂`` is stable.

    Raises
    ------
    ValueError
        Shapes that do not match, or NaN/Inf entries; the message names the argument.

    References
    ----------
    Faruque et al. 2018, Eq 4–8.

    Examples
    --------
    The paper's insect example: the Eq 26 plant and the identified Eq 27 closed loop give
    the Eq 29 gain (printed there as 106.5, −41.15, 21.91, ... to about 3 digits).

    >>> import oidviz as oid
    >>> from oidviz.plants import EQ27_A_CL
    >>> plant = oid.drosophila_hydei()
    >>> g = oid.extract_gain(plant.A, plant.B, EQ27_A_CL)
    >>> g.K[:, :3].round(1).tolist()  # rows Φ, β_c, φ_off; columns u, w, q
    [[106.4, -41.1, 21.9], [48.6, -16.7, -0.3], [-44.0, 17.7, -11.6]]
    >>> g.closed_loop_stable, g.rank_B, bool(g.residual < 1e-6)
    (True, 3, True)
    """
    A, B = check_system(A, B)
    n = A.shape[0]
    A_cl = check_matrix("A_cl", A_cl, (n, n))
    D = A - A_cl
    K, _, rank, _ = np.linalg.lstsq(B, D, rcond=None)
    res = float(np.linalg.norm(B @ K - D, "fro"))
    dn = float(np.linalg.norm(D, "fro"))
    eig = np.linalg.eigvals(A - B @ K)
    return GainResult(
        K=K,
        residual=res,
        relative_residual=res / dn if dn > 0 else 0.0,
        closed_loop_stable=bool(np.all(eig.real < 0)),
        closed_loop_eigenvalues=eig,
        rank_B=int(rank),
    )


def direct_gain(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Direct route: least squares of the inputs on the states, ``u = −K x + c``.

    Parameters
    ----------
    x : ndarray, shape (N, 4)
        Measured states at N samples. The returned gain keeps the first four regression
        coefficients, so ``x`` must have four columns (the insect's [u, w, q, θ]).
    u : ndarray, shape (N, p)
        Measured inputs at the same samples; a constant offset ``c`` is fitted and
        dropped.

    Returns
    -------
    K : ndarray, shape (p, 4)
        Column-scaled least squares with an intercept (unbiased only for noise-free states).

    Examples
    --------
    Noise-free data of a known gain with a constant input offset: the gain is recovered.

    >>> import numpy as np
    >>> import oidviz as oid
    >>> rng = np.random.default_rng(0)
    >>> x = rng.standard_normal((500, 4))
    >>> K = np.array([[1.0, -2.0, 0.5, 0.0]])
    >>> u = -x @ K.T + 0.3
    >>> bool(np.allclose(oid.direct_gain(x, u), K, atol=1e-9))
    True
    """
    Z = np.column_stack([x, np.ones(len(x))])
    scale = np.linalg.norm(Z, axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(Z / scale, u, rcond=None)
    coef = coef / scale[:, None]
    return -coef[:4].T  # u = −K x + c


def block_bootstrap(
    plant: LinearPlant,
    xs: np.ndarray,
    us: np.ndarray,
    fs: float,
    fwb: float,
    n: int,
    seed: int,
    objective: str,
) -> dict:
    """Wingbeat-block bootstrap of the direct route: K̂ entries and relative Q̂/R̂ diagonals.

    Whole wingbeats of the filtered segment are resampled with replacement; each resample
    gives a direct-route K̂ (always) and, when the exact inverse LQR is feasible for it, the
    relative weights (the approximate inverse, ~1 s a solve, is not run per resample).
    Percentile intervals at 95 %. They measure sampling variation within the segment only,
    not the errors-in-variables bias that tracking noise puts into the regression (on the
    synthetic set K_true often lies outside them).

    Parameters
    ----------
    plant : LinearPlant
        Open-loop model whose ``A`` (4, 4) and ``B`` (4, p) the exact inverse LQR uses.
    xs : ndarray, shape (N, 4)
        Filtered states of the segment, as for :func:`direct_gain`.
    us : ndarray, shape (N, p)
        Filtered inputs of the segment.
    fs : float
        Sample rate, Hz.
    fwb : float
        Wingbeat frequency, Hz; a block is ``round(fs / fwb)`` samples (at least 2).
    n : int
        Number of bootstrap resamples.
    seed : int
        Seed of the NumPy random generator choosing the blocks.
    objective : {"max_diagonal", "condition"}
        Objective of the exact inverse LQR (:func:`oidviz.inverse.inverse_lqr`).

    Returns
    -------
    dict
        ``{"status": "skipped", "reason": ...}`` with fewer than 4 whole wingbeats;
        otherwise the counts ``n_resamples``, ``n_optimal``, ``n_not_optimal``, the
        labels ``route``, ``block``, ``level`` (0.95), the 2.5/97.5 % percentiles
        ``K_lo``/``K_hi`` (nested lists, shape (p, 4)) and, when any resample was
        optimal, ``Q_rel_lo``/``Q_rel_hi`` and ``R_rel_lo``/``R_rel_hi``: the diagonals
        of Q̂ and R̂ each normalised to sum 1.
    """
    rng = np.random.default_rng(seed)
    L = max(2, int(round(fs / fwb)))
    nb = len(xs) // L
    if nb < 4:
        return {"status": "skipped", "reason": f"only {nb} whole wingbeats"}
    blocks = np.arange(nb * L).reshape(nb, L)
    qs, rs, ks, fails = [], [], [], 0
    for _ in range(n):
        idx = blocks[rng.integers(0, nb, nb)].ravel()
        K = direct_gain(xs[idx], us[idx])
        ks.append(K)
        inv = inverse_lqr(plant.A, plant.B, K, objective=objective, approximate=False)
        if inv.status != "optimal":
            fails += 1
            continue
        q, r = np.diag(inv.Q), np.diag(inv.R)
        qs.append(q / q.sum())
        rs.append(r / r.sum())
    out = {
        "n_resamples": n,
        "n_optimal": len(qs),
        "n_not_optimal": fails,
        "route": "direct",
        "block": "one wingbeat",
        "level": 0.95,
    }
    out["K_lo"], out["K_hi"] = (a.tolist() for a in np.percentile(ks, [2.5, 97.5], axis=0))
    if qs:
        out["Q_rel_lo"], out["Q_rel_hi"] = np.percentile(qs, [2.5, 97.5], axis=0).tolist()
        out["R_rel_lo"], out["R_rel_hi"] = np.percentile(rs, [2.5, 97.5], axis=0).tolist()
    return out
