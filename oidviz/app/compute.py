"""The app's one adapter to the numerical core (``oidviz.insect``, ``oidviz.microquad``, ...).

Everything the app computes goes through the functions here, so that a renamed field in the
core is a one-file fix. No viser or rerun import.

* :class:`TrialStore` loads trials lazily from the dataset (only the summary is read at start)
  and keeps an LRU cache of prepared trials (:func:`oidviz.insect.prepare_trial`, the
  expensive kinematics) so a crop change only re-runs :func:`oidviz.insect.analyze`.
* :func:`make_settings` builds :class:`oidviz.insect.AnalysisSettings` from the GUI's edge
  values (degrees, fractions, Hz), converting once.
* :func:`result_summary` turns a ``TrialResult`` into the small JSON-able dict the GUI,
  the project file and the population view use.
* :func:`run_microquad_case` wraps :func:`oidviz.microquad.run_microquad`.

``oidviz.insect`` is imported lazily: while it is missing, :func:`insect_status` says so and
the app still shows kinematics, the 3D scene and the micro-quadrotor page.
"""

from __future__ import annotations

import importlib
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.conventions import (
    FILTER_KINDS,
    MIN_WINGBEATS,
    PITCH_TOL_DEG,
    ROUTES,
    SPEED_TOL_FRAC,
    YAW_RATE_MAX_DEG_S,
)
from oidviz.io import load_trial, read_summary
from oidviz.jsonsafe import json_safe
from oidviz.kinematics import (
    BodyKinematics,
    WingKinematics,
    body_kinematics,
    wing_kinematics,
)
from oidviz.trials import Trial

if TYPE_CHECKING:
    from os import PathLike

    from oidviz.insect import AnalysisSettings, FastStages, TrialResult
    from oidviz.microquad import MicroquadCase

__all__ = [
    "InsectUnavailable",
    "insect",
    "insect_status",
    "TrialData",
    "TrialStore",
    "make_settings",
    "default_settings",
    "settings_to_dict",
    "settings_from_dict",
    "settings_crop",
    "with_crop",
    "analyze",
    "WarmStartCache",
    "warm_start_info",
    "result_summary",
    "population_summary",
    "run_microquad_case",
    "PLANT_CHOICES",
    "FILTER_KINDS",
]

PLANT_CHOICES = ("eq26", "quasi_steady")
# The app's K̂ routes and filter kinds are oidviz.conventions' ROUTES and FILTER_KINDS
# (imported above). Default route first: the structured estimate (``ml_lqr``), the only
# route that gives Q̂/R̂ on noisy insect segments (the direct regression's K̂ is attenuated
# and usually not stabilising, so the SDP has nothing to invert). A cold fit takes seconds
# (benchmarks/bench_ml_lqr_speed.py); during a crop drag it is warm-started from the
# previous crop and shown as provisional until the cold fit at rest.


class InsectUnavailable(RuntimeError):
    """``oidviz.insect`` (the per-trial insect analysis) cannot be imported."""


def insect() -> ModuleType:
    """Import the per-trial insect analysis on first use.

    Returns
    -------
    module
        ``oidviz.insect``.

    Raises
    ------
    InsectUnavailable
        When it cannot be imported (the message says why); the app then shows kinematics,
        the 3D scene and the micro-quadrotor page only.
    """
    try:
        return importlib.import_module("oidviz.insect")
    except ImportError as exc:
        raise InsectUnavailable(f"per-trial insect analysis unavailable: {exc}") from None


def insect_status() -> str:
    """Whether the per-trial insect analysis (``oidviz.insect``) can be imported.

    Returns
    -------
    str
        ``""`` when it can, else the reason it cannot (shown in the Trials tab).
    """
    try:
        insect()
    except InsectUnavailable as exc:
        return str(exc)
    return ""


# ---------------------------------------------------------------------------------------------
# Trials, lazily


@dataclass(frozen=True, eq=False)
class TrialData:
    """One loaded trial with its kinematics and (if available) the prepared insect analysis.

    Attributes
    ----------
    trial : Trial
    body : BodyKinematics
    wings : WingKinematics
    prepared : object or None
        :func:`oidviz.insect.prepare_trial` output; None while the module is unavailable.
    prepare_error : str
        Why ``prepared`` is None ("" otherwise).
    """

    trial: Trial
    body: BodyKinematics
    wings: WingKinematics
    prepared: Any
    prepare_error: str

    @property
    def f_wingbeat(self) -> float:
        f = getattr(self.prepared, "f_wingbeat", None) if self.prepared is not None else None
        return float(f) if f is not None else float(self.wings.f_wingbeat)


