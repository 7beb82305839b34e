"""Per-trial insect OID: raw kinematics → segment → filter → K̂ → Q̂/R̂ (Sect 4.2, 5.2.2–5.4.2).

:func:`prepare_trial` does the expensive, settings-independent work once per trial (body
and wing kinematics, model states and inputs, the wingbeat frequency); :func:`analyze`
does the rest for given :class:`AnalysisSettings` and never raises for a failed stage:
the :class:`TrialResult` carries a ``status`` and a ``reason``.

Three routes to K̂; the two free-gain routes are always computed and reported, with the
inverse-LQR SDP's verdict on their K̂:

``"ml_lqr"`` (default; structured OID, :mod:`oidviz.ml_lqr`)
    Estimate the LQR weights themselves: ``K = lqr(A, B, Q, R)`` with diagonal Q, R, by
    maximising the likelihood of the raw tracked pose (arc length, height, pitch) and the
    measured inputs under the closed loop with motor noise, gusts and tracking errors.
    Every estimate is a stabilising LQR gain with weights, with Cramér–Rao intervals.
``"direct"``
    The insect's inputs are measured, so regress the filtered inputs on the filtered
    states, ``u = −K x + c``, by least squares over the segment. Not in the paper; it is
    also a consistency check of the open-loop model (``K_distance``).
``"closed_loop"`` (the paper's route)
    Identify ``x' = A_cl x + c`` from the filtered states by equation error
    (Savitzky–Golay derivatives; θ' = q fixed), then Eq 7: ``K̂ = B†(A − A_cl)``.
    The regressors are noisy filtered states, so the estimate is biased (errors in
    variables, see :mod:`oidviz.identify`); output error does not apply because the loop
    is driven by unmeasured process noise. Measured on the synthetic set this route is
    far off (see the README); the result says which route gave ``K_hat``.

Sign of β_c: the model input β_c is the Eq 26 sense, positive when the stroke plane tilts
*forward* (Eq 26: X_β ≈ +g, M_β < 0), the opposite of the kinematic stroke-plane angle
(:data:`oidviz.conventions.BETA_C_SIGN`); :attr:`oidviz.kinematics.WingKinematics.inputs`
applies it, and :func:`model_inputs` returns those inputs.

States are de-meaned over the analysed segment (perturbations about the segment's mean
flight condition; an intercept in the direct regression). Inputs likewise.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from oidviz.blas import single_threaded
from oidviz.control import simulate
from oidviz.conventions import FILTER_KINDS, INPUT_NAMES, ROUTES, STATE_NAMES
from oidviz.extract import block_bootstrap, direct_gain, extract_gain
from oidviz.filters import FilterSpec, apply_filter
from oidviz.identify import Structure, fit_percent, identify
from oidviz.inverse import InverseLQRResult, inverse_lqr
from oidviz.jsonsafe import json_safe
from oidviz.kinematics import body_kinematics, wing_kinematics
from oidviz.ml_lqr import (
    MLLQRResult,
    NoiseShape,
    default_noise_theta,
    fit_ml_lqr,
    nearest_lqr_theta,
    segment_measurements,
)
from oidviz.noise_budget import TrackingNoise, noise_sd, reliability
from oidviz.plants import LinearPlant, drosophila_hydei, load_plant
from oidviz.segments import Segmentation, SegmentCriteria, straight_segments_from_body
from oidviz.series import mask_runs

__all__ = [
    "AnalysisSettings",
    "PreparedTrial",
    "TrialResult",
    "prepare_trial",
    "analyze",
    "fast_stages",
    "FastStages",
    "analyze_trial",
    "model_inputs",
    "resolve_plant",
    "population_summary",
    "ROUTES",
    "STATE_NAMES",
    "INPUT_NAMES",
]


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


@dataclass(frozen=True)
class PreparedTrial:
    """Settings-independent per-trial work (cache one per trial).

    Attributes
    ----------
    trial : Trial
    body : BodyKinematics
    wings : WingKinematics
    x : ndarray, shape (N, 4)
        ``[u, w, q, θ]`` absolute (m/s, m/s, rad/s, rad); de-meaned later per segment.
    u : ndarray, shape (N, 3)
        Model inputs ``[Φ, β_c, φ_off]`` perturbations (rad), Eq 26 sign convention.
    f_wingbeat : float
        Detected wingbeat frequency, Hz.
    default_segmentation : Segmentation
        With the paper's criteria.
    prepare_s : float
        Time spent, s.
    """

    trial: Any
    body: Any
    wings: Any
    x: np.ndarray
    u: np.ndarray
    f_wingbeat: float
    default_segmentation: Segmentation
    prepare_s: float

    @property
    def t(self) -> np.ndarray:
        return self.body.t

    @property
    def fs(self) -> float:
        return float(self.body.fs)


def model_inputs(wings) -> np.ndarray:
    """Model inputs ``[Φ, β_c, φ_off]`` (Eq 26 order and sign) from wing kinematics, (N, 3), rad.

    :attr:`oidviz.kinematics.WingKinematics.inputs` (β_c sign:
    :data:`oidviz.conventions.BETA_C_SIGN`).
    """
    return wings.inputs


@single_threaded
def prepare_trial(trial) -> PreparedTrial:
    """Body and wing kinematics, model states and inputs, default segmentation."""
    t0 = time.perf_counter()
    fs = float(trial.frame_rate)
    body = body_kinematics(trial.position, trial.q_body, fs, trial.valid)
    wings = wing_kinematics(fs, trial.q_body, trial.q_left, trial.q_right, trial.valid)
    x = body.states
    u = model_inputs(wings)
    seg = straight_segments_from_body(body, wings.f_wingbeat, SegmentCriteria())
    return PreparedTrial(
        trial, body, wings, x, u, float(wings.f_wingbeat), seg, time.perf_counter() - t0
    )


@dataclass(frozen=True, kw_only=True)
class TrialResult:
    """One trial's analysis. Arrays in SI units; ``to_dict`` gives the JSON form.

    Attributes
    ----------
    trial_id, status, reason : str
        ``status``: "ok" (Q̂/R̂ optimal for K̂), "flagged" (``ml_lqr`` weights the data do
        not support well: see ``reason``), "approximate" (no exact weights; nearest
        optimal gain), "infeasible", "no_segment", "too_short", "failed".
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
    K_distance : float
        ‖K_direct − K_closed_loop‖_F / ‖K_direct‖_F (open-loop model consistency check).
    Q_hat, R_hat : ndarray or None
        Normalised weights (tr R̂ = 3) for ``K_hat``.
    inverse : InverseLQRResult or None
    gain_relative_residual : float
        Eq 8 residual of the closed-loop route's extraction, relative.
    t_seg, x_seg, u_seg, x_sim : ndarray or None
        Segment times, filtered de-meaned states and inputs, and the simulation.
    K_true, K_error, K_error_direct, K_error_closed_loop :
        For synthetic trials: ‖K̂ − K_true‖_F / ‖K_true‖_F.
    ci : dict
        Intervals of K̂ and of the relative Q̂ and R̂ diagonal weights: 90 % Cramér–Rao
        intervals of the ``ml_lqr`` route, or the direct route's 95 % bootstrap when
        requested.
    ml : MLLQRResult or None
        The structured estimate (``ml_lqr`` route): noise levels, likelihood, information.
    route_checks : dict
        The inverse-LQR SDP's verdict on the free-gain routes' K̂ (``direct``,
        ``closed_loop``) when the ``ml_lqr`` route is reported.
    filter : dict
        The filter spec applied.
    plant : dict
        Plant description and source.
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
        """diag(Q̂)/Σ diag(Q̂) and diag(R̂)/Σ diag(R̂) (Fig 15), or None."""
        if self.Q_hat is None or self.R_hat is None:
            return None
        q, r = np.diag(self.Q_hat), np.diag(self.R_hat)
        return q / q.sum(), r / r.sum()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (strict JSON: NaN and ±inf become None)."""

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


def _rel_err(K, K_true) -> float:
    return float(np.linalg.norm(K - K_true) / np.linalg.norm(K_true))


def _closed_loop_structure() -> Structure:
    # [A_cl | c]: rows u, w, q free (with an intercept); θ' = q.
    free = np.ones((4, 5), bool)
    free[3] = False
    value = np.zeros((4, 5))
    value[3, 2] = 1.0
    names = np.array(
        [[f"a_cl[{i},{j}]" if j < 4 else f"c[{i}]" for j in range(5)] for i in range(4)],
        dtype=object,
    )
    return Structure(free, value, names)


def _pick_segment(prep: PreparedTrial, settings: AnalysisSettings, seg: Segmentation):
    t = prep.t
    accepted = [c for c in seg.candidates if c.accepted]
    warning = ""
    if settings.crop is not None:
        a, b = settings.crop
        i0 = int(np.searchsorted(t, a))
        i1 = int(np.searchsorted(t, b, side="right"))
        inside = [c for c in accepted if c.start <= i0 and i1 <= c.stop]
        if not inside:
            if accepted:
                spans = ", ".join(f"{c.t_start:.3f}–{c.t_stop:.3f} s" for c in accepted)
                warning = (
                    f"crop {a:.3f}–{b:.3f} s leaves the accepted region ({spans}); "
                    "the straight-flight criteria do not hold throughout"
                )
            else:
                warning = (
                    f"crop {a:.3f}–{b:.3f} s: no segment of this trial meets the "
                    "straight-flight criteria"
                )
        return i0, i1, warning
    if not accepted:
        return None, None, ""
    best = max(accepted, key=lambda c: c.stop - c.start)
    return best.start, best.stop, ""


def analyze(
    prep: PreparedTrial,
    settings: AnalysisSettings | None = None,
    *,
    inverse: bool = True,
    warm_start: tuple | None = None,
) -> TrialResult:
    """Analyse one prepared trial; never raises for a failed stage (status + reason).

    ``fast_stages(prep, settings).complete(warm_start)``. With ``inverse=False`` only the
    fast stages run (segment, filter, both K̂ routes, simulation) and the status is
    ``"preview"``. ``warm_start`` is passed to the slow stage: a previous approximate
    inverse-LQR solution ``(Q, R, K_ref)`` (:func:`oidviz.inverse.inverse_lqr`), or the
    previous crop's ML-LQR parameter vector (:func:`oidviz.ml_lqr.fit_ml_lqr`).
    """
    stages = fast_stages(prep, settings)
    return stages.complete(warm_start) if inverse else stages.result


@dataclass(frozen=True)
class FastStages:
    """The fast stages of one analysis, and what its slow stage needs to complete them.

    Attributes
    ----------
    result : TrialResult
        The preview (status ``"preview"``: segment, filter, both free-gain K̂ routes and the
        simulation of the one shown), or the final result when a stage ended the analysis
        early (no segment, too short, failed).
    settings : AnalysisSettings

    :meth:`complete` runs the slow stage (the ML-LQR fit or the inverse-LQR SDP) on these
    fast stages, so a preview and its completed result are one computation: the completed
    result has the preview's segment, filtered signals and free-gain K̂ routes (the same
    arrays), and the app logs the slow stage on top of the preview.
    """

    result: TrialResult
    settings: AnalysisSettings
    context: dict | None = field(default=None, repr=False, compare=False)

    @property
    def final(self) -> bool:
        """True when a stage ended the analysis early: :meth:`complete` returns ``result``."""
        return self.context is None

    @single_threaded
    def complete(self, warm_start=None) -> TrialResult:
        """The full result: the slow stage run on these fast stages (never raises)."""
        if self.context is None:
            return self.result
        ctx = self.context
        timings = dict(self.result.timings)  # the preview keeps its own
        try:
            return _complete(ctx, self.settings, timings, warm_start)
        except Exception as exc:  # a failed stage is a status, never a crash of the caller
            return TrialResult(
                trial_id=ctx["tid"],
                status="failed",
                reason=f"{type(exc).__name__}: {exc}",
                timings=timings,
                settings=self.settings.to_dict(),
            )


@single_threaded
def fast_stages(prep: PreparedTrial, settings: AnalysisSettings | None = None) -> FastStages:
    """Segment, filter, both free-gain K̂ routes and the simulation (never raises).

    These take milliseconds to a few tenths of a second; the slow stage that completes them
    (:meth:`FastStages.complete`) can take seconds, so the app shows them first.
    """
    settings = settings or AnalysisSettings()
    tid = prep.trial.trial_id
    timings: dict[str, float] = {}
    base = {"settings": settings.to_dict()}
    try:
        out = _fast(prep, settings, timings, base)
    except Exception as exc:  # a failed stage is a status, never a crash of the caller
        out = TrialResult(
            trial_id=tid,
            status="failed",
            reason=f"{type(exc).__name__}: {exc}",
            timings=timings,
            **base,
        )
    if isinstance(out, TrialResult):
        return FastStages(out, settings)
    running = "ML-LQR" if settings.route == "ml_lqr" else "inverse LQR"
    notes = (f"fast stages done; {running} running", *out["notes"])
    preview = TrialResult(
        trial_id=tid, status="preview", reason="; ".join(r for r in notes if r), **out["fast"]
    )
    return FastStages(preview, settings, out)


def _fast_fields(ctx: dict, K_hat, route: str, timings: dict) -> dict:
    """The result fields that follow from the fast stages and the K̂ shown (Fig 13 fit)."""
    plant, xs, us, ts = ctx["plant"], ctx["xs"], ctx["us"], ctx["ts"]
    K_direct, K_cl = ctx["K_direct"], ctx["K_cl"]
    K_dist = (
        float("nan")
        if K_cl is None
        else float(np.linalg.norm(K_direct - K_cl) / np.linalg.norm(K_direct))
    )
    # Simulation (Fig 13): closed loop A − BK̂ driven by the non-feedback part of the input.
    A_cl_hat = plant.A - plant.B @ K_hat
    if np.all(np.linalg.eigvals(A_cl_hat).real < 0):
        v = us + xs @ K_hat.T
        x_sim = simulate(A_cl_hat, plant.B, ts, v, xs[0])
        fit = fit_percent(xs, x_sim)
    else:  # an unstable closed loop diverges; a fit % would be meaningless
        x_sim, fit = None, None
    truth = {}
    gt = ctx["ground_truth"]
    if gt is not None:
        K_true = np.asarray(gt.K_true)
        truth = dict(
            K_true=K_true,
            K_error=_rel_err(K_hat, K_true),
            K_error_direct=_rel_err(K_direct, K_true),
            K_error_closed_loop=None if K_cl is None else _rel_err(K_cl, K_true),
        )
    return dict(
        u0=ctx["u0"],
        fit_pct=fit,
        route=route,
        K_hat=K_hat,
        K_direct=K_direct,
        K_closed_loop=K_cl,
        K_distance=K_dist,
        gain_relative_residual=ctx["rel_res"],
        t_seg=ctx["t_seg"],
        x_seg=xs,
        u_seg=us,
        x_sim=x_sim,
        **truth,
        **{**ctx["common"], "timings": timings},
    )


def _fast(prep, settings, timings, base) -> TrialResult | dict:
    """The fast stages: a final TrialResult when one ends the analysis, else the context."""
    tid = prep.trial.trial_id
    tic = time.perf_counter()
    if settings.criteria == SegmentCriteria():
        seg = prep.default_segmentation
    else:
        seg = straight_segments_from_body(prep.body, prep.f_wingbeat, settings.criteria)
    timings["segments_s"] = time.perf_counter() - tic
    if seg.status == "failed":
        return TrialResult(
            trial_id=tid,
            status="failed",
            reason=f"segmentation failed: {seg.reason}",
            segmentation=seg,
            timings=timings,
            **base,
        )
    i0, i1, warning = _pick_segment(prep, settings, seg)
    if i0 is None:
        reasons = "; ".join(c.reason for c in seg.candidates[:3]) or seg.reason
        return TrialResult(
            trial_id=tid,
            status="no_segment",
            reason=f"no straight-flight segment: {reasons}",
            segmentation=seg,
            timings=timings,
            **base,
        )
    fs, fwb = prep.fs, prep.f_wingbeat
    t = prep.t
    seg_t = (float(t[i0]), float(t[min(i1, t.size) - 1]))
    n_wb = (i1 - i0) * fwb / fs
    common = dict(segment=seg_t, segmentation=seg, crop_warning=warning, timings=timings, **base)
    if n_wb < 2:
        return TrialResult(
            trial_id=tid,
            status="too_short",
            reason=f"segment is {n_wb:.2f} wingbeats long; at least two are needed to filter "
            "and identify",
            **common,
        )
    # Filter the whole trial (matched windows need context), then cut the segment.
    tic = time.perf_counter()
    spec = settings.filter_spec(fs, fwb)
    fx = apply_filter(spec, prep.x)
    fu = apply_filter(spec, prep.u)
    timings["filter_s"] = time.perf_counter() - tic
    common["filter"] = spec.to_dict()
    sl = slice(i0, i1)
    ok = fx.defined[sl] & fu.defined[sl]
    shrink_note = ""
    if not np.all(ok):
        bad = np.flatnonzero(~ok)
        # Dropouts (or filter edges) inside the segment: analyse the longest clean run.
        clean = [np.arange(a, b) for a, b in zip(*mask_runs(ok), strict=True)]
        longest = max(clean, key=len) if clean else np.array([], int)
        if longest.size * fwb / fs < 2:
            return TrialResult(
                trial_id=tid,
                status="too_short",
                reason=f"{bad.size} undefined frames (dropouts or "
                f"filter edges) inside the segment leave no clean run of two "
                f"wingbeats",
                **common,
            )
        n_seg, at_start, at_end = i1 - i0, i0 == 0, i1 >= t.size
        lead, trail = int(longest[0]), n_seg - int(longest[-1]) - 1
        i0, i1 = i0 + int(longest[0]), i0 + int(longest[-1]) + 1
        sl = slice(i0, i1)
        common["segment"] = (float(t[i0]), float(t[i1 - 1]))
        # At the trial's first and last frames the loss is structural (no inputs before the
        # first half-stroke, the filter's half window); say so only when dropouts split the
        # segment or more than one wingbeat is lost elsewhere.
        lost = (0 if at_start else lead) + (0 if at_end else trail)
        if len(clean) > 1 or lost > fs / fwb:
            shrink_note = (
                f"analysed {t[i0]:.3f}–{t[i1 - 1]:.3f} s of {seg_t[0]:.3f}–{seg_t[1]:.3f} s: "
                f"the longest clean run ({bad.size} undefined frames: dropouts, frames "
                "before the first half-stroke, or filter edges)"
            )
    ts = t[sl] - t[i0]
    xs_abs, us_abs = fx.y[sl], fu.y[sl]
    u0 = float(np.mean(xs_abs[:, 0]))
    xs = xs_abs - xs_abs.mean(0)
    us = us_abs - us_abs.mean(0)
    tic = time.perf_counter()
    plant = resolve_plant(settings.plant, u0)
    timings["plant_s"] = time.perf_counter() - tic
    common["plant"] = {"description": plant.description, "source": plant.source}
    budget, budget_note = {}, ""
    if settings.noise_budget:
        tic = time.perf_counter()
        budget, budget_note = _noise_budget(prep, spec, xs, us)
        timings["noise_budget_s"] = time.perf_counter() - tic
    common["noise_budget"] = budget
    # Route 1: direct regression u on x.
    tic = time.perf_counter()
    K_direct = direct_gain(xs, us)
    timings["direct_s"] = time.perf_counter() - tic
    # Route 2: the paper's — identify A_cl, then Eq 7.
    tic = time.perf_counter()
    K_cl, rel_res, cl_error = None, float("nan"), ""
    try:
        ident = identify(
            ts,
            xs,
            np.ones((ts.size, 1)),
            structure=_closed_loop_structure(),
            method="equation_error",
            derivative="savgol",
            savgol_window=_odd(fs / fwb / 2),
        )
        gain = extract_gain(plant.A, plant.B, ident.A_cl)
        K_cl, rel_res = gain.K, gain.relative_residual
    except ValueError as exc:
        cl_error = f"closed-loop route failed: {exc}"
    timings["closed_loop_s"] = time.perf_counter() - tic
    ctx = dict(
        tid=tid,
        prep=prep,
        plant=plant,
        i0=i0,
        i1=i1,
        xs=xs,
        us=us,
        ts=ts,
        t_seg=t[sl],
        u0=u0,
        K_direct=K_direct,
        K_cl=K_cl,
        rel_res=rel_res,
        ground_truth=getattr(prep.trial, "ground_truth", None),
        common=common,
        notes=(shrink_note, budget_note, cl_error),
        warning=warning,
    )
    K_hat = K_direct if settings.route != "closed_loop" or K_cl is None else K_cl
    route = "direct" if K_hat is K_direct else "closed_loop"
    ctx["route"] = route
    ctx["fast"] = _fast_fields(ctx, K_hat, route, timings)
    return ctx


def _complete(ctx: dict, settings, timings: dict, warm_start=None) -> TrialResult:
    """The slow stage on the fast stages ``ctx``: the ML-LQR fit, or the inverse-LQR SDP."""
    tid, prep, plant = ctx["tid"], ctx["prep"], ctx["plant"]
    i0, i1, xs, us = ctx["i0"], ctx["i1"], ctx["xs"], ctx["us"]
    K_direct, K_cl = ctx["K_direct"], ctx["K_cl"]
    fs, fwb = prep.fs, prep.f_wingbeat
    shrink_note, budget_note, cl_error = ctx["notes"]
    warning = ctx["warning"]
    ml_res, ml_note = None, ""
    if settings.route == "ml_lqr":
        tic = time.perf_counter()
        ml_warm = warm_start if isinstance(warm_start, np.ndarray) else None
        ml_res = _ml_estimate(prep, plant, i0, i1, xs, K_direct, ml_warm)
        timings["ml_lqr_s"] = time.perf_counter() - tic
        if ml_res.K is None:
            ml_note = f"ML-LQR failed ({ml_res.reason}); reporting the direct route"
            ml_res = None
    if ml_res is not None:  # K̂ and its simulation change; segment and signals do not
        fast = _fast_fields(ctx, ml_res.K, "ml_lqr", timings)
    else:
        fast = {**ctx["fast"], "timings": timings}
    route = fast["route"]
    K_hat = fast["K_hat"]
    if ml_res is not None:
        return _ml_result(
            tid,
            prep,
            plant,
            settings,
            ml_res,
            K_direct,
            K_cl,
            fast,
            timings,
            (warning, shrink_note, budget_note, cl_error),
        )
    tic = time.perf_counter()
    inv_ws = None if isinstance(warm_start, np.ndarray) else warm_start
    inv = inverse_lqr(plant.A, plant.B, K_hat, objective=settings.objective, warm_start=inv_ws)
    timings["inverse_s"] = time.perf_counter() - tic
    status = {"optimal": "ok"}.get(inv.status, inv.status)
    # Everything a user should know, in one line: inverse, crop, the paper's route.
    notes = (ml_note, inv.reason, warning, shrink_note, budget_note, cl_error)
    reason = "; ".join(r for r in notes if r)
    ci = {}
    if settings.bootstrap > 0 and route == "direct":
        tic = time.perf_counter()
        ci = block_bootstrap(
            plant, xs, us, fs, fwb, settings.bootstrap, settings.seed, settings.objective
        )
        timings["bootstrap_s"] = time.perf_counter() - tic
    return TrialResult(
        trial_id=tid,
        status=status,
        reason=reason,
        Q_hat=inv.Q,
        R_hat=inv.R,
        inverse=inv,
        ci=ci,
        **fast,
    )


#: Scoring iterations of a warm-started ML-LQR fit (from the previous crop's estimate).
ML_WARM_MAXITER = 3


def ml_inputs(prep, i0: int, i1: int, xs, sample_hz: float | None = None) -> tuple:
    """``(measurements, Bryson log-weights, noise start, noise shape)`` for frames
    ``[i0, i1)`` of a prepared trial, for :func:`oidviz.ml_lqr.fit_ml_lqr`.

    Sampled once a wingbeat of this trial, or at ``sample_hz`` (pooled segments share
    one sample interval)."""
    track = TrackingNoise()
    t = prep.trial
    meas = segment_measurements(
        prep.fs, t.position, t.q_body, t.valid, prep.body.velocity, prep.u,
        sample_hz or prep.f_wingbeat, i0, i1,
    )  # fmt: skip
    a = -np.log(np.maximum(np.var(xs, axis=0), 1e-30))
    b = -np.log(np.maximum(np.nanvar(meas.y[:, 3:], axis=0), 1e-30))
    bryson = np.concatenate([a - b.mean(), (b - b.mean())[:2]])  # Σ log R = 0
    pos_sd, pitch_sd = track.position_rms_m / math.sqrt(3.0), math.radians(track.body_rpy_deg[1])
    noise0 = default_noise_theta(meas, pos_sd, pitch_sd)
    return meas, bryson, noise0, NoiseShape(tau_track_s=track.tau_body_s)


def _ml_estimate(prep, plant, i0, i1, xs, K_direct, warm=None) -> MLLQRResult:
    """The ``ml_lqr`` stage on frames ``[i0, i1)`` (:func:`oidviz.ml_lqr.fit_ml_lqr`)."""
    meas, bryson, noise0, shape = ml_inputs(prep, i0, i1, xs)
    starts = [bryson]
    if warm is None:
        try:
            starts.insert(0, nearest_lqr_theta(plant.A, plant.B, K_direct, bryson))
        except (ValueError, np.linalg.LinAlgError):
            pass
    # Warm-started (a crop drag): a few scoring steps from the previous crop's optimum, a
    # provisional answer the app replaces by the cold fit once the crop rests.
    return fit_ml_lqr(
        plant.A, plant.B, meas, starts=starts, noise_start=noise0, shape=shape, warm=warm,
        K_reference=K_direct, prior_mean=bryson,
        maxiter=60 if warm is None else ML_WARM_MAXITER,
    )  # fmt: skip


def _ml_result(tid, prep, plant, settings, ml, K_direct, K_cl, fast, timings, notes):
    """The final TrialResult of the ``ml_lqr`` route, with the SDP verdict on the others."""
    tic = time.perf_counter()
    checks = {}
    for name, K in (("direct", K_direct), ("closed_loop", K_cl)):
        if K is None:
            continue
        inv = inverse_lqr(plant.A, plant.B, K, objective=settings.objective, approximate=False)
        checks[name] = {"inverse_status": inv.status, "inverse_reason": inv.reason}
    timings["route_checks_s"] = time.perf_counter() - tic
    n_wb = (fast["t_seg"][-1] - fast["t_seg"][0]) * prep.f_wingbeat
    floor = ""
    if np.isfinite(ml.K_rel_sd):
        need = n_wb * (ml.K_rel_sd / 0.10) ** 2
        floor = (
            f"this segment ({n_wb:.0f} wingbeats) determines K to ±{100 * ml.K_rel_sd:.0f} % "
            f"(1 SD, Cramér–Rao under the fitted model); ±10 % needs ≈ {need:.0f} wingbeats "
            "at this noise"
        )
    verdict = ", ".join(f"{k} K̂ {v['inverse_status']}" for k, v in checks.items())
    parts = (ml.reason, floor, f"SDP on the free gains: {verdict}" if verdict else "") + notes
    status = "ok" if ml.status == "ok" else "flagged"
    return TrialResult(
        trial_id=tid,
        status=status,
        reason="; ".join(p for p in parts if p),
        Q_hat=ml.Q,
        R_hat=ml.R,
        ci=dict(ml.intervals),
        ml=ml,
        route_checks=checks,
        **fast,
    )


def trial_noise_sd(prep, spec, segment_frames=None, model=None):
    """:func:`oidviz.noise_budget.noise_sd` for a prepared trial: the nominal flight uses
    the whole trial's mean speed and pitch, so it is computed once per trial and filter
    (then cached) and only the window length varies."""
    return noise_sd(
        prep.fs,
        prep.t.size,
        prep.f_wingbeat,
        float(np.nanmean(prep.body.u)),
        float(np.nanmean(prep.body.theta)),
        spec,
        model or TrackingNoise(),
        segment_frames=segment_frames,
    )


def _noise_budget(prep, spec, xs, us) -> tuple[dict, str]:
    """Noise share of the segment's filtered states and inputs (:mod:`oidviz.noise_budget`)."""
    model = TrackingNoise()
    try:
        nx, nu = trial_noise_sd(prep, spec, len(xs), model)
    except Exception as exc:  # a diagnostic: never fail the analysis for it
        return {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}, ""
    rx, ru = reliability(xs, nx), reliability(us, nu)
    budget = {
        "status": "ok",
        "model": model.source,
        "state_noise_sd": nx.tolist(),
        "input_noise_sd": nu.tolist(),
        "state_reliability": rx.tolist(),
        "input_reliability": ru.tolist(),
        "states": list(STATE_NAMES),
        "inputs": list(INPUT_NAMES),
        "note": "reliability = 1 − var(noise)/var(measured) over the segment; an estimate "
        "under the assumed model (the segment holds few independent noise samples)",
    }
    low = [f"{n} {100 * (1 - r):.0f}%" for n, r in zip(STATE_NAMES, rx, strict=True) if r < 0.5]
    note = ""
    if any(n.split()[0] in ("u", "w") for n in low):
        note = (
            "noise budget: assumed tracking noise (Fontaine et al. 2009) ≈ "
            + ", ".join(low)
            + " of the variance over the segment, so a regression K̂ (routes direct, "
            "closed_loop) is biased toward zero (errors in variables); the ml_lqr route "
            "models this noise"
        )
    return budget, note


def _odd(n: float) -> int:
    k = max(5, int(round(n)))
    return k if k % 2 else k + 1


def analyze_trial(trial, settings: AnalysisSettings | None = None) -> TrialResult:
    """:func:`prepare_trial` then :func:`analyze`; a failed preparation is a status."""
    try:
        prep = prepare_trial(trial)
    except Exception as exc:
        return TrialResult(
            trial_id=getattr(trial, "trial_id", "?"),
            status="failed",
            reason=f"kinematics failed: {type(exc).__name__}: {exc}",
        )
    return analyze(prep, settings)


# Kept importable from here: the population stage and the direct route's helpers.
from oidviz.population import population_summary  # noqa: E402

_direct_gain = direct_gain
_bootstrap_direct = block_bootstrap
