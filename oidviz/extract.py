"""Feedback-gain extraction (paper Sect 3.4, Eq 4–8).

Given the open-loop model (A, B) and an identified closed-loop matrix A_cl, the gain
is the least-squares solution of ``B K = A − A_cl`` (Eq 5): ``K̂ = B†(A − A_cl)`` (Eq 7),
which minimises the Frobenius residual of Eq 8. We solve it with ``numpy.linalg.lstsq``
(an SVD) rather than forming ``(BᵀB)⁻¹Bᵀ``: the insect's B has entries from 1e-2 to
6e4, and the normal equations would square that conditioning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oidviz.control import check_matrix, check_system

__all__ = ["GainResult", "extract_gain"]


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


def extract_gain(A, B, A_cl) -> GainResult:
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

    Raises
    ------
    ValueError
        Shapes that do not match, or NaN/Inf entries; the message names the argument.

    References
    ----------
    Faruque et al. 2018, Eq 4–8.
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
