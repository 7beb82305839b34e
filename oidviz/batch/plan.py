"""From command-line paths to tasks: files, trials, and the settings each trial is run with.

A task is a plain dict (it travels to Dask workers by pickle, and holds no arrays): ``file``
(absolute path), ``file_sha256``, ``trial_id`` and ``runs``, a list of ``{"settings",
"settings_source", "curated"}`` entries (one output row each). The worker opens the file
itself (:func:`oidviz.batch.tasks.run_task`); h5py handles do not pickle.

Settings per trial, first match wins:

1. ``--crop T0 T1`` (one trial only): the command-line settings with that crop.
2. A saved record of the trial in the project file (``--project FILE``, else the dataset's own
   ``<dataset>.oidviz.json`` when it exists, :mod:`oidviz.app.project`): its settings whole
   (``project_settings="all"``, which reproduces the app's curated result), or the
   command-line settings with its crop (``"crop"``).
3. The command-line settings.
"""

from __future__ import annotations

import fnmatch
import glob
import os
from dataclasses import dataclass, field
from pathlib import Path

import oidviz
from oidviz.app.project import Project, project_path_for
from oidviz.io import list_trials
from oidviz.summary import file_sha256, settings_hash

__all__ = ["Plan", "expand_paths", "make_plan"]

DATASET_SUFFIXES = (".h5", ".hdf5")


def expand_paths(paths: list[str]) -> tuple[list[Path], list[str]]:
    """Dataset files named by ``paths`` (files, directories searched recursively for
    ``*.h5``/``*.hdf5``, glob patterns), each once, in order.

    Returns ``(files, problems)``: a path that names nothing is a problem (a message naming
    it), not an exception, so the other inputs are still analysed.

    Parameters
    ----------
    paths : list of str
        Command-line arguments: dataset files (any name), directories (their ``.h5`` and
        ``.hdf5`` files below, hidden files excluded) and glob patterns (``**``
        recursive).

    Returns
    -------
    files : list of Path
        The dataset files, resolved to absolute paths, duplicates removed, in argument
        order (sorted within a directory or pattern).
    problems : list of str
        One message per argument that named no dataset file.
    """
    files: list[Path] = []
    problems: list[str] = []
    for arg in paths:
        if glob.has_magic(arg):
            hits = sorted(glob.glob(arg, recursive=True))
            found = [Path(h) for h in hits if Path(h).is_file()]
            found += [f for h in hits if Path(h).is_dir() for f in _datasets_in(Path(h))]
            if not found:
                problems.append(f"{arg}: no dataset file matches this pattern")
        elif Path(arg).is_dir():
            found = _datasets_in(Path(arg))
            if not found:
                problems.append(f"{arg}: no .h5 or .hdf5 dataset file in this directory")
        elif Path(arg).is_file():
            found = [Path(arg)]
        elif os.path.lexists(arg):  # exists, but not a file or folder (device, FIFO, …)
            problems.append(f"{arg}: not a regular file or directory")
            found = []
        else:
            problems.append(f"{arg}: no such file or directory")
            found = []
        files.extend(found)
    seen, unique = set(), []
    for f in files:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(r)
    return unique, problems


def _datasets_in(d: Path) -> list[Path]:
    return sorted(
        p
        for p in d.rglob("*")
        if p.is_file() and p.suffix.lower() in DATASET_SUFFIXES and not p.name.startswith(".")
    )


@dataclass
class Plan:
    """What to run.

    Attributes
    ----------
    tasks : list of dict
        One per (file, trial) with at least one run left (module docstring).
    problems : list of str
        Inputs skipped, each naming the path and what was wrong.
    n_rows : int
        Runs in ``tasks`` (output rows to compute).
    n_skipped : int
        Runs already in the output (``--resume``).
    files : list of Path
        Dataset files read.
    projects : dict
        Dataset file → the project file whose records were used.
    """

    tasks: list[dict] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    n_rows: int = 0
    n_skipped: int = 0
    files: list[Path] = field(default_factory=list)
    projects: dict = field(default_factory=dict)


def _canonical(settings: dict) -> dict:
    from oidviz.insect import AnalysisSettings

    return AnalysisSettings.from_dict(settings).to_dict()


def _project_records(project_file: Path) -> tuple[dict[str, dict], list[str]]:
    """Saved (curated) records of a project file by trial id (:mod:`oidviz.app.project`),
    and the project's problems: entries it set aside as invalid (their trials then run with
    the command-line settings, and the message says so)."""
    from oidviz.insect import AnalysisSettings

    proj = Project(project_file, validate_settings=AnalysisSettings.from_dict)
    records = {tid: proj.saved(tid) for tid in proj.saved_ids()}
    notes = [f"{p} (set aside: that trial runs with the command-line settings)"
             for p in proj.problems]  # fmt: skip
    return records, notes


