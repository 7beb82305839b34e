"""Quasi-steady flapping-wing aerodynamics and the open-loop model it implies (Eq 23-26).

* :mod:`oidviz.aero.coefficients` -- Dickinson, Lehmann & Sane 1999 lift/drag (Eq 23);
* :mod:`oidviz.aero.morphology` -- D. hydei morphology with sources, spanwise strips;
* :mod:`oidviz.aero.blade` -- blade-element forces (Eq 24-25), vectorised over samples and strips;
* :mod:`oidviz.aero.model` -- stroke averages, trim at u0, linearisation to Eq 3's A, B;
* :mod:`oidviz.aero.instroke` -- per-frame loads for simulators.

:func:`oidviz.plants.from_quasi_steady` wraps :func:`build_qs_plant` into a ``LinearPlant``.
"""

from oidviz.aero.blade import WingForces, blade_element_forces, wing_vectors
from oidviz.aero.coefficients import DLS1999, AeroCoefficients
from oidviz.aero.instroke import (
    InstrokeForces,
    instroke_forces,
    longitudinal_body_state,
    longitudinal_loads,
)
from oidviz.aero.model import (
    EQ3_FREE_A,
    EQ3_FREE_B,
    INPUT_NAMES,
    STATE_NAMES,
    TRIM_MODES,
    Linearisation,
    QSModel,
    QSPlantResult,
    StrokeAverage,
    TrimResult,
    WingbeatParams,
    build_qs_plant,
    linearise,
    reference_params,
    stroke_averaged,
    trim,
    weight_support_ratio,
)
from oidviz.aero.morphology import MORPHOLOGY_SOURCES, Morphology, WingStrips, wing_strips

__all__ = [
    "AeroCoefficients",
    "DLS1999",
    "EQ3_FREE_A",
    "EQ3_FREE_B",
    "INPUT_NAMES",
    "InstrokeForces",
    "Linearisation",
    "MORPHOLOGY_SOURCES",
    "Morphology",
    "QSModel",
    "QSPlantResult",
    "STATE_NAMES",
    "StrokeAverage",
    "TRIM_MODES",
    "TrimResult",
    "WingForces",
    "WingStrips",
    "WingbeatParams",
    "blade_element_forces",
    "build_qs_plant",
    "instroke_forces",
    "linearise",
    "longitudinal_body_state",
    "longitudinal_loads",
    "reference_params",
    "stroke_averaged",
    "trim",
    "weight_support_ratio",
    "wing_strips",
    "wing_vectors",
]
