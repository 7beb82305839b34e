"""One recompute of a trial, fast stages first: what a settings change runs on the worker."""

from __future__ import annotations

import time

from oidviz.app import compute
from oidviz.app.rr_log import (
    log_trial_result,
)
from oidviz.app.rr_session import RerunSession
from oidviz.app.status import model_note


def run_analysis(session: RerunSession, data, settings, on_preview=None, warm_cache=None):
    """One recompute, fast stages first: what a settings change runs on the worker.

    1. :func:`compute.analyze_fast` (segment, filter, K̂, model simulation; a few ms) is logged
       to ``trial/<id>/v<k>`` at once (``stage="fast"``) and ``on_preview(preview, summary,
       version, seconds)`` is called (the GUI shows it);
    2. :func:`compute.analyze` (the full analysis, whose inverse LQR can take ~0.7 s) follows;
       if it reproduces the preview's segment and K̂, only its inverse-LQR part is added to the
       same version (``stage="inverse"``), otherwise everything is logged to a new version so
       no plot mixes the two.

    With ``warm_cache`` (a :class:`compute.WarmStartCache`, one per tab) the inverse is
    warm-started from the last approximate solution of this trial, plant and objective, and
    step 1 is skipped when the cache expects the inverse to be fast
    (:meth:`compute.WarmStartCache.expect_fast`): the preview only exists to hide a slow
    inverse, and running the fast stages twice costs more than the warm inverse. Should the
    warm start then be rejected, that one recompute shows nothing until the cold solve ends.

    Returns ``(version, result, summary, times)``; ``times`` has ``fast_s`` (until the preview
    was logged; NaN without one), ``analyze_s``, ``log_s`` (s) and ``preview`` (bool).
    """
    tid = data.trial.trial_id
    sdict = compute.settings_to_dict(settings)
    t0 = time.perf_counter()
    skip_preview = warm_cache is not None and warm_cache.expect_fast(
        compute.WarmStartCache.key(tid, settings)
    )
    preview = None
    if not skip_preview:
        try:
            preview = compute.analyze_fast(data, settings)
        except Exception:  # noqa: BLE001 - the full analysis reports any failure itself
            preview = None
    version = session.next_version(tid)
    t_fast = float("nan")
    if preview is not None:
        psum = compute.result_summary(preview)
        psum["model_note"] = model_note(preview, settings)
        log_trial_result(session, data, preview, psum, sdict, version, stage="fast")
        t_fast = time.perf_counter() - t0
        if on_preview is not None:
            on_preview(preview, psum, version, t_fast)
    t1 = time.perf_counter()
    result = compute.analyze(data, settings, warm_cache=warm_cache)
    t2 = time.perf_counter()
    summary = compute.result_summary(result)
    summary["model_note"] = model_note(result, settings)
    if compute.same_fast_stages(preview, result):
        log_trial_result(session, data, result, summary, sdict, version, stage="inverse")
    else:
        if preview is not None:
            version = session.next_version(tid)
        log_trial_result(session, data, result, summary, sdict, version, stage="all")
    t3 = time.perf_counter()
    times = {"fast_s": t_fast, "analyze_s": t2 - t1, "log_s": t3 - t2, "preview": not skip_preview}
    return version, result, summary, times
