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


@dataclass(frozen=True)
class AnalysisSettings:
    """Everything a user can tune for one trial's analysis (JSON-able via :meth:`to_dict`).

    Attributes
    ----------
    criteria : SegmentCriteria
        Straight-flight thresholds (paper: 12°, 10%, 650°/s).
    crop : (float, float) or None
        Manual segment [t_start, t_stop], s; None = the longest accepted segment.
    filter_kind : {"matched", "butterworth", "none"}
        Matched = moving average over ``filter_periods`` wingbeats (Sect 5.2.2).
    filter_periods : float
    cutoff_hz : float or None
        Butterworth cut-off; default half the wingbeat frequency.
    filter_order : int
    plant : str
        ``"eq26"`` (paper Eq 26), ``"quasi_steady"`` (:func:`oidviz.plants.from_quasi_steady`
        at the trial's u0) or a path to a JSON/TOML plant file.
    route : {"ml_lqr", "direct", "closed_loop"}
        Which K̂ is reported: the structured estimate (weights directly) or a free gain
        inverted by the SDP.
    objective : {"max_diagonal", "condition"}
    bootstrap : int
        Bootstrap resamples (wingbeat blocks) for intervals of the direct route; 0 = none
        (the ``ml_lqr`` route has its own Cramér–Rao intervals and skips it).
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

    def replace(self, **changes) -> AnalysisSettings:
        return replace(self, **changes)

    def filter_spec(self, fs: float, f_wingbeat: float) -> FilterSpec:
        if self.filter_kind == "matched":
            return FilterSpec.matched(fs, f_wingbeat, self.filter_periods)
        if self.filter_kind == "butterworth":
            return FilterSpec.butterworth(fs, self.cutoff_hz or f_wingbeat / 2, self.filter_order)
        return FilterSpec.none(fs)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["criteria"] = asdict(self.criteria)
        d["crop"] = None if self.crop is None else list(self.crop)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AnalysisSettings:
        d = dict(d)
        crit = d.pop("criteria", None)
        if isinstance(crit, dict):
            known = set(SegmentCriteria.__dataclass_fields__)
            crit = SegmentCriteria(**{k: v for k, v in crit.items() if k in known})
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
    """``"eq26"``, ``"quasi_steady"`` (at ``u0``) or a plant file path → LinearPlant."""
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
