"""The project file's schema: its fields, their checks, and the conversions of older files.

:func:`validate_document` checks a parsed ``<dataset>.oidviz.json`` field by field
(:func:`check_entry`), sets an invalid trial entry aside instead of refusing the file,
converts version 1 files (which wrote every analysis's settings over the saved ones) and
summaries of the older app shape (:func:`upgrade_last`). :class:`oidviz.app.project.Project`
reads, edits and writes the file; this module only judges its contents (no I/O).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from oidviz.summary import INTERVAL_FIELDS

__all__ = [
    "CURATED_FIELDS",
    "DRAFT_FIELDS",
    "ENTRY_FIELDS",
    "MAX_PROJECT_BYTES",
    "MIGRATED_NOTE",
    "PROJECT_SCHEMA",
    "PROJECT_VERSION",
    "ProjectError",
    "check_entry",
    "check_segment",
    "upgrade_last",
    "validate_document",
]

PROJECT_SCHEMA = "oidviz-project"
PROJECT_VERSION = 2

#: the fields of a curated record (the top level of a trial's entry)
CURATED_FIELDS = ("curated", "segment", "settings", "last", "saved", "migrated")
#: every key a trial's entry may hold
ENTRY_FIELDS = (*CURATED_FIELDS, "draft", "modified")
DRAFT_FIELDS = ("settings", "last", "modified")
#: Bytes of a project file read at start (a 92-trial project is ~1 MB).
MAX_PROJECT_BYTES = 64 * 2**20

MIGRATED_NOTE = (
    "read from an oidviz-project version 1 file, which wrote every analysis's settings over "
    "the saved ones: settings and last may include edits made after the save"
)


class ProjectError(ValueError):
    """The project file is malformed; the message names the file and the field."""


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


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(v) -> bool:
    """A (nested) list of finite numbers or nulls."""
    if isinstance(v, list):
        return all(_numbers(x) for x in v)
    return v is None or _is_num(v)


# the fields of an analysis summary (``last``) the app reads, and what each must be: the
# keys of oidviz.summary.FIELDS and the app's extras, and the old shape's QR_diag_rel and ci
# (read, then converted by _upgrade_last)
_LAST_CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    **{
        k: (lambda v: v is None or isinstance(v, str), "a string or null")
        for k in (
            "trial_id",
            "file",
            "file_sha256",
            "settings_hash",
            "oidviz_version",
            "settings_source",
            "status",
            "reason",
            "route",
            "inverse_status",
            "inverse_reason",
            "crop_warning",
            "interval_kind",
            "model_note",
        )
    },
    **{
        k: (lambda v: v is None or _is_num(v), "a finite number or null")
        for k in (
            "u0",
            "K_distance",
            "K_error",
            "K_error_direct",
            "K_error_closed_loop",
            "K_rel_sd",
            "inverse_gain_error",
            "gain_relative_residual",
            "interval_level",
            "time_prepare_s",
            "time_analyze_s",
        )
    },
    "curated": (lambda v: v is None or isinstance(v, bool), "true, false or null"),
    "n_accepted": (
        lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 0),
        "a non-negative integer or null",
    ),
    "warm_started": (lambda v: v is None or isinstance(v, bool), "true, false or null"),
    **{
        k: (lambda v: v is None or (isinstance(v, list) and _numbers(v)), "a list of numbers")
        for k in (
            "fit_pct",
            "K_hat",
            "K_lo",
            "K_hi",
            "K_true",
            "Q_hat",
            "R_hat",
            "Q_rel",
            "R_rel",
            "Q_rel_lo",
            "Q_rel_hi",
            "R_rel_lo",
            "R_rel_hi",
        )
    },
    "QR_diag_rel": (
        lambda v: (
            v is None
            or (
                isinstance(v, dict)
                and set(v) == {"Q", "R"}
                and all(isinstance(v[k], list) and _numbers(v[k]) for k in "QR")
            )
        ),
        'null or {"Q": [numbers], "R": [numbers]}',
    ),
    **{
        k: (lambda v: v is None or isinstance(v, dict), "an object or null")
        for k in ("ci", "route_checks", "noise_budget", "interval_notes", "timings", "settings")
    },
}


def upgrade_last(last: Any, trial_id: str | None = None) -> Any:
    """An analysis summary of the old app shape in the shape of :data:`oidviz.summary.FIELDS`.

    The app once stored ``QR_diag_rel = {"Q": [...], "R": [...]}`` and the intervals in one
    ``ci`` object; they become ``Q_rel``/``R_rel``, the interval ends ``K_lo``/``K_hi``,
    ``Q_rel_lo``/``_hi``, ``R_rel_lo``/``_hi``, ``interval_level`` (``ci["level"]``),
    ``interval_kind`` (Cramér–Rao on the ml_lqr route, else the bootstrap, as
    :func:`oidviz.summary.summarize` names them) and ``interval_notes`` (the rest of
    ``ci``: route, number of resamples, ...). A summary already in the new shape, or not a
    dict, is returned as it is.

    Parameters
    ----------
    last : object
        A stored ``last`` summary (checked by :func:`check_entry` first).
    trial_id : str or None, optional
        The trial, set as ``trial_id`` when an old-shape summary has none.

    Returns
    -------
    object
        A new dict in the new shape (the input is not changed), or ``last`` itself.
    """
    if not isinstance(last, dict):
        return last
    if "QR_diag_rel" not in last and "ci" not in last:
        return last
    out = {k: v for k, v in last.items() if k not in ("QR_diag_rel", "ci")}
    if trial_id is not None:
        out.setdefault("trial_id", trial_id)
    if "QR_diag_rel" in last:
        rel = last["QR_diag_rel"] or {}
        out.setdefault("Q_rel", rel.get("Q"))
        out.setdefault("R_rel", rel.get("R"))
    ci = last.get("ci") or {}
    ends = {k: ci[k] for k in INTERVAL_FIELDS if ci.get(k) is not None}
    for k in INTERVAL_FIELDS:
        out.setdefault(k, ends.get(k))
    if ends:
        out.setdefault("interval_level", ci.get("level"))
        kind = "cramer_rao" if last.get("route") == "ml_lqr" else "bootstrap"
        out.setdefault("interval_kind", kind if ci.get("level") is not None else None)
    else:
        out.setdefault("interval_level", None)
        out.setdefault("interval_kind", None)
    notes = {k: v for k, v in ci.items() if k not in INTERVAL_FIELDS and not isinstance(v, list)}
    out.setdefault("interval_notes", notes)
    return out


def _check_last(where: str, last: Any) -> None:
    if last is None:
        return
    if not isinstance(last, dict):
        raise ProjectError(f"{where}: expected an object (an analysis summary) or null")
    for key, (ok, what) in _LAST_CHECKS.items():
        if key in last and not ok(last[key]):
            raise ProjectError(f"{where}.{key}: expected {what}")
    if "segment" in last:
        check_segment(f"{where}.segment", last["segment"])


def check_segment(where: str, seg: Any) -> list[float] | None:
    """``seg`` as ``[t_start, t_stop]`` floats (s), or None; :class:`ProjectError` naming
    ``where`` unless it is None or two finite numbers with ``t_start < t_stop``.

    Parameters
    ----------
    where : str
        The field's name in the message (``"<file>: trials.<id>.segment"``).
    seg : object
        The segment as read or as given (a list or tuple).

    Returns
    -------
    list of float or None
        The checked segment.

    Raises
    ------
    ProjectError
        When it is neither None nor a valid segment.
    """
    if seg is None:
        return None
    if not (
        isinstance(seg, (list, tuple))
        and len(seg) == 2
        and all(_is_num(v) for v in seg)
        and seg[0] < seg[1]
    ):
        raise ProjectError(f"{where}: expected [t_start, t_stop] with t_start < t_stop")
    return [float(seg[0]), float(seg[1])]


def _check_time(where: str, v: Any) -> None:
    if v is not None and not (_is_num(v) and v >= 0):
        raise ProjectError(f"{where}: expected a Unix time (seconds) or null")


def _check_settings(where: str, settings: Any, validate) -> None:
    if not isinstance(settings, dict):
        raise ProjectError(f"{where}: expected an object")
    if validate is not None:
        try:
            validate(settings)
        except Exception as exc:  # noqa: BLE001 - any failure of the caller's check
            raise ProjectError(f"{where}: {exc}") from None


def _shown(key: str) -> str:
    """A key of the file as messages show it: as is when printable, else quoted, so that every
    message stays on one line."""
    return key if key and key.isprintable() and key.strip() == key else repr(key)


def check_entry(
    where: str, entry: Any, validate_settings: Callable[[dict], Any] | None = None
) -> None:
    """Raise :class:`ProjectError` naming the first invalid field of a trial's entry.

    Parameters
    ----------
    where : str
        Prefix of the field names in the message (``"<file>: trials.<id>"``).
    entry : object
        The trial's entry as read from JSON: an object with only the known fields
        (``curated`` bool, ``segment`` ``[t_start, t_stop]`` in s, ``settings`` object,
        ``last`` summary, ``saved``/``modified`` Unix times in s, ``migrated`` text,
        ``draft`` object with ``settings``, ``last``, ``modified``).
    validate_settings : callable or None, optional
        Called on every settings object (curated and draft); any exception it raises is
        reported as that field's problem.

    Raises
    ------
    ProjectError
        On the first invalid field.
    """
    if not isinstance(entry, dict):
        raise ProjectError(f"{where}: expected an object")
    unknown = sorted(set(entry) - set(ENTRY_FIELDS))
    if unknown:
        raise ProjectError(
            f"{where}.{_shown(unknown[0])}: unknown field (allowed: {list(ENTRY_FIELDS)})"
        )
    if "curated" in entry and not isinstance(entry["curated"], bool):
        raise ProjectError(f"{where}.curated: expected true or false")
    check_segment(f"{where}.segment", entry.get("segment"))
    if "settings" in entry:
        _check_settings(f"{where}.settings", entry["settings"], validate_settings)
    _check_last(f"{where}.last", entry.get("last"))
    for key in ("saved", "modified"):
        _check_time(f"{where}.{key}", entry.get(key))
    if "migrated" in entry and not isinstance(entry["migrated"], str):
        raise ProjectError(f"{where}.migrated: expected a string")
    draft = entry.get("draft")
    if draft is not None:
        if not isinstance(draft, dict) or "settings" not in draft:
            raise ProjectError(f"{where}.draft: expected an object with a settings object")
        unknown = sorted(set(draft) - set(DRAFT_FIELDS))
        if unknown:
            raise ProjectError(f"{where}.draft.{_shown(unknown[0])}: unknown field")
        _check_settings(f"{where}.draft.settings", draft["settings"], validate_settings)
        _check_last(f"{where}.draft.last", draft.get("last"))
        _check_time(f"{where}.draft.modified", draft.get("modified"))


def _upgrade_entry(entry: dict, trial_id: str) -> dict:
    """The entry with its ``last`` summaries (curated and draft) in the new shape; the
    entry itself when none needed it."""
    last = upgrade_last(entry.get("last"), trial_id) if "last" in entry else None
    draft = entry.get("draft")
    dlast = upgrade_last(draft.get("last"), trial_id) if draft and "last" in draft else None
    if last is entry.get("last") and (draft is None or dlast is draft.get("last")):
        return entry
    out = dict(entry)
    if "last" in entry:
        out["last"] = last
    if draft is not None and "last" in draft:
        out["draft"] = {**draft, "last": dlast}
    return out


def validate_document(
    path: Path, doc: Any, validate_settings: Callable[[dict], Any] | None = None
) -> tuple[dict, dict, list[str]]:
    """Check a project document field by field (:func:`check_entry`), set invalid entries
    aside, and convert version 1 files and old-shape summaries.

    Parameters
    ----------
    path : Path
        The project file (named in every message).
    doc : object
        Its parsed JSON.
    validate_settings : callable or None, optional
        Passed to :func:`check_entry`.

    Returns
    -------
    doc : dict
        The document (version :data:`PROJECT_VERSION`) with its valid entries.
    bad : dict
        The set-aside entries, as they were in the file.
    problems : list of str
        One message per set-aside entry.

    Raises
    ------
    ProjectError
        When the file is not a project file at all (not an object, another schema or
        version, no trials object).
    """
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
    raw = copy.deepcopy(trials)
    if doc["version"] == 1:
        doc = _migrate_v1(doc)
    bad: dict[str, Any] = {}
    problems: list[str] = []
    for tid in list(doc["trials"]):
        entry = doc["trials"][tid]
        try:
            shown = _shown(tid)
            check_entry(f"{path}: trials.{shown}", entry, validate_settings)
            # a summary of the old app shape is read in the new one, then checked again
            upgraded = _upgrade_entry(entry, tid)
            if upgraded is not entry:
                check_entry(f"{path}: trials.{shown}", upgraded, validate_settings)
                entry = doc["trials"][tid] = upgraded
        except ProjectError as exc:
            problems.append(f"{exc} -- entry set aside (kept in the file), the rest loaded")
            bad[tid] = raw[tid]
            del doc["trials"][tid]
            continue
        if "segment" in entry:  # checked above; stored as floats
            entry["segment"] = check_segment(
                f"{path}: trials.{_shown(tid)}.segment", entry["segment"]
            )
    return doc, bad, problems