def _prepare(trial: Trial) -> TrialData:
    prepared, err = None, ""
    try:
        prepared = insect().prepare_trial(trial)
    except InsectUnavailable as exc:
        err = str(exc)
    except Exception as exc:  # noqa: BLE001 - shown in the UI
        err = f"prepare_trial failed: {type(exc).__name__}: {exc}"
    body = getattr(prepared, "body", None)
    wings = getattr(prepared, "wings", None)
    if not isinstance(body, BodyKinematics):
        body = body_kinematics(trial.position, trial.q_body, trial.frame_rate, trial.valid)
    if not isinstance(wings, WingKinematics):
        wings = wing_kinematics(
            trial.frame_rate, trial.q_body, trial.q_left, trial.q_right, trial.valid
        )
    return TrialData(trial, body, wings, prepared, err)


class TrialStore:
    """Dataset access for the app: summary at start, trials on demand, small LRU cache.

    Parameters
    ----------
    path : path-like
        HDF5 dataset (:mod:`oidviz.io.hdf5`).
    cache_size : int
        Prepared trials kept in memory (each ~ tens of MB at 7500 Hz); bounds the resident
        size however many trials the dataset holds.
    """

    def __init__(self, path: str | Path, cache_size: int = 4):
        self.path = Path(path)
        self.summary: list[dict] = read_summary(self.path)
        self.ids = [s["trial_id"] for s in self.summary]
        self._by_id = {s["trial_id"]: s for s in self.summary}
        self._cache: OrderedDict[str, TrialData] = OrderedDict()
        self._cache_size = max(1, int(cache_size))
        self._lock = threading.Lock()
        self._loading: dict[str, threading.Lock] = {}

    def info(self, trial_id: str) -> dict:
        """The dataset summary row of one trial (read at start, no trial data loaded).

        Parameters
        ----------
        trial_id : str
            Trial id as the dataset names it.

        Returns
        -------
        dict
            The row :func:`oidviz.io.read_summary` gave for it (``trial_id``,
            ``frame_rate_hz``, ``n_frames``, ``duration_s``, ``mean_speed_m_s`` in m/s,
            ``notes``, ...).

        Raises
        ------
        KeyError
            When the dataset has no such trial.
        """
        if trial_id not in self._by_id:
            raise KeyError(f"trial_id: {trial_id!r} is not in {self.path}")
        return self._by_id[trial_id]

    def get(self, trial_id: str) -> TrialData:
        """Load and prepare a trial (cached); thread-safe, one load per trial at a time.

        Parameters
        ----------
        trial_id : str
            Trial id as the dataset names it.

        Returns
        -------
        TrialData
            The trial, its body and wing kinematics and, when ``oidviz.insect`` imports,
            the prepared analysis; the same object while it stays in the LRU cache.

        Raises
        ------
        KeyError
            When the dataset has no such trial.
        """
        self.info(trial_id)
        with self._lock:
            if trial_id in self._cache:
                self._cache.move_to_end(trial_id)
                return self._cache[trial_id]
            lock = self._loading.setdefault(trial_id, threading.Lock())
        with lock:
            with self._lock:
                if trial_id in self._cache:
                    return self._cache[trial_id]
            data = _prepare(load_trial(self.path, trial_id))
            with self._lock:
                self._cache[trial_id] = data
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
            return data

    def cached_ids(self) -> list[str]:
        """Trials held in the cache of prepared trials.

        Returns
        -------
        list of str
            Their ids, least recently used first.
        """
        with self._lock:
            return list(self._cache)


# ---------------------------------------------------------------------------------------------
# Settings


def default_settings(data: TrialData | None = None) -> AnalysisSettings:
    """The library's default analysis settings (the paper's criteria, matched filter).

    Parameters
    ----------
    data : TrialData or None, optional
        The trial the settings are for; unused (the defaults do not depend on the trial),
        kept so that callers name the trial they build settings for.

    Returns
    -------
    AnalysisSettings
        ``oidviz.insect.AnalysisSettings()``.
    """
    return insect().AnalysisSettings()


