"""The analysis of a prepared trial: the fast stages (segment, filter, free-gain K̂ routes,
simulation), then the slow stage (ML-LQR fit or inverse-LQR SDP) that completes them."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.blas import single_threaded
from oidviz.control import simulate
from oidviz.extract import block_bootstrap, direct_gain, extract_gain
from oidviz.filters import apply_filter
from oidviz.identify import Structure, fit_percent, identify
from oidviz.insect.budget import segment_noise_budget
from oidviz.insect.ml_stage import ml_estimate, ml_trial_result
from oidviz.insect.prepare import PreparedTrial, prepare_trial
from oidviz.insect.result import TrialResult
from oidviz.insect.settings import AnalysisSettings, resolve_plant
from oidviz.inverse import inverse_lqr
from oidviz.segments import Segmentation, SegmentCriteria, straight_segments_from_body
from oidviz.series import mask_runs

if TYPE_CHECKING:
    from collections.abc import Callable

    from oidviz.trials import Trial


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
    warm_start: tuple | np.ndarray | None = None,
) -> TrialResult:
    """Analyse one prepared trial; never raises for a failed stage (status + reason).

    ``fast_stages(prep, settings).complete(warm_start)``. With ``inverse=False`` only the
    fast stages run (segment, filter, both K̂ routes, simulation) and the status is
    ``"preview"`` (or that of a fast stage that ended the analysis). ``warm_start`` is
    passed to the slow stage: a previous approximate inverse-LQR solution
    ``(Q, R, K_ref)`` (:func:`oidviz.inverse.inverse_lqr`), or the previous crop's ML-LQR
    parameter vector (:func:`oidviz.ml_lqr.fit_ml_lqr`).

    Parameters
    ----------
    prep : PreparedTrial
        The trial's settings-independent work (:func:`prepare_trial`).
    settings : AnalysisSettings, optional
        What to compute (segment criteria, crop, filter, plant, route, ...); None = the
        defaults (the paper's straight-flight thresholds, matched filter, Eq 26 plant,
        route ``"ml_lqr"``).
    inverse : bool
        Run the slow stage (the ML-LQR fit or the inverse-LQR SDP); False = the fast
        stages' preview only.
    warm_start : tuple or ndarray, optional
        Start of the slow stage from a neighbouring solution, see
        :meth:`FastStages.complete`; None = a cold start.

    Returns
    -------
    TrialResult
        The analysis; a stage that failed or ended it early is its ``status`` and
        ``reason`` (:class:`TrialResult` lists them).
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
    def complete(
        self,
        warm_start: tuple | np.ndarray | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> TrialResult:
        """The full result: the slow stage run on these fast stages (never raises).

        ``should_stop`` (a callable) is polled by the slow stage's iterations; when it
        returns True the result has status ``"cancelled"`` and no weights.

        Parameters
        ----------
        warm_start : tuple or ndarray, optional
            A start from a neighbouring solution (e.g. the previous crop of the same
            trial). An ndarray is an ML-LQR parameter vector (``theta`` of
            :class:`oidviz.ml_lqr.MLLQRResult`: log-weights, then log noise SDs): with route
            ``"ml_lqr"`` the fit is refined from it alone for
            :data:`~oidviz.insect.ML_WARM_MAXITER` scoring iterations; the other routes
            ignore it. A tuple ``(Q, R, K_ref)`` is a previous approximate inverse-LQR
            solution and the gain it was fitted to (the ``warm_start`` of
            :func:`oidviz.inverse.inverse_lqr`), used by the inverse-LQR SDP of the
            ``direct`` and ``closed_loop`` routes, and of the ``ml_lqr`` route when its fit
            fails and the direct route is reported; a malformed tuple gives status
            ``"failed"``. None = a cold start.
        should_stop : callable, optional
            ``should_stop() -> bool``, called by the ML-LQR fit before every likelihood
            evaluation and by the approximate inverse LQR at every residual evaluation;
            when it returns True that stage is abandoned. None = never stop.

        Returns
        -------
        TrialResult
            ``result`` itself when a fast stage ended the analysis (:attr:`final`);
            otherwise the preview's fields with the slow stage's weights and status (and,
            for route ``ml_lqr``, its K̂ and simulation):
            ``"ok"`` or ``"flagged"`` (route ``ml_lqr``), ``"ok"``, ``"approximate"`` or
            ``"infeasible"`` (the inverse-LQR SDP), ``"cancelled"`` (stopped; no weights)
            or ``"failed"`` (an exception, named in ``reason``).
        """
        if self.context is None:
            return self.result
        ctx = self.context
        timings = dict(self.result.timings)  # the preview keeps its own
        try:
            return _complete(ctx, self.settings, timings, warm_start, should_stop)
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

    Parameters
    ----------
    prep : PreparedTrial
        The trial's settings-independent work (:func:`prepare_trial`).
    settings : AnalysisSettings, optional
        What to compute; None = the defaults.

    Returns
    -------
    FastStages
        Its ``result`` is the preview (status ``"preview"``: segment, filtered de-meaned
        states and inputs, ``K_direct``, ``K_closed_loop``, the K̂ of the direct or
        closed-loop route and its simulation when that closed loop is stable, the noise
        budget), or the final result when a stage ended the analysis: status
        ``"no_segment"``, ``"too_short"`` (fewer than two wingbeats, or no clean run of
        two) or ``"failed"``.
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
        x_sim = simulate(A_cl_hat, plant.B, ts, v, xs[0]).x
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
        budget, budget_note = segment_noise_budget(prep, spec, xs, us)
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


def _cancelled(ctx: dict, settings, timings: dict, what: str) -> TrialResult:
    return TrialResult(
        trial_id=ctx["tid"],
        status="cancelled",
        reason=f"{what} stopped before it ended (a newer request came)",
        **{**ctx["fast"], "timings": timings},
    )


def _complete(ctx: dict, settings, timings: dict, warm_start=None, should_stop=None):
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
        ml_res = ml_estimate(prep, plant, i0, i1, xs, K_direct, ml_warm, should_stop)
        timings["ml_lqr_s"] = time.perf_counter() - tic
        if ml_res.status == "cancelled":
            return _cancelled(ctx, settings, timings, "the ML-LQR fit")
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
        return ml_trial_result(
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
    inv = inverse_lqr(
        plant.A, plant.B, K_hat, objective=settings.objective, warm_start=inv_ws,
        should_stop=should_stop,
    )  # fmt: skip
    timings["inverse_s"] = time.perf_counter() - tic
    if inv.status == "cancelled":
        return _cancelled(ctx, settings, timings, "the approximate inverse LQR")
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


def _odd(n: float) -> int:
    k = max(5, int(round(n)))
    return k if k % 2 else k + 1


def analyze_trial(trial: Trial, settings: AnalysisSettings | None = None) -> TrialResult:
    """:func:`prepare_trial` then :func:`analyze`; a failed preparation is a status.

    Parameters
    ----------
    trial : Trial
        One tracked flight (:class:`oidviz.trials.Trial`).
    settings : AnalysisSettings, optional
        What to compute; None = the defaults.

    Returns
    -------
    TrialResult
        The full analysis (slow stage included, cold start); status ``"failed"`` with a
        ``"kinematics failed: ..."`` reason when the preparation raised.
    """
    try:
        prep = prepare_trial(trial)
    except Exception as exc:
        return TrialResult(
            trial_id=getattr(trial, "trial_id", "?"),
            status="failed",
            reason=f"kinematics failed: {type(exc).__name__}: {exc}",
        )
    return analyze(prep, settings)
