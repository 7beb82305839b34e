"""The curation project file: per-trial segments, settings and last status, beside the dataset.

One JSON file ``<dataset>.oidviz.json`` (e.g. ``dhydei-synthetic.h5.oidviz.json``) holds, per
trial id, the analysis settings (:meth:`oidviz.insect.AnalysisSettings.to_dict` form, opaque
here), whether the trial is curated (its segment accepted for the population view), the
accepted segment ``[t_start, t_stop]`` (s), the last analysis status and the summary figures
the population view needs.

Every edit is written at once with :func:`oidviz.atomic.atomic_write_text` (temporary file in
the same folder, fsync, ``os.replace``), so a crash or ``kill -9`` at any moment leaves either
the previous or the new complete file: at most the last edit is lost, the file is never
half-written. All access goes through one lock, because viser callbacks and the compute worker
run on different threads and two browser tabs may edit different trials at once.

This module imports neither viser nor rerun (it is tested on its own).
"""

from __future__ import annotations

import copy
import glob
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

from oidviz.atomic import atomic_write_text

__all__ = ["PROJECT_SCHEMA", "PROJECT_VERSION", "ProjectError", "Project", "project_path_for"]

PROJECT_SCHEMA = "oidviz-project"
PROJECT_VERSION = 1


class ProjectError(ValueError):
    """The project file is malformed; the message names the file and the field."""


def project_path_for(dataset: str | os.PathLike) -> Path:
    """``<dataset>.oidviz.json`` in the dataset's folder."""
    dataset = Path(dataset)
    return dataset.with_name(dataset.name + ".oidviz.json")


def _check_segment(path: Path, where: str, seg: Any) -> list[float] | None:
    if seg is None:
        return None
    if (
        not isinstance(seg, (list, tuple))
        or len(seg) != 2
        or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in seg)
        or not seg[0] < seg[1]
    ):
        raise ProjectError(f"{path}: {where}: expected [t_start, t_stop] with t_start < t_stop")
    return [float(seg[0]), float(seg[1])]


def _validate(path: Path, doc: Any) -> dict:
    if not isinstance(doc, dict):
        raise ProjectError(f"{path}: top level: expected a JSON object")
    if doc.get("schema") != PROJECT_SCHEMA:
        raise ProjectError(
            f"{path}: schema: expected {PROJECT_SCHEMA!r}, got {doc.get('schema')!r}"
        )
    if doc.get("version") != PROJECT_VERSION:
        raise ProjectError(
            f"{path}: version: expected {PROJECT_VERSION}, got {doc.get('version')!r}"
        )
    trials = doc.get("trials")
    if not isinstance(trials, dict):
        raise ProjectError(f"{path}: trials: expected an object keyed by trial id")
    for tid, entry in trials.items():
        if not isinstance(entry, dict):
            raise ProjectError(f"{path}: trials.{tid}: expected an object")
        if "settings" in entry and not isinstance(entry["settings"], dict):
            raise ProjectError(f"{path}: trials.{tid}.settings: expected an object")
        if "curated" in entry and not isinstance(entry["curated"], bool):
            raise ProjectError(f"{path}: trials.{tid}.curated: expected true or false")
        entry["segment"] = _check_segment(path, f"trials.{tid}.segment", entry.get("segment"))
    return doc


STALE_TEMP_S = 60.0


def remove_stale_temporaries(path: str | os.PathLike, older_than_s: float = STALE_TEMP_S):
    """Delete temporary files that an interrupted atomic write of ``path`` left behind.

    :func:`oidviz.atomic.atomic_path` writes ``.<name>.<random>.tmp`` beside the target and
    renames it; a ``kill -9`` between the two leaves the temporary (the target is intact).
    Only files older than ``older_than_s`` are removed, so a write in progress in another
    process is never touched (a write takes milliseconds). Returns the removed paths.
    """
    path = Path(path)
    removed = []
    if not path.parent.is_dir():
        return removed
    now = time.time()
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        try:
            if now - tmp.stat().st_mtime > older_than_s:
                tmp.unlink()
                removed.append(tmp)
        except FileNotFoundError:  # removed by someone else meanwhile
            continue
    return removed


class Project:
    """Thread-safe per-trial curation state backed by an atomically written JSON file.

    Parameters
    ----------
    path : path-like
        The project file; created on the first edit if missing.
    dataset : path-like, optional
        Recorded in the file for readers.

    Raises
    ------
    ProjectError
        The existing file is not a valid project file (it is left untouched).
    """

    def __init__(self, path: str | os.PathLike, dataset: str | os.PathLike | None = None):
        self.path = Path(path)
        self._lock = threading.RLock()
        self._doc: dict = {
            "schema": PROJECT_SCHEMA,
            "version": PROJECT_VERSION,
            "dataset": None if dataset is None else str(dataset),
            "trials": {},
        }
        self.n_writes = 0
        self.removed_temporaries = remove_stale_temporaries(self.path)
        if self.path.exists():
            try:
                doc = json.loads(self.path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise ProjectError(f"{self.path}: not valid JSON ({exc})") from None
            self._doc = _validate(self.path, doc)

    # -- reading -------------------------------------------------------------------------------

    def trial(self, trial_id: str) -> dict:
        """A deep copy of one trial's entry (empty dict if never edited)."""
        with self._lock:
            return copy.deepcopy(self._doc["trials"].get(trial_id, {}))

    def trials(self) -> dict[str, dict]:
        """A deep copy of all entries."""
        with self._lock:
            return copy.deepcopy(self._doc["trials"])

    def curated_ids(self) -> list[str]:
        with self._lock:
            return [k for k, v in self._doc["trials"].items() if v.get("curated")]

    # -- writing -------------------------------------------------------------------------------

    def update(self, trial_id: str, *, save: bool = True, **fields: Any) -> dict:
        """Merge ``fields`` into one trial's entry and (by default) write the file atomically.

        ``segment`` is validated (``[t_start, t_stop]`` with ``t_start < t_stop``, or None);
        every value must be JSON-serialisable. Returns a copy of the new entry.
        """
        if "segment" in fields:
            fields["segment"] = _check_segment(self.path, "segment", fields["segment"])
        if "curated" in fields and not isinstance(fields["curated"], bool):
            raise ProjectError(f"{self.path}: curated: expected a bool")
        json.dumps(fields, allow_nan=False)  # fail before touching the state
        with self._lock:
            entry = self._doc["trials"].setdefault(trial_id, {})
            entry.update(copy.deepcopy(fields))
            entry["modified"] = time.time()
            if save:
                self._save_locked()
            return copy.deepcopy(entry)

    def save(self) -> None:
        with self._lock:
            self._save_locked()

    def _save_locked(self) -> None:
        text = json.dumps(self._doc, indent=1, sort_keys=True, allow_nan=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path, text + "\n")
        self.n_writes += 1
