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

A record's ``last`` summary has the keys of :data:`oidviz.summary.FIELDS` (the shape of
every ``oidviz analyze`` output) and the app's extras. Summaries of the older app shape
(``QR_diag_rel`` and ``ci``) are read and converted (:func:`upgrade_last`), so curated results
saved by an earlier version load as they were; the file is written in the new shape at the
next edit.

Loading validates the file field by field (:mod:`oidviz.app.project_schema`: known keys,
types, ranges; the settings through the caller's ``validate_settings``). An invalid trial
entry is reported (:attr:`Project.problems`), *set aside* -- kept in the file as it is,
invisible to the app -- and the rest loads; when that trial is saved anew, its old entry
is first copied to ``<project>.bad.json``. Only a file that is not a project file at all
(not JSON, another schema, no trials object) is refused whole.

A project file that cannot be written (read-only or missing folder, full disk) is detected at
start (:attr:`Project.write_problem`): drafts are then kept in memory only, and an explicit
save raises :class:`ProjectError` naming the project file and the reason, so analysis never
depends on the project folder being writable.

This module imports neither viser nor rerun (it is tested on its own).
"""

from __future__ import annotations

import copy
import glob
import json
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from oidviz.app.project_schema import (
    CURATED_FIELDS,
    MAX_PROJECT_BYTES,
    PROJECT_SCHEMA,
    PROJECT_VERSION,
    ProjectError,
    check_entry,
    check_segment,
    upgrade_last,
    validate_document,
)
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
    "check_entry",
    "upgrade_last",
]


def project_path_for(dataset: str | os.PathLike) -> Path:
    """Where the project file of a dataset lives.

    Parameters
    ----------
    dataset : path-like
        The HDF5 dataset (need not exist).

    Returns
    -------
    Path
        ``<dataset>.oidviz.json`` in the dataset's folder.
    """
    dataset = Path(dataset)
    return dataset.with_name(dataset.name + ".oidviz.json")


def _probe_writable(path: Path) -> str | None:
    """None if a file can be created beside ``path`` (an atomic write's temporary), else why."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".probe"):
            pass
    except OSError as exc:
        return f"{path}: cannot write the project file ({exc.strerror or exc})"
    return None


STALE_TEMP_S = 60.0


def remove_stale_temporaries(
    path: str | os.PathLike, older_than_s: float = STALE_TEMP_S
) -> list[Path]:
    """Delete temporary files that an interrupted atomic write of ``path`` left behind.

    :func:`oidviz.atomic.atomic_path` writes ``.<name>.<random>.tmp`` beside the target and
    renames it; a ``kill -9`` between the two leaves the temporary (the target is intact).

    Parameters
    ----------
    path : path-like
        The file whose temporaries are looked for (in its folder).
    older_than_s : float, optional
        Only temporaries last modified more than this many seconds ago are removed, so a
        write in progress in another process is never touched (a write takes
        milliseconds); default 60 s.

    Returns
    -------
    list of Path
        The removed files (empty when the folder does not exist).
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
    """Whether two settings objects are equal up to float round-off.

    A GUI round trip of degrees ↔ radians changes the last bits of an angle, which must not
    count as an unsaved change.

    Parameters
    ----------
    a, b : object
        Settings as JSON data (dicts, lists, numbers, strings, None); dicts must have the
        same keys and lists the same length, compared element-wise.
    rel_tol : float, optional
        Relative tolerance of two numbers (:func:`math.isclose`).
    abs_tol : float, optional
        Absolute tolerance of two numbers, in their own units (rad, s, Hz, ...).

    Returns
    -------
    bool
        True when equal; booleans compare by identity (``True`` is not ``1``).
    """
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
    """Whether a trial's entry holds a curated record (it was saved at least once).

    Parameters
    ----------
    entry : dict
        The trial's entry (:meth:`Project.trial`).

    Returns
    -------
    bool
        True when it has a ``saved`` time or a ``curated`` flag (a migrated version 1
        record).
    """
    return entry.get("saved") is not None or "curated" in entry


class Project:
    """Thread-safe per-trial curation state backed by an atomically written JSON file.

    Parameters
    ----------
    path : path-like
        The project file; created on the first edit if missing.
    dataset : path-like, optional
        Recorded in the file for readers.
    validate_settings : callable, optional
        Called on every stored settings object at load; an exception sets the entry aside.

    Attributes
    ----------
    problems : list of str
        One line per invalid entry set aside at load (names the file and the field).
    write_problem : str or None
        Why the project file cannot be written (detected at start, updated by each write),
        or None.

    Raises
    ------
    ProjectError
        The existing file is not a project file at all (it is left untouched).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        dataset: str | os.PathLike | None = None,
        validate_settings: Callable[[dict], Any] | None = None,
    ):
        self.path = Path(path)
        self._lock = threading.RLock()
        self._doc: dict = {
            "schema": PROJECT_SCHEMA,
            "version": PROJECT_VERSION,
            "dataset": None if dataset is None else str(dataset),
            "trials": {},
        }
        self.n_writes = 0
        self.problems: list[str] = []
        self._bad: dict[str, Any] = {}  # set-aside raw entries, written back as they were
        self._bad_needs_move = False
        try:
            self.removed_temporaries = remove_stale_temporaries(self.path)
        except OSError:
            self.removed_temporaries = []
        if self.path.exists():
            try:
                size = self.path.stat().st_size
                if size > MAX_PROJECT_BYTES:
                    raise ProjectError(
                        f"{self.path}: {size} bytes exceeds the limit of {MAX_PROJECT_BYTES}"
                    )
                doc = json.loads(self.path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise ProjectError(f"{self.path}: not valid JSON ({exc})") from None
            except (OSError, UnicodeDecodeError) as exc:
                raise ProjectError(f"{self.path}: cannot read ({exc})") from None
            version = doc.get("version") if isinstance(doc, dict) else None
            self._doc, self._bad, self.problems = validate_document(
                self.path, doc, validate_settings
            )
            # set-aside entries of a version 1 file mean something else in version 2: they
            # go to the .bad file, not back into the (now version 2) project file
            self._bad_needs_move = version != PROJECT_VERSION
        self.write_problem: str | None = _probe_writable(self.path)

    @property
    def bad_path(self) -> Path:
        """Where the set-aside entry of a trial saved anew is copied (``<project>.bad.json``)."""
        return self.path.with_name(self.path.name + ".bad.json")

    # -- reading -------------------------------------------------------------------------------

    def trial(self, trial_id: str) -> dict:
        """A deep copy of one trial's entry.

        Parameters
        ----------
        trial_id : str
            Trial id.

        Returns
        -------
        dict
            Its curated record fields and draft (empty dict if never edited or set aside).
        """
        with self._lock:
            return copy.deepcopy(self._doc["trials"].get(trial_id, {}))

    def trials(self) -> dict[str, dict]:
        """A deep copy of all entries.

        Returns
        -------
        dict of str to dict
            Entry per trial id (set-aside entries excluded).
        """
        with self._lock:
            return copy.deepcopy(self._doc["trials"])

    def curated_ids(self) -> list[str]:
        """Trials whose curated record marks them curated (used in the population view).

        Returns
        -------
        list of str
            Their ids, in the file's order.
        """
        with self._lock:
            return [k for k, v in self._doc["trials"].items() if v.get("curated")]

    def saved(self, trial_id: str) -> dict | None:
        """The trial's curated record (the fields :meth:`save_curated` wrote).

        Parameters
        ----------
        trial_id : str
            Trial id.

        Returns
        -------
        dict or None
            A copy of ``curated``, ``segment``, ``settings``, ``last``, ``saved`` and
            ``migrated`` (those present), or None when it was never saved.
        """
        with self._lock:
            entry = self._doc["trials"].get(trial_id, {})
            if not is_saved(entry):
                return None
            return copy.deepcopy({k: entry[k] for k in CURATED_FIELDS if k in entry})

    def draft(self, trial_id: str) -> dict | None:
        """The trial's unsaved draft.

        Parameters
        ----------
        trial_id : str
            Trial id.

        Returns
        -------
        dict or None
            A copy of ``settings``, ``last`` and ``modified`` (Unix time, s), or None.
        """
        with self._lock:
            return copy.deepcopy(self._doc["trials"].get(trial_id, {}).get("draft"))

    def saved_ids(self) -> list[str]:
        """Trials that have a curated record, curated or not.

        Returns
        -------
        list of str
            Their ids, in the file's order.
        """
        with self._lock:
            return [k for k, v in self._doc["trials"].items() if is_saved(v)]

    # -- writing -------------------------------------------------------------------------------

    def save_curated(
        self,
        trial_id: str,
        *,
        curated: bool,
        segment: list[float] | tuple[float, float] | None,
        settings: dict | None,
        last: dict | None,
    ) -> dict:
        """Write the trial's curated record (what "save curation" keeps) and drop its draft.

        The new record replaces the old one whole; the file is written at once.

        Parameters
        ----------
        trial_id : str
            Trial id.
        curated : bool
            Whether the trial is used in the population view.
        segment : (float, float) or None
            The analysed segment ``[t_start, t_stop]``, s, ``t_start < t_stop``; None when
            the analysis found none.
        settings : dict or None
            The analysis settings (``settings_to_dict`` form); None leaves them out.
        last : dict or None
            The summary of that analysis (``oidviz.app.compute.result_summary``: the keys of
            :data:`oidviz.summary.FIELDS` and the app's extras); None leaves it out.

        Returns
        -------
        dict
            A copy of the new entry.

        Raises
        ------
        ProjectError
            When a field is invalid or the file cannot be written (the message says why).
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
        must not erase the draft it offers).

        Parameters
        ----------
        trial_id : str
            Trial id.
        settings : dict
            The analysis settings (``settings_to_dict`` form), strict JSON.
        last : dict or None, optional
            The summary of that analysis, strict JSON.

        Returns
        -------
        bool
            True when these settings are a draft (recorded; kept in memory only when the
            file cannot be written).
        """
        json.dumps({"settings": settings, "last": last}, allow_nan=False)
        with self._lock:
            entry = self._doc["trials"].get(trial_id, {})
            if is_saved(entry) and same_settings(entry.get("settings"), settings):
                return False
            draft = {"settings": copy.deepcopy(settings), "modified": time.time()}
            if last is not None:
                draft["last"] = copy.deepcopy(last)
            # a draft is working state: when the file cannot be written it stays in memory
            self._edit(trial_id, {"draft": draft}, required=False)
            return True

    def discard_draft(self, trial_id: str) -> None:
        """Forget a trial's unsaved draft (no write when there is none).

        Parameters
        ----------
        trial_id : str
            Trial id.
        """
        with self._lock:
            if "draft" in self._doc["trials"].get(trial_id, {}):
                self._edit(trial_id, {}, drop=["draft"], required=False)

    def update(self, trial_id: str, *, save: bool = True, **fields: Any) -> dict:
        """Merge ``fields`` into one trial's curated record and (by default) write the file.

        A low-level edit of the record (the app saves with :meth:`save_curated` and keeps
        working state with :meth:`set_draft`); e.g. replacing a stored warm-started ``last`` by
        its cold re-solve. ``segment`` is validated (``[t_start, t_stop]`` with ``t_start <
        t_stop``, or None); every value must be JSON-serialisable.

        Parameters
        ----------
        trial_id : str
            Trial id.
        save : bool, optional
            Write the file now (default); False changes the state in memory only.
        **fields : object
            Fields of the curated record to set (names from the module docstring).

        Returns
        -------
        dict
            A copy of the entry.
        """
        with self._lock:
            return self._edit(trial_id, fields, write=save)

    def save(self) -> None:
        """Write the project file now (atomically).

        Set-aside entries are written back as they were read (those of a version 1 file go
        to :attr:`bad_path` instead).

        Raises
        ------
        ProjectError
            When the file cannot be written (:attr:`write_problem` says why).
        """
        with self._lock:
            self._save_locked()

    def _edit(self, trial_id, fields, *, drop=(), saved=False, write=True, required=True) -> dict:
        if "segment" in fields:
            fields["segment"] = check_segment(f"{self.path}: segment", fields["segment"])
        if "curated" in fields and not isinstance(fields["curated"], bool):
            raise ProjectError(f"{self.path}: curated: expected a bool")
        json.dumps(fields, allow_nan=False)  # fail before touching the state
        if trial_id in self._bad:
            try:
                self._set_aside_to_bad_file(trial_id)
            except ProjectError:
                if required:
                    raise
                # a draft: kept in memory; the set-aside entry stays in the file meanwhile
        entry = self._doc["trials"].setdefault(trial_id, {})
        entry.update(copy.deepcopy(fields))
        for k in drop:
            entry.pop(k, None)
        now = time.time()
        entry["modified"] = now
        if saved:
            entry["saved"] = now
        if write:
            self._save_locked(required=required)
        return copy.deepcopy(entry)

    def _set_aside_to_bad_file(self, trial_id: str) -> None:
        """Copy a set-aside entry to ``<project>.bad.json`` before its trial is written anew."""
        try:
            old = json.loads(self.bad_path.read_text(encoding="utf-8"))
            if not isinstance(old, dict):
                old = {}
        except (OSError, ValueError):
            old = {}
        prev = old.get(trial_id, [])
        old[trial_id] = [*(prev if isinstance(prev, list) else [prev]), self._bad[trial_id]]
        try:
            atomic_write_text(self.bad_path, json.dumps(old, indent=1, sort_keys=True) + "\n")
        except OSError as exc:
            raise ProjectError(
                f"{self.bad_path}: cannot keep the set-aside entry of {trial_id} "
                f"({exc.strerror or exc}); not saved"
            ) from None
        del self._bad[trial_id]

    def _save_locked(self, required: bool = True) -> None:
        if self._bad and self._bad_needs_move:
            try:
                for tid in list(self._bad):
                    self._set_aside_to_bad_file(tid)
            except ProjectError:
                if required:
                    raise
                return  # a draft: kept in memory, the file stays as it was
        doc = self._doc
        if self._bad:  # set-aside entries go back as they were read
            doc = {**doc, "trials": {**doc["trials"], **self._bad}}
        # every edit was checked to be strict JSON; a set-aside entry may hold the NaN or
        # Infinity it was read with (Python's json reads and writes them back alike)
        text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=bool(self._bad))
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(self.path, text + "\n")
        except OSError as exc:
            self.write_problem = (
                f"{self.path}: cannot write the project file ({exc.strerror or exc})"
            )
            if required:
                raise ProjectError(f"{self.write_problem}; not saved") from None
            return
        self.write_problem = None
        self.n_writes += 1
