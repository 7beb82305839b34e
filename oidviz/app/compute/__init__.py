"""The app's one adapter to the numerical core (``oidviz.insect``, ``oidviz.microquad``, ...).

Everything the app computes goes through this package, so that a renamed field in the core
is a fix here only. No viser or rerun import. Callers use the names below as
``compute.<name>``; the modules hold them by subject:

* :mod:`~oidviz.app.compute.core` -- ``oidviz.insect`` is imported lazily: while it is
  missing, :func:`insect_status` says so and the app still shows kinematics, the 3D scene
  and the micro-quadrotor page.
* :mod:`~oidviz.app.compute.trials` -- :class:`TrialStore` loads trials lazily from the
  dataset (only the summary is read at start) and keeps an LRU cache of prepared trials
  (:func:`oidviz.insect.prepare_trial`, the expensive kinematics) so a crop change only
  re-runs :func:`oidviz.insect.analyze`; :func:`criteria_signals` for the plots.
* :mod:`~oidviz.app.compute.settings` -- :func:`make_settings` builds
  :class:`oidviz.insect.AnalysisSettings` from the GUI's edge values (degrees, fractions,
  Hz), converting once; :data:`GUI_DEFAULTS` are the widgets' initial values.
* :mod:`~oidviz.app.compute.analysis` -- :func:`analyze` (fast stages, slow stage, warm
  starts from a :class:`WarmStartCache`); :func:`result_summary` turns a ``TrialResult``
  into its :class:`oidviz.summary.TrialSummary` row (the shape of ``oidviz analyze``'s
  outputs) plus :data:`APP_SUMMARY_EXTRAS`, what the GUI, the rerun report, the project
  file and the exports use;
  :func:`run_microquad_case` wraps :func:`oidviz.microquad.run_microquad`.
* :mod:`~oidviz.app.compute.tables` -- :func:`population_from_table`, Fig 15 from a
  results table.
"""

from oidviz.app.compute.analysis import (
    APP_SUMMARY_EXTRAS,
    WarmStartCache,
    analyze,
    analyze_fast,
    fast_stages,
    pooled_population,
    population_summary,
    result_summary,
    run_microquad_case,
    summary_intervals,
    summary_weights,
    warm_start_info,
    warm_started,
)
from oidviz.app.compute.core import InsectUnavailable, insect, insect_status
from oidviz.app.compute.settings import (
    GUI_DEFAULTS,
    PLANT_CHOICES,
    default_settings,
    gui_default_settings,
    gui_values,
    make_settings,
    settings_crop,
    settings_from_dict,
    settings_to_dict,
    validate_plant_file,
    with_crop,
)
from oidviz.app.compute.tables import population_from_table
from oidviz.app.compute.trials import TrialData, TrialStore, criteria_signals
from oidviz.conventions import FILTER_KINDS, ROUTES

__all__ = [
    "InsectUnavailable",
    "insect",
    "insect_status",
    "TrialData",
    "TrialStore",
    "criteria_signals",
    "GUI_DEFAULTS",
    "make_settings",
    "default_settings",
    "gui_default_settings",
    "gui_values",
    "validate_plant_file",
    "settings_to_dict",
    "settings_from_dict",
    "settings_crop",
    "with_crop",
    "analyze",
    "fast_stages",
    "analyze_fast",
    "WarmStartCache",
    "warm_started",
    "warm_start_info",
    "result_summary",
    "APP_SUMMARY_EXTRAS",
    "summary_intervals",
    "summary_weights",
    "population_summary",
    "pooled_population",
    "run_microquad_case",
    "population_from_table",
    "PLANT_CHOICES",
    "FILTER_KINDS",
    "ROUTES",
]

# loads one trial's TrialData without the store; benchmarks/bench_app_recompute.py times it
from oidviz.app.compute.trials import _prepare as _prepare  # noqa: E402
