"""Analysis settings from the GUI's values and back (degrees, fractions and Hz at the edge).

:func:`make_settings` builds :class:`oidviz.insect.AnalysisSettings` from the GUI's edge
values, converting once to SI (rad, rad/s, s, Hz); :func:`gui_values` converts back.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from oidviz.app.compute.core import insect
from oidviz.conventions import (
    FILTER_KINDS,
    MIN_WINGBEATS,
    PITCH_TOL_DEG,
    ROUTES,
    SPEED_TOL_FRAC,
    YAW_RATE_MAX_DEG_S,
)

if TYPE_CHECKING:
    from oidviz.app.compute.trials import TrialData
    from oidviz.insect import AnalysisSettings

__all__ = [
    "PLANT_CHOICES",
    "GUI_DEFAULTS",
    "default_settings",
    "gui_default_settings",
    "make_settings",
    "validate_plant_file",
    "settings_to_dict",
    "settings_from_dict",
    "settings_crop",
    "with_crop",
    "gui_values",
]

PLANT_CHOICES = ("eq26", "quasi_steady")
# The app's K̂ routes and filter kinds are oidviz.conventions' ROUTES and FILTER_KINDS
# (imported above). Default route first: the structured estimate (``ml_lqr``), the only
# route that gives Q̂/R̂ on noisy insect segments (the direct regression's K̂ is attenuated
# and usually not stabilising, so the SDP has nothing to invert). A cold fit takes seconds
# (benchmarks/bench_ml_lqr_speed.py); during a crop drag it is warm-started from the
# previous crop and shown as provisional until the cold fit at rest.


def default_settings(data: TrialData | None = None) -> AnalysisSettings:
    """The library's default analysis settings (the paper's criteria, matched filter).

    Parameters
    ----------
    data : TrialData or None, optional
        The trial the settings are for; unused (the defaults do not depend on the trial),
        kept so that callers name the trial they build settings for.

    Returns
    -------
    AnalysisSettings
        ``oidviz.insect.AnalysisSettings()``.
    """
    return insect().AnalysisSettings()


#: The GUI's initial values in edge units (degrees, fractions, Hz): the paper's criteria
#: (Sect 4.2), the minimum length of :class:`oidviz.segments.SegmentCriteria`, the matched
#: filter, the Eq 26 plant. The server's widgets start from these; tests and benchmarks that
#: reproduce what the worker computes build their settings from them too.
GUI_DEFAULTS = {
    "pitch_tol_deg": PITCH_TOL_DEG,
    "speed_tol_frac": SPEED_TOL_FRAC,
    "yaw_rate_max_deg_s": YAW_RATE_MAX_DEG_S,
    "min_wingbeats": MIN_WINGBEATS,
    "filter_kind": FILTER_KINDS[0],
    "filter_periods": 1.0,
    "cutoff_hz": 0.0,  # 0 = half the detected wingbeat frequency, as the library default
    "order": 4,
    "plant": "eq26",
    "objective": "max_diagonal",
    "route": ROUTES[0],
}


def gui_default_settings(
    data: TrialData, crop: tuple[float, float] | None = None
) -> AnalysisSettings:
    """Settings as the GUI builds them from :data:`GUI_DEFAULTS`, with ``crop``.

    Tests and benchmarks that reproduce what the app's worker computes start from these.

    Parameters
    ----------
    data : TrialData
        The trial they are for (its frame rate and wingbeat frequency check the filter).
    crop : (float, float) or None, optional
        Manual segment ``(t_start, t_stop)``, s; None uses the longest accepted segment.

    Returns
    -------
    AnalysisSettings
        The paper's criteria (Faruque et al. 2018, Sect 4.2), the matched filter, the
        Eq 26 plant and the default K̂ route.
    """
    return make_settings(default_settings(data), data, crop=crop, **GUI_DEFAULTS)


def make_settings(
    base: AnalysisSettings,
    data: TrialData,
    *,
    pitch_tol_deg: float,
    speed_tol_frac: float,
    yaw_rate_max_deg_s: float,
    min_wingbeats: float,
    crop: tuple[float, float] | None,
    filter_kind: str,
    filter_periods: float,
    cutoff_hz: float,
    order: int,
    plant: str,
    objective: str,
    route: str = ROUTES[0],
) -> AnalysisSettings:
    """New settings from GUI values (degrees and Hz at this edge, SI inside).

    Parameters
    ----------
    base : AnalysisSettings
        Settings the new ones start from (fields the GUI does not set, such as the
        bootstrap count and seed, are kept).
    data : TrialData
        The trial they are for: its frame rate (Hz) and wingbeat frequency (Hz) check the
        filter.
    pitch_tol_deg : float
        Straight-flight pitch tolerance about the mean pitch, degrees, > 0 (paper: 12°).
    speed_tol_frac : float
        Forward-speed tolerance as a fraction of the mean speed u0, > 0 (paper: 0.10).
    yaw_rate_max_deg_s : float
        Largest accepted yaw rate, deg/s, > 0 (paper: 650 deg/s).
    min_wingbeats : float
        Shortest accepted segment, wingbeats, >= 0.
    crop : (float, float) or None
        Manual segment ``(t_start, t_stop)``, s, with ``t_stop > t_start``; None uses the
        longest accepted segment.
    filter_kind : str
        One of :data:`FILTER_KINDS` (``"matched"``: moving average over wingbeats,
        ``"butterworth"``, ``"none"``).
    filter_periods : float
        Window of the matched filter, wingbeats, > 0.
    cutoff_hz : float
        Butterworth cut-off, Hz, below the Nyquist frequency; 0 means half the wingbeat
        frequency.
    order : int
        Butterworth order, >= 1.
    plant : str
        ``"eq26"`` (Faruque et al. 2018, Eq 26), ``"quasi_steady"`` (Eq 23-25 at the
        trial's u0) or the path of a JSON/TOML plant file with 4 states and 3 inputs.
    objective : str
        Inverse-LQR objective, a key of :data:`oidviz.inverse.OBJECTIVES`
        (``"max_diagonal"``, ``"condition"``).
    route : str, optional
        Which K̂ is reported, one of :data:`ROUTES` (default the structured ML-LQR
        estimate).

    Returns
    -------
    AnalysisSettings
        ``base`` with these fields replaced, criteria and angles in SI units (rad, rad/s),
        the filter already checked for this trial.

    Raises
    ------
    ValueError
        Naming the field for bad values (zero-length crop, cutoff above Nyquist, a plant
        file with wrong shapes, ...), which the GUI shows.
    """
    from oidviz.segments import SegmentCriteria

    criteria = SegmentCriteria.from_degrees(
        pitch_tol_deg, speed_tol_frac, yaw_rate_max_deg_s, min_wingbeats
    )
    if filter_kind not in FILTER_KINDS:
        raise ValueError(f"filter: expected one of {FILTER_KINDS}, got {filter_kind!r}")
    if crop is not None:
        lo, hi = float(crop[0]), float(crop[1])
        if not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo <= 0:
            raise ValueError(f"crop: zero-length or reversed range [{lo:.4f}, {hi:.4f}] s")
        crop = (lo, hi)
    if plant not in PLANT_CHOICES:
        p = Path(plant).expanduser()
        if not p.is_file():
            raise ValueError(f"plant: {plant!r} is neither {PLANT_CHOICES} nor an existing file")
        insect().resolve_plant(str(p))  # validates the file and the 4x4 / 4x3 shapes now
        plant = str(p)
    settings = base.replace(
        criteria=criteria,
        crop=crop,
        filter_kind=filter_kind,
        filter_periods=float(filter_periods),
        # 0 (the GUI default) = None = half the wingbeat frequency (AnalysisSettings)
        cutoff_hz=float(cutoff_hz) if float(cutoff_hz) > 0 else None,
        filter_order=int(order),
        plant=plant,
        objective=objective,
        route=route,
    )
    # Validate the filter for this trial (e.g. a cutoff above Nyquist) before analysing.
    f_wb = float(data.f_wingbeat)
    if not (math.isfinite(f_wb) and f_wb > 0):
        tr = data.trial
        raise ValueError(
            f"trial {tr.trial_id}: no wingbeat frequency could be estimated from its "
            f"{tr.n_frames} frames ({1e3 * (float(tr.t[-1]) - float(tr.t[0])):.1f} ms; a "
            "wingbeat is ~5 ms), and the filters and criteria are set in wingbeats: nothing "
            "to analyse"
        )
    settings.filter_spec(float(data.trial.frame_rate), f_wb)
    return settings


def validate_plant_file(path: str | Path) -> None:
    """Raise ``ValueError`` naming the file and field if it is not a 4-state, 3-input plant.

    Parameters
    ----------
    path : str or Path
        A JSON or TOML plant file (:mod:`oidviz.plants`).
    """
    insect().resolve_plant(str(path))


def settings_to_dict(settings: AnalysisSettings) -> dict:
    """Analysis settings as JSON-able data (what the project file and the reports store).

    Parameters
    ----------
    settings : AnalysisSettings
        The settings of one analysis.

    Returns
    -------
    dict
        ``AnalysisSettings.to_dict()``: angles in rad, times in s, frequencies in Hz.
    """
    return settings.to_dict()


def settings_from_dict(d: dict) -> AnalysisSettings:
    """Analysis settings from the data :func:`settings_to_dict` wrote.

    Parameters
    ----------
    d : dict
        A stored settings object (project file, report, results table).

    Returns
    -------
    AnalysisSettings
        The settings it describes.

    Raises
    ------
    ValueError
        For a key that is not a settings field or an invalid value.
    InsectUnavailable
        Without the per-trial insect analysis.
    """
    return insect().AnalysisSettings.from_dict(d)


def settings_crop(settings: AnalysisSettings) -> tuple[float, float] | None:
    """The manual crop of analysis settings.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings of one analysis.

    Returns
    -------
    (float, float) or None
        ``(t_start, t_stop)`` in s, or None when the longest accepted segment is analysed.
    """
    return settings.crop


def with_crop(settings: AnalysisSettings, crop: tuple[float, float] | None) -> AnalysisSettings:
    """The same settings with another manual crop.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings to copy.
    crop : (float, float) or None
        ``(t_start, t_stop)`` in s with ``t_stop > t_start``, or None for the longest
        accepted segment.

    Returns
    -------
    AnalysisSettings
        A new settings object (the original is unchanged).
    """
    return settings.replace(crop=crop)


def gui_values(settings: AnalysisSettings) -> dict:
    """Settings in GUI units (degrees, fractions, Hz): the inverse of :func:`make_settings`.

    Parameters
    ----------
    settings : AnalysisSettings
        The settings to show.

    Returns
    -------
    dict
        ``pitch_tol_deg`` (degrees), ``speed_tol_frac`` (fraction of u0),
        ``yaw_rate_max_deg_s`` (deg/s), ``min_wingbeats``, ``filter_kind``,
        ``filter_periods`` (wingbeats), ``cutoff_hz`` (Hz, None = half the wingbeat
        frequency), ``filter_order``, ``plant``, ``objective``, ``route``.
    """
    c = settings.criteria
    return {
        "pitch_tol_deg": math.degrees(c.pitch_tol),
        "speed_tol_frac": c.speed_tol_frac,
        "yaw_rate_max_deg_s": math.degrees(c.yaw_rate_max),
        "min_wingbeats": c.min_wingbeats,
        "filter_kind": settings.filter_kind,
        "filter_periods": settings.filter_periods,
        "cutoff_hz": settings.cutoff_hz,
        "filter_order": settings.filter_order,
        "plant": settings.plant,
        "objective": settings.objective,
        "route": settings.route,
    }
