"""One trial's analysis as one flat, frozen record: the shape of every batch output.

:class:`TrialSummary` holds what a user needs to judge one trial × settings analysis
(identity, status and reason, segment, u0, route, fit %, K̂ and its intervals, the Q̂/R̂
relative diagonal weights of Fig 15 and their intervals, the inverse-LQR verdict, the error
against ground truth, timings, the full settings, the oidviz version). Its keys are the
column names of ``oidviz analyze --out`` (Parquet, CSV, JSON) and of the batch text output;
:data:`FIELDS` describes each one (kind, shape, unit, axes) so that writers derive their
schema from it and readers need no oidviz.

It is built from an :class:`oidviz.insect.TrialResult` by :func:`summarize`, has no UI
import, and round-trips through :meth:`TrialSummary.to_dict` / :meth:`TrialSummary.from_dict`
(strict JSON: NaN and ±inf are None).

References
----------
Faruque, I. A., Muijres, F. T., Macfarlane, K. M., Kehlenbeck, A., & Humbert, J. S. (2018).
Identification of optimal feedback control rules from micro-quadrotor and insect flight
trajectories. Biological Cybernetics 112, 165–179 (Fig 15: relative diagonal weights).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import oidviz
from oidviz.conventions import INPUT_NAMES, STATE_NAMES

if TYPE_CHECKING:
    from oidviz.insect import TrialResult

__all__ = [
    "FIELDS",
    "Field",
    "INPUT_NAMES",
    "INTERVAL_FIELDS",
    "STATE_NAMES",
    "SUMMARY_SCHEMA",
    "SUMMARY_SCHEMA_VERSION",
    "TrialSummary",
    "error_summary",
    "file_sha256",
    "row_key",
    "settings_hash",
    "summarize",
]

SUMMARY_SCHEMA = "oidviz-trial-summary"
SUMMARY_SCHEMA_VERSION = 1

#: The fields that hold interval ends (their level and kind: ``interval_level``,
#: ``interval_kind``).
INTERVAL_FIELDS = ("K_lo", "K_hi", "Q_rel_lo", "Q_rel_hi", "R_rel_lo", "R_rel_hi")


@dataclass(frozen=True)
class Field:
    """One key of the summary.

    Attributes
    ----------
    name : str
    kind : {"str", "float", "int", "bool", "json"}
        Element type; ``json`` is a JSON object stored as text in columnar files.
    shape : tuple of int
        ``()`` for a scalar, else the array shape (fixed for every row).
    axes : tuple of str
        What each array axis runs over: ``"states"`` (u, w, q, θ), ``"inputs"``
        (Φ, β_c, φ_off) or ``"bounds"`` (start, stop).
    unit : str
    doc : str
    nullable : bool
        False for the keys every row has (a string is then "" rather than None).
    """

    name: str
    kind: str
    shape: tuple[int, ...] = ()
    axes: tuple[str, ...] = ()
    unit: str = ""
    doc: str = ""
    nullable: bool = True

    def names(self, axis: str) -> tuple[str, ...]:
        """Labels of the entries along one array axis (column names in flat files).

        Parameters
        ----------
        axis : {"states", "inputs", "bounds"}
            An entry of :attr:`axes`.

        Returns
        -------
        tuple of str
            ``STATE_NAMES`` (u, w, q, θ), ``INPUT_NAMES`` (Φ, β_c, φ_off) or
            ``("start", "stop")``.
        """
        return {"states": STATE_NAMES, "inputs": INPUT_NAMES, "bounds": ("start", "stop")}[axis]


_S, _I = ("states",), ("inputs",)
_K = ("inputs", "states")
_KU = "rad per (m/s, m/s, rad/s, rad)"

#: Every key of :class:`TrialSummary`, in column order.
FIELDS: tuple[Field, ...] = (
    Field("trial_id", "str", nullable=False, doc="trial id within its file"),
    Field(
        "file",
        "str",
        nullable=False,
        doc="dataset file (absolute path); (file, trial_id) is unique",
    ),
    Field("file_sha256", "str", nullable=False, doc="SHA-256 of the dataset file's bytes"),
    Field("settings_hash", "str", nullable=False, doc="SHA-256 of the canonical JSON of settings"),
    Field("oidviz_version", "str", nullable=False),
    Field(
        "settings_source",
        "str",
        nullable=False,
        doc='"command line", "project", "crop" or "app" (the GUI)',
    ),
    Field("curated", "bool", doc="the project record's curated flag (None without one)"),
    Field(
        "status", "str", nullable=False, doc="TrialResult status, or 'error' when the task raised"
    ),
    Field("reason", "str", nullable=False),
    Field("crop_warning", "str", nullable=False),
    Field("segment", "float", (2,), ("bounds",), "s", "analysed [t_start, t_stop]"),
    Field("n_accepted", "int", doc="accepted straight-flight candidates"),
    Field("u0", "float", unit="m/s", doc="mean forward speed over the segment"),
    Field("route", "str", doc="which route gave K_hat (ml_lqr, direct, closed_loop)"),
    Field("fit_pct", "float", (4,), _S, "%", "NRMSE fit of the closed-loop simulation"),
    Field("K_hat", "float", (3, 4), _K, _KU, "reported gain, u = −K x"),
    Field("K_lo", "float", (3, 4), _K, _KU, "lower interval bound of K_hat"),
    Field("K_hi", "float", (3, 4), _K, _KU, "upper interval bound of K_hat"),
    Field("K_rel_sd", "float", doc="ml_lqr: Cramér–Rao relative SD of K̂"),
    Field("K_distance", "float", doc="‖K_direct − K_closed_loop‖/‖K_direct‖"),
    Field("gain_relative_residual", "float", doc="Eq 8 residual of the closed-loop route"),
    Field("Q_hat", "float", (4, 4), ("states", "states"), doc="Q̂ normalised tr R̂ = 3"),
    Field("R_hat", "float", (3, 3), ("inputs", "inputs"), doc="R̂ normalised tr R̂ = 3"),
    Field("Q_rel", "float", (4,), _S, doc="diag Q̂ / Σ diag Q̂ (Fig 15)"),
    Field("R_rel", "float", (3,), _I, doc="diag R̂ / Σ diag R̂ (Fig 15)"),
    Field("Q_rel_lo", "float", (4,), _S),
    Field("Q_rel_hi", "float", (4,), _S),
    Field("R_rel_lo", "float", (3,), _I),
    Field("R_rel_hi", "float", (3,), _I),
    Field("interval_level", "float", doc="0.90 (Cramér–Rao) or 0.95 (bootstrap)"),
    Field("interval_kind", "str", doc='"cramer_rao", "bootstrap" or None'),
    Field("inverse_status", "str", doc="inverse-LQR SDP status (None on the ml_lqr route)"),
    Field("inverse_reason", "str"),
    Field("inverse_gain_error", "float", doc="‖K(Q̂,R̂) − K̂‖/‖K̂‖ of the inverse"),
    Field("K_true", "float", (3, 4), _K, _KU, "ground truth of synthetic trials"),
    Field("K_error", "float", doc="‖K̂ − K_true‖/‖K_true‖"),
    Field("K_error_direct", "float"),
    Field("K_error_closed_loop", "float"),
    Field("warm_started", "bool", doc="Q̂/R̂ came from a warm start"),
    Field("time_prepare_s", "float", unit="s", doc="kinematics (prepare_trial)"),
    Field("time_analyze_s", "float", unit="s", doc="insect.analyze"),
    Field("timings", "json", unit="s", doc="seconds per analysis stage"),
    Field("settings", "json", doc="AnalysisSettings.to_dict()"),
)
FIELD_BY_NAME = {f.name: f for f in FIELDS}
#: the keys identifying a row (:attr:`TrialSummary.key`)
KEY_FIELDS = ("file", "file_sha256", "trial_id", "settings_hash", "oidviz_version")


def _tup(a, shape):
    """Nested tuple of floats (NaN kept) of exactly ``shape``, or None."""
    if a is None:
        return None
    arr = np.asarray(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    return _nest(arr)


def _nest(arr):
    if arr.ndim == 1:
        return tuple(float(v) for v in arr)
    return tuple(_nest(r) for r in arr)


def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _plain(v):
    """JSON form: tuples → lists, non-finite floats → None."""
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


@dataclass(frozen=True)
class TrialSummary:
    """One trial × settings analysis, flat (keys and units in :data:`FIELDS`).

    Arrays are nested tuples of floats (shape in :data:`FIELDS`; NaN where undefined), or
    None when the stage did not produce them. ``timings`` and ``settings`` are plain dicts:
    treat them as read-only.
    """

    trial_id: str
    file: str
    file_sha256: str
    settings_hash: str
    oidviz_version: str
    settings_source: str
    curated: bool | None
    status: str
    reason: str
    crop_warning: str = ""
    segment: tuple | None = None
    n_accepted: int | None = None
    u0: float | None = None
    route: str | None = None
    fit_pct: tuple | None = None
    K_hat: tuple | None = None
    K_lo: tuple | None = None
    K_hi: tuple | None = None
    K_rel_sd: float | None = None
    K_distance: float | None = None
    gain_relative_residual: float | None = None
    Q_hat: tuple | None = None
    R_hat: tuple | None = None
    Q_rel: tuple | None = None
    R_rel: tuple | None = None
    Q_rel_lo: tuple | None = None
    Q_rel_hi: tuple | None = None
    R_rel_lo: tuple | None = None
    R_rel_hi: tuple | None = None
    interval_level: float | None = None
    interval_kind: str | None = None
    inverse_status: str | None = None
    inverse_reason: str | None = None
    inverse_gain_error: float | None = None
    K_true: tuple | None = None
    K_error: float | None = None
    K_error_direct: float | None = None
    K_error_closed_loop: float | None = None
    warm_started: bool | None = None
    time_prepare_s: float | None = None
    time_analyze_s: float | None = None
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, str, str, str, str]:
        """``(file, file_sha256, trial_id, settings_hash, oidviz_version)``: one row per key
        in a table, and what ``--resume`` skips on. The path is part of it so that identical
        copies of a dataset each keep their rows; the hash, so that a changed file is
        analysed again."""
        return (
            self.file, self.file_sha256, self.trial_id, self.settings_hash, self.oidviz_version
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """Strict-JSON dict (lists, None for NaN) with the keys of :data:`FIELDS` in order.

        Returns
        -------
        dict
            One entry per field: strings, numbers, booleans or None, arrays as nested
            lists (NaN as None), ``timings`` and ``settings`` as plain dicts.
        """
        return {f.name: _plain(getattr(self, f.name)) for f in FIELDS}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrialSummary:
        """Inverse of :meth:`to_dict` (None in an array becomes NaN).

        Parameters
        ----------
        d : dict
            A row with keys of :data:`FIELDS` (missing keys become None, or empty dicts
            for the JSON fields); arrays as nested lists of the field's shape.

        Returns
        -------
        TrialSummary
            The row with arrays as nested tuples of float.

        Raises
        ------
        ValueError
            A key that is not a field.
        """
        unknown = sorted(set(d) - set(FIELD_BY_NAME))
        if unknown:
            raise ValueError(f"summary: unknown key(s) {unknown}")
        kw = {}
        for f in FIELDS:
            v = d.get(f.name)
            if f.shape and v is not None:
                v = _tup(np.array(v, dtype=float), f.shape)
            elif f.kind == "json":
                v = dict(v or {})
            kw[f.name] = v
        return cls(**kw)


def row_key(row: dict) -> tuple[str, str, str, str, str]:
    """:attr:`TrialSummary.key` of a :meth:`TrialSummary.to_dict` row.

    Parameters
    ----------
    row : dict
        A summary row; must hold every key of ``KEY_FIELDS``.

    Returns
    -------
    tuple of str
        ``(file, file_sha256, trial_id, settings_hash, oidviz_version)``.
    """
    return tuple(row[k] for k in KEY_FIELDS)


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 hex digest of a file's bytes.

    Parameters
    ----------
    path : str or os.PathLike
        The file to hash (read in binary).

    Returns
    -------
    str
        64 lower-case hexadecimal characters.
    """
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def settings_hash(settings: dict) -> str:
    """SHA-256 of the settings' canonical JSON (sorted keys, repr floats).

    A plant given as a file path also hashes the file's bytes, so editing the plant file
    makes a different key (its name alone would not).

    Parameters
    ----------
    settings : dict
        ``AnalysisSettings.to_dict()``; its ``plant`` entry, when a path to an existing
        file (not ``"eq26"`` or ``"quasi_steady"``), adds the file's SHA-256.

    Returns
    -------
    str
        64 lower-case hexadecimal characters.
    """
    doc = {"settings": settings}
    plant = settings.get("plant")
    if plant not in (None, "eq26", "quasi_steady") and Path(str(plant)).is_file():
        doc["plant_file_sha256"] = file_sha256(plant)
    text = json.dumps(_plain(doc), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _identity(trial_id, file, file_hash, settings, settings_source, curated) -> dict:
    return dict(
        trial_id=str(trial_id),
        file=str(file),
        file_sha256=str(file_hash),
        settings_hash=settings_hash(settings),
        oidviz_version=oidviz.__version__,
        settings_source=settings_source,
        curated=curated,
        settings=dict(settings),
    )


def summarize(
    result: TrialResult,
    *,
    file: str | os.PathLike,
    file_hash: str,
    settings: dict,
    settings_source: str = "command line",
    curated: bool | None = None,
    time_prepare_s: float | None = None,
    time_analyze_s: float | None = None,
) -> TrialSummary:
    """The summary of one :class:`oidviz.insect.TrialResult`.

    Parameters
    ----------
    result : TrialResult
        The analysed trial (:func:`oidviz.insect.analyze`).
    file : str or os.PathLike
        The dataset file the trial came from (stored as given, as a string).
    file_hash : str
        Its :func:`file_sha256`.
    settings : dict
        ``AnalysisSettings.to_dict()`` the result was computed with.
    settings_source : str
        Where the settings came from ("command line", "project", "crop").
    curated : bool or None
        The project record's curated flag, when the settings came from one.
    time_prepare_s : float, optional
        Wall time of ``prepare_trial``, s.
    time_analyze_s : float, optional
        Wall time of ``analyze``, s.

    Returns
    -------
    TrialSummary
        The flat row: identity keys, status, segment, gain K̂ (3, 4) with intervals,
        weights Q̂ (4, 4), R̂ (3, 3) and their relative diagonals, errors against the
        ground truth of synthetic trials, timings.
    """
    inv = result.inverse
    ci = dict(result.ci or {})
    rw = result.relative_weights()
    level = _num(ci.get("level")) if ("K_lo" in ci or "Q_rel_lo" in ci) else None
    kind = None if level is None else ("cramer_rao" if result.ml is not None else "bootstrap")
    seg = result.segmentation
    ml = result.ml
    warm = None
    if ml is not None:
        warm = bool(ml.warm_started)
    elif inv is not None:
        warm = bool((inv.solver_stats or {}).get("warm_start", {}).get("used", False))

    def ci_arr(key, shape):
        return _tup(ci[key], shape) if key in ci else None

    return TrialSummary(
        **_identity(result.trial_id, file, file_hash, settings, settings_source, curated),
        status=result.status,
        reason=result.reason or "",
        crop_warning=result.crop_warning or "",
        segment=None if result.segment is None else _tup(result.segment, (2,)),
        n_accepted=None if seg is None else len(seg.accepted),
        u0=_num(result.u0),
        route=result.route,
        fit_pct=_tup(result.fit_pct, (4,)),
        K_hat=_tup(result.K_hat, (3, 4)),
        K_lo=ci_arr("K_lo", (3, 4)),
        K_hi=ci_arr("K_hi", (3, 4)),
        K_rel_sd=None if ml is None else _num(ml.K_rel_sd),
        K_distance=_num(result.K_distance),
        gain_relative_residual=_num(result.gain_relative_residual),
        Q_hat=_tup(result.Q_hat, (4, 4)),
        R_hat=_tup(result.R_hat, (3, 3)),
        Q_rel=None if rw is None else _tup(rw[0], (4,)),
        R_rel=None if rw is None else _tup(rw[1], (3,)),
        Q_rel_lo=ci_arr("Q_rel_lo", (4,)),
        Q_rel_hi=ci_arr("Q_rel_hi", (4,)),
        R_rel_lo=ci_arr("R_rel_lo", (3,)),
        R_rel_hi=ci_arr("R_rel_hi", (3,)),
        interval_level=level,
        interval_kind=kind,
        inverse_status=result.inverse_status,
        inverse_reason=None if inv is None else (inv.reason or None),
        inverse_gain_error=None if inv is None else _num(inv.gain_error),
        K_true=_tup(result.K_true, (3, 4)),
        K_error=_num(result.K_error),
        K_error_direct=_num(result.K_error_direct),
        K_error_closed_loop=_num(result.K_error_closed_loop),
        warm_started=warm,
        time_prepare_s=_num(time_prepare_s),
        time_analyze_s=_num(time_analyze_s),
        timings={k: _num(v) for k, v in (result.timings or {}).items()},
    )


def error_summary(
    trial_id: str,
    *,
    file: str | os.PathLike,
    file_hash: str,
    settings: dict,
    reason: str,
    settings_source: str = "command line",
    curated: bool | None = None,
) -> TrialSummary:
    """The row of a trial whose task raised (status ``"error"``, ``reason`` says what).

    Parameters
    ----------
    trial_id : str
        The trial's id within its file.
    file : str or os.PathLike
        The dataset file.
    file_hash : str
        Its :func:`file_sha256`.
    settings : dict
        ``AnalysisSettings.to_dict()`` the task ran with.
    reason : str
        What went wrong (e.g. the exception's type and message).
    settings_source : str
        Where the settings came from ("command line", "project", "crop").
    curated : bool or None
        The project record's curated flag, when the settings came from one.

    Returns
    -------
    TrialSummary
        A row with the identity keys, ``status="error"`` and every result field at its
        default (None; an empty ``crop_warning`` and ``timings``).
    """
    ident = _identity(trial_id, file, file_hash, settings, settings_source, curated)
    return TrialSummary(**ident, status="error", reason=reason)
