"""``oidviz analyze``: per-trial insect OID and the population summary (Sect 5.2.2–5.4.2)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import TYPE_CHECKING

from oidviz.commands.analyze_text import print_rows_table, report
from oidviz.conventions import (
    FILTER_KINDS,
    MIN_WINGBEATS,
    PITCH_TOL_DEG,
    ROUTES,
    SPEED_TOL_FRAC,
    YAW_RATE_MAX_DEG_S,
)
from oidviz.insect import (
    AnalysisSettings,
    TrialResult,
)
from oidviz.inverse import OBJECTIVES
from oidviz.population import POOL_NOISE
from oidviz.segments import SegmentCriteria

if TYPE_CHECKING:
    from collections.abc import Callable
    from pathlib import Path

    from oidviz.batch.plan import Plan
    from oidviz.batch.table import PartStore


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``analyze`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "analyze",
        help="straight-flight segments, K̂ and Q̂/R̂ for every insect trial",
        description="For each trial of the datasets (default: the shipped synthetic D. hydei "
        "set): body and wing kinematics from the raw poses, straight-flight segment (paper "
        "Sect 4.2 criteria), matched filter, K̂ by the chosen route, inverse LQR; then the "
        "population table of relative Q̂ and R̂ diagonal weights against u0 (Fig 15). "
        "Several datasets, directories or globs make a batch: one summary row per trial "
        "(oidviz.summary), written with --out as Parquet, CSV or JSON, in parallel with "
        "--workers or --scheduler, restartable with --resume.",
    )
    p.add_argument(
        "paths",
        nargs="*",
        metavar="PATH",
        help="HDF5 dataset files, directories (searched for *.h5, *.hdf5) or glob patterns "
        "(default: the shipped dataset); a trial is identified by file and trial id",
    )
    p.add_argument("--trial", action="append", help="analyse only this trial id (repeatable)")
    p.add_argument(
        "--trials",
        action="append",
        metavar="PATTERNS",
        help="comma-separated trial ids or fnmatch patterns, on the id or on "
        "'<file name>:<id>' (repeatable); each must match a trial",
    )
    p.add_argument(
        "--crop",
        type=float,
        nargs=2,
        metavar=("T0", "T1"),
        help="analyse [T0, T1] s of the one selected trial (overrides a project's crop)",
    )
    p.add_argument(
        "--project",
        metavar="FILE",
        help="curation project file (oidviz serve's save curation) whose saved trials are "
        "analysed with their saved settings; default: the dataset's own "
        "<dataset>.oidviz.json when it exists",
    )
    p.add_argument("--no-project", action="store_true", help="ignore every project file")
    p.add_argument(
        "--project-settings",
        choices=("all", "crop"),
        default="all",
        help="all (default): a saved trial's settings whole, which reproduces the app's "
        "curated result; crop: the command-line settings with the saved crop",
    )
    p.add_argument("--json", action="store_true", help="print a JSON list of per-trial objects")
    add_settings_arguments(p)
    p.add_argument(
        "--pool",
        action="store_true",
        help="also fit one controller to all analysed segments (structured OID, shared "
        "weights; see --pool-noise); with --json the output is {trials, pooled}",
    )
    p.add_argument(
        "--pool-noise",
        choices=POOL_NOISE,
        default="per_segment",
        help="with --pool: each segment its own noise levels (per_segment, default) or one "
        "set for all (shared)",
    )
    p.add_argument(
        "--hierarchical",
        action="store_true",
        help="with --pool: also each trial's weights shrunk toward the pooled ones "
        "(empirical Bayes; the pooled output gains a 'hierarchical' object)",
    )
    add_batch_arguments(p)
    p.set_defaults(func=run)


def add_settings_arguments(p: argparse.ArgumentParser) -> None:
    """Add the analysis settings options (:func:`settings_from_args` builds them).

    Shared by ``oidviz analyze`` and ``oidviz sweep`` (whose ``--grid`` axes are these
    options): ``--route``, ``--plant``, ``--objective``, ``--filter``, ``--cutoff-hz``,
    ``--filter-periods``, the segment criteria ``--pitch-tol-deg``, ``--speed-tol``,
    ``--yaw-rate-max-deg-s``, ``--min-wingbeats``, and ``--bootstrap``,
    ``--no-noise-budget``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser the options are added to.
    """
    p.add_argument(
        "--route",
        choices=ROUTES,
        default="ml_lqr",
        help="which K̂ is reported: ml_lqr estimates the LQR weights directly (structured "
        "OID, default); direct and closed_loop are free gains inverted by the SDP (both are "
        "always computed, with the SDP's verdict)",
    )
    p.add_argument("--plant", default="eq26", help="eq26, quasi_steady, or a JSON/TOML plant file")
    p.add_argument("--objective", choices=OBJECTIVES, default="max_diagonal")
    p.add_argument("--filter", choices=FILTER_KINDS, default=FILTER_KINDS[0])
    p.add_argument(
        "--cutoff-hz",
        type=float,
        metavar="HZ",
        help="butterworth filter cut-off (default: half the wingbeat frequency)",
    )
    p.add_argument(
        "--filter-periods",
        type=float,
        default=1.0,
        metavar="N",
        help="matched filter length, wingbeats (default 1)",
    )
    p.add_argument("--pitch-tol-deg", type=float, default=PITCH_TOL_DEG)
    p.add_argument("--speed-tol", type=float, default=SPEED_TOL_FRAC, help="fraction of u0")
    p.add_argument("--yaw-rate-max-deg-s", type=float, default=YAW_RATE_MAX_DEG_S)
    p.add_argument("--min-wingbeats", type=float, default=MIN_WINGBEATS)
    p.add_argument(
        "--bootstrap",
        type=int,
        default=100,
        help="wingbeat-block bootstrap resamples for 95%% intervals of K̂ and of the relative "
        "Q̂/R̂ weights (default 100; 0 = off)",
    )
    p.add_argument(
        "--no-noise-budget",
        action="store_true",
        help="skip the tracking-noise share estimate (oidviz.noise_budget)",
    )


def add_batch_arguments(p: argparse.ArgumentParser) -> None:
    """Add --out, --resume, --checkpoint-s, --workers, --scheduler, --scheduler-timeout, --quiet.

    Shared by ``oidviz analyze`` and ``oidviz sweep``; :func:`check_batch_args` checks the
    values and :func:`open_output` opens ``--out``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser the options are added to.
    """
    p.add_argument(
        "--out",
        metavar="FILE",
        help="write one row per trial x settings to FILE (.parquet, .csv or .json; keys of "
        "oidviz.summary.FIELDS), atomically",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="with --out: keep the rows already in FILE (of any settings) and the parts of an "
        "interrupted run, and skip the trials whose (file, file hash, trial id, settings "
        "hash, version) they hold; without it FILE is replaced by this run's rows",
    )
    p.add_argument(
        "--checkpoint-s",
        type=float,
        default=1.0,
        metavar="S",
        help="with --out: write finished rows to the parts folder beside FILE at least every "
        "S seconds (0: after every trial), what --resume keeps after a crash (default 1)",
    )
    add_executor_arguments(p, "trials", "the dataset files")


def add_executor_arguments(
    p: argparse.ArgumentParser, what: str, files: str, quiet_help: str = "no progress bar"
) -> None:
    """Add --workers, --scheduler, --scheduler-timeout and --quiet: where the work runs.

    In-process by default, on a local Dask cluster (``--workers N``), or on an existing one
    (``--scheduler ADDRESS``); :func:`check_executor_args` checks the values.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser the options are added to.
    what : str
        What runs, in the options' help (``"trials"``, ``"the shards"``).
    files : str
        What an existing cluster's workers must see at the same paths, in the help of
        ``--scheduler`` (``"the dataset files"``).
    quiet_help : str, optional
        The help of ``--quiet``.
    """
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"run {what} on a local Dask cluster of N processes, one thread each "
        '(pip install "oidviz[cluster]")',
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help=f"run {what} on an existing Dask cluster (e.g. tcp://host:8786; the workers "
        f"must see {files} at the same paths)",
    )
    p.add_argument(
        "--scheduler-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up connecting to --scheduler after S seconds (default 10)",
    )
    p.add_argument("--quiet", action="store_true", help=quiet_help)


def settings_from_args(args: argparse.Namespace) -> AnalysisSettings:
    """The analysis settings of the options that :func:`add_settings_arguments` adds.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options, or any namespace with the attributes those options set
        (``route``, ``plant``, ``objective``, ``filter``, ``cutoff_hz``,
        ``filter_periods``, ``pitch_tol_deg``, ``speed_tol``, ``yaw_rate_max_deg_s``,
        ``min_wingbeats``, ``bootstrap``, ``no_noise_budget``): ``oidviz sweep`` passes a
        copy with one grid point's values.

    Returns
    -------
    AnalysisSettings
        The :class:`~oidviz.insect.AnalysisSettings`: segment criteria from the four
        criterion options (degrees, fraction of the mean speed, deg/s, wingbeats), filter,
        plant, K̂ route, objective, bootstrap resamples and whether to estimate the noise
        budget.

    Raises
    ------
    ValueError
        Naming the option, in the units it takes: a criterion that is not a positive
        finite number, or a ``--plant`` file that cannot be read or is not a plant.
    """
    for name, unit in (
        ("pitch_tol_deg", "degrees"),
        ("speed_tol", "a fraction of the trial's mean speed"),
        ("yaw_rate_max_deg_s", "deg/s"),
        ("min_wingbeats", "wingbeats"),
    ):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            option = "--" + name.replace("_", "-")
            raise ValueError(f"{option}: expected a positive number ({unit}), got {v:g}")
    if args.plant not in ("eq26", "quasi_steady"):
        from oidviz.insect import resolve_plant

        try:
            resolve_plant(args.plant)
        except (OSError, ValueError) as exc:
            raise ValueError(f"--plant: {exc}") from exc
    return AnalysisSettings(
        criteria=SegmentCriteria.from_degrees(
            args.pitch_tol_deg, args.speed_tol, args.yaw_rate_max_deg_s, args.min_wingbeats
        ),
        filter_kind=args.filter,
        cutoff_hz=args.cutoff_hz,
        filter_periods=args.filter_periods,
        plant=args.plant,
        route=args.route,
        objective=args.objective,
        bootstrap=args.bootstrap,
        noise_budget=not args.no_noise_budget,
    )


def check_batch_args(args: argparse.Namespace) -> None:
    """Check the values of the options that :func:`add_batch_arguments` adds.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options (``out``, ``resume`` and the executor options).

    Raises
    ------
    ValueError
        Naming the option: a bad executor option (:func:`check_executor_args`), or
        ``--resume`` without ``--out``.
    """
    check_executor_args(args)
    if args.resume and not args.out:
        raise ValueError("--resume: needs --out FILE (the table to resume)")
    if not (math.isfinite(args.checkpoint_s) and args.checkpoint_s >= 0):
        raise ValueError(f"--checkpoint-s: expected seconds >= 0, got {args.checkpoint_s}")


def check_executor_args(args: argparse.Namespace) -> None:
    """Check the values of the options that :func:`add_executor_arguments` adds.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options (``workers``, ``scheduler``, ``scheduler_timeout``).

    Raises
    ------
    ValueError
        Naming the option: both ``--workers`` and ``--scheduler``, ``--workers`` below 1,
        or a ``--scheduler-timeout`` that is not a positive finite number of seconds.
    """
    if args.workers is not None and args.scheduler:
        raise ValueError("--workers and --scheduler: give one (a local cluster or an existing one)")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: expected a positive integer, got {args.workers}")
    if not (math.isfinite(args.scheduler_timeout) and args.scheduler_timeout > 0):
        raise ValueError(f"--scheduler-timeout: expected seconds > 0, got {args.scheduler_timeout}")


def _check_args(args) -> None:
    check_batch_args(args)
    if args.project and args.no_project:
        raise ValueError("--project and --no-project: give one")
    if args.crop is not None:
        a, b = args.crop
        if not (math.isfinite(a) and math.isfinite(b) and b > a):
            raise ValueError(f"--crop: expected T0 < T1 (s), got {a} {b}")


def open_output(
    args: argparse.Namespace, command: str = "analyze"
) -> tuple[Path | None, PartStore | None, list[dict], set]:
    """Open ``--out`` for a batch: its part store, and with ``--resume`` what it already holds.

    Without ``--resume`` the parts an interrupted run left beside ``--out`` are removed (and
    a note naming how many goes to stderr).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options; read are ``out`` (str or None), ``resume`` (bool) and
        ``checkpoint_s`` (s).
    command : str, optional
        The subcommand's name, in the note on stderr (``"analyze"``, ``"sweep"``).

    Returns
    -------
    out : Path or None
        The checked output path; None without ``--out`` (the rows are printed).
    parts : PartStore or None
        The :class:`~oidviz.batch.table.PartStore` beside ``out``; None without ``--out``.
    prior : list of dict
        With ``--resume``, the summary rows already in ``out`` (of any settings); else
        empty.
    done : set
        With ``--resume``, the row keys (:func:`oidviz.summary.row_key`) of ``prior`` and
        of the interrupted run's parts, whose runs are skipped; else empty.

    Raises
    ------
    ValueError
        ``--out`` is not a ``.parquet``, ``.csv`` or ``.json`` name in an existing folder
        (or Parquet without pyarrow), or the file to resume is not a summary table.
    """
    from oidviz.batch.table import PartStore, check_out_path, read_rows
    from oidviz.summary import row_key

    out = check_out_path(args.out) if args.out else None
    parts = PartStore(out, flush_s=args.checkpoint_s) if out is not None else None
    prior: list[dict] = []
    done: set = set()
    if out is not None and args.resume:
        if out.exists():
            prior = read_rows(out)
        done = {row_key(r) for r in prior} | {row_key(r) for r in parts.read()}
    elif parts is not None:
        n_old = parts.clear()
        if n_old:
            print(
                f"oidviz {command}: removed {n_old} part(s) of an interrupted run of {out} "
                "(use --resume to keep them)",
                file=sys.stderr,
            )
    return out, parts, prior, done


def trial_patterns(args: argparse.Namespace) -> list[str]:
    """The ``--trials`` patterns, split at commas.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options; ``trials`` is the list of ``--trials`` arguments (None when
        not given).

    Returns
    -------
    list of str
        Each comma-separated trial id or fnmatch pattern, stripped, empty ones dropped, in
        the order given.
    """
    return [p.strip() for arg in (args.trials or []) for p in arg.split(",") if p.strip()]


def run(args: argparse.Namespace) -> int:
    """Analyse the selected trials: the detailed report of one dataset, or a batch table.

    One dataset file analysed in-process without ``--out`` gives the per-trial text (or the
    full JSON records with ``--json``), the population table and, with ``--pool``, the
    pooled controller; anything else (several files, ``--out``, ``--workers``,
    ``--scheduler``) is a batch of summary rows (:func:`run_batch`).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz analyze`` options (see ``oidviz analyze --help``): the dataset
        ``paths``, the trial selection (``trial``, ``trials``, ``crop``), the project
        options, the :func:`add_settings_arguments` and :func:`add_batch_arguments`
        options, ``json``, ``pool``, ``pool_noise`` and ``hierarchical``.

    Returns
    -------
    int
        The process exit code: 0, or 1 when an input was skipped (its problem is printed to
        stderr) or, in a batch, a trial's analysis raised (its row's status is
        ``"error"``).

    Raises
    ------
    ValueError
        Naming the option: ``--project`` with ``--no-project``, a ``--crop`` that is not
        T0 < T1, ``--hierarchical`` without ``--pool``, ``--pool`` with a batch, a bad
        settings, batch or ``--out`` value, or a selection that leaves no dataset or matches
        no trial (:func:`oidviz.cli.main` prints it and exits 2).
    """
    from oidviz.batch.plan import make_plan
    from oidviz.io import default_dataset_path

    _check_args(args)
    paths = list(args.paths) or [str(default_dataset_path())]
    patterns = trial_patterns(args)
    out, parts, prior, done = open_output(args, "analyze")
    plan = make_plan(
        paths,
        settings_from_args(args).to_dict(),
        trial_patterns=patterns or None,
        exact_trials=args.trial,
        crop=None if args.crop is None else tuple(args.crop),
        project=args.project,
        use_projects=not args.no_project,
        project_settings=args.project_settings,
        done=done,
    )
    for msg in plan.problems:
        print(f"oidviz analyze: {msg}", file=sys.stderr)
    distributed = args.workers is not None or bool(args.scheduler)
    legacy = not distributed and out is None and len(plan.files) == 1
    if args.hierarchical and not args.pool:
        raise ValueError("--hierarchical: needs --pool (it shrinks toward the pooled fit)")
    if args.pool and not legacy:
        raise ValueError(
            "--pool: needs one dataset file analysed in-process without --out (the pooled "
            "fit uses every segment's arrays in one process)"
        )
    if legacy:
        return _run_legacy(args, plan) or (1 if plan.problems else 0)
    return run_batch(args, plan, out, parts, prior)


def _progress(args, total: int, desc: str = "analyze", unit: str = "trial"):
    from tqdm import tqdm

    return tqdm(
        total=total, unit=unit, disable=args.quiet, file=sys.stderr, mininterval=0.5,
        dynamic_ncols=True, desc=desc,
    )  # fmt: skip


def _stream(args, plan, keep: bool, clock: dict | None = None, desc: str = "analyze"):
    """``(task, rows or TaskOutput)`` as tasks finish, with the progress bar.

    ``clock["start"]`` is set when the first task is submitted (after a cluster's start-up
    and the workers' imports, which ``clock["startup_s"]`` measures)."""
    from oidviz.batch.execute import dask_client, iter_dask, iter_in_process, warm_up

    clock = {} if clock is None else clock
    t0 = time.perf_counter()
    failed = 0
    if args.workers is None and not args.scheduler:
        clock["startup_s"], clock["start"] = 0.0, time.perf_counter()
        bar = _progress(args, plan.n_rows, desc, getattr(args, "progress_unit", "trial"))
        try:
            for task, got in iter_in_process(plan.tasks, keep=keep):
                rows = got.rows if keep else got
                failed += sum(r["status"] == "error" for r in rows)
                bar.update(len(rows))
                bar.set_postfix(failed=failed, refresh=False)
                yield task, got
        finally:
            bar.close()
        return
    with dask_client(args.workers, args.scheduler, args.scheduler_timeout) as client:
        warm_up(client)
        clock["start"] = time.perf_counter()
        clock["startup_s"] = clock["start"] - t0
        clock["nthreads"] = sum(client.nthreads().values())
        bar = _progress(args, plan.n_rows, desc, getattr(args, "progress_unit", "trial"))
        try:
            for task, rows in iter_dask(client, plan.tasks):
                failed += sum(r["status"] == "error" for r in rows)
                bar.update(len(rows))
                bar.set_postfix(failed=failed, refresh=False)
                yield task, rows
        finally:
            bar.close()


def _run_legacy(args, plan) -> int:
    """One dataset in-process without --out: the detailed text, or the full JSON records."""
    path = plan.files[0]
    preps, results, sources = [], [], {}
    for task, got in _stream(args, plan, keep=True):
        if got.prepared is not None:
            preps.append(got.prepared)
        # a task that raised while loading or preparing its trial has rows but no results
        got_results = got.results if got.results is not None else [None] * len(got.rows)
        for run_, row, res in zip(task["runs"], got.rows, got_results, strict=True):
            sources[task["trial_id"]] = run_["settings_source"]
            if res is None:  # the task raised: its summary row says why
                res = TrialResult(trial_id=task["trial_id"], status="error", reason=row["reason"])
            results.append(res)
    if plan.projects:
        n = sum(v == "project" for v in sources.values())
        print(
            f"oidviz analyze: {n} trial(s) with the saved settings of {plan.projects[path]}",
            file=sys.stderr,
        )
    return report(args, path, preps, results)


def run_batch(
    args: argparse.Namespace,
    plan: Plan,
    out: Path | None,
    parts: PartStore | None,
    prior: list[dict],
    *,
    command: str = "analyze",
    noun: str = "trial(s)",
    print_rows: Callable[[list[dict]], None] | None = None,
) -> int:
    """Run a plan's tasks and write their summary rows (:mod:`oidviz.summary`) or print them.

    Rows are added to ``parts`` as tasks finish (flushed even when interrupted, so
    ``--resume`` keeps them), then compacted with ``prior`` into ``out``; without ``--out``
    they are printed (as JSON with ``--json``). A closing tally gives the rows analysed,
    where, how fast, the rows skipped and the status counts.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options; read are the executor options (``workers``, ``scheduler``,
        ``scheduler_timeout``, ``quiet``) and ``json``.
    plan : Plan
        What to run (:func:`oidviz.batch.plan.make_plan`).
    out : Path or None
        The output file, from :func:`open_output`; None to print the rows.
    parts : PartStore or None
        ``out``'s part store, from :func:`open_output`; None exactly when ``out`` is.
    prior : list of dict
        Rows already in ``out`` kept with ``--resume`` (from :func:`open_output`).
    command : str, optional
        The subcommand's name, on the progress bar.
    noun : str, optional
        What a row is, in the tally (``"trial(s)"``; ``oidviz sweep``: ``"run(s)"``).
    print_rows : callable, optional
        Prints the merged rows when there is no ``out`` and no ``--json``; default one
        line per row.

    Returns
    -------
    int
        The process exit code: 0, or 1 when the plan skipped an input or a row's status is
        ``"error"``.
    """
    from oidviz.batch.table import merge_rows

    clock: dict = {}
    kept: list[dict] = []
    counts: dict[str, int] = {}
    n_new = 0
    try:
        for _, rows in _stream(args, plan, keep=False, clock=clock, desc=command):
            n_new += len(rows)
            for r in rows:
                counts[r["status"]] = counts.get(r["status"], 0) + 1
            if parts is not None:
                parts.add(rows)
            else:
                kept.extend(rows)
    finally:
        if parts is not None:
            parts.flush()  # an interrupted run keeps what it finished (--resume)
    wall = time.perf_counter() - clock.get("start", time.perf_counter())
    if args.workers is None and not args.scheduler:
        where = "in-process"
    else:
        where = (
            f"on {args.workers} local workers" if args.workers else f"on {args.scheduler}"
        ) + f" ({clock.get('nthreads', '?')} threads; start-up {clock.get('startup_s', 0):.1f} s)"
    rate = f"{n_new / wall:.2f} {noun.removesuffix('(s)')}s/s" if wall > 0 and n_new else "—"
    tally = (
        f"{n_new} {noun} analysed {where} in {wall:.1f} s ({rate}); "
        f"{plan.n_skipped} already in the output; statuses {dict(sorted(counts.items()))}"
    )
    if parts is not None:
        table = parts.compact(prior)
        size = out.stat().st_size
        print(f"wrote {out}: {len(table)} rows, {size / 1e3:.1f} kB; {tally}")
        return 1 if plan.problems or counts.get("error") or counts.get("failed") else 0
    table = merge_rows(kept)
    if args.json:
        print(json.dumps(table, indent=1, allow_nan=False))
        print(tally, file=sys.stderr)
    else:
        (print_rows or print_rows_table)(table)
        print(tally)
    return 1 if plan.problems or counts.get("error") or counts.get("failed") else 0
