"""Strict-JSON form of nested results: NaN and ±inf become None (RFC 8259 has neither)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["json_safe"]


def json_safe(v: Any) -> Any:
    """Replace non-finite floats with None and numpy scalars with Python ones, recursively
    through dicts, lists and tuples (tuples become lists).

    Parameters
    ----------
    v : Any
        A value: a dict, list or tuple is converted element by element; a float or
        NumPy float becomes a Python float (None when NaN or ±inf), a NumPy integer a
        Python int; anything else (str, bool, None, ndarray) is returned unchanged.

    Returns
    -------
    Any
        The converted value, safe for ``json.dumps(..., allow_nan=False)`` when it holds
        only dicts, lists, strings, numbers, booleans and None.
    """
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
