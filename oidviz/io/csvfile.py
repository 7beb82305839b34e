"""CSV import/export of one trial.

Format
------
UTF-8 text, comma-separated, one header row, then one row per frame. Lines starting with
``#`` before the header are comments and are ignored. Columns (exact names, any order):

=========================================  =====  ==========================================
column                                     unit   meaning
=========================================  =====  ==========================================
``t``                                      s      timestamp, strictly increasing
``x``, ``y``, ``z``                        m      body position, lab frame (z up)
``qb_w``, ``qb_x``, ``qb_y``, ``qb_z``     --     body -> lab quaternion, scalar first
``ql_w``, ``ql_x``, ``ql_y``, ``ql_z``     --     left wing -> body quaternion, scalar first
``qr_w``, ``qr_x``, ``qr_y``, ``qr_z``     --     right wing -> body quaternion, scalar first
``valid`` (optional)                       0/1    tracking valid (default 1)
=========================================  =====  ==========================================

Empty cells and ``nan`` read as NaN: such frames are marked invalid (see :class:`Trial`).
Missing, unknown or duplicated columns, unparsable cells and any failure of the Trial checks
raise :class:`DatasetError` naming the file and the column (or row). A file larger than
:data:`~oidviz.io.limits.MAX_CSV_BYTES`, or not a regular file, is refused before it is read.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from oidviz.atomic import atomic_write_text
from oidviz.io.errors import DatasetError
from oidviz.io.limits import MAX_CSV_BYTES, check_regular_file, memory_error
from oidviz.trials import Trial, TrialError

__all__ = ["CSV_COLUMNS", "import_csv", "export_csv"]

CSV_COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "qb_w",
    "qb_x",
    "qb_y",
    "qb_z",
    "ql_w",
    "ql_x",
    "ql_y",
    "ql_z",
    "qr_w",
    "qr_x",
    "qr_y",
    "qr_z",
)
OPTIONAL_COLUMNS = ("valid",)
_GROUPS = {
    "position": ("x", "y", "z"),
    "q_body": ("qb_w", "qb_x", "qb_y", "qb_z"),
    "q_left": ("ql_w", "ql_x", "ql_y", "ql_z"),
    "q_right": ("qr_w", "qr_x", "qr_y", "qr_z"),
}
_FIELD_TO_COLUMNS = {"t": ("t",), "valid": ("valid",), **_GROUPS}


def _cell(path, col: str, row: int, text: str) -> float:
    s = text.strip()
    if s == "" or s.lower() == "nan":
        return np.nan
    try:
        return float(s)
    except ValueError:
        shown = text if len(text) <= 40 else text[:40] + "…"
        raise DatasetError(path, f"column '{col}' row {row}", f"not a number: {shown!r}") from None


def import_csv(
    path: str | os.PathLike,
    *,
    trial_id: str | None = None,
    frame_rate: float | None = None,
    species: str = "",
    notes: str = "",
) -> Trial:
    """Read one trial from a CSV file in the documented column format.

    Parameters
    ----------
    path : path-like
        The CSV file (UTF-8; ``#`` lines are comments), at most ``MAX_CSV_BYTES``.
    trial_id : str, optional
        Defaults to the file stem.
    frame_rate : float, optional
        Hz; defaults to ``1 / median(diff(t))``.
    species, notes : str
        Stored on the trial as given (species name, free text).

    Returns
    -------
    Trial
        The trial: times (s), position (m), body and wing quaternions (scalar first) and
        the validity mask, with ``provenance`` naming the file.

    Raises
    ------
    DatasetError
        Any malformed content; the message names the file and the column.
    """
    path = Path(path)
    check_regular_file(path, MAX_CSV_BYTES)
    try:
        return _import_csv(path, trial_id, frame_rate, species, notes)
    except MemoryError:
        raise memory_error(path, "file") from None


def _lines(path: Path):
    """The file's lines that are not ``#`` comments, streamed (the file is never held whole)."""
    try:
        with open(path, encoding="utf-8", newline="") as f:
            for ln in f:
                if not ln.lstrip().startswith("#"):
                    yield ln
    except UnicodeDecodeError as exc:
        raise DatasetError(path, "file", f"not UTF-8 text (byte {exc.start} of a block)") from None
    except OSError as exc:
        raise DatasetError(path, "file", f"cannot read ({exc.strerror})") from None


def _import_csv(path: Path, trial_id, frame_rate, species, notes) -> Trial:
    # Two streaming passes: count the candidate rows, then parse into one preallocated array
    # (a list of parsed rows costs ~10x the file in memory).
    n_upper = sum(1 for ln in _lines(path) if ln.strip(" \t\r\n,"))
    reader = csv.reader(_lines(path))
    try:
        first = next(reader, None)
    except csv.Error as exc:
        raise DatasetError(path, "file", f"CSV syntax error ({exc})") from exc
    if first is None:
        raise DatasetError(path, "header", "empty file (expected a header row)")
    header = [h.strip() for h in first]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise DatasetError(path, f"column '{dup[0]}'", "appears more than once in the header")
    missing = [c for c in CSV_COLUMNS if c not in header]
    unknown = [h for h in header if h not in CSV_COLUMNS and h not in OPTIONAL_COLUMNS]
    if missing:
        hint = f"; unknown column(s) {unknown} (misnamed?)" if unknown else ""
        raise DatasetError(
            path, f"column '{missing[0]}'", f"missing (required: {list(CSV_COLUMNS)}){hint}"
        )
    if unknown:
        raise DatasetError(
            path,
            f"column '{unknown[0]}'",
            f"unknown column (allowed: {list(CSV_COLUMNS) + list(OPTIONAL_COLUMNS)})",
        )
    ncol = len(header)
    data = np.empty((max(n_upper - 1, 0), ncol))
    i = 0
    try:
        for r in reader:
            if not any(c.strip() for c in r):
                continue
            if len(r) != ncol:
                raise DatasetError(path, f"row {i + 2}", f"has {len(r)} cells, header has {ncol}")
            if i >= data.shape[0]:  # the file changed between the passes
                raise DatasetError(path, "file", "changed while it was being read")
            for j, c in enumerate(r):
                data[i, j] = _cell(path, header[j], i + 2, c)
            i += 1
    except csv.Error as exc:
        raise DatasetError(path, "file", f"CSV syntax error ({exc})") from exc
    data = data[:i]
    if i < 2:
        raise DatasetError(path, "rows", f"need at least 2 data rows, got {i}")
    col = {h: data[:, j] for j, h in enumerate(header)}
    t = col["t"]
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise DatasetError(path, "column 't'", f"empty or non-finite timestamp at data row {i + 2}")
    if "valid" in col:
        v = col["valid"]
        if not np.all(np.isin(v, (0.0, 1.0))):
            raise DatasetError(path, "column 'valid'", "must contain only 0 and 1")
        valid = v.astype(bool)
    else:
        valid = None
    if frame_rate is None:
        dt = np.diff(t)
        med = float(np.median(dt))
        if not med > 0:
            raise DatasetError(path, "column 't'", "timestamps do not increase (median step <= 0)")
        frame_rate = 1.0 / med
    try:
        return Trial(
            t=t,
            frame_rate=frame_rate,
            valid=valid,
            trial_id=trial_id or path.stem,
            species=species,
            notes=notes,
            provenance={"importer": "oidviz.io.import_csv", "file": str(path)},
            **{k: np.column_stack([col[c] for c in cols]) for k, cols in _GROUPS.items()},
        )
    except TrialError as exc:
        fname = str(exc).split(":", 1)[0]
        cols = _FIELD_TO_COLUMNS.get(fname)
        where = f"column(s) {', '.join(cols)}" if cols else fname
        raise DatasetError(path, where, str(exc)) from exc


def export_csv(trial: Trial, path: str | os.PathLike) -> Path:
    """Write ``trial`` in the format :func:`import_csv` reads (atomically); full float precision.

    Parameters
    ----------
    trial : Trial
        The trial to write (ground truth and provenance are not part of the format).
    path : str or os.PathLike
        Destination CSV file.

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path`.
    """
    buf = io.StringIO()
    buf.write(f"# oidviz trial {trial.trial_id}; frame_rate_hz={trial.frame_rate!r}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(CSV_COLUMNS) + ["valid"])
    block = np.column_stack(
        [
            trial.t,
            trial.position,
            trial.q_body,
            trial.q_left,
            trial.q_right,
            trial.valid.astype(float),
        ]
    )
    for row in block:
        w.writerow(
            [repr(float(v)) if np.isfinite(v) else "" for v in row[:-1]] + [str(int(row[-1]))]
        )
    path = Path(path)
    atomic_write_text(path, buf.getvalue())
    return path
