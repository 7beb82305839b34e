"""The curation project file: per-trial curated results and unsaved drafts, beside the dataset.

One JSON file ``<dataset>.oidviz.json`` (e.g. ``dhydei-synthetic.h5.oidviz.json``) holds, per
trial id, two separate records:

* the **curated record** (top-level fields, written only by :meth:`Project.save_curated`, the
  app's "save curation"): the analysis settings (:meth:`oidviz.insect.AnalysisSettings.to_dict`
  form, opaque here), whether the trial is curated (its segment accepted for the population
  view), the accepted segment ``[t_start, t_stop]`` (s), the summary figures of that analysis
  (``last``) and when it was saved (``saved``, Unix time);
* the **draft** (``draft``: ``settings``, ``last``, ``modified``), the working state of the
  latest analysis that was not saved (:meth:`Project.set_draft`). A draft never changes the
  curated record; saving replaces the record and drops the draft; a draft whose settings equal
  the curated ones is not recorded (nothing is unsaved).

So a restart reopens the curated crop, and a draft can be offered, labelled as such.

Every edit is written at once with :func:`oidviz.atomic.atomic_write_text` (temporary file in
the same folder, fsync, ``os.replace``), so a crash or ``kill -9`` at any moment leaves either
the previous or the new complete file: at most the last edit is lost, the file is never
half-written. All access goes through one lock, because viser callbacks and the compute worker
run on different threads and two browser tabs may edit different trials at once.

Files of version 1 (which wrote the settings of every analysis over the saved ones) are read
and converted: an entry that was ever saved (it has ``curated`` or ``segment``) becomes a
curated record marked ``migrated`` (its settings may include unsaved edits), any other entry
becomes a draft.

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

__all__ = [
    "PROJECT_SCHEMA",
    "PROJECT_VERSION",
    "ProjectError",
    "Project",
    "project_path_for",
    "is_saved",
    "remove_stale_temporaries",
    "same_settings",
]

PROJECT_SCHEMA = "oidviz-project"
PROJECT_VERSION = 2

#: the fields of a curated record (the top level of a trial's entry)
CURATED_FIELDS = ("curated", "segment", "settings", "last", "saved", "migrated")

MIGRATED_NOTE = (
    "read from an oidviz-project version 1 file, which wrote every analysis's settings over "
    "the saved ones: settings and last may include edits made after the save"
)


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


def _migrate_v1(doc: dict) -> dict:
    """Version 1 → 2: split each entry into its curated record and a draft (module doc)."""
    for entry in doc["trials"].values():
        if not isinstance(entry, dict):
            continue  # reported by _validate
        if "curated" in entry or "segment" in entry:
            entry.setdefault("saved", entry.get("modified"))
            entry["migrated"] = MIGRATED_NOTE
        else:
            draft = {k: entry.pop(k) for k in ("settings", "last") if k in entry}
            if draft:
                draft["modified"] = entry.get("modified")
                entry["draft"] = draft
    doc["version"] = PROJECT_VERSION
    return doc


def _validate(path: Path, doc: Any) -> dict:
    if not isinstance(doc, dict):
        raise ProjectError(f"{path}: top level: expected a JSON object")
    if doc.get("schema") != PROJECT_SCHEMA:
        raise ProjectError(
            f"{path}: schema: expected {PROJECT_SCHEMA!r}, got {doc.get('schema')!r}"
        )
    if doc.get("version") not in (1, PROJECT_VERSION):
        raise ProjectError(
            f"{path}: version: expected 1 or {PROJECT_VERSION}, got {doc.get('version')!r}"
        )
    trials = doc.get("trials")
    if not isinstance(trials, dict):
        raise ProjectError(f"{path}: trials: expected an object keyed by trial id")
    if doc["version"] == 1:
        doc = _migrate_v1(doc)
    for tid, entry in trials.items():
        if not isinstance(entry, dict):
            raise ProjectError(f"{path}: trials.{tid}: expected an object")
        if "settings" in entry and not isinstance(entry["settings"], dict):
            raise ProjectError(f"{path}: trials.{tid}.settings: expected an object")
        if "curated" in entry and not isinstance(entry["curated"], bool):
            raise ProjectError(f"{path}: trials.{tid}.curated: expected true or false")
        entry["segment"] = _check_segment(path, f"trials.{tid}.segment", entry.get("segment"))
        draft = entry.get("draft")
        if draft is not None and (
            not isinstance(draft, dict) or not isinstance(draft.get("settings"), dict)
        ):
            raise ProjectError(
                f"{path}: trials.{tid}.draft: expected an object with a settings object"
            )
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


def same_settings(a: Any, b: Any, rel_tol: float = 1e-9, abs_tol: float = 1e-12) -> bool:
    """True when two settings dicts are equal up to float round-off (a GUI round trip of
    degrees ↔ radians changes the last bits); lists and dicts compare element-wise."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_settings(a[k], b[k], rel_tol, abs_tol) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(
            same_settings(x, y, rel_tol, abs_tol) for x, y in zip(a, b, strict=True)
        )
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=rel_tol, abs_tol=abs_tol)
    return a == b