#: The GUI's initial values in edge units (degrees, fractions, Hz): the paper's criteria
#: (Sect 4.2), the minimum length of :class:`oidviz.segments.SegmentCriteria`, the matched
#: filter, the Eq 26 plant. The server's widgets start from these; tests and benchmarks that
#: reproduce what the worker computes build their settings from them too.
GUI_DEFAULTS = {
    "pitch_tol_deg": PITCH_TOL_DEG,
    "speed_tol_frac": SPEED_TOL_FRAC,
    "yaw_rate_max_deg_s": YAW_RATE_MAX_DEG_S,
    "min_wingbeats": MIN_WINGBEATS,
    "filter_kind": FILTER_KINDS[0],
    "filter_periods": 1.0,
    "cutoff_hz": 0.0,  # 0 = half the detected wingbeat frequency, as the library default
    "order": 4,
    "plant": "eq26",
    "objective": "max_diagonal",
    "route": ROUTES[0],
}


def gui_default_settings(
    data: TrialData, crop: tuple[float, float] | None = None
) -> AnalysisSettings:
    """Settings as the GUI builds them from :data:`GUI_DEFAULTS`, with ``crop``."""
    return make_settings(default_settings(data), data, crop=crop, **GUI_DEFAULTS)


def make_settings(
    base: AnalysisSettings,
    data: TrialData,
    *,
    pitch_tol_deg: float,
    speed_tol_frac: float,
    yaw_rate_max_deg_s: float,
    min_wingbeats: float,
    crop: tuple[float, float] | None,
    filter_kind: str,
    filter_periods: float,
    cutoff_hz: float,
    order: int,
    plant: str,
    objective: str,
    route: str = ROUTES[0],
) -> AnalysisSettings:
    """New settings from GUI values (degrees and Hz at this edge, SI inside).

    Parameters
    ----------
    base : AnalysisSettings
        Settings the new ones start from (fields the GUI does not set, such as the
        bootstrap count and seed, are kept).
    data : TrialData
        The trial they are for: its frame rate (Hz) and wingbeat frequency (Hz) check the
        filter.
    pitch_tol_deg : float
        Straight-flight pitch tolerance about the mean pitch, degrees, > 0 (paper: 12°).
    speed_tol_frac : float
        Forward-speed tolerance as a fraction of the mean speed u0, > 0 (paper: 0.10).
    yaw_rate_max_deg_s : float
        Largest accepted yaw rate, deg/s, > 0 (paper: 650 deg/s).
    min_wingbeats : float
        Shortest accepted segment, wingbeats, >= 0.
    crop : (float, float) or None
        Manual segment ``(t_start, t_stop)``, s, with ``t_stop > t_start``; None uses the
        longest accepted segment.
    filter_kind : str
        One of :data:`FILTER_KINDS` (``"matched"``: moving average over wingbeats,
        ``"butterworth"``, ``"none"``).
    filter_periods : float
        Window of the matched filter, wingbeats, > 0.
    cutoff_hz : float
        Butterworth cut-off, Hz, below the Nyquist frequency; 0 means half the wingbeat
        frequency.
    order : int
        Butterworth order, >= 1.
    plant : str
        ``"eq26"`` (Faruque et al. 2018, Eq 26), ``"quasi_steady"`` (Eq 23-25 at the
        trial's u0) or the path of a JSON/TOML plant file with 4 states and 3 inputs.
    objective : str
        Inverse-LQR objective, a key of :data:`oidviz.inverse.OBJECTIVES`
        (``"max_diagonal"``, ``"condition"``).
    route : str, optional
        Which K̂ is reported, one of :data:`ROUTES` (default the structured ML-LQR
        estimate).

    Returns
    -------
    AnalysisSettings
        ``base`` with these fields replaced, criteria and angles in SI units (rad, rad/s),
        the filter already checked for this trial.

    Raises
    ------
    ValueError
        Naming the field for bad values (zero-length crop, cutoff above Nyquist, a plant
        file with wrong shapes, ...), which the GUI shows.
    """
    from oidviz.segments import SegmentCriteria

    criteria = SegmentCriteria.from_degrees(
        pitch_tol_deg, speed_tol_frac, yaw_rate_max_deg_s, min_wingbeats
    )
    if filter_kind not in FILTER_KINDS:
        raise ValueError(f"filter: expected one of {FILTER_KINDS}, got {filter_kind!r}")
    if crop is not None:
        lo, hi = float(crop[0]), float(crop[1])
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo <= 0:
            raise ValueError(f"crop: zero-length or reversed range [{lo:.4f}, {hi:.4f}] s")
        crop = (lo, hi)
    if plant not in PLANT_CHOICES:
        p = Path(plant).expanduser()
        if not p.is_file():
            raise ValueError(f"plant: {plant!r} is neither {PLANT_CHOICES} nor an existing file")
        insect().resolve_plant(str(p))  # validates the file and the 4x4 / 4x3 shapes now
        plant = str(p)
    settings = base.replace(
        criteria=criteria,
        crop=crop,
        filter_kind=filter_kind,
        filter_periods=float(filter_periods),
        # 0 (the GUI default) = None = half the wingbeat frequency (AnalysisSettings)
        cutoff_hz=float(cutoff_hz) if float(cutoff_hz) > 0 else None,
        filter_order=int(order),
        plant=plant,
        objective=objective,
        route=route,
    )
    # Validate the filter for this trial (e.g. a cutoff above Nyquist) before analysing.
    settings.filter_spec(float(data.trial.frame_rate), data.f_wingbeat)
    return settings


