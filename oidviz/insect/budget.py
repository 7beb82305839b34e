"""The tracking-noise share of a segment's filtered states and inputs
(:mod:`oidviz.noise_budget`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from oidviz.conventions import INPUT_NAMES, STATE_NAMES
from oidviz.noise_budget import TrackingNoise, noise_sd, reliability

if TYPE_CHECKING:
    from oidviz.filters import FilterSpec
    from oidviz.insect.prepare import PreparedTrial


def trial_noise_sd(
    prep: PreparedTrial,
    spec: FilterSpec,
    segment_frames: int | None = None,
    model: TrackingNoise | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`oidviz.noise_budget.noise_sd` for a prepared trial: the nominal flight uses
    the whole trial's mean speed and pitch, so it is computed once per trial and filter
    (then cached) and only the window length varies.

    Parameters
    ----------
    prep : PreparedTrial
        The trial: its frame rate (Hz), number of frames, wingbeat frequency (Hz) and the
        NaN-ignoring means of its forward speed ``u`` (m/s) and body pitch θ (rad) set the
        nominal straight, level flight the noise is simulated on.
    spec : FilterSpec
        The analysis filter (:meth:`oidviz.insect.AnalysisSettings.filter_spec`), applied
        to the simulated kinematics as the analysis applies it to the measured ones.
    segment_frames : int, optional
        Length of the analysed segment, frames: the SD is then taken about the means of
        windows of that length, as the analysis de-means each segment; None = about the
        whole trial's mean.
    model : TrackingNoise, optional
        The tracking-noise model; None = the :class:`~oidviz.noise_budget.TrackingNoise`
        defaults (Fontaine et al. 2009 RMS errors).

    Returns
    -------
    x_sd : ndarray, shape (4,)
        Noise SD of the filtered states u, w (m/s), q (rad/s), θ (rad).
    u_sd : ndarray, shape (3,)
        Noise SD of the filtered inputs Φ, β_c, φ_off (rad).
    """
    return noise_sd(
        prep.fs,
        prep.t.size,
        prep.f_wingbeat,
        float(np.nanmean(prep.body.u)),
        float(np.nanmean(prep.body.theta)),
        spec,
        model or TrackingNoise(),
        segment_frames=segment_frames,
    )


def segment_noise_budget(
    prep: PreparedTrial, spec: FilterSpec, xs: np.ndarray, us: np.ndarray
) -> tuple[dict, str]:
    """Noise share of the segment's filtered states and inputs (:mod:`oidviz.noise_budget`).

    Parameters
    ----------
    prep : PreparedTrial
        The trial (frame rate, wingbeat frequency, trim speed and pitch of the noise model).
    spec : FilterSpec
        The filter the segment's signals went through (the noise goes through it too).
    xs : ndarray, shape (M, 4)
        The segment's filtered, de-meaned states u, w, q, θ (m/s, m/s, rad/s, rad).
    us : ndarray, shape (M, 3)
        The segment's filtered, de-meaned inputs Φ, β_c, φ_off (rad).

    Returns
    -------
    budget : dict
        ``status`` and, when ``"ok"``, the modelled noise SDs and reliabilities
        (1 − var(noise)/var(measured)) per state and input, with the noise model's source;
        ``{"status": "failed", "reason": ...}`` when the noise model cannot be evaluated
        (a diagnostic never fails the analysis).
    note : str
        A sentence for the result's reason when the regression routes' states are mostly
        noise (errors in variables), else ``""``.
    """
    model = TrackingNoise()
    try:
        nx, nu = trial_noise_sd(prep, spec, len(xs), model)
    except Exception as exc:  # a diagnostic: never fail the analysis for it
        return {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}, ""
    rx, ru = reliability(xs, nx), reliability(us, nu)
    budget = {
        "status": "ok",
        "model": model.source,
        "state_noise_sd": nx.tolist(),
        "input_noise_sd": nu.tolist(),
        "state_reliability": rx.tolist(),
        "input_reliability": ru.tolist(),
        "states": list(STATE_NAMES),
        "inputs": list(INPUT_NAMES),
        "note": "reliability = 1 − var(noise)/var(measured) over the segment; an estimate "
        "under the assumed model (the segment holds few independent noise samples)",
    }
    low = [f"{n} {100 * (1 - r):.0f}%" for n, r in zip(STATE_NAMES, rx, strict=True) if r < 0.5]
    note = ""
    if any(n.split()[0] in ("u", "w") for n in low):
        note = (
            "noise budget: assumed tracking noise (Fontaine et al. 2009) ≈ "
            + ", ".join(low)
            + " of the variance over the segment, so a regression K̂ (routes direct, "
            "closed_loop) is biased toward zero (errors in variables); the ml_lqr route "
            "models this noise"
        )
    return budget, note
