"""Access to the per-trial insect analysis (``oidviz.insect``), imported on first use.

While it cannot be imported, :func:`insect_status` says why and the app still shows
kinematics, the 3D scene and the micro-quadrotor page.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["InsectUnavailable", "insect", "insect_status"]


class InsectUnavailable(RuntimeError):
    """``oidviz.insect`` (the per-trial insect analysis) cannot be imported."""


def insect() -> ModuleType:
    """Import the per-trial insect analysis on first use.

    Returns
    -------
    module
        ``oidviz.insect``.

    Raises
    ------
    InsectUnavailable
        When it cannot be imported (the message says why); the app then shows kinematics,
        the 3D scene and the micro-quadrotor page only.
    """
    try:
        return importlib.import_module("oidviz.insect")
    except ImportError as exc:
        raise InsectUnavailable(f"per-trial insect analysis unavailable: {exc}") from None


def insect_status() -> str:
    """Whether the per-trial insect analysis (``oidviz.insect``) can be imported.

    Returns
    -------
    str
        ``""`` when it can, else the reason it cannot (shown in the Trials tab).
    """
    try:
        insect()
    except InsectUnavailable as exc:
        return str(exc)
    return ""
