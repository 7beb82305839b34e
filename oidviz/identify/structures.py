"""Model structures for closed-loop identification: which entries of ``[A_cl | E]`` are free.

A :class:`Structure` fixes the known entries of the closed-loop model (kinematic rows,
gravity, the reference input) and names the free ones; :func:`microquad_closed_loop_structure`
(Faruque et al. 2018 Eq 21, Sect 3.3) and :func:`eq3_structure` (Eq 3) are the paper's two
patterns. Re-exported by :mod:`oidviz.identify`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Structure", "microquad_closed_loop_structure", "eq3_structure"]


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
        """Every entry of ``[A_cl | E]`` free.

        Parameters
        ----------
        n : int
            Number of states (rows of ``A_cl``).
        m : int
            Number of loop inputs (columns of ``E``).

        Returns
        -------
        Structure
            All n (n + m) entries free, starting values zero, default names
            ``a[i,j]`` / ``e[i,j]``.
        """
        return cls(np.ones((n, n + m), bool), np.zeros((n, n + m)), None)

    def matrix(self, theta: np.ndarray) -> np.ndarray:
        """``[A_cl | E]`` with the free entries set to ``theta`` (row-major order).

        Parameters
        ----------
        theta : ndarray, shape (n_free,)
            Values of the free parameters, in :attr:`param_names` order.

        Returns
        -------
        ndarray, shape (n, n + m)
            The model matrix, fixed entries from ``value``.
        """
        M = self.value.copy()
        M[self.free] = theta
        return M


def microquad_closed_loop_structure() -> Structure:
    """Structure of the micro-quadrotor tracking loop (Eq 21) with Sect 3.3's free parameters.

    Rows x_i and x are kinematic (x_i' = x − r, x' = u) and θ' = q; in the u row X_u
    and X_q are free (X_θ = −g fixed); the whole q row (M_xi, M_x, M_u, M_q, M_θ) is free
    because the feedback acts there. E = [−1, 0, 0, 0, 0]ᵀ (Eq 16) is fixed. (The paper
    also lists Z_u, which has no row in this 5-state model.)

    Returns
    -------
    Structure
        Shape (5, 6) over states [x_i, x, u, q, θ] and the reference r, with 7 free
        parameters (X_u, X_q, M_xi, M_x, M_u, M_q, M_theta) and g = 9.81 m/s² fixed.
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

    Parameters
    ----------
    g : float
        Gravitational acceleration, m/s²; fixes ``A[0, 3] = −g`` (the u' = −g θ term).

    Returns
    -------
    Structure
        Shape (4, 7) over states [u, w, q, θ] and inputs [Φ, β_c, φ_off], with the 13
        Eq 3 parameters free.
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
