"""``oidviz sweep``: ``oidviz analyze`` over a grid of settings, one row per trial × point.

The grid's axes are ``oidviz analyze``'s settings options, named as the option without its
dashes (``--pitch-tol-deg`` → ``pitch_tol_deg``), with the option's unit: each point is the
command-line settings with the point's values put in (:func:`point_settings`, which calls
:func:`oidviz.commands.analyze.settings_from_args`), so a sweep row equals the row of
``oidviz analyze`` run with those options. Points are the cartesian product of the axes'
values, in the order the axes are given (grid file first, then ``--grid``), the last axis
varying fastest.

The runs go through the batch path of ``oidviz analyze`` (:func:`oidviz.batch.plan.make_plan`
with one settings dict per point; one task per trial, whose kinematics are prepared once for
all its points), in-process or on Dask, into the same table schema (the settings of each row
are in its ``settings`` and ``settings.*`` columns, as in every batch row), resumable with
``--resume`` (a row's key holds its settings hash). Every value is checked before anything
runs (and before ``--out``'s parts of an interrupted run are touched).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

from oidviz.commands.analyze import (
    add_batch_arguments,
    add_settings_arguments,
    check_batch_args,
    open_output,
    run_batch,
    settings_from_args,
    trial_patterns,
)
from oidviz.conventions import FILTER_KINDS, ROUTES
from oidviz.inverse import OBJECTIVES

__all__ = ["AXES", "expand_grid", "parse_grid", "point_settings", "register"]


def _number(lo_open: float | None = None, lo_closed: float | None = None, unit: str = ""):
    def parse(raw):
        if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
            raise ValueError("expected a number")
        try:
            v = float(raw)
        except ValueError:
            raise ValueError("expected a number") from None
        if not math.isfinite(v):
            raise ValueError("expected a finite number")
        if lo_open is not None and not v > lo_open:
            raise ValueError(f"expected a number > {lo_open:g}{unit}")
        if lo_closed is not None and not v >= lo_closed:
            raise ValueError(f"expected a number >= {lo_closed:g}{unit}")
        return v

    return parse


def _choice(choices):
    def parse(raw):
        if raw not in choices:
            raise ValueError(f"expected one of {', '.join(choices)}")
        return raw

    return parse


def _cutoff(raw):
    if isinstance(raw, str) and raw.lower() in ("none", "default"):
        return None  # half the wingbeat frequency
    return _number(lo_open=0, unit=" Hz")(raw)


def _count(raw):
    if isinstance(raw, bool):
        raise ValueError("expected a non-negative integer")
    try:
        v = int(raw)
    except (TypeError, ValueError):
        raise ValueError("expected a non-negative integer") from None
    if v < 0 or (isinstance(raw, float) and v != raw):
        raise ValueError("expected a non-negative integer")
    return v


def _plant(raw):
    if not isinstance(raw, str) or not raw:
        raise ValueError("expected eq26, quasi_steady or a plant file")
    if raw in ("eq26", "quasi_steady"):
        return raw
    if not Path(raw).is_file():
        raise ValueError("expected eq26, quasi_steady or a plant file (no such file)")
    from oidviz.insect import resolve_plant

    try:
        resolve_plant(raw)
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise ValueError(f"unreadable plant file ({exc})") from None
    return raw  # as given, as oidviz analyze --plant keeps it (same settings hash)


#: grid axis → (argparse dest of ``oidviz analyze``'s option, value parser). The parsers
#: check what the analysis would reject only later (or silently: a negative tolerance).
AXES = {
    "pitch_tol_deg": ("pitch_tol_deg", _number(lo_open=0, unit=" deg")),
    "speed_tol": ("speed_tol", _number(lo_open=0, unit=" (fraction of u0)")),
    "yaw_rate_max_deg_s": ("yaw_rate_max_deg_s", _number(lo_open=0, unit=" deg/s")),
    "min_wingbeats": ("min_wingbeats", _number(lo_closed=0, unit=" wingbeats")),
    "filter": ("filter", _choice(FILTER_KINDS)),
    "cutoff_hz": ("cutoff_hz", _cutoff),
    "filter_periods": ("filter_periods", _number(lo_open=0, unit=" wingbeats")),
    "plant": ("plant", _plant),
    "route": ("route", _choice(ROUTES)),
    "objective": ("objective", _choice(OBJECTIVES)),
    "bootstrap": ("bootstrap", _count),
}


def _axis_values(source: str, axis, raw_values: list) -> tuple[str, list]:
    if axis not in AXES:
        raise ValueError(f"{source}: unknown axis {axis!r} (axes: {', '.join(AXES)})")
    if not raw_values:
        raise ValueError(f"{source}: axis {axis}: no values")
    parse = AXES[axis][1]
    vals: list = []
    for raw in raw_values:
        try:
            v = parse(raw)
        except ValueError as exc:
            raise ValueError(f"{source}: axis {axis}: invalid value {raw!r}: {exc}") from None
        if v not in vals:
            vals.append(v)
    return axis, vals


def _grid_arg(text: str) -> tuple[str, list]:
    axis, sep, values = text.partition("=")
    axis = axis.strip().replace("-", "_")
    if not sep:
        raise ValueError(f"--grid {text}: expected AXIS=V1,V2,... (axes: {', '.join(AXES)})")
    raw = [v.strip() for v in values.split(",")]
    if any(v == "" for v in raw):
        raise ValueError(f"--grid {text}: axis {axis}: empty value")
    return _axis_values(f"--grid {text}", axis, raw)


def _grid_file(path: str) -> list[tuple[str, list]]:
    p = Path(path)
    src = f"--grid-file {path}"
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{src}: {exc.strerror or exc}") from None
    try:
        if p.suffix.lower() == ".toml":
            import tomllib

            doc = tomllib.loads(text)
        elif p.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            raise ValueError("expected a .toml or .json file")
    except (ValueError, json.JSONDecodeError) as exc:  # TOMLDecodeError is a ValueError
        raise ValueError(f"{src}: {exc}") from None
    if isinstance(doc, dict) and set(doc) == {"grid"} and isinstance(doc["grid"], dict):
        doc = doc["grid"]
    if not isinstance(doc, dict) or not doc:
        raise ValueError(f"{src}: expected a table of axis = [values] (axes: {', '.join(AXES)})")
    out = []
    for axis, vals in doc.items():
        vals = vals if isinstance(vals, list) else [vals]
        out.append(_axis_values(src, axis, vals))
    return out


def parse_grid(grid_args: list[str] | None, grid_file: str | None) -> list[tuple[str, list]]:
    """``[(axis, values), ...]`` of ``--grid-file`` then the ``--grid`` arguments.

    Parameters
    ----------
    grid_args : list of str or None
        The ``--grid`` arguments, each ``AXIS=V1,V2,...`` (an axis of :data:`AXES`, its
        values in the option's units, e.g. ``pitch_tol_deg=8,12``).
    grid_file : str or None
        Path of a ``--grid-file``: a ``.toml`` or ``.json`` table ``axis = [values]``
        (optionally under a ``grid`` key).

    Returns
    -------
    list of tuple (str, list)
        Each axis with its parsed, checked values, the file's axes first.

    Raises
    ------
    ValueError
        One line naming the argument, the axis and the value: an unknown axis, a value the
        axis does not take, an axis given twice, no axis at all.
    """
    axes = _grid_file(grid_file) if grid_file else []
    axes += [_grid_arg(g) for g in grid_args or []]
    if not axes:
        raise ValueError(
            "--grid/--grid-file: give at least one axis, e.g. --grid pitch_tol_deg=8,12"
        )
    seen: set[str] = set()
    for axis, _ in axes:
        if axis in seen:
            raise ValueError(f"--grid: axis {axis} given twice (list its values once: {axis}=a,b)")
        seen.add(axis)
    return axes


def point_settings(args: argparse.Namespace, point: dict) -> dict:
    """``AnalysisSettings.to_dict()`` of the command-line options with ``point``'s axis
    values put in (the builder of ``oidviz analyze``).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz sweep`` options (the settings options of ``oidviz
        analyze``); not modified.
    point : dict
        One grid point: axis name → value, in the option's units.

    Returns
    -------
    dict
        The point's ``AnalysisSettings.to_dict()``.

    Raises
    ------
    ValueError
        The settings reject the combination of values.
    """
    ns = argparse.Namespace(**vars(args))
    for axis, v in point.items():
        setattr(ns, AXES[axis][0], v)
    return settings_from_args(ns).to_dict()


def expand_grid(
    args: argparse.Namespace, axes: list[tuple[str, list]]
) -> tuple[list[dict], list[dict]]:
    """``(points, settings)``: the cartesian product of the axes, and each point's settings.

    Raises ``ValueError`` naming the point when its settings are rejected as a whole.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz sweep`` options; values not on the grid come from here.
    axes : list of tuple (str, list)
        The axes and their values (:func:`parse_grid`), in order; the last varies
        fastest.

    Returns
    -------
    points : list of dict
        Each grid point as axis name → value.
    settings : list of dict
        The ``AnalysisSettings.to_dict()`` of each point, in the same order.
    """
    names = [a for a, _ in axes]
    combos = itertools.product(*(v for _, v in axes))
    points = [dict(zip(names, combo, strict=True)) for combo in combos]
    settings = []
    for pt in points:
        try:
            settings.append(point_settings(args, pt))
        except ValueError as exc:
            desc = " ".join(f"{k}={v}" for k, v in pt.items())
            raise ValueError(f"--grid point {desc}: {exc}") from None
    return points, settings


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``).
    """
    p = sub.add_parser(
        "sweep",
        help="oidviz analyze over a grid of settings: one row per trial x settings point",
        description="Run the insect analysis of every selected trial at every point of a grid "
        "of settings (cartesian product of the axes), in-process or on Dask, into the table "
        "of oidviz analyze --out (one row per trial x point; the point's settings are in the "
        "row's settings and settings.* columns). Axes: "
        + ", ".join(AXES)
        + " (the analyze options of the same names and units; options not on the grid keep "
        "their command-line values).",
        epilog="example: oidviz sweep archive/ --grid pitch_tol_deg=8,12,16 "
        "--grid filter=butterworth,none --grid route=direct,ml_lqr --out sweep.parquet",
    )
    p.add_argument(
        "paths",
        nargs="*",
        metavar="PATH",
        help="HDF5 dataset files, directories or glob patterns (default: the shipped dataset)",
    )
    p.add_argument(
        "--trials",
        action="append",
        metavar="PATTERNS",
        help="comma-separated trial ids or fnmatch patterns (as oidviz analyze --trials)",
    )
    p.add_argument(
        "--grid",
        action="append",
        metavar="AXIS=V1,V2,...",
        help="one axis and its values (repeatable; e.g. pitch_tol_deg=8,12,16, "
        "filter=butterworth,none, cutoff_hz=none,20; plant=eq26,plant.toml)",
    )
    p.add_argument(
        "--grid-file",
        metavar="FILE",
        help="TOML or JSON table of axis = [values] (optionally under [grid])",
    )
    p.add_argument(
        "--project",
        metavar="FILE",
        help="project file whose saved crops are used (with every grid point); default: the "
        "dataset's own <dataset>.oidviz.json when it exists",
    )
    p.add_argument("--no-project", action="store_true", help="ignore every project file")
    p.add_argument("--json", action="store_true", help="without --out: print the rows as JSON")
    add_settings_arguments(p)
    add_batch_arguments(p)
    p.set_defaults(func=run, progress_unit="run")


def _fmt_value(v) -> str:
    return "none" if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def _printer(points_by_hash: dict):
    def print_rows(rows: list[dict]) -> None:
        from oidviz.conventions import INPUT_NAMES, STATE_NAMES

        q_head = f"Q_rel ({','.join(STATE_NAMES)})"
        r_head = f"R_rel ({','.join(INPUT_NAMES)})"
        print(f"{'file:trial_id':<36} {'point':<40} {'status':<10} {q_head:<27} {r_head}")
        order = {h: i for i, h in enumerate(points_by_hash)}
        rows = sorted(rows, key=lambda r: (r["file"], r["trial_id"],
                                           order.get(r["settings_hash"], len(order))))  # fmt: skip
        for r in rows:
            pt = points_by_hash.get(r["settings_hash"], {})
            desc = " ".join(f"{k}={_fmt_value(v)}" for k, v in pt.items())
            name = f"{Path(r['file']).name}:{r['trial_id']}"
            q = "—" if r["Q_rel"] is None else " ".join(f"{x:.3f}" for x in r["Q_rel"])
            rr = "—" if r["R_rel"] is None else " ".join(f"{x:.3f}" for x in r["R_rel"])
            print(f"{name:<36} {desc:<40} {r['status']:<10} {q:<27} {rr}")
            if r["status"] == "error":
                print(f"  reason: {r['reason']}")

    return print_rows


def run(args) -> int:
    from oidviz.batch.plan import make_plan
    from oidviz.io import default_dataset_path
    from oidviz.summary import settings_hash

    check_batch_args(args)
    if args.project and args.no_project:
        raise ValueError("--project and --no-project: give one")
    axes = parse_grid(args.grid, args.grid_file)
    points, settings = expand_grid(args, axes)
    hashes = [settings_hash(s) for s in settings]
    keep = sorted({h: i for i, h in reversed(list(enumerate(hashes)))}.values())  # first wins
    n_points = len(points)
    points, settings = [points[i] for i in keep], [settings[i] for i in keep]
    hashes = [hashes[i] for i in keep]
    paths = list(args.paths) or [str(default_dataset_path())]
    out, parts, prior, done = open_output(args, "sweep")
    plan = make_plan(
        paths,
        settings,
        trial_patterns=trial_patterns(args) or None,
        project=args.project,
        use_projects=not args.no_project,
        project_settings="crop",
        done=done,
    )
    for msg in plan.problems:
        print(f"oidviz sweep: {msg}", file=sys.stderr)
    n_trials = (plan.n_rows + plan.n_skipped) // len(settings)
    shape = " x ".join(f"{a} ({len(v)})" for a, v in axes)
    same = f", {n_points - len(keep)} duplicate(s) dropped" if len(keep) < n_points else ""
    print(
        f"oidviz sweep: grid {shape} = {len(settings)} settings point(s){same}; "
        f"{n_trials} trial(s) -> {len(settings) * n_trials} run(s), {plan.n_rows} to compute, "
        f"{plan.n_skipped} already in the output",
        file=sys.stderr,
    )
    # points by the hash of the settings their rows carry (a project crop changes it)
    by_hash = dict(zip(hashes, points, strict=True))
    for task in plan.tasks:
        for r in task["runs"]:
            h = settings_hash(r["settings"])
            if h not in by_hash:
                base = dict(r["settings"], crop=None)
                i = next((k for k, s in enumerate(settings) if s == base), None)
                if i is not None:
                    by_hash[h] = points[i]
    return run_batch(
        args, plan, out, parts, prior, command="sweep", noun="run(s)",
        print_rows=_printer(by_hash),
    )  # fmt: skip