def validate_plant_file(path: str | Path) -> None:
    """Raise ``ValueError`` naming the file and field if it is not a 4-state, 3-input plant."""
    insect().resolve_plant(str(path))


def settings_to_dict(settings: AnalysisSettings) -> dict:
    """Analysis settings as JSON-able data (what the project file and the reports store).

    Parameters
    ----------
    settings : AnalysisSettings
        The settings of one analysis.

    Returns
    -------
    dict
        ``AnalysisSettings.to_dict()``: angles in rad, times in s, frequencies in Hz.
    """
    return settings.to_dict()


def settings_from_dict(d: dict) -> AnalysisSettings:
    """Analysis settings from the data :func:`settings_to_dict` wrote.

    Parameters
    ----------
    d : dict
        A stored settings object (project file, report, results table).

    Returns
    -------
    AnalysisSettings
        The settings it describes.

    Raises
    ------
    ValueError
        For a key that is not a settings field or an invalid value.
    InsectUnavailable
        Without the per-trial insect analysis.
    """
    return insect().AnalysisSettings.from_dict(d)


def settings_crop(settings: AnalysisSettings) -> tuple[float, float] | None:
    """The manual crop of analysis settings.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings of one analysis.

    Returns
    -------
    (float, float) or None
        ``(t_start, t_stop)`` in s, or None when the longest accepted segment is analysed.
    """
    return settings.crop


def with_crop(settings: AnalysisSettings, crop: tuple[float, float] | None) -> AnalysisSettings:
    """The same settings with another manual crop.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings to copy.
    crop : (float, float) or None
        ``(t_start, t_stop)`` in s with ``t_stop > t_start``, or None for the longest
        accepted segment.

    Returns
    -------
    AnalysisSettings
        A new settings object (the original is unchanged).
    """
    return settings.replace(crop=crop)


def gui_values(settings: AnalysisSettings) -> dict:
    """Settings in GUI units (degrees, fractions, Hz)."""
    c = settings.criteria
    return {
        "pitch_tol_deg": math.degrees(c.pitch_tol),
        "speed_tol_frac": c.speed_tol_frac,
        "yaw_rate_max_deg_s": math.degrees(c.yaw_rate_max),
        "min_wingbeats": c.min_wingbeats,
        "filter_kind": settings.filter_kind,
        "filter_periods": settings.filter_periods,
        "cutoff_hz": settings.cutoff_hz,
        "filter_order": settings.filter_order,
        "plant": settings.plant,
        "objective": settings.objective,
        "route": settings.route,
    }


# ---------------------------------------------------------------------------------------------
# Analysis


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
    """True when ``result``'s Q̂/R̂ came from a warm start (they then depend on the crops
    visited before; the app re-solves cold when the crop rests and before saving)."""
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


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _arr(x) -> list | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    return np.where(np.isfinite(a), a, np.nan).tolist() if a.size else []


