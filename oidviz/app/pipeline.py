"""One recompute of a trial, fast stages first: what a settings change runs on the worker."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from oidviz.app import compute
from oidviz.app.rr_log import log_trial_result
from oidviz.app.rr_session import RerunSession
from oidviz.app.status import model_note

if TYPE_CHECKING:
    from collections.abc import Callable

    from oidviz.app.compute import TrialData, WarmStartCache
    from oidviz.insect import AnalysisSettings, TrialResult


def run_analysis(
    session: RerunSession,
    data: TrialData,
    settings: AnalysisSettings,
    on_preview: Callable[[TrialResult, dict, int, float], None] | None = None,
    warm_cache: WarmStartCache | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[int, TrialResult, dict | None, dict]:
    """One recompute, fast stages first: what a settings change runs on the worker.

    1. :func:`compute.fast_stages` (segment, filter, K̂, model simulation; a few ms) and
       ``on_preview(preview, summary, version, seconds)`` is called (the GUI shows it); the
       preview is logged to rerun as ``trial/<id>/v<k>`` (``stage="fast"``) once the slow
       stage has run :data:`PREVIEW_DELAY_S` (a quick slow stage is logged whole instead:
       :class:`_DeferredPreview`);
    2. :func:`compute.analyze` completes those same fast stages with the slow one (the
       ML-LQR fit or the inverse LQR, seconds) and adds it to the same version: Q̂/R̂ only
       (``stage="inverse"``) when K̂ is the preview's, or also K̂ and its model fit
       (``stage="complete"``) when the slow stage estimates K̂ itself (``ml_lqr``). A slow
       stage that fails is logged whole to a new version, so no plot mixes the two.

    With ``warm_cache`` (a :class:`compute.WarmStartCache`, one per tab) the inverse is
    warm-started from the last approximate solution of this trial, plant and objective, and
    step 1 is skipped when the cache expects the inverse to be fast
    (:meth:`compute.WarmStartCache.expect_fast`): the preview only exists to hide a slow
    inverse, and running the fast stages twice costs more than the warm inverse. Should the
    warm start then be rejected, that one recompute shows nothing until the cold solve ends.

    ``should_stop`` (callable) is polled by the slow stage; when it ends it (status
    ``"cancelled"``) nothing more is logged and ``summary`` is None.

    Parameters
    ----------
    session : RerunSession
        The tab's rerun session the results are logged to (and whose version counter
        numbers them).
    data : TrialData
        The trial, prepared.
    settings : AnalysisSettings
        The settings to analyse it with.
    on_preview : callable, optional
        ``on_preview(preview, summary, version, seconds)``, called on this thread once the
        fast stages' preview is logged (not called without a preview); ``seconds`` since the
        start of this recompute.
    warm_cache : WarmStartCache, optional
        The tab's warm-start cache; None: every inverse is solved cold, with a preview.
    should_stop : callable, optional
        ``should_stop() -> bool``, polled by the slow stage: True cancels it.

    Returns
    -------
    version : int
        The rerun version the final result is logged to (the preview's, or a new one).
    result : TrialResult
        The complete analysis (status ``"cancelled"`` when stopped).
    summary : dict or None
        Its :func:`compute.result_summary` with ``model_note``; None when cancelled.
    times : dict
        ``fast_s`` (until the preview was logged; NaN without one), ``analyze_s``,
        ``log_s`` (s) and ``preview`` (bool: the fast stages were run first).
    """
    tid = data.trial.trial_id
    sdict = compute.settings_to_dict(settings)
    t0 = time.perf_counter()
    skip_preview = warm_cache is not None and warm_cache.expect_fast(
        compute.WarmStartCache.key(tid, settings)
    )
    stages = None
    if not skip_preview:
        try:
            stages = compute.fast_stages(data, settings)
        except Exception:  # noqa: BLE001 - the full analysis reports any failure itself
            stages = None
    preview = None if stages is None or stages.final else stages.result
    version = session.next_version(tid)
    t_fast = float("nan")
    deferred = None
    if preview is not None:
        psum = compute.result_summary(preview, data, sdict)
        psum["model_note"] = model_note(preview, settings)
        deferred = _DeferredPreview(
            lambda: log_trial_result(session, data, preview, psum, sdict, version, stage="fast"),
            should_stop,
        )
        t_fast = time.perf_counter() - t0
        if on_preview is not None:
            on_preview(preview, psum, version, t_fast)
    t1 = time.perf_counter()
    result = compute.analyze(
        data,
        settings,
        warm_cache=warm_cache,
        stages=stages,
        should_stop=should_stop if deferred is None else deferred.poll,
    )
    t2 = time.perf_counter()
    if result.status == "cancelled":  # a newer request answers; nothing more is logged
        times = {"fast_s": t_fast, "analyze_s": t2 - t1, "log_s": 0.0, "preview": not skip_preview}
        return version, result, None, times
    summary = compute.result_summary(result, data, sdict)
    summary["model_note"] = model_note(result, settings)
    if deferred is not None and not deferred.logged:
        preview = None  # the slow stage was quick: the viewer gets the complete version only
    if preview is None:
        stage = "all"
    elif result.K_hat is not None and result.x_seg is preview.x_seg:
        # completed from the preview's own fast stages: the same version
        stage = "inverse" if result.K_hat is preview.K_hat else "complete"
    else:  # the slow stage failed: a new version, so no plot mixes the two
        version = session.next_version(tid)
        stage = "all"
    log_trial_result(session, data, result, summary, sdict, version, stage=stage)
    t3 = time.perf_counter()
    times = {"fast_s": t_fast, "analyze_s": t2 - t1, "log_s": t3 - t2, "preview": not skip_preview}
    return version, result, summary, times


#: A preview is logged to rerun only when the slow stage takes longer than this, s.
PREVIEW_DELAY_S = 0.3


class _DeferredPreview:
    """Logs the fast stages' preview to rerun once the slow stage has run
    :data:`PREVIEW_DELAY_S` (polled through the slow stage's ``should_stop``).

    A warm-started slow stage usually ends first; its version then reaches the viewer
    whole, and the preview costs no entity paths (rerun keeps native state for every path
    ever logged, and each preview's time series go to new ones: see
    :mod:`oidviz.app.rr_log`). The GUI shows every preview at once regardless.
    """

    def __init__(self, log: Callable[[], None], should_stop: Callable[[], bool] | None):
        self._log, self._should_stop = log, should_stop
        self._t0 = time.perf_counter()
        self.logged = False

    def poll(self) -> bool:
        """``should_stop`` for the slow stage: log the preview when due, then forward."""
        if not self.logged and time.perf_counter() - self._t0 > PREVIEW_DELAY_S:
            self.logged = True
            self._log()
        return self._should_stop() if self._should_stop is not None else False