def is_saved(entry: dict) -> bool:
    """True when a trial's entry holds a curated record (it was saved at least once)."""
    return entry.get("saved") is not None or "curated" in entry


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

    def saved(self, trial_id: str) -> dict | None:
        """The trial's curated record (the fields :meth:`save_curated` wrote), or None."""
        with self._lock:
            entry = self._doc["trials"].get(trial_id, {})
            if not is_saved(entry):
                return None
            return copy.deepcopy({k: entry[k] for k in CURATED_FIELDS if k in entry})

    def draft(self, trial_id: str) -> dict | None:
        """The trial's unsaved draft (``settings``, ``last``, ``modified``), or None."""
        with self._lock:
            return copy.deepcopy(self._doc["trials"].get(trial_id, {}).get("draft"))

    def saved_ids(self) -> list[str]:
        with self._lock:
            return [k for k, v in self._doc["trials"].items() if is_saved(v)]

    # -- writing -------------------------------------------------------------------------------

    def save_curated(
        self,
        trial_id: str,
        *,
        curated: bool,
        segment,
        settings: dict | None,
        last: dict | None,
    ) -> dict:
        """Write the trial's curated record (what "save curation" keeps) and drop its draft.

        Returns a copy of the new entry.
        """
        fields = {"curated": curated, "segment": segment, "settings": settings, "last": last}
        fields = {k: v for k, v in fields.items() if v is not None or k == "segment"}
        with self._lock:
            # the new record replaces the old one whole: no field of an earlier save survives
            drop = ["draft", *(k for k in CURATED_FIELDS if k not in fields)]
            return self._edit(trial_id, fields, drop=drop, saved=True)

    def set_draft(self, trial_id: str, *, settings: dict, last: dict | None = None) -> bool:
        """Record the latest unsaved analysis of a trial as its draft; the curated record is
        left as it is. Settings equal to the curated record's are no draft (nothing is
        unsaved): nothing is written, and an earlier draft stays (reopening the curated crop
        must not erase the draft it offers). Returns True when these settings are a draft."""
        json.dumps({"settings": settings, "last": last}, allow_nan=False)
        with self._lock:
            entry = self._doc["trials"].get(trial_id, {})
            if is_saved(entry) and same_settings(entry.get("settings"), settings):
                return False
            draft = {"settings": copy.deepcopy(settings), "modified": time.time()}
            if last is not None:
                draft["last"] = copy.deepcopy(last)
            self._edit(trial_id, {"draft": draft})
            return True

    def discard_draft(self, trial_id: str) -> None:
        """Forget a trial's unsaved draft (no write when there is none)."""
        with self._lock:
            if "draft" in self._doc["trials"].get(trial_id, {}):
                self._edit(trial_id, {}, drop=["draft"])

    def update(self, trial_id: str, *, save: bool = True, **fields: Any) -> dict:
        """Merge ``fields`` into one trial's curated record and (by default) write the file.

        A low-level edit of the record (the app saves with :meth:`save_curated` and keeps
        working state with :meth:`set_draft`); e.g. replacing a stored warm-started ``last`` by
        its cold re-solve. ``segment`` is validated (``[t_start, t_stop]`` with ``t_start <
        t_stop``, or None); every value must be JSON-serialisable. Returns a copy of the entry.
        """
        with self._lock:
            return self._edit(trial_id, fields, write=save)

    def save(self) -> None:
        with self._lock:
            self._save_locked()

    def _edit(self, trial_id, fields, *, drop=(), saved=False, write=True) -> dict:
        if "segment" in fields:
            fields["segment"] = _check_segment(self.path, "segment", fields["segment"])
        if "curated" in fields and not isinstance(fields["curated"], bool):
            raise ProjectError(f"{self.path}: curated: expected a bool")
        json.dumps(fields, allow_nan=False)  # fail before touching the state
        entry = self._doc["trials"].setdefault(trial_id, {})
        entry.update(copy.deepcopy(fields))
        for k in drop:
            entry.pop(k, None)
        now = time.time()
        entry["modified"] = now
        if saved:
            entry["saved"] = now
        if write:
            self._save_locked()
        return copy.deepcopy(entry)

    def _save_locked(self) -> None:
        text = json.dumps(self._doc, indent=1, sort_keys=True, allow_nan=False)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path, text + "\n")
        self.n_writes += 1
