"""What one insect analysis is computed from: :class:`AnalysisSettings`, and the plant it names."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from oidviz.conventions import FILTER_KINDS, ROUTES
from oidviz.filters import FilterSpec
from oidviz.plants import LinearPlant, drosophila_hydei, load_plant
from oidviz.segments import SegmentCriteria

#: most bootstrap resamples one analysis may ask for (each costs about 20 ms: the direct
#: route's regression and inverse-LQR SDP again), so a project file or a request cannot
#: tie a worker up for hours
MAX_BOOTSTRAP = 10_000


@dataclass(frozen=True)
class AnalysisSettings:
    """Everything a user can tune for one trial's analysis (JSON-able via :meth:`to_dict`).

    Attributes
    ----------
    criteria : SegmentCriteria
        Straight-flight thresholds in SI units (rad, rad/s; paper: 12°, 10 %, 650°/s). The
        CLI options and the app's fields give the pitch tolerance and the yaw-rate limit
        in degrees and degrees per second and convert them.
    crop : (float, float) or None
        Manual segment [t_start, t_stop], s (trial time); None = the longest accepted
        segment.
    filter_kind : {"matched", "butterworth", "none"}
        Matched = moving average over ``filter_periods`` wingbeats (Sect 5.2.2).
    filter_periods : float
        Window of the matched filter in wingbeat periods (1 in the paper).
    cutoff_hz : float or None
        Butterworth cut-off, Hz; None (or 0) = half the trial's wingbeat frequency.
    filter_order : int
        Order of one pass of the Butterworth filter (run forwards and backwards).
    plant : str
        ``"eq26"`` (paper Eq 26), ``"quasi_steady"`` (:func:`oidviz.plants.from_quasi_steady`
        at the trial's u0) or a path to a JSON/TOML plant file.
    route : {"ml_lqr", "direct", "closed_loop"}
        Which K̂ is reported: the structured estimate (weights directly) or a free gain
        inverted by the SDP.
    objective : {"max_diagonal", "condition"}
        Objective of the inverse-LQR SDP (:func:`oidviz.inverse.inverse_lqr`): Eq 12's
        maximally diagonal weights, or the condition number of Priess et al. 2015.
    bootstrap : int
        Bootstrap resamples (wingbeat blocks) for intervals of the direct route; 0 = none
        (the ``ml_lqr`` route has its own Cramér–Rao intervals and skips it); at most
        :data:`MAX_BOOTSTRAP`.
    seed : int
        Bootstrap seed.
    noise_budget : bool
        Estimate how much of each filtered state's and input's variance over the segment is
        tracking noise under the default :class:`oidviz.noise_budget.TrackingNoise` model
        (Fontaine et al. 2009 magnitudes), and say so when it is most of u or w.
    """

    criteria: SegmentCriteria = field(default_factory=SegmentCriteria)
    crop: tuple[float, float] | None = None
    filter_kind: str = FILTER_KINDS[0]
    filter_periods: float = 1.0
    cutoff_hz: float | None = None
    filter_order: int = 4
    plant: str = "eq26"
    route: str = ROUTES[0]
    objective: str = "max_diagonal"
    bootstrap: int = 0
    seed: int = 0
    noise_budget: bool = True

    def __post_init__(self) -> None:
        if self.crop is not None:
            a, b = (float(v) for v in self.crop)
            if not (math.isfinite(a) and math.isfinite(b) and b > a):
                raise ValueError(
                    f"crop: expected [t_start, t_stop] with t_stop > t_start, got {self.crop!r}"
                )
            object.__setattr__(self, "crop", (a, b))
        if self.filter_kind not in FILTER_KINDS:
            raise ValueError(
                f"filter_kind: expected one of {FILTER_KINDS}, got {self.filter_kind!r}"
            )
        if self.route not in ROUTES:
            raise ValueError(f"route: expected one of {ROUTES}, got {self.route!r}")
        if int(self.bootstrap) != self.bootstrap or self.bootstrap < 0:
            raise ValueError(f"bootstrap: expected a non-negative integer, got {self.bootstrap!r}")
        if self.bootstrap > MAX_BOOTSTRAP:
            raise ValueError(
                f"bootstrap: at most {MAX_BOOTSTRAP} resamples (about 20 ms each), "
                f"got {self.bootstrap!r}"
            )

    def replace(self, **changes: Any) -> AnalysisSettings:
        """A copy with some fields changed, validated like a new instance.

        Parameters
        ----------
        **changes : Any
            New values by field name (``route="direct"``, ``crop=(0.1, 0.4)``, ...), in the
            units of the attributes above (crop in s, ``cutoff_hz`` in Hz, ``criteria`` a
            :class:`~oidviz.segments.SegmentCriteria` in SI units).

        Returns
        -------
        AnalysisSettings
            A new instance; ``self`` is unchanged (the settings are frozen).

        Raises
        ------
        ValueError
            An invalid value (crop, filter kind, route or bootstrap count).
        TypeError
            A name that is not a field.
        """
        return replace(self, **changes)

    def filter_spec(self, fs: float, f_wingbeat: float) -> FilterSpec:
        """The filter these settings name, for a trial's frame rate and wingbeat frequency.

        Parameters
        ----------
        fs : float
            Frame rate of the trial, Hz.
        f_wingbeat : float
            Wingbeat frequency of the trial, Hz: the matched window is
            ``filter_periods / f_wingbeat`` s, and the Butterworth cut-off defaults to half
            of it.

        Returns
        -------
        FilterSpec
            ``FilterSpec.matched(fs, f_wingbeat, filter_periods)``,
            ``FilterSpec.butterworth(fs, cutoff_hz or f_wingbeat / 2, filter_order)`` or
            ``FilterSpec.none(fs)``, by ``filter_kind``.
        """
        if self.filter_kind == "matched":
            return FilterSpec.matched(fs, f_wingbeat, self.filter_periods)
        if self.filter_kind == "butterworth":
            return FilterSpec.butterworth(fs, self.cutoff_hz or f_wingbeat / 2, self.filter_order)
        return FilterSpec.none(fs)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-ready), the inverse of :meth:`from_dict`.

        Returns
        -------
        dict
            Every field by name; ``criteria`` as a dict of the
            :class:`~oidviz.segments.SegmentCriteria` fields in SI units (``pitch_tol`` in
            rad, ``yaw_rate_max`` in rad/s, not the degrees of the CLI and the app), and
            ``crop`` as a list ``[t_start, t_stop]`` (s) or None.
        """
        d = asdict(self)
        d["criteria"] = asdict(self.criteria)
        d["crop"] = None if self.crop is None else list(self.crop)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AnalysisSettings:
        """Settings from the form :meth:`to_dict` writes.

        Parameters
        ----------
        d : dict
            Field values by name, as :meth:`to_dict` gives them; missing fields take their
            defaults. ``criteria`` may be a dict of
            :class:`~oidviz.segments.SegmentCriteria` fields in SI units (a key that is
            not a field is an error, missing ones take their defaults) or a ``SegmentCriteria``;
            ``crop`` a two-element sequence (s). ``d`` itself is not modified.

        Returns
        -------
        AnalysisSettings
            The validated settings.

        Raises
        ------
        ValueError
            A top-level key that is not a field, or an invalid value.
        """
        d = dict(d)
        crit = d.pop("criteria", None)
        if isinstance(crit, dict):
            known = set(SegmentCriteria.__dataclass_fields__)
            unknown = sorted(set(crit) - known)
            if unknown:
                raise ValueError(
                    f"criteria: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})"
                )
            crit = SegmentCriteria(**crit)
        if crit is not None:
            d["criteria"] = crit
        if d.get("crop") is not None:
            d["crop"] = tuple(d["crop"])
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"settings: unknown field(s) {unknown}")
        return cls(**d)