def make_plan(
    paths: list[str],
    base_settings: dict | list[dict],
    *,
    trial_patterns: list[str] | None = None,
    exact_trials: list[str] | None = None,
    crop: tuple[float, float] | None = None,
    project: str | None = None,
    use_projects: bool = True,
    project_settings: str = "all",
    done: set | None = None,
) -> Plan:
    """Expand ``paths`` and build the tasks (module docstring for the settings rules).

    Parameters
    ----------
    paths : list of str
        Dataset files, directories, glob patterns.
    base_settings : dict or list of dict
        The command-line ``AnalysisSettings.to_dict()``; a list (``oidviz sweep``'s grid
        points) makes one run per element for every trial, in that order, with one
        task per trial (its kinematics prepared once for all its runs).
    trial_patterns : list of str, optional
        ``fnmatch`` patterns on the trial id or on ``<file name>:<trial id>``; each must
        match at least one trial.
    exact_trials : list of str, optional
        Trial ids that must exist (``--trial``, the single-file form).
    crop : (float, float), optional
        Needs exactly one selected trial.
    project : str, optional
        Project file for the (single) dataset; default each dataset's own, if present.
    use_projects : bool
        False: ignore project files.
    project_settings : {"all", "crop"}
        What a saved project record contributes: its settings whole (``"all"``, the
        app's curated result), or only its crop on the command-line settings
        (``"crop"``).
    done : set, optional
        Row keys (:func:`oidviz.summary.row_key`) already computed; their runs are skipped.

    Returns
    -------
    Plan
        The tasks (one per file and trial with runs left), the skipped inputs with
        reasons, the counts of runs to compute and already done, the files read and
        the project files used.

    Raises
    ------
    ValueError
        Naming the argument: no dataset left, an unmatched ``--trials`` pattern, ``--crop``
        with other than one trial, ``--project`` with several datasets or missing.
    """
    if project_settings not in ("all", "crop"):
        raise ValueError(f"--project-settings: expected all or crop, got {project_settings!r}")
    grid = isinstance(base_settings, list)
    if grid and (not base_settings or (project_settings == "all" and use_projects)):
        raise ValueError(
            "make_plan: a list of settings needs at least one element and "
            "project_settings='crop' or use_projects=False (saved settings would replace them)"
        )
    files, problems = expand_paths(paths)
    plan = Plan(problems=problems)
    if project is not None:
        if len(files) != 1:
            raise ValueError(
                f"--project: applies to one dataset file, got {len(files)} "
                "(each dataset's own <dataset>.oidviz.json is used by default)"
            )
        if not Path(project).is_file():
            raise ValueError(f"--project: {project}: no such file")
    bases = [_canonical(b) for b in (base_settings if grid else [base_settings])]
    base_hashes = [settings_hash(b) for b in bases]
    done = done or set()
    selected: list[tuple[Path, str, str]] = []  # (file, trial_id, file hash)
    records_by_file: dict[Path, dict] = {}
    matched = dict.fromkeys(trial_patterns or [], False)
    found_exact: set[str] = set()
    for f in files:
        try:
            ids = list_trials(f)
            digest = file_sha256(f)
        except (ValueError, OSError) as exc:  # DatasetError is a ValueError
            plan.problems.append(f"{f}: skipped: {exc}")
            continue
        proj_file = Path(project) if project is not None else None
        if proj_file is None and use_projects:
            own = project_path_for(f)
            proj_file = own if own.is_file() else None
        if proj_file is not None and use_projects:
            try:
                records_by_file[f], notes = _project_records(proj_file)
            except (ValueError, OSError) as exc:  # ProjectError is a ValueError
                plan.problems.append(f"{f}: skipped: project file {exc}")
                continue
            plan.projects[f] = proj_file
            plan.problems.extend(notes)
        plan.files.append(f)
        for tid in ids:
            if exact_trials is not None and tid not in exact_trials:
                continue
            if trial_patterns:
                hit = [p for p in trial_patterns if _matches(p, f, tid)]
                for p in hit:
                    matched[p] = True
                if not hit:
                    continue
            found_exact.add(tid)
            selected.append((f, tid, digest))
    if not plan.files:
        raise ValueError("; ".join(plan.problems) or "no dataset file given")
    if exact_trials is not None:
        missing = sorted(set(exact_trials) - found_exact)
        if missing:
            raise ValueError(
                f"--trial: {missing} not in {', '.join(map(str, plan.files))} "
                f"({len(found_exact)} of the {len(set(exact_trials))} named trials found)"
            )
    unmatched = [p for p, ok in matched.items() if not ok]
    if unmatched:
        raise ValueError(f"--trials: {unmatched} match no trial id in the given datasets")
    if crop is not None and len(selected) != 1:
        raise ValueError(
            f"--crop: applies to exactly one trial, but {len(selected)} are selected "
            "(choose one with --trials or --trial)"
        )
    for f, tid, digest in selected:
        runs = []
        for base, base_hash in zip(bases, base_hashes, strict=True):
            if crop is not None:
                s = _canonical({**base, "crop": [float(crop[0]), float(crop[1])]})
                run = {"settings": s, "settings_source": "crop", "curated": None}
            elif (rec := records_by_file.get(f, {}).get(tid)) is not None:
                run = _project_run(rec, base, project_settings, plan.projects[f], tid)
            else:
                run = {"settings": base, "settings_source": "command line", "curated": None}
            h = base_hash if run["settings"] is base else settings_hash(run["settings"])
            if (str(f), digest, tid, h, oidviz.__version__) in done:
                plan.n_skipped += 1
                continue
            runs.append(run)
        if runs:
            task = {"file": str(f), "file_sha256": digest, "trial_id": tid, "runs": runs}
            plan.tasks.append(task)
            plan.n_rows += len(runs)
    return plan


def _project_run(rec: dict, base: dict, mode: str, proj_file: Path, tid: str) -> dict:
    saved = rec.get("settings")
    curated = rec.get("curated")
    if mode == "all" and saved is not None:
        try:
            s = _canonical(saved)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{proj_file}: trials.{tid}.settings: {exc}") from None
        return {"settings": s, "settings_source": "project", "curated": curated}
    # "crop", or a record saved without settings: its crop, else its accepted segment
    crop = saved.get("crop") if saved is not None else rec.get("segment")
    s = _canonical({**base, "crop": None if crop is None else list(crop)})
    return {"settings": s, "settings_source": "project", "curated": curated}


def _matches(pattern: str, f: Path, tid: str) -> bool:
    return fnmatch.fnmatchcase(tid, pattern) or fnmatch.fnmatchcase(f"{f.name}:{tid}", pattern)
