"""One trial's analysis: :class:`TrialResult`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from oidviz.conventions import INPUT_NAMES, STATE_NAMES
from oidviz.insect.settings import METHODS
from oidviz.inverse import InverseLQRResult
from oidviz.jsonsafe import json_safe
from oidviz.ml_lqr import (
    MLLQRResult,
)
from oidviz.segments import Segmentation


@dataclass(frozen=True, kw_only=True)
class TrialResult:
    """One trial's analysis. Arrays in SI units; ``to_dict`` gives the JSON form.

    Attributes
    ----------
    trial_id, status, reason : str
        ``status``: "ok" (Q̂/R̂ optimal for K̂), "flagged" (``ml_lqr`` weights the data do
        not support well: see ``reason``), "approximate" (no exact weights; nearest
        optimal gain), "infeasible", "no_segment", "too_short", "failed", "cancelled"
        (``should_stop`` ended the slow stage: the fast stages' fields only), "preview"
        (the fast stages, before the slow one).
    segment : (float, float) or None
        Analysed [t_start, t_stop], s.
    segmentation : Segmentation or None
        Candidates with their reasons, for these settings' criteria.
    crop_warning : str
        Non-empty when a manual crop leaves the accepted region.
    u0 : float
        Mean forward speed over the segment, m/s.
    fit_pct : ndarray, shape (4,) or None
        NRMSE fit % of the closed-loop simulation (Fig 13) per state.
    route : str
        Which route gave ``K_hat``.
    K_hat, K_direct, K_closed_loop : ndarray, shape (3, 4) or None
        Gains ``u = −K x``, rad per (m/s, m/s, rad/s, rad): the reported one (of
        ``route``), the direct regression's and the closed-loop route's (Eq 7; None when
        that route failed).
    K_distance : float
        ‖K_direct − K_closed_loop‖_F / ‖K_direct‖_F (open-loop model consistency check).
    Q_hat, R_hat : ndarray or None
        Normalised weights (tr R̂ = 3) for ``K_hat``.
    inverse : InverseLQRResult or None
        The inverse-LQR SDP on ``K_hat`` (routes ``direct`` and ``closed_loop``).
    gain_relative_residual : float
        Eq 8 residual of the closed-loop route's extraction, relative.
    t_seg, x_seg, u_seg, x_sim : ndarray or None
        Segment times, filtered de-meaned states and inputs, and the simulation.
    K_true, K_error, K_error_direct, K_error_closed_loop : ndarray or float or None
        For synthetic trials: the true gain (3, 4) and ‖K̂ − K_true‖_F / ‖K_true‖_F of
        ``K_hat``, ``K_direct`` and ``K_closed_loop``; None otherwise.
    ci : dict
        Intervals of K̂ and of the relative Q̂ and R̂ diagonal weights: 90 % Cramér–Rao
        intervals of the ``ml_lqr`` route, or the direct route's 95 % bootstrap when
        requested.
    ml : MLLQRResult or None
        The structured estimate (``ml_lqr`` route): noise levels, likelihood, information.
    route_checks : dict
        The inverse-LQR SDP's verdict on the free-gain routes' K̂ (``direct``,
        ``closed_loop``) when the ``ml_lqr`` route is reported.
    noise_budget : dict
        The tracking-noise share of the segment's filtered states and inputs
        (:mod:`oidviz.noise_budget`) when :attr:`AnalysisSettings.noise_budget` is set.
    filter : dict
        The filter spec applied.
    plant : dict
        Plant description and source.
    settings : dict
        The :class:`~oidviz.insect.AnalysisSettings` used (:meth:`AnalysisSettings.to_dict`).
    timings : dict
        Seconds per stage.
    """

    trial_id: str
    status: str
    reason: str
    segment: tuple[float, float] | None = None
    segmentation: Segmentation | None = None
    crop_warning: str = ""
    u0: float = float("nan")
    fit_pct: np.ndarray | None = None
    route: str | None = None
    K_hat: np.ndarray | None = None
    K_direct: np.ndarray | None = None
    K_closed_loop: np.ndarray | None = None
    K_distance: float = float("nan")
    Q_hat: np.ndarray | None = None
    R_hat: np.ndarray | None = None
    inverse: InverseLQRResult | None = None
    gain_relative_residual: float = float("nan")
    t_seg: np.ndarray | None = None
    x_seg: np.ndarray | None = None
    u_seg: np.ndarray | None = None
    x_sim: np.ndarray | None = None
    K_true: np.ndarray | None = None
    K_error: float | None = None
    K_error_direct: float | None = None
    K_error_closed_loop: float | None = None
    ci: dict = field(default_factory=dict)
    ml: MLLQRResult | None = None
    route_checks: dict = field(default_factory=dict)
    noise_budget: dict = field(default_factory=dict)
    filter: dict = field(default_factory=dict)
    plant: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def inverse_status(self) -> str | None:
        return None if self.inverse is None else self.inverse.status

    def relative_weights(self) -> tuple[np.ndarray, np.ndarray] | None:
        """diag(Q̂)/Σ diag(Q̂) and diag(R̂)/Σ diag(R̂) (Fig 15), or None.

        Returns
        -------
        tuple of ndarray, or None
            The relative state weights, shape (4,), for u, w, q, θ and the relative input
            weights, shape (3,), for Φ, β_c, φ_off, each summing to 1 (of the weights in
            SI units); None when the result has no weights.
        """
        if self.Q_hat is None or self.R_hat is None:
            return None
        q, r = np.diag(self.Q_hat), np.diag(self.R_hat)
        return q / q.sum(), r / r.sum()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (strict JSON: NaN and ±inf become None).

        Returns
        -------
        dict
            The scalar, gain and weight fields and the dicts under their own names
            (``trial_id`` as ``trial``, ``ml`` as ``ml_lqr``, arrays as nested lists),
            the segmentation as ``segment_candidates``, the inverse result as
            ``inverse_status``, ``inverse_reason`` and ``inverse_gain_error``, plus
            ``Q_rel`` and ``R_rel`` (:meth:`relative_weights`), ``methods`` (how each
            route works, when there is a K̂) and ``units``. The time series (``t_seg``,
            ``x_seg``, ``u_seg``, ``x_sim``) are left out.
        """

        def arr(a):
            return None if a is None else np.asarray(a).tolist()

        rw = self.relative_weights()
        return json_safe(
            {
                "trial": self.trial_id,
                "status": self.status,
                "reason": self.reason,
                "segment": None if self.segment is None else list(self.segment),
                "segment_candidates": (
                    None
                    if self.segmentation is None
                    else [c.to_dict() for c in self.segmentation.candidates]
                ),
                "crop_warning": self.crop_warning,
                "u0": self.u0,
                "fit_pct": arr(self.fit_pct),
                "route": self.route,
                "methods": None if self.K_hat is None else dict(METHODS),
                "K_hat": arr(self.K_hat),
                "K_direct": arr(self.K_direct),
                "K_closed_loop": arr(self.K_closed_loop),
                "K_distance": self.K_distance,
                "gain_relative_residual": self.gain_relative_residual,
                "Q_hat": arr(self.Q_hat),
                "R_hat": arr(self.R_hat),
                "Q_rel": None if rw is None else rw[0].tolist(),
                "R_rel": None if rw is None else rw[1].tolist(),
                "inverse_status": self.inverse_status,
                "inverse_reason": None if self.inverse is None else self.inverse.reason,
                "inverse_gain_error": None if self.inverse is None else self.inverse.gain_error,
                "K_true": arr(self.K_true),
                "K_error": self.K_error,
                "K_error_direct": self.K_error_direct,
                "K_error_closed_loop": self.K_error_closed_loop,
                "ci": self.ci,
                "ml_lqr": None if self.ml is None else self.ml.to_dict(),
                "route_checks": self.route_checks,
                "noise_budget": self.noise_budget,
                "filter": self.filter,
                "plant": self.plant,
                "settings": self.settings,
                "timings": self.timings,
                "units": {
                    "u0": "m/s",
                    "segment": "s",
                    "K": "rad per (m/s, m/s, rad/s, rad)",
                    "states": list(STATE_NAMES),
                    "inputs": list(INPUT_NAMES),
                },
            }
        )