METHODS = {
    "ml_lqr": "maximum likelihood (posterior mode under a weak prior centred on Bryson's rule) "
    "of diagonal LQR weights from the raw arc length, height, pitch and inputs: Kalman filter "
    "over the closed loop with motor noise, gusts and tracking errors (oidviz.ml_lqr)",
    "direct": "least squares of the inputs on the states with an intercept (u = −K x + c)",
    "closed_loop": "equation error on the A_cl structure (rows u, w, q free, θ' = q) with "
    "Savitzky–Golay state derivatives, as the paper's SIDPAC fit; then Eq 7. No output-error "
    "refinement: this route has no measured input (the loop is driven by unmeasured "
    "disturbances), so a simulation from x0 only decays and cannot be fitted",
}


def resolve_plant(spec: str, u0: float | None = None) -> LinearPlant:
    """The insect plant an :attr:`AnalysisSettings.plant` string names.

    Parameters
    ----------
    spec : str
        ``"eq26"`` (:func:`oidviz.plants.drosophila_hydei`, Faruque et al. 2018, Eq 26),
        ``"quasi_steady"`` (:func:`oidviz.plants.from_quasi_steady`, linearised at ``u0``),
        or anything else as the path of a ``.json`` or ``.toml`` plant file
        (:func:`oidviz.plants.load_plant`).
    u0 : float, optional
        Forward trim speed for ``"quasi_steady"``, m/s, usually the segment's mean ``u``;
        None or non-finite = 0.368 m/s (the trial of Fig 13). Ignored by the other specs.

    Returns
    -------
    LinearPlant
        The open-loop model with 4 states ``[u, w, q, θ]`` and 3 inputs
        ``[Φ, β_c, φ_off]`` (SI units, β_c in the Eq 26 sense).

    Raises
    ------
    ValueError
        A plant file that cannot be read (:class:`oidviz.plants.PlantFileError`) or whose A
        is not (4, 4) or B not (4, 3), or a quasi-steady trim that fails.
    """
    if spec == "eq26":
        return drosophila_hydei()
    if spec == "quasi_steady":
        from oidviz.plants import from_quasi_steady

        return from_quasi_steady(u0=0.368 if u0 is None or not np.isfinite(u0) else float(u0))
    path = Path(spec)
    plant = load_plant(path)
    if plant.A.shape != (4, 4) or plant.B.shape != (4, 3):
        raise ValueError(
            f"plant: {path} has A {plant.A.shape}, B {plant.B.shape}; the insect "
            "analysis needs 4 states [u, w, q, theta] and 3 inputs"
        )
    return plant
