"""Fig 15 from a results table (``oidviz analyze --out`` or ``oidviz sweep --out``).

:func:`population_from_table` groups a table's rows by settings point, as the Population tab
offers them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from os import PathLike

__all__ = ["population_from_table"]


def _leaves(d, prefix: str = "") -> dict:
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_leaves(v, key + "."))
        else:
            out[key] = v
    return out


def population_from_table(path: str | PathLike) -> list[dict]:
    """Fig 15 for each settings point of a results table (``oidviz analyze`` or ``oidviz
    sweep`` ``--out FILE``: Parquet, CSV or JSON rows of :mod:`oidviz.summary`).

    Parameters
    ----------
    path : str or path-like
        The table (``.parquet``, ``.csv`` or ``.json``).

    Returns
    -------
    list of dict
        One dict per settings point, in the table's order: ``hash`` (the rows'
        ``settings_hash``), ``settings``, ``label`` (the settings in which the points
        differ, angles in degrees, and how many trials have weights), ``rows``
        (:func:`oidviz.app.rr_figures.log_population` rows: trial, u0 in m/s, relative Q̂/R̂
        diagonals and their intervals) and ``without`` ((trial, status) of the rows
        without weights). Trial ids are prefixed with their file's stem when the table
        holds several files.

    Raises
    ------
    ValueError
        Naming the file when it is not such a table or has no rows.
    """
    from oidviz.batch.table import read_rows

    table = read_rows(path)
    if not table:
        raise ValueError(f"{path}: the table has no rows")
    files = {r.get("file") for r in table}
    points: dict[str, dict] = {}
    for r in table:
        h = str(r["settings_hash"])
        p = points.setdefault(
            h, {"hash": h, "settings": r.get("settings"), "rows": [], "without": []}
        )
        tid = str(r["trial_id"])
        if len(files) > 1:  # trial ids are unique per file only
            tid = f"{Path(str(r.get('file'))).stem}:{tid}"
        if r.get("Q_rel") is not None and r.get("R_rel") is not None and r.get("u0") is not None:
            ci = {k: r[k] for k in ("Q_rel_lo", "Q_rel_hi", "R_rel_lo", "R_rel_hi") if r.get(k)}
            row = {"trial_id": tid, "u0": float(r["u0"]), "Q": r["Q_rel"], "R": r["R_rel"]}
            p["rows"].append({**row, "ci": ci})
        else:
            p["without"].append((tid, str(r.get("status") or "no weights")))
    leaves = {
        h: _leaves(p["settings"] if isinstance(p["settings"], dict) else {})
        for h, p in points.items()
    }
    keys = sorted({k for lv in leaves.values() for k in lv})
    differ = [k for k in keys if len({repr(lv.get(k)) for lv in leaves.values()}) > 1]
    for h, p in points.items():
        parts = [f"{k.split('.')[-1]} {_setting_text(k, leaves[h].get(k))}" for k in differ]
        n, m = len(p["rows"]), len(p["rows"]) + len(p["without"])
        p["label"] = f"{', '.join(parts) or 'settings ' + h[:8]}: {n} of {m} trials with weights"
    return list(points.values())


def _setting_text(key: str, v) -> str:
    """A setting's value for a label, angles in degrees (the settings hold radians)."""
    if isinstance(v, float):
        if key.endswith(("pitch_tol", "yaw_rate_max")):
            unit = "°" if key.endswith("pitch_tol") else "°/s"
            return f"{math.degrees(v):.4g}{unit}"
        return f"{v:.4g}"
    return "—" if v is None else str(v)
