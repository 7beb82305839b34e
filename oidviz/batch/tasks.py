"""One batch task, runnable in any process: open the dataset, analyse one trial, summarise.

The task dict (:mod:`oidviz.batch.plan`) holds the file path, its hash, the trial id and the
runs (settings); the trial is loaded and its kinematics prepared once for all runs. Nothing
raises out of :func:`run_task`: a run whose loading or analysis raised is a row with status
``"error"`` and the exception in ``reason``, so one bad trial never stops a batch.
"""

from __future__ import annotations

import time
import traceback
from typing import TYPE_CHECKING, Any

from oidviz.blas import single_threaded
from oidviz.summary import error_summary, summarize

if TYPE_CHECKING:
    from oidviz.insect import PreparedTrial, TrialResult

__all__ = ["run_task", "TaskOutput"]


class TaskOutput:
    """What an in-process run keeps beside the rows (:func:`run_task` with ``keep=True``).

    Attributes
    ----------
    rows : list of dict
        :meth:`oidviz.summary.TrialSummary.to_dict` rows, one per run.
    results : list of TrialResult or None
    prepared : PreparedTrial or None
    """

    __slots__ = ("rows", "results", "prepared")

    def __init__(
        self,
        rows: list[dict],
        results: list[TrialResult | None] | None = None,
        prepared: PreparedTrial | None = None,
    ) -> None:
        self.rows, self.results, self.prepared = rows, results, prepared


def _describe(exc: BaseException) -> str:
    # the innermost frame says where it broke; the full traceback would bloat every row
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"


@single_threaded  # a Dask worker's task: parallel across trials, one BLAS thread inside
def run_task(task: dict[str, Any], keep: bool = False) -> list[dict] | TaskOutput:
    """Run one task; returns its rows (list of dict), or a :class:`TaskOutput` with
    ``keep=True`` (the full results and the prepared trial, for in-process callers).

    Parameters
    ----------
    task : dict
        ``file, file_sha256, trial_id, runs`` (:mod:`oidviz.batch.plan`).
    keep : bool
        Also return the :class:`oidviz.insect.TrialResult` objects and the prepared trial.

    Returns
    -------
    list of dict or TaskOutput
        One :meth:`~oidviz.summary.TrialSummary.to_dict` row per run (status
        ``"error"`` with the exception in ``reason`` for a run that raised; every run's
        row is an error row when the trial could not be loaded), or with ``keep=True`` a
        :class:`TaskOutput` holding those rows, the results (None for a run that raised)
        and the prepared trial (None when preparing it failed).
    """
    from oidviz.insect import AnalysisSettings, analyze, analyze_trial, prepare_trial
    from oidviz.io import load_trial

    ident = dict(file=task["file"], file_hash=task["file_sha256"])
    tid = task["trial_id"]
    runs = task["runs"]

    def error_rows(reason):
        return [
            error_summary(
                tid, **ident, settings=r["settings"], reason=reason,
                settings_source=r["settings_source"], curated=r["curated"],
            ).to_dict()
            for r in runs
        ]  # fmt: skip

    try:
        trial = load_trial(task["file"], tid)
        tic = time.perf_counter()
        try:
            prep = prepare_trial(trial)
        except Exception:  # noqa: BLE001 - analyze_trial turns it into a "failed" status
            prep = None
        t_prep = time.perf_counter() - tic
    except Exception as exc:  # noqa: BLE001 - a row, never a crash of the batch
        return TaskOutput(error_rows(_describe(exc))) if keep else error_rows(_describe(exc))
    rows, results = [], []
    for r in runs:
        try:
            settings = AnalysisSettings.from_dict(r["settings"])
            tic = time.perf_counter()
            res = analyze(prep, settings) if prep is not None else analyze_trial(trial, settings)
            t_an = time.perf_counter() - tic
            row = summarize(
                res, **ident, settings=r["settings"], settings_source=r["settings_source"],
                curated=r["curated"], time_prepare_s=t_prep, time_analyze_s=t_an,
            ).to_dict()  # fmt: skip
        except Exception as exc:  # noqa: BLE001
            row, res = error_rows(_describe(exc))[0], None
        rows.append(row)
        results.append(res)
    if keep:
        return TaskOutput(rows, results, prep)
    return rows
