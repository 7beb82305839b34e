"""Batch results as tables: Parquet, CSV, JSON; crash-safe parts for ``--resume``.

One row per trial × settings, the keys of :data:`oidviz.summary.FIELDS`, plus the settings
flattened into ``settings.<name>`` columns (``settings.criteria.pitch_tol``, ...: sweeps
group by them) beside the full ``settings`` JSON text.

* **Parquet** (pyarrow): arrays are fixed-size list columns (K̂ is a 3-list of 4-lists, rows
  inputs Φ, β_c, φ_off, columns states u, w, q, θ); each array field's metadata names its
  axes and unit, and the schema metadata ``oidviz`` (JSON) lists the state and input names,
  the summary schema and version. Readable by pyarrow or pandas without oidviz.
* **CSV**: one scalar per column; arrays flattened to ``<name>.<axis name>...`` (e.g.
  ``K_hat.Phi.u``, ``segment.start``); empty cell = None; JSON fields as JSON text.
* **JSON**: a list of row objects (strict JSON; ``pandas.read_json`` reads it).

Writes are atomic (:func:`oidviz.atomic.atomic_path`). While a batch runs, finished rows go
to part files in ``.<out name>.parts/`` beside the output, each written atomically; at the
end the parts (and, with ``--resume``, the rows already in the output) are compacted into
the output, and only then removed. A ``kill -9`` at any moment leaves the previous output
(or none) intact and every finished part readable; rows are deduplicated by
:func:`oidviz.summary.row_key` (last wins), so a part compacted before a kill and read again
adds nothing twice.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import oidviz
from oidviz.atomic import atomic_path, atomic_write_text
from oidviz.summary import (
    FIELD_BY_NAME,
    FIELDS,
    INPUT_NAMES,
    KEY_FIELDS,
    STATE_NAMES,
    SUMMARY_SCHEMA,
    SUMMARY_SCHEMA_VERSION,
    row_key,
)

if TYPE_CHECKING:
    import pyarrow as pa

__all__ = [
    "FORMATS",
    "PartStore",
    "arrow_schema",
    "check_out_path",
    "csv_text",
    "merge_rows",
    "read_rows",
    "settings_columns",
    "to_arrow",
    "write_rows",
]

FORMATS = (".parquet", ".csv", ".json")
PART_SCHEMA = "oidviz-batch-part"


def check_out_path(path: str | os.PathLike) -> Path:
    """The output path, or ``ValueError`` naming ``--out`` (format, folder, pyarrow).

    Parameters
    ----------
    path : str or os.PathLike
        The ``--out`` argument: a ``.parquet``, ``.csv`` or ``.json`` file name (any
        case) in an existing folder; Parquet needs pyarrow installed.

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path` (not resolved).

    Raises
    ------
    ValueError
        Unknown suffix, missing folder, or Parquet without pyarrow.
    """
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise ValueError(f"--out: expected a .parquet, .csv or .json file name, got {p}")
    if not p.parent.resolve().is_dir():
        raise ValueError(f"--out: {p.parent} is not a directory")
    if p.suffix.lower() == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError(
                '--out: Parquet needs pyarrow (pip install "oidviz[parquet]"); '
                ".csv and .json need nothing"
            ) from None
    return p


# -- settings columns ----------------------------------------------------------------------


def _settings_leaves() -> list[tuple[str, str, tuple]]:
    """``(column, kind, shape)`` of every settings leaf, from ``AnalysisSettings()``."""
    from oidviz.insect import AnalysisSettings

    out = []

    def walk(prefix, d):
        for k, v in d.items():
            name = f"{prefix}.{k}"
            if isinstance(v, dict):
                walk(name, v)
            elif k == "crop":
                out.append((name, "float", (2,)))
            elif k == "cutoff_hz" or isinstance(v, float):
                out.append((name, "float", ()))
            elif isinstance(v, bool):
                out.append((name, "bool", ()))
            elif isinstance(v, int):
                out.append((name, "int", ()))
            else:
                out.append((name, "str", ()))

    walk("settings", AnalysisSettings().to_dict())
    return out


def settings_columns(settings: dict) -> dict:
    """The ``settings.<name>`` values of one row's settings (missing leaves → None).

    Parameters
    ----------
    settings : dict
        ``AnalysisSettings.to_dict()`` of the row (nested dicts, e.g. ``criteria``).

    Returns
    -------
    dict
        One entry per leaf of the default ``AnalysisSettings().to_dict()``, named by its
        dotted path (``settings.criteria.pitch_tol``), with the row's value or None.
    """
    vals = {}
    for name, _, _ in _settings_leaves():
        v = settings
        for part in name.split(".")[1:]:
            v = v.get(part) if isinstance(v, dict) else None
        vals[name] = v
    return vals


# -- Arrow / Parquet ----------------------------------------------------------------------


def _arrow_type(kind: str, shape: tuple):
    import pyarrow as pa

    t = {"str": pa.string(), "float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}.get(
        kind, pa.string()
    )
    for n in reversed(shape):
        t = pa.list_(t, n)
    return t


def arrow_schema() -> pa.Schema:
    """The Parquet schema: :data:`oidviz.summary.FIELDS`, then the settings columns.

    Returns
    -------
    pyarrow.Schema
        One field per summary key (fixed-size list types for arrays, with ``kind``,
        ``unit``, ``doc``, ``axes`` and axis ``names`` metadata), then the
        ``settings.<name>`` columns; the schema metadata ``oidviz`` is JSON naming the
        summary schema and version, the oidviz version, the state and input names and
        the key fields.
    """
    import pyarrow as pa

    cols = []
    for f in FIELDS:
        meta = {"kind": f.kind}
        if f.unit:
            meta["unit"] = f.unit
        if f.doc:
            meta["doc"] = f.doc
        if f.axes:
            meta["axes"] = ",".join(f.axes)
            meta["names"] = json.dumps([list(f.names(a)) for a in f.axes])
        typ = _arrow_type(f.kind, f.shape)
        cols.append(pa.field(f.name, typ, nullable=f.nullable, metadata=meta))
    for name, kind, shape in _settings_leaves():
        cols.append(pa.field(name, _arrow_type(kind, shape), metadata={"kind": kind}))
    doc = {
        "schema": SUMMARY_SCHEMA,
        "schema_version": SUMMARY_SCHEMA_VERSION,
        "oidviz_version": oidviz.__version__,
        "states": list(STATE_NAMES),
        "inputs": list(INPUT_NAMES),
        "key": list(KEY_FIELDS),
        "note": "one row per trial x settings; K arrays are [input][state]",
    }
    return pa.schema(cols, metadata={"oidviz": json.dumps(doc)})


def _cell(f_kind: str, v):
    if f_kind == "json":
        return json.dumps(v or {}, sort_keys=True, allow_nan=False)
    return v


def to_arrow(rows: list[dict]) -> pa.Table:
    """A ``pyarrow.Table`` of summary rows (:meth:`oidviz.summary.TrialSummary.to_dict`).

    Parameters
    ----------
    rows : list of dict
        Summary rows; a missing key is a null cell, JSON fields become JSON text.

    Returns
    -------
    pyarrow.Table
        One row per input row, in :func:`arrow_schema`, the settings flattened into
        their columns.
    """
    import pyarrow as pa

    schema = arrow_schema()
    data = {f.name: [_cell(f.kind, r.get(f.name)) for r in rows] for f in FIELDS}
    flat = [settings_columns(r.get("settings") or {}) for r in rows]
    for name, _, _ in _settings_leaves():
        data[name] = [s[name] for s in flat]
    return pa.Table.from_pydict(data, schema=schema)


def _from_arrow(table) -> list[dict]:
    names = set(FIELD_BY_NAME)
    rows = []
    for r in table.to_pylist():
        row = {k: v for k, v in r.items() if k in names}
        for f in FIELDS:
            if f.kind == "json":
                row[f.name] = json.loads(row.get(f.name) or "{}")
        rows.append(row)
    return rows


# -- CSV ----------------------------------------------------------------------------------


def _flat_names(name: str, axes: tuple, f) -> list[tuple[str, tuple]]:
    labels = [f.names(a) for a in axes]
    return [
        (".".join([name, *combo]), idx)
        for combo, idx in zip(
            itertools.product(*labels),
            itertools.product(*(range(len(x)) for x in labels)),
            strict=True,
        )
    ]


def _csv_columns() -> list[tuple[str, object, tuple]]:
    cols = []
    for f in FIELDS:
        if f.shape:
            cols += [(n, f, idx) for n, idx in _flat_names(f.name, f.axes, f)]
        else:
            cols.append((f.name, f, ()))
    return cols


def _csv_cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def csv_text(rows: list[dict]) -> str:
    """The CSV text :func:`write_rows` writes for ``rows`` (the app's export uses it too).

    Parameters
    ----------
    rows : list of dict
        Summary rows (:meth:`oidviz.summary.TrialSummary.to_dict`); keys that are not
        fields are ignored, missing ones are empty cells.

    Returns
    -------
    str
        A header row (the flattened :data:`oidviz.summary.FIELDS`, then the
        ``settings.<name>`` columns), one line per row.
    """
    cols = _csv_columns()
    leaves = _settings_leaves()
    header = [c[0] for c in cols]
    for name, _, shape in leaves:
        header += [f"{name}.{b}" for b in ("start", "stop")] if shape else [name]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        line = []
        for _, f, idx in cols:
            v = r.get(f.name)
            if f.kind == "json":
                v = json.dumps(v or {}, sort_keys=True, allow_nan=False)
            elif idx:
                for i in idx:
                    v = None if v is None else v[i]
            line.append(_csv_cell(v))
        s = settings_columns(r.get("settings") or {})
        for name, _, shape in leaves:
            v = s[name]
            line += (
                [_csv_cell(None if v is None else v[i]) for i in range(2)]
                if shape
                else [_csv_cell(v)]
            )
        w.writerow(line)
    return buf.getvalue()


def _parse(kind: str, text: str):
    if text == "":
        return None
    if kind == "float":
        return float(text)
    if kind == "int":
        return int(text)
    if kind == "bool":
        return text == "True"
    if kind == "json":
        return json.loads(text)
    return text


def _from_csv(text: str) -> list[dict]:
    reader = csv.DictReader(io.StringIO(text))
    rows = []
    for rec in reader:
        row = {}
        for f in FIELDS:
            if not f.shape:
                text = rec.get(f.name, "")
                row[f.name] = text if f.kind == "str" and not f.nullable else _parse(f.kind, text)
                if f.kind == "json" and row[f.name] is None:
                    row[f.name] = {}
                continue
            flat = _flat_names(f.name, f.axes, f)
            vals = [_parse("float", rec.get(n, "")) for n, _ in flat]
            if all(v is None for v in vals):
                row[f.name] = None
                continue
            it = iter(vals)
            row[f.name] = _reshape(it, f.shape)
        rows.append(row)
    return rows


def _reshape(it, shape):
    if len(shape) == 1:
        return [next(it) for _ in range(shape[0])]
    return [_reshape(it, shape[1:]) for _ in range(shape[0])]


# -- any format ---------------------------------------------------------------------------


def write_rows(path: str | os.PathLike, rows: list[dict]) -> None:
    """Write ``rows`` to ``path`` (format from its suffix), atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file: ``.parquet`` (pyarrow), ``.csv`` or ``.json``.
    rows : list of dict
        Summary rows (:meth:`oidviz.summary.TrialSummary.to_dict`), written in order.

    Raises
    ------
    ValueError
        Unknown suffix.
    """
    path = Path(path)
    fmt = path.suffix.lower()
    if fmt == ".parquet":
        import pyarrow.parquet as pq

        table = to_arrow(rows)
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp)
    elif fmt == ".csv":
        atomic_write_text(path, csv_text(rows))
    elif fmt == ".json":
        atomic_write_text(path, json.dumps(rows, indent=1, allow_nan=False) + "\n")
    else:
        raise ValueError(f"--out: expected a .parquet, .csv or .json file name, got {path}")


def read_rows(path: str | os.PathLike) -> list[dict]:
    """Summary rows of an output written by :func:`write_rows` (any format).

    Raises ``ValueError`` naming the file when it is not such a table.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.parquet``, ``.csv`` or ``.json`` table.

    Returns
    -------
    list of dict
        The rows with the keys of :data:`oidviz.summary.FIELDS` (arrays as nested
        lists, JSON fields as dicts; the flattened settings columns are dropped).
    """
    path = Path(path)
    fmt = path.suffix.lower()
    try:
        if fmt == ".parquet":
            import pyarrow.parquet as pq

            rows = _from_arrow(pq.read_table(path))
        elif fmt == ".csv":
            rows = _from_csv(path.read_text(encoding="utf-8"))
        elif fmt == ".json":
            rows = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(rows, list):
                raise ValueError("expected a JSON list of rows")
        else:
            raise ValueError(f"unknown format {fmt!r}")
        for r in rows:
            row_key(r)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{path}: not an oidviz batch table ({type(exc).__name__}: {exc})"
        ) from None
    return rows


def _sort_key(row: dict):
    return (str(row.get("file")), str(row.get("trial_id")), str(row.get("settings_hash")))


def merge_rows(*groups: list[dict]) -> list[dict]:
    """Rows of all groups, one per :func:`oidviz.summary.row_key` (later groups win), sorted
    by file, trial id and settings hash (the same table whatever order tasks finished in).

    Parameters
    ----------
    *groups : list of dict
        Lists of summary rows, oldest first (e.g. the previous output, then the parts).

    Returns
    -------
    list of dict
        The deduplicated, sorted rows.
    """
    by_key = {}
    for g in groups:
        for r in g:
            by_key[row_key(r)] = r
    return sorted(by_key.values(), key=_sort_key)


class PartStore:
    """Finished rows of a running batch, in atomically written part files beside ``out``.

    Parameters
    ----------
    out : path-like
        The final output; parts live in ``.<name>.parts/`` in its folder.
    flush_s : float
        A part is written when the oldest buffered row is this old (and at :meth:`flush`).
    """

    def __init__(self, out: str | os.PathLike, flush_s: float = 1.0):
        self.out = Path(out)
        self.dir = self.out.with_name(f".{self.out.name}.parts")
        self.flush_s = float(flush_s)
        self._buf: list[dict] = []
        self._t0 = None
        self._seq = 0
        self.n_written = 0

    def part_files(self) -> list[Path]:
        """The finished part files, oldest first.

        Returns
        -------
        list of Path
            ``part-*.json`` files in the parts folder, sorted by name (the name starts
            with the write time in ns); empty when the folder does not exist.
        """
        if not self.dir.is_dir():
            return []
        return sorted(p for p in self.dir.glob("part-*.json"))

    def read(self) -> list[dict]:
        """Rows of every finished part (temporaries of interrupted writes are ignored).

        Returns
        -------
        list of dict
            The rows of all parts, in part order.

        Raises
        ------
        ValueError
            A part that cannot be read or is not a batch part (the message names it).
        """
        rows = []
        for p in self.part_files():
            try:
                doc = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as exc:
                raise ValueError(f"{p}: unreadable batch part ({exc})") from None
            if not isinstance(doc, dict) or doc.get("schema") != PART_SCHEMA:
                raise ValueError(f"{p}: schema: expected {PART_SCHEMA!r}")
            rows.extend(doc["rows"])
        return rows

    def clear(self) -> int:
        """Remove every part (and leftover temporaries); returns how many parts there were.

        Returns
        -------
        int
            Number of finished part files removed (0 when there was no parts folder).
        """
        n = len(self.part_files())
        if self.dir.is_dir():
            for p in self.dir.iterdir():
                p.unlink(missing_ok=True)
            self.dir.rmdir()
        return n

    def add(self, rows: list[dict]) -> None:
        """Buffer finished rows; write a part once the oldest buffered row is ``flush_s`` old.

        Parameters
        ----------
        rows : list of dict
            Summary rows of one finished task (nothing happens for an empty list).
        """
        if not rows:
            return
        if not self._buf:
            self._t0 = time.monotonic()
        self._buf.extend(rows)
        if time.monotonic() - self._t0 >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        """Write the buffered rows as one part file, atomically (nothing when empty)."""
        if not self._buf:
            return
        self.dir.mkdir(exist_ok=True)
        self._seq += 1
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self._seq:06d}.json"
        doc = {"schema": PART_SCHEMA, "rows": self._buf}
        atomic_write_text(self.dir / name, json.dumps(doc, allow_nan=False))
        self.n_written += len(self._buf)
        self._buf = []

    def compact(self, prior: list[dict] | None = None) -> list[dict]:
        """Write ``prior`` rows + every part's rows to the output (deduplicated, sorted),
        then remove the parts. Returns the rows written.

        Parameters
        ----------
        prior : list of dict, optional
            Rows already in the output (``--resume``); rows of the parts with the same
            :func:`~oidviz.summary.row_key` replace them.

        Returns
        -------
        list of dict
            The rows written to :attr:`out`.
        """
        self.flush()
        rows = merge_rows(prior or [], self.read())
        write_rows(self.out, rows)
        self.clear()
        return rows