def result_summary(result: TrialResult) -> dict:
    """The figures the GUI, the project file and the population view show, JSON-safe.

    Parameters
    ----------
    result : TrialResult
        An analysis (a preview or complete).

    Returns
    -------
    dict
        Keys ``status, reason, segment`` (``[t_start, t_stop]``, s), ``crop_warning, u0``
        (mean forward speed, m/s), ``fit_pct`` (model fit per state, %), ``route, K_hat``
        (3 × 4, Faruque et al. 2018, Eq 7), ``K_distance, Q_hat, R_hat`` (Eq 9-12),
        ``QR_diag_rel`` (Fig 15 relative weights ``{"Q": diag Q̂ / sum, "R": diag R̂ /
        sum}``, :meth:`oidviz.insect.TrialResult.relative_weights`), ``inverse_status,
        inverse_reason, ci`` (intervals), ``route_checks, K_rel_sd, inverse_gain_error,
        gain_relative_residual, K_error, n_accepted, warm_started, noise_budget, timings``
        (s). Non-finite numbers become None.
    """
    inv = result.inverse
    rw = result.relative_weights()
    seg = result.segmentation
    out = {
        "status": result.status,
        "reason": result.reason,
        "segment": None if result.segment is None else [float(v) for v in result.segment],
        "crop_warning": result.crop_warning,
        "u0": _num(result.u0),
        "fit_pct": _arr(result.fit_pct),
        "route": result.route,
        "K_hat": _arr(result.K_hat),
        "K_distance": _num(result.K_distance),
        "Q_hat": _arr(result.Q_hat),
        "R_hat": _arr(result.R_hat),
        "QR_diag_rel": None if rw is None else {"Q": rw[0].tolist(), "R": rw[1].tolist()},
        "inverse_status": result.inverse_status,
        "inverse_reason": None if inv is None else inv.reason,
        "ci": json_safe(dict(getattr(result, "ci", None) or {})),
        "route_checks": json_safe(dict(getattr(result, "route_checks", None) or {})),
        "K_rel_sd": None if getattr(result, "ml", None) is None else _num(result.ml.K_rel_sd),
        "inverse_gain_error": None if inv is None else _num(inv.gain_error),
        "gain_relative_residual": _num(result.gain_relative_residual),
        "K_error": _num(result.K_error),
        "n_accepted": 0 if seg is None else len(seg.accepted),
        "warm_started": warm_started(result),
        "noise_budget": dict(getattr(result, "noise_budget", None) or {}),
        "timings": json_safe(dict(result.timings or {})),
    }
    return json_safe(out)


def result_dict(result: TrialResult) -> dict:
    """The full JSON-able result (``TrialResult.to_dict``)."""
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


# ---------------------------------------------------------------------------------------------
# Micro-quadrotor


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
    case = run_microquad(
        noise, seed, Q=np.diag(q_diag), R=np.array([[float(r)]]), objective=objective
    )
    return case, json_safe(case.to_dict())


# ---------------------------------------------------------------------------------------------
# Fast stages first


def fast_stages(data: TrialData, settings: AnalysisSettings) -> FastStages | None:
    """:func:`oidviz.insect.fast_stages` on the cached prepared trial: segment, filter, the
    free-gain K̂ routes and the model simulation, to be completed by :func:`analyze`.

    The slow stage (the ML-LQR fit, or the approximate inverse LQR of Priess et al. 2015)
    can take seconds, so the worker logs these first (``.result``, status ``"preview"``)
    and the slow stage on top. None when the trial is not prepared.
    """
    prep = data.prepared
    if prep is None:
        return None
    return insect().fast_stages(prep, settings)


def analyze_fast(data: TrialData, settings: AnalysisSettings) -> TrialResult | None:
    """The preview of :func:`fast_stages` (status ``"preview"``), or None when a stage ends
    the analysis early (then only the full analysis is shown)."""
    stages = fast_stages(data, settings)
    return None if stages is None or stages.final else stages.result


