"""Strict-JSON form of nested results: NaN and ±inf become None (RFC 8259 has neither)."""

from __future__ import annotations

import numpy as np

__all__ = ["json_safe"]


def json_safe(v):
    """Replace non-finite floats with None and numpy scalars with Python ones, recursively
    through dicts, lists and tuples (tuples become lists)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v
