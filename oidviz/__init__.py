"""oidviz: optimal identification of feedback controllers (Faruque et al. 2018).

The public API, importable as ``import oidviz as oid``:

Stages of the method (paper Fig 2b)
    Open-loop plant (Sect 3.1): :class:`LinearPlant`, :func:`microquad_position` (Eq 14),
    :func:`drosophila_hydei` (Eq 26), :func:`from_quasi_steady`, :func:`builtin_plant`,
    :func:`load_plant`, :func:`save_plant`.
    LQR and closed-loop simulation (Sect 4.1): :func:`lqr`, :func:`closed_loop`,
    :func:`simulate`, :func:`simulate_closed_loop` (→ :class:`Simulation`),
    :func:`square_wave_reference`, :func:`time_vector`, :func:`position_tracking_E`.
    Closed-loop identification (Sect 3.3): :func:`identify`, :func:`validate`,
    :class:`Structure`, :func:`microquad_closed_loop_structure`, :func:`eq3_structure`.
    Gain extraction (Sect 3.4, Eq 4-8): :func:`extract_gain`, :func:`direct_gain`.
    Inverse LQR (Sect 3.5, Eq 9-12): :func:`inverse_lqr`, :func:`necessary_conditions`.
    The chain composed: :func:`optimal_identification`.
The two cases
    Micro-quadrotor (Sect 4.1, 5.x.1): :func:`run_microquad`.
    *D. hydei* trials (Sect 4.2, 5.x.2): :func:`prepare_trial`, :func:`analyze`,
    :func:`analyze_trial`, :class:`AnalysisSettings`; trials are :class:`Trial` objects
    read by :func:`load_dataset` / :func:`load_trial`; :func:`summarize` flattens a
    result into a :class:`TrialSummary` row.
Result types
    :class:`IdentificationResult`, :class:`ValidationResult`, :class:`GainResult`,
    :class:`InverseLQRResult`, :class:`OIDResult`, :class:`MicroquadCase`,
    :class:`PreparedTrial`, :class:`TrialResult`, :class:`TrialSummary`; errors
    :class:`LQRError`.

The names are loaded on first use (PEP 562), so ``import oidviz`` stays cheap (no cvxpy,
scipy or h5py until a stage is used) and never imports the UI libraries (viser, rerun,
OpenCV), which only :mod:`oidviz.app` and :mod:`oidviz.video` use.

``oid.identify`` is the identification *function*, also after the module of the same name
is imported (so ``import oidviz.identify as m`` binds the function too; use
``from oidviz.identify import Structure`` or ``sys.modules["oidviz.identify"]`` for the
module). ``oid.microquad`` is the module of the micro-quadrotor case; the Eq 13 plant is
``oidviz.plants.microquad`` (or ``oid.builtin_plant("microquad")``).

Examples
--------
The micro-quadrotor case end to end (Sect 4.1, 5.x.1): simulate the Eq 21 loop under the
Eq 19 design, identify A_cl from the states and the reference alone, extract K̂ (Eq 7) and
invert it (Eq 12). Noise-free and with the discrete fit, every stage is exact.

>>> import oidviz as oid
>>> case = oid.run_microquad(method="discrete")
>>> case.result.status
'optimal'
>>> d = case.to_dict()
>>> bool(d["K_max_deviation_pct"] < 1e-6), bool(d["QR_mean_error_pct"] < 1e-4)
(True, True)
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    name: module
    for module, names in {
        "oidviz.plants": (
            "LinearPlant",
            "microquad_position",
            "drosophila_hydei",
            "from_quasi_steady",
            "builtin_plant",
            "load_plant",
            "save_plant",
        ),
        "oidviz.control": (
            "LQRError",
            "lqr",
            "closed_loop",
            "Simulation",
            "simulate",
            "simulate_closed_loop",
            "square_wave_reference",
            "time_vector",
            "position_tracking_E",
        ),
        "oidviz.identify": (
            "identify",
            "validate",
            "Structure",
            "IdentificationResult",
            "ValidationResult",
            "microquad_closed_loop_structure",
            "eq3_structure",
        ),
        "oidviz.extract": ("extract_gain", "direct_gain", "GainResult"),
        "oidviz.inverse": ("inverse_lqr", "necessary_conditions", "InverseLQRResult"),
        "oidviz.pipeline": ("optimal_identification", "OIDResult"),
        "oidviz.microquad": ("run_microquad", "MicroquadCase"),
        "oidviz.insect": (
            "prepare_trial",
            "analyze",
            "analyze_trial",
            "AnalysisSettings",
            "PreparedTrial",
            "TrialResult",
        ),
        "oidviz.trials": ("Trial",),
        "oidviz.io": ("load_dataset", "load_trial"),
        "oidviz.summary": ("summarize", "TrialSummary"),
    }.items()
    for name in names
}

__all__ = [  # grouped by stage, as in _EXPORTS
    "__version__",
    # plants
    "LinearPlant",
    "microquad_position",
    "drosophila_hydei",
    "from_quasi_steady",
    "builtin_plant",
    "load_plant",
    "save_plant",
    # LQR and simulation
    "LQRError",
    "lqr",
    "closed_loop",
    "Simulation",
    "simulate",
    "simulate_closed_loop",
    "square_wave_reference",
    "time_vector",
    "position_tracking_E",
    # identification
    "identify",
    "validate",
    "Structure",
    "IdentificationResult",
    "ValidationResult",
    "microquad_closed_loop_structure",
    "eq3_structure",
    # extraction, inverse LQR, the chain
    "extract_gain",
    "direct_gain",
    "GainResult",
    "inverse_lqr",
    "necessary_conditions",
    "InverseLQRResult",
    "optimal_identification",
    "OIDResult",
    # the two cases
    "run_microquad",
    "MicroquadCase",
    "prepare_trial",
    "analyze",
    "analyze_trial",
    "AnalysisSettings",
    "PreparedTrial",
    "TrialResult",
    "Trial",
    "load_dataset",
    "load_trial",
    "summarize",
    "TrialSummary",
]

#: Public names that equal a submodule's name: the function keeps the package attribute.
_SHADOWED = frozenset(n for n, m in _EXPORTS.items() if m == f"{__name__}.{n}")


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """The package module; importing ``oidviz.identify`` does not rebind ``oid.identify``."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _SHADOWED and isinstance(value, types.ModuleType):
            return  # the import system binding the submodule; the module stays in sys.modules
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from oidviz.control import (
        LQRError,
        Simulation,
        closed_loop,
        lqr,
        position_tracking_E,
        simulate,
        simulate_closed_loop,
        square_wave_reference,
        time_vector,
    )
    from oidviz.extract import GainResult, direct_gain, extract_gain
    from oidviz.identify import (
        IdentificationResult,
        Structure,
        ValidationResult,
        eq3_structure,
        identify,
        microquad_closed_loop_structure,
        validate,
    )
    from oidviz.insect import (
        AnalysisSettings,
        PreparedTrial,
        TrialResult,
        analyze,
        analyze_trial,
        prepare_trial,
    )
    from oidviz.inverse import InverseLQRResult, inverse_lqr, necessary_conditions
    from oidviz.io import load_dataset, load_trial
    from oidviz.microquad import MicroquadCase, run_microquad
    from oidviz.pipeline import OIDResult, optimal_identification
    from oidviz.plants import (
        LinearPlant,
        builtin_plant,
        drosophila_hydei,
        from_quasi_steady,
        load_plant,
        microquad_position,
        save_plant,
    )
    from oidviz.summary import TrialSummary, summarize
    from oidviz.trials import Trial
