"""Analyses for the app: one trial (fast stages, then the slow stage), warm starts, summaries,
and the micro-quadrotor example.

:func:`analyze` runs :func:`oidviz.insect.analyze` on a cached prepared trial, warm-started
from a :class:`WarmStartCache` during a crop drag; :func:`result_summary` turns a
``TrialResult`` into the JSON-able :class:`oidviz.summary.TrialSummary` row (plus a few
app-only extras) the GUI, the rerun report, the project file and the exports use;
:func:`run_microquad_case` wraps :func:`oidviz.microquad.run_microquad`.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from oidviz.app.compute.core import InsectUnavailable, insect
from oidviz.jsonsafe import json_safe
from oidviz.summary import INTERVAL_FIELDS

if TYPE_CHECKING:
    from oidviz.app.compute.trials import TrialData
    from oidviz.insect import AnalysisSettings, FastStages, TrialResult
    from oidviz.microquad import MicroquadCase

__all__ = [
    "WarmStartCache",
    "analyze",
    "fast_stages",
    "analyze_fast",
    "warm_started",
    "warm_start_info",
    "APP_SUMMARY_EXTRAS",
    "result_summary",
    "summary_intervals",
    "summary_weights",
    "result_dict",
    "population_summary",
    "pooled_population",
    "run_microquad_case",
]


class WarmStartCache:
    """The last approximate inverse-LQR solution per (trial id, plant, objective).

    One per browser tab (:class:`oidviz.app.client.ClientUI`): a crop drag changes K̂ a
    little at a time, so the previous solution of the same trial, plant and objective is an
    excellent start for :func:`oidviz.inverse.inverse_lqr`'s ``warm_start`` (which accepts
    it only when its bound holds, else runs the full multi-start). Entries are immutable
    tuples ``(Q̂, R̂, K̂)`` (read-only copies); every access holds the lock, so a cache may be
    shared across threads. At most ``max_entries`` keys are kept (least recently used out).
    """

    def __init__(self, max_entries: int = 16):
        self._d: OrderedDict[tuple, tuple] = OrderedDict()
        self._inverse_s: OrderedDict[tuple, float] = OrderedDict()
        self._max = max(1, int(max_entries))
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    @staticmethod
    def key(trial_id: str, settings: AnalysisSettings) -> tuple:
        """The cache key of a trial's analysis: what a warm start must share with it.

        Parameters
        ----------
        trial_id : str
            Trial id.
        settings : AnalysisSettings
            Its settings: the plant, the objective and the K̂ route enter the key (the
            crop, criteria and filter do not: a crop drag reuses the entry).

        Returns
        -------
        tuple
            ``(trial_id, plant, objective, route)`` as strings.
        """
        # route too: K̂ (and so the inverse's cost) differs between the two routes
        return (
            str(trial_id),
            str(settings.plant),
            str(settings.objective),
            str(getattr(settings, "route", "direct")),
        )

    def get(self, key: tuple) -> tuple | np.ndarray | None:
        """The warm start cached for ``key`` (counted as a hit or a miss).

        Parameters
        ----------
        key : tuple
            A key from :meth:`key`.

        Returns
        -------
        tuple of ndarray, ndarray or None
            ``(Q̂, R̂, K̂)`` of an approximate inverse LQR (read-only), or the parameter
            vector of a structured ML-LQR estimate (read-only), or None.
        """
        with self._lock:
            ws = self._d.get(key)
            if ws is None:
                self.misses += 1
            else:
                self.hits += 1
                self._d.move_to_end(key)
            return ws

    def update(self, key: tuple, result: TrialResult) -> None:
        """Remember ``result``'s weights when its inverse is approximate, or its structured
        estimate's parameters (``ml_lqr`` route; else leave as is).

        Parameters
        ----------
        key : tuple
            A key from :meth:`key` (the trial and settings ``result`` was computed for).
        result : TrialResult
            A completed analysis; an ML-LQR estimate with status ``"ok"`` or
            ``"flagged"``, or an inverse with status ``"approximate"``, is kept.
        """
        ml = getattr(result, "ml", None)
        if ml is not None and ml.theta is not None and ml.status in ("ok", "flagged"):
            theta = np.array(ml.theta, dtype=float)
            theta.flags.writeable = False
            with self._lock:
                self._d[key] = theta
                self._d.move_to_end(key)
                while len(self._d) > self._max:
                    self._d.popitem(last=False)
            return
        inv = getattr(result, "inverse", None)
        if inv is None or inv.status != "approximate" or inv.Q is None or result.K_hat is None:
            return
        entry = []
        for M in (inv.Q, inv.R, result.K_hat):
            M = np.array(M, dtype=float)
            M.flags.writeable = False
            entry.append(M)
        with self._lock:
            self._d[key] = tuple(entry)
            self._d.move_to_end(key)
            while len(self._d) > self._max:
                self._d.popitem(last=False)

    def discard(self, key: tuple) -> None:
        """Forget the warm start of ``key`` (one the inverse rejected as malformed).

        Parameters
        ----------
        key : tuple
            A key from :meth:`key`; nothing happens when it is not cached.
        """
        with self._lock:
            self._d.pop(key, None)

    def note_inverse_time(self, key: tuple, seconds: float | None) -> None:
        """Record how long the last cold (not warm-started) inverse LQR of ``key`` took.

        Parameters
        ----------
        key : tuple
            A key from :meth:`key`.
        seconds : float or None
            Wall time of that inverse, s; None or a non-finite value records nothing.
        """
        if seconds is None or not math.isfinite(seconds):
            return
        with self._lock:
            self._inverse_s[key] = float(seconds)
            self._inverse_s.move_to_end(key)
            while len(self._inverse_s) > 4 * self._max:
                self._inverse_s.popitem(last=False)

    def expect_fast(self, key: tuple, limit_s: float = 0.05) -> bool:
        """True when the next inverse of ``key`` is expected to take < ``limit_s``: a warm
        start is cached, or the last inverse of ``key`` was that fast (e.g. it stopped at a
        failed necessary condition). The app then skips its fast-stages preview.

        Parameters
        ----------
        key : tuple
            A key from :meth:`key`.
        limit_s : float, optional
            Wall time below which the inverse counts as fast, s (default 0.05 s).

        Returns
        -------
        bool
            Whether the preview can be skipped.
        """
        with self._lock:
            if key in self._d and not isinstance(self._d[key], np.ndarray):
                return True  # a warm approximate inverse (an ML-LQR refinement is slower)
            t = self._inverse_s.get(key)
            return t is not None and t < limit_s

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)


def analyze(
    data: TrialData,
    settings: AnalysisSettings,
    warm_cache: WarmStartCache | None = None,
    stages: FastStages | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> TrialResult:
    """:func:`oidviz.insect.analyze` on the cached prepared trial (never raises for a stage).

    Parameters
    ----------
    data : TrialData
        The trial, prepared (:attr:`TrialData.prepared` not None).
    settings : AnalysisSettings
        What to compute.
    warm_cache : WarmStartCache or None, optional
        When given, the slow stage is warm-started from the last solution of the same
        (trial, plant, route, objective), and the cache is updated with the new one; a
        cached start the inverse rejects is dropped and the analysis solved cold.
    stages : FastStages or None, optional
        :func:`fast_stages` of the same trial and settings: only the slow stage runs, on
        those fast stages, so a preview and its result are one computation.
    should_stop : callable or None, optional
        Polled by the slow stage; returning True ends it with status ``"cancelled"`` (the
        cache is then left as it was).

    Returns
    -------
    TrialResult
        The analysis; a failed stage is a status (``"failed"`` with its reason).

    Raises
    ------
    InsectUnavailable
        When the trial is not prepared.
    ValueError
        When ``stages`` were computed for other settings.
    """
    if data.prepared is None:
        raise InsectUnavailable(data.prepare_error or "trial not prepared")
    if stages is None:
        stages = insect().fast_stages(data.prepared, settings)
    elif stages.settings != settings:
        raise ValueError("stages: computed for other settings than the ones given")
    if warm_cache is None:
        return stages.complete(should_stop=should_stop)
    key = WarmStartCache.key(data.trial.trial_id, settings)
    ws = warm_cache.get(key)
    result = stages.complete(ws, should_stop=should_stop)
    if ws is not None and result.status == "failed" and "warm_start" in (result.reason or ""):
        # A cached start the inverse rejects as malformed: drop it and solve cold.
        warm_cache.discard(key)
        result = stages.complete(should_stop=should_stop)
    if result.status == "cancelled":
        return result
    warm_cache.update(key, result)
    if not warm_start_info(result).get("used"):  # only cold solves predict the next one
        warm_cache.note_inverse_time(key, (result.timings or {}).get("inverse_s"))
    return result


def warm_started(result: TrialResult) -> bool:
    """Whether an analysis' Q̂/R̂ came from a warm start.

    Warm-started weights depend on the crops visited before (the refinement is local); the
    app re-solves cold when the crop rests and before saving.

    Parameters
    ----------
    result : TrialResult
        A completed analysis.

    Returns
    -------
    bool
        True when its inverse LQR accepted a warm start, or its ML-LQR estimate was
        refined from the previous crop's.
    """
    return bool(warm_start_info(result).get("used"))


def warm_start_info(result: TrialResult) -> dict:
    """How the slow stage of an analysis was started.

    Parameters
    ----------
    result : TrialResult
        A completed analysis.

    Returns
    -------
    dict
        ``solver_stats["warm_start"]`` of its inverse LQR (``{}`` when no warm start was
        given; ``"used"`` says whether the one given was accepted), or
        ``{"used": True, "kind": "ml_lqr"}`` for a structured (ML-LQR) estimate refined from
        the previous crop's.
    """
    ml = getattr(result, "ml", None)
    if ml is not None:
        return {"used": True, "kind": "ml_lqr"} if ml.warm_started else {}
    inv = getattr(result, "inverse", None)
    return dict((inv.solver_stats or {}).get("warm_start", {})) if inv is not None else {}


#: Keys the app's summary adds to :meth:`oidviz.summary.TrialSummary.to_dict` (GUI and
#: report only; not columns of ``oidviz analyze --out``). :mod:`oidviz.app.pipeline` adds
#: one more, ``model_note`` (the model-fit note of the Status panel).
APP_SUMMARY_EXTRAS = ("route_checks", "noise_budget", "interval_notes")


def result_summary(
    result: TrialResult,
    data: TrialData,
    settings: AnalysisSettings | dict,
    *,
    settings_source: str = "app",
) -> dict:
    """The summary the GUI, the rerun report, the project file and the exports show.

    The row of :func:`oidviz.summary.summarize` -- the shape of every ``oidviz analyze``
    output, keys in :data:`oidviz.summary.FIELDS` -- plus the app-only extras
    :data:`APP_SUMMARY_EXTRAS`.

    Parameters
    ----------
    result : TrialResult
        An analysis (a preview or complete).
    data : TrialData
        The trial it analysed: its ``file`` and ``file_sha256`` (computed once per dataset
        by :meth:`TrialStore.file_sha256`) are the row's identity.
    settings : AnalysisSettings or dict
        The settings it ran with (or their ``settings_to_dict`` form).
    settings_source : str, optional
        Where the settings came from (``"app"``: the GUI).

    Returns
    -------
    dict
        :meth:`oidviz.summary.TrialSummary.to_dict` (``trial_id``, ``status``, ``segment``
        in s, ``u0`` in m/s, ``fit_pct`` in %, ``K_hat`` 3 × 4 (Faruque et al. 2018, Eq 7)
        with ``K_lo``/``K_hi``, ``Q_hat``, ``R_hat`` (Eq 9-12), the Fig 15 relative
        diagonals ``Q_rel``/``R_rel`` with ``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``,
        ``interval_level``/``interval_kind``, ``settings``, ...), and ``route_checks``,
        ``noise_budget`` and ``interval_notes`` (the interval's scalar entries: route,
        number of resamples, method, ...). Strict JSON: non-finite numbers are None.
    """
    from oidviz.app.compute.settings import settings_to_dict
    from oidviz.summary import summarize

    sdict = settings if isinstance(settings, dict) else settings_to_dict(settings)
    row = summarize(
        result,
        file=data.file,
        file_hash=data.file_sha256,
        settings=sdict,
        settings_source=settings_source,
    ).to_dict()
    ci = dict(getattr(result, "ci", None) or {})
    notes = {k: v for k, v in ci.items() if not isinstance(v, (list, tuple, np.ndarray))}
    row["route_checks"] = json_safe(dict(getattr(result, "route_checks", None) or {}))
    row["noise_budget"] = json_safe(dict(getattr(result, "noise_budget", None) or {}))
    row["interval_notes"] = json_safe(notes)
    return row  # to_dict is strict JSON already


def summary_weights(summary: dict | None) -> dict | None:
    """The Fig 15 relative diagonal weights of a :func:`result_summary`, or None.

    Parameters
    ----------
    summary : dict or None
        A summary (its ``Q_rel`` and ``R_rel``).

    Returns
    -------
    dict or None
        ``{"Q": Q_rel, "R": R_rel}`` (diag Q̂ and diag R̂, each relative to its sum;
        Faruque et al. 2018, Fig 15), or None unless both are present.
    """
    s = summary if isinstance(summary, dict) else {}
    q, r = s.get("Q_rel"), s.get("R_rel")
    return None if q is None or r is None else {"Q": q, "R": r}


def summary_intervals(summary: dict | None) -> dict:
    """The intervals of a :func:`result_summary` as one dict, read defensively.

    Parameters
    ----------
    summary : dict or None
        A summary (its ``K_lo``/``K_hi``, ``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``,
        ``interval_level``, ``interval_kind`` and ``interval_notes``).

    Returns
    -------
    dict
        The interval ends present (not None), ``level`` (``interval_level``, in (0, 1)),
        ``kind`` and the scalar notes (route, number of resamples, method, ...); ``{}``
        when the summary has no interval.
    """
    s = summary if isinstance(summary, dict) else {}
    out = {k: s[k] for k in INTERVAL_FIELDS if s.get(k) is not None}
    if not out:
        return {}
    notes = s.get("interval_notes")
    out.update({k: v for k, v in (notes if isinstance(notes, dict) else {}).items()})
    if s.get("interval_level") is not None:
        out["level"] = s["interval_level"]
    if s.get("interval_kind") is not None:
        out["kind"] = s["interval_kind"]
    return out


def result_dict(result: TrialResult) -> dict:
    """The full result as JSON-able data.

    Parameters
    ----------
    result : TrialResult
        An analysis.

    Returns
    -------
    dict
        ``TrialResult.to_dict()`` with non-finite numbers as None.
    """
    return json_safe(result.to_dict())


def population_summary(results: list[TrialResult]) -> dict:
    """:func:`oidviz.insect.population_summary` (Fig 15 relative weights vs u0), JSON-safe.

    Parameters
    ----------
    results : list of TrialResult
        One analysis per trial of the population (those without weights are counted, not
        drawn).

    Returns
    -------
    dict
        The population summary with non-finite numbers as None.
    """
    return json_safe(insect().population_summary(results))


def pooled_population(
    pairs: list[tuple[TrialData, TrialResult]],
    plant: str,
    noise: str = "per_segment",
    should_stop: Callable[[], bool] | None = None,
) -> dict:
    """One controller for the trials' analysed segments, and each trial shrunk toward it.

    :func:`oidviz.population.pooled_estimate` with ``hierarchical=True``, JSON-safe.

    Parameters
    ----------
    pairs : list of (TrialData, TrialResult)
        Each trial (prepared) with its cold analysis; trials without a prepared analysis or
        without an analysed segment are left out.
    plant : str
        The plant of the analyses (``"eq26"``, ``"quasi_steady"`` or a plant file).
    noise : {"per_segment", "shared"}
        Noise levels per segment or one set for all (:data:`oidviz.population.POOL_NOISE`).
    should_stop : callable or None, optional
        Polled before every likelihood evaluation; True ends the fits (status
        ``"cancelled"``).

    Returns
    -------
    dict
        The pooled estimate (relative weights, intervals, ``u0`` in m/s, the hierarchical
        rows) with non-finite numbers as None.
    """
    from oidviz.population import pooled_estimate

    usable = [(d.prepared, r) for d, r in pairs if d.prepared is not None]
    return json_safe(
        pooled_estimate(usable, plant, noise=noise, hierarchical=True, should_stop=should_stop)
    )


def fast_stages(data: TrialData, settings: AnalysisSettings) -> FastStages | None:
    """:func:`oidviz.insect.fast_stages` on the cached prepared trial: segment, filter, the
    free-gain K̂ routes and the model simulation, to be completed by :func:`analyze`.

    The slow stage (the ML-LQR fit, or the approximate inverse LQR of Priess et al. 2015)
    can take seconds, so the worker logs these first (``.result``, status ``"preview"``)
    and the slow stage on top.

    Parameters
    ----------
    data : TrialData
        The trial, prepared.
    settings : AnalysisSettings
        What to compute.

    Returns
    -------
    FastStages or None
        The fast stages and what the slow stage needs (``.result`` is the preview), or
        None when the trial is not prepared.
    """
    prep = data.prepared
    if prep is None:
        return None
    return insect().fast_stages(prep, settings)


def analyze_fast(data: TrialData, settings: AnalysisSettings) -> TrialResult | None:
    """The preview of :func:`fast_stages`: segment, filtered signals and free-gain K̂.

    Parameters
    ----------
    data : TrialData
        The trial, prepared.
    settings : AnalysisSettings
        What to compute.

    Returns
    -------
    TrialResult or None
        The preview (status ``"preview"``), or None when the trial is not prepared or a
        stage ends the analysis early (then only the full analysis is shown).
    """
    stages = fast_stages(data, settings)
    return None if stages is None or stages.final else stages.result


def run_microquad_case(
    q_diag: Sequence[float],
    r: float,
    noise: float,
    seed: int = 0,
    objective: str = "max_diagonal",
) -> tuple[MicroquadCase, dict]:
    """Run :func:`oidviz.microquad.run_microquad` with design ``Q = diag(q_diag)``, ``R = r``.

    Parameters
    ----------
    q_diag : sequence of float, shape (5,)
        Diagonal of the design state weight Q, non-negative, in the Eq 18 state order
        (Faruque et al. 2018, Eq 19: ``(10, 10, 5, 1, 1)``).
    r : float
        The design input weight R (one input), > 0 (Eq 19: 20).
    noise : float
        Measurement noise σ as a fraction of each state's standard deviation (0.01 = 1 %
        RMS), >= 0.
    seed : int, optional
        Seed of the noise.
    objective : str, optional
        Inverse-LQR objective (a key of :data:`oidviz.inverse.OBJECTIVES`).

    Returns
    -------
    case : MicroquadCase
        The run: true and identified gains, recovered weights.
    summary : dict
        ``MicroquadCase.to_dict()``, JSON-safe (``QR_design``, ``QR_hat``: diag Q / R).

    Raises
    ------
    ValueError
        When ``q_diag`` is not 5 finite non-negative numbers or ``r`` is not positive.
    """
    from oidviz.microquad import run_microquad

    q_diag = np.asarray(q_diag, float)
    if q_diag.shape != (5,) or not np.all(np.isfinite(q_diag)) or np.any(q_diag < 0):
        raise ValueError(f"Q: expected 5 non-negative diagonal entries, got {q_diag.tolist()}")
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"R: expected a positive number, got {r}")
    from oidviz.control import LQRError

    try:
        case = run_microquad(
            noise, seed, Q=np.diag(q_diag), R=np.array([[float(r)]]), objective=objective
        )
    except LQRError as exc:  # the design weights admit no stabilising controller
        raise ValueError(
            f"Q = diag({', '.join(f'{v:g}' for v in q_diag)}), R = {r:g}: no stabilising "
            f"LQR design for these weights ({exc}); make the Q entries positive"
        ) from exc
    return case, json_safe(case.to_dict())