def criteria_signals(body, f_wingbeat: float, criteria) -> dict[str, np.ndarray]:
    """The signals the straight-flight criteria are applied to, SI units, shape (N,).

    ``u`` and ``theta`` averaged over ``criteria.smooth_wingbeats`` wingbeats and ``r`` over
    ``criteria.yaw_rate_smooth_wingbeats`` (NaN where the window is incomplete), within each
    run of defined frames, exactly as :func:`oidviz.segments.straight_segments` smooths them
    before its tests; NaN outside the runs.

    Parameters
    ----------
    body : BodyKinematics
        ``t, u, theta, r, defined``.
    f_wingbeat : float
        Wingbeat frequency used by the segmentation, Hz (``Segmentation.f_wingbeat``).
    criteria : SegmentCriteria

    Returns
    -------
    dict
        ``{"u": m/s, "theta": rad, "r": rad/s}``.

    References
    ----------
    Faruque et al. 2018, Sect 4.2.
    """
    # the segmentation's own smoothing helper, so the plot is what the tests see
    from oidviz.segments import _smooth

    t = np.asarray(body.t, float)
    u = np.asarray(body.u, float)
    th = np.asarray(body.theta, float)
    r = np.asarray(body.r, float)
    defined = getattr(body, "defined", None)
    ok = np.ones(t.size, bool) if defined is None else np.asarray(defined, bool)
    ok = ok & np.isfinite(u) & np.isfinite(th) & np.isfinite(r)
    out = {"u": np.where(ok, u, np.nan), "theta": np.where(ok, th, np.nan)}
    out["r"] = np.where(ok, r, np.nan)
    if t.size < 2 or not (f_wingbeat > 0):
        return out
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return out
    fs = 1.0 / dt
    win = criteria.smooth_wingbeats / f_wingbeat
    out["u"] = _smooth(u, ok, fs, win)
    out["theta"] = _smooth(th, ok, fs, win)
    out["r"] = _smooth(r, ok, fs, criteria.yaw_rate_smooth_wingbeats / f_wingbeat, edges="nan")
    return out


def _leaves(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_leaves(v, key + "."))
        else:
            out[key] = v
    return out


def population_from_table(path: str | PathLike) -> list[dict]:
    """Fig 15 for each settings point of a results table (``oidviz analyze`` or ``oidviz
    sweep`` ``--out FILE``: Parquet, CSV or JSON rows of :mod:`oidviz.summary`).

    Returns one dict per settings point, in the table's order: ``hash`` (the rows'
    ``settings_hash``), ``label`` (the settings in which the points differ, and how many
    trials have weights), ``rows`` (:func:`oidviz.app.rr_log.log_population` rows: trial,
    u0 in m/s, relative Q̂/R̂ diagonals and their intervals) and ``without`` ((trial,
    status) of the rows without weights). Raises ``ValueError`` naming the file when it is
    not such a table.
    """
    from oidviz.batch.table import read_rows

    table = read_rows(path)
    if not table:
        raise ValueError(f"{path}: the table has no rows")
    files = {r.get("file") for r in table}
    points: dict[str, dict] = {}
    for r in table:
        h = str(r["settings_hash"])
        p = points.setdefault(
            h, {"hash": h, "settings": r.get("settings"), "rows": [], "without": []}
        )
        tid = str(r["trial_id"])
        if len(files) > 1:  # trial ids are unique per file only
            tid = f"{Path(str(r.get('file'))).stem}:{tid}"
        if r.get("Q_rel") is not None and r.get("R_rel") is not None and r.get("u0") is not None:
            ci = {k: r[k] for k in ("Q_rel_lo", "Q_rel_hi", "R_rel_lo", "R_rel_hi") if r.get(k)}
            row = {"trial_id": tid, "u0": float(r["u0"]), "Q": r["Q_rel"], "R": r["R_rel"]}
            p["rows"].append({**row, "ci": ci})
        else:
            p["without"].append((tid, str(r.get("status") or "no weights")))
    leaves = {
        h: _leaves(p["settings"] if isinstance(p["settings"], dict) else {})
        for h, p in points.items()
    }
    keys = sorted({k for lv in leaves.values() for k in lv})
    differ = [k for k in keys if len({repr(lv.get(k)) for lv in leaves.values()}) > 1]
    for h, p in points.items():
        parts = [f"{k.split('.')[-1]} {_setting_text(k, leaves[h].get(k))}" for k in differ]
        n, m = len(p["rows"]), len(p["rows"]) + len(p["without"])
        p["label"] = f"{', '.join(parts) or 'settings ' + h[:8]}: {n} of {m} trials with weights"
    return list(points.values())


def _setting_text(key: str, v) -> str:
    """A setting's value for a label, angles in degrees (the settings hold radians)."""
    if isinstance(v, float):
        if key.endswith(("pitch_tol", "yaw_rate_max")):
            unit = "°" if key.endswith("pitch_tol") else "°/s"
            return f"{math.degrees(v):.4g}{unit}"
        return f"{v:.4g}"
    return "—" if v is None else str(v)
