"""Wing and body morphology for the quasi-steady model, with *Drosophila hydei* defaults.

Every default carries its source in ``MORPHOLOGY_SOURCES``. Most *D. hydei* numbers come from
the Dickinson lab's body-model analysis code and have no published source; "unverified" means
no independent source confirms them, so treat them as adjustable parameters.

Body frame b (oidviz convention): origin at the centre of mass, x_b forward along the body long
axis, y_b to the fly's left, z_b dorsal. SI units throughout.

Spanwise chord distribution
---------------------------
The chord follows Ellington's (1984) beta distribution, ``c(r) ~ r^(p-1) (1-r)^(q-1)`` on
``r = r/R`` in [0, 1], with first and second moments ``r1_hat`` and ``r2_hat``. Only ``r2_hat``
is given for *D. hydei*; ``r1_hat`` follows Ellington's empirical relation
``r2_hat = 0.929 r1_hat^0.732`` unless set explicitly.

References
----------
Ellington, C. P. (1984) The aerodynamics of hovering insect flight. II. Morphological
parameters. Phil Trans R Soc Lond B 305:17-40.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy import special

__all__ = ["Morphology", "MORPHOLOGY_SOURCES", "WingStrips", "wing_strips"]

MORPHOLOGY_SOURCES = {
    "mass": "2.05 mg: midpoint of the D. hydei body mass range 1.8 mg (starved) - 2.3 mg "
    "(fresh), from the Dickinson lab's body-model analysis code (unpublished)",
    "wing_length": "2.99 mm, from the Dickinson lab's body-model analysis code (unpublished)",
    "aspect_ratio": "R / mean chord = 3.158 (mean chord 0.947 mm, area 2.83 mm^2), from the "
    "Dickinson lab's body-model analysis code (unpublished)",
    "r2_hat": "0.59, derived from a template wing outline in the Dickinson lab's analysis code "
    "(unpublished); unverified",
    "r1_hat": "None: from Ellington 1984 r2 = 0.929 r1^0.732 (r1 ~ 0.538 for r2 = 0.59)",
    "body_length": "3.14 mm, from the Dickinson lab's body-model analysis code (unpublished)",
    "hinge": "[0.2021, 0.1055, 0.1477] body lengths from the centre of mass (x fwd, y left, "
    "z dorsal). The Dickinson lab's body-model analysis code (unpublished) gives "
    "[0.2021, +-0.1055, -0.1477] from its body-model origin. That frame is x forward, y right, "
    "z down: the Dickinson-lab flycity code "
    "(FlyRanch/flycity, Initial_cg_and_orientation.m) sets the body's initial orientation "
    "with R_strk' * diag(1, -1, -1). So its z = -0.1477 is dorsal, +0.1477 in our z-dorsal "
    "frame, as anatomy says (the wings articulate on the dorsal thorax). Eq 26 agrees: at fixed "
    "kinematics its M_u > 0 needs the hinge above the centre of mass "
    "(benchmarks/qs_sign_study.py [3]). ASSUMPTION: that origin is the centre of mass (the "
    "flycity body model also stores a separate cg_b, value not available here)",
    "I_yy": "1.6e-12 kg m^2, pitch moment of inertia of a cylinder body model (derived, close "
    "to m L^2 / 12), from the Dickinson lab's body-model analysis code (unpublished)",
}


@dataclass(frozen=True)
class Morphology:
    """Body and wing morphology (SI units).

    Attributes
    ----------
    mass : float
        Body mass, kg.
    wing_length : float
        Wing length R (hinge to tip), m.
    aspect_ratio : float
        R / mean chord (one wing).
    r2_hat : float
        Non-dimensional radius of the second moment of area, ``r2^2 = (1/(S R^2)) int c r^2 dr``.
    r1_hat : float or None
        Non-dimensional first moment of area; None derives it from ``r2_hat`` (Ellington 1984).
    body_length : float
        Body length, m (unit of ``hinge``).
    hinge : tuple of 3 floats
        Left-wing hinge position from the centre of mass in body lengths, body frame
        (x forward, y left, z dorsal); the right hinge mirrors y.
    I_yy : float
        Pitch moment of inertia about the centre of mass, kg m^2.
    """

    mass: float = 2.05e-6
    wing_length: float = 2.99e-3
    aspect_ratio: float = 3.158
    r2_hat: float = 0.59
    r1_hat: float | None = None
    body_length: float = 3.14e-3
    hinge: tuple[float, float, float] = (0.2021, 0.1055, 0.1477)
    I_yy: float = 1.6e-12

    def __post_init__(self) -> None:
        for name in ("mass", "wing_length", "aspect_ratio", "body_length", "I_yy"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"Morphology.{name}: must be positive and finite, got {v}")
            object.__setattr__(self, name, v)
        r2 = float(self.r2_hat)
        if not 0 < r2 < 1:
            raise ValueError(f"Morphology.r2_hat: must lie in (0, 1), got {r2}")
        object.__setattr__(self, "r2_hat", r2)
        hinge = tuple(float(v) for v in self.hinge)
        if len(hinge) != 3 or not all(np.isfinite(hinge)):
            raise ValueError(f"Morphology.hinge: expected 3 finite numbers, got {self.hinge}")
        object.__setattr__(self, "hinge", hinge)
        r1 = self.r1_hat_value
        if not (r1**2 < r2**2 < r1):
            raise ValueError(
                f"Morphology.r1_hat: {r1:.4f} with r2_hat {r2:.4f} is not a valid wing shape "
                "(need r1^2 < r2^2 < r1)"
            )

    @property
    def r1_hat_value(self) -> float:
        """First-moment radius used (given, or from Ellington's r2 = 0.929 r1^0.732)."""
        if self.r1_hat is not None:
            return float(self.r1_hat)
        return float((self.r2_hat / 0.929) ** (1.0 / 0.732))

    @property
    def mean_chord(self) -> float:
        """Mean chord R / aspect ratio, m."""
        return self.wing_length / self.aspect_ratio

    @property
    def wing_area(self) -> float:
        """Area S of one wing, m^2."""
        return self.wing_length * self.mean_chord

    @property
    def weight(self) -> float:
        """Body weight m g, N (g = 9.81 m/s^2 as in Eq 26)."""
        return self.mass * 9.81

    def hinge_position(self, side: int) -> np.ndarray:
        """Hinge position in the body frame, m; ``side`` +1 left, -1 right.

        Parameters
        ----------
        side : {1, -1}
            +1 for the left wing, -1 for the right wing (multiplies the lateral coordinate).

        Returns
        -------
        ndarray, shape (3,)
            Hinge position relative to the centre of mass, body frame (x_b forward, y_b left,
            z_b dorsal), m: :attr:`hinge` (body lengths) times :attr:`body_length`.
        """
        x, y, z = self.hinge
        return np.array([x, side * y, z]) * self.body_length

    def to_dict(self) -> dict:
        """Parameters as plain numbers (SI), with derived values and sources.

        Returns
        -------
        dict
            Every field (``hinge`` as a list; ``r1_hat`` as a note when it is derived), plus
            ``r1_hat_used``, ``mean_chord`` (m), ``wing_area`` (m^2) and ``sources``
            (a copy of :data:`MORPHOLOGY_SOURCES`); JSON-serialisable.
        """
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["hinge"] = list(self.hinge)
        if self.r1_hat is None:
            d["r1_hat"] = "derived from r2_hat (Ellington 1984)"
        d["r1_hat_used"] = self.r1_hat_value
        d["mean_chord"] = self.mean_chord
        d["wing_area"] = self.wing_area
        d["sources"] = dict(MORPHOLOGY_SOURCES)
        return d


@dataclass(frozen=True)
class WingStrips:
    """Spanwise blade elements of one wing.

    Attributes
    ----------
    r : ndarray, shape (N,)
        Strip radius from the hinge, m: the radius preserving the strip's second moment of area,
        so ``sum(area * r**2) = S R^2 r2_hat^2`` exactly (Eq 23's closed form is reproduced).
    area : ndarray, shape (N,)
        Strip area, m^2 (sums to S).
    chord : ndarray, shape (N,)
        Mean strip chord, m (area / strip width).
    width : float
        Strip width dr, m.
    """

    r: np.ndarray
    area: np.ndarray
    chord: np.ndarray
    width: float


def wing_strips(morph: Morphology, n_strips: int = 20) -> WingStrips:
    """Cut the wing into ``n_strips`` equal-width spanwise strips (beta chord distribution).

    Parameters
    ----------
    morph : Morphology
        Gives the wing length R, area S and the radii ``r1_hat``, ``r2_hat`` of Ellington's
        (1984) beta-distributed chord.
    n_strips : int
        Number of strips of width ``R / n_strips`` from hinge to tip (>= 1).

    Returns
    -------
    WingStrips
        Strip radii (m, preserving each strip's second moment of area, so the strips
        reproduce ``S R^2 r2_hat^2`` exactly), areas (m^2, summing to S), mean chords (m) and
        the strip width (m).

    Raises
    ------
    ValueError
        ``n_strips`` < 1.
    """
    n = int(n_strips)
    if n < 1:
        raise ValueError(f"n_strips: must be >= 1, got {n_strips}")
    r1, r2 = morph.r1_hat_value, morph.r2_hat
    nu = r1 * (1 - r1) / (r2**2 - r1**2) - 1.0
    p, q = r1 * nu, (1 - r1) * nu
    edges = np.linspace(0.0, 1.0, n + 1)
    frac = np.diff(special.betainc(p, q, edges))
    # E[r^2 ; strip] of Beta(p, q) = p(p+1)/((p+q)(p+q+1)) * dI_{p+2,q}
    m2 = p * (p + 1) / ((p + q) * (p + q + 1)) * np.diff(special.betainc(p + 2, q, edges))
    r_hat = np.sqrt(m2 / frac)
    R, S = morph.wing_length, morph.wing_area
    width = R / n
    area = S * frac
    return WingStrips(r=r_hat * R, area=area, chord=area / width, width=width)
