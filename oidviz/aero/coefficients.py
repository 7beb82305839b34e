"""Translational force coefficients of a *Drosophila* wing (paper Eq 23; Dickinson et al. 1999).

The quasi-steady model takes lift and drag coefficients from RoboFly measurements on a
dynamically scaled *Drosophila* wing revolving at constant angle of attack:

    C_L(alpha) = 0.225 + 1.58 sin(2.13 alpha - 7.2 deg)
    C_D(alpha) = 1.92  - 1.55 cos(2.04 alpha - 9.82 deg)

with alpha in degrees in the fit, measured over 0 <= alpha <= 90 deg. Functions here take
alpha in rad. Faruque et al. (2018) cite "Dickinson et al. 1954"; that is this 1999 paper,
whose first page is 1954.

References
----------
Dickinson, M. H., Lehmann, F.-O. & Sane, S. P. (1999) Wing rotation and the aerodynamic basis
of insect flight. Science 284:1954-1960.
Sane, S. P. & Dickinson, M. H. (2002) The aerodynamic effects of wing rotation and a revised
quasi-steady model of flapping flight. J Exp Biol 205:1087-1096 (rotational coefficient).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AeroCoefficients", "DLS1999"]


@dataclass(frozen=True)
class AeroCoefficients:
    """Lift/drag curve ``C_L = l0 + l1 sin(l2 a - l3)``, ``C_D = d0 - d1 cos(d2 a - d3)``.

    ``a`` is the angle of attack in degrees inside the fit (as published); the phase offsets
    ``l3``/``d3`` are in degrees. ``C_rot`` is the rotational-force coefficient
    (``F_rot = C_rot rho alpha_dot c^2 |U| dr``).

    Attributes
    ----------
    l0, l1, l2, l3, d0, d1, d2, d3 : float
        Fit constants (dimensionless; l3, d3 in degrees).
    C_rot : float
        Rotational coefficient (dimensionless).
    source : str
        Citation of the numbers.
    """

    l0: float = 0.225
    l1: float = 1.58
    l2: float = 2.13
    l3: float = 7.2
    d0: float = 1.92
    d1: float = 1.55
    d2: float = 2.04
    d3: float = 9.82
    C_rot: float = 1.55
    source: str = (
        "C_L, C_D: Dickinson, Lehmann & Sane 1999, Science 284:1954 (Faruque et al. 2018 Eq 23); "
        "C_rot = 1.55: Sane & Dickinson 2002, J Exp Biol 205:1087"
    )

    def C_L(self, alpha: np.ndarray) -> np.ndarray:
        """Lift coefficient at angle of attack ``alpha`` (rad).

        Parameters
        ----------
        alpha : array_like
            Angle of attack, rad, any shape; the fit was measured over 0 to pi/2
            (Dickinson, Lehmann & Sane 1999), so values outside are an extrapolation (the
            blade-element model folds the angle into that range, Eq 25).

        Returns
        -------
        ndarray
            Dimensionless ``l0 + l1 sin(l2 a - l3)`` with ``a`` in degrees, same shape as
            ``alpha`` (about 0.03 at 0, 1.8 near 45 deg, 0.10 at 90 deg for :data:`DLS1999`).
        """
        a = np.rad2deg(alpha)
        return self.l0 + self.l1 * np.sin(np.deg2rad(self.l2 * a - self.l3))

    def C_D(self, alpha: np.ndarray) -> np.ndarray:
        """Drag coefficient at angle of attack ``alpha`` (rad).

        Parameters
        ----------
        alpha : array_like
            Angle of attack, rad, any shape; fitted over 0 to pi/2 (Dickinson, Lehmann &
            Sane 1999).

        Returns
        -------
        ndarray
            Dimensionless ``d0 - d1 cos(d2 a - d3)`` with ``a`` in degrees, same shape as
            ``alpha`` (about 0.39 at 0, 1.7 at 45 deg and 3.5 at 90 deg for :data:`DLS1999`).
        """
        a = np.rad2deg(alpha)
        return self.d0 - self.d1 * np.cos(np.deg2rad(self.d2 * a - self.d3))


DLS1999 = AeroCoefficients()
