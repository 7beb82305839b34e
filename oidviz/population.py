"""The population stage (Fig 15): relative Q̂ and R̂ per trial, and one pooled controller.

:func:`population_summary` tabulates each trial's relative diagonal weights against u0;
:func:`pooled_estimate` fits one controller to all accepted segments at once
(shared LQR weights; each segment its own noise levels, initial state and offsets, or
one set of noise levels for all), as a population study assumes one controller, and
optionally each trial's weights shrunk toward it (hierarchical mode).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.blas import single_threaded
from oidviz.conventions import INPUT_NAMES, STATE_NAMES

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable

    from oidviz.insect import PreparedTrial, TrialResult

__all__ = ["population_summary", "pooled_estimate", "POOL_NOISE"]


def population_summary(results: Iterable[TrialResult]) -> dict[str, Any]:
    """Fig 15: relative Q̂ and R̂ diagonal weights per trial against u0, and the tally.

    Only trials with weights (status "ok" or "approximate") enter the table; the rest
    are counted with their statuses.

    Parameters
    ----------
    results : iterable of TrialResult
        Analysed trials (:func:`oidviz.insect.analyze`), any status.

    Returns
    -------
    dict
        ``rows``: per trial with weights, sorted by u0 (m/s), its ``trial``, ``u0``,
        ``status``, ``route``, ``inverse_status``, ``Q_rel`` (4) and ``R_rel`` (3) (each
        diagonal normalised to sum 1), ``ci`` and the ``largest_state`` of Q_rel;
        ``status_counts`` and ``n_trials`` over all results; ``largest_state_counts``;
        ``states`` and ``inputs`` (the names, in array order).
    """
    rows = []
    counts: dict[str, int] = {}
    for res in results:
        counts[res.status] = counts.get(res.status, 0) + 1
        rw = res.relative_weights()
        if rw is None:
            continue
        rows.append(
            {
                "trial": res.trial_id,
                "u0": res.u0,
                "status": res.status,
                "route": res.route,
                "inverse_status": res.inverse_status,
                "Q_rel": rw[0].tolist(),
                "R_rel": rw[1].tolist(),
                "ci": res.ci,
                "largest_state": STATE_NAMES[int(np.argmax(rw[0]))],
            }
        )
    rows.sort(key=lambda r: r["u0"])
    largest = [r["largest_state"] for r in rows]
    return {
        "rows": rows,
        "status_counts": counts,
        "n_trials": sum(counts.values()),
        "largest_state_counts": {s: largest.count(s) for s in STATE_NAMES},
        "states": list(STATE_NAMES),
        "inputs": list(INPUT_NAMES),
    }


#: How the pooled fit treats the segments' noise levels.
POOL_NOISE = ("per_segment", "shared")


@single_threaded
def pooled_estimate(
    pairs: Iterable[tuple[PreparedTrial, TrialResult]],
    plant_spec: str = "eq26",
    noise: str = "per_segment",
    hierarchical: bool = False,
    should_stop: Callable[[], bool] | None = None,
) -> dict[str, Any]:
    """One controller for all analysed segments (structured OID, pooled).

    Parameters
    ----------
    pairs : iterable of (PreparedTrial, TrialResult)
        Each result's analysed span (``t_seg``, filtered states ``x_seg``) is one segment;
        results without one are skipped.
    plant_spec : str
        ``"eq26"``, ``"quasi_steady"`` (at the mean u0) or a plant file.
    noise : {"per_segment", "shared"}
        ``"per_segment"`` (default): each segment has its own noise levels (motor noise,
        gusts, tracking and input errors), fitted by block-coordinate sweeps
        (:func:`oidviz.ml_lqr.fit_pooled`); ``"shared"``: one set of levels for all
        (:func:`oidviz.ml_lqr.fit_ml_lqr` over the list).
    hierarchical : bool
        Also refit each trial with its log-weights shrunk toward the pooled ones
        (:func:`oidviz.ml_lqr.shrink_to_population`; needs the trials' own ``ml_lqr``
        fits, trials without one are skipped).
    should_stop : callable, optional
        Polled before every likelihood evaluation; returning True abandons the fits (status
        ``"cancelled"``).

    Returns
    -------
    dict
        ``status, reason, K_hat, Q_rel, R_rel, ci`` (90 % Cramér–Rao intervals),
        ``K_rel_sd, noise_sd, noise_mode, n_segments, duration_s, trials``, ``u0`` (the
        segments' mean trim speed, m/s), and
        ``K_true, K_error`` when every trial carries the same true gain; with
        ``noise="per_segment"`` also ``segment_noise_sd`` (one dict per segment); with
        ``hierarchical`` a ``hierarchical`` dict: ``tau`` (between-trial SD of the
        log-weights, natural-log units) and ``trials``, each with ``trial_id, status,
        K_hat, Q_rel, R_rel, ci`` (and ``K_error`` when the truth is known).

    Raises
    ------
    ValueError
        ``noise`` is not one of :data:`POOL_NOISE`.

    Notes
    -----
    Each segment keeps its own initial state and offsets (trim speed, pitch and inputs;
    restricted likelihood). The starts are the median of the per-trial estimates and the
    estimates themselves (when the trials were analysed by the ``ml_lqr`` route; the two
    with the highest pooled likelihood are refined), else the mean of the segments'
    Bryson-rule weights, which also centres the weak prior.
    """
    from oidviz.insect import ml_inputs, resolve_plant
    from oidviz.ml_lqr import fit_ml_lqr, fit_pooled

    if noise not in POOL_NOISE:
        raise ValueError(f"noise: expected one of {POOL_NOISE}, got {noise!r}")
    pairs = [
        (p, r) for p, r in pairs if r.t_seg is not None and r.x_seg is not None and len(r.t_seg) > 1
    ]
    # one sample interval for all: once per wingbeat at the segments' mean frequency
    f_sample = float(np.mean([p.f_wingbeat for p, _ in pairs])) if pairs else 0.0
    segs, thetas, u0s, trials, dur, K_trues = [], [], [], [], 0.0, []
    for prep, res in pairs:
        i0 = int(np.searchsorted(prep.t, res.t_seg[0]))
        segs.append(ml_inputs(prep, i0, i0 + len(res.t_seg), res.x_seg, sample_hz=f_sample))
        if res.ml is not None and res.ml.theta is not None:
            thetas.append(res.ml.theta)
        u0s.append(res.u0)
        trials.append(res.trial_id)
        dur += float(res.t_seg[-1] - res.t_seg[0])
        K_trues.append(res.K_true)
    out: dict[str, Any] = {
        "n_segments": len(segs), "duration_s": dur, "trials": trials, "noise_mode": noise,
    }  # fmt: skip
    if not segs:
        return {**out, "status": "no_segment", "reason": "no analysed segment to pool"}
    out["u0"] = float(np.mean(u0s))  # m/s: the segments' mean trim speed
    plant = resolve_plant(plant_spec, out["u0"])
    bryson = np.mean([s[1] for s in segs], axis=0)
    noise0 = np.median([s[2] for s in segs], axis=0)
    if thetas and len({t.size for t in thetas}) == 1:
        start = np.median(thetas, axis=0)
        # the pooled likelihood has several optima: the individual fits are starts too
        # (fit_ml_lqr refines the two most likely at the start)
        starts = [start, *thetas]
    else:
        start = np.concatenate([bryson, noise0])
        starts = [start]
    meas_list = [s[0] for s in segs]
    try:
        if noise == "shared":
            ml = fit_ml_lqr(
                plant.A, plant.B, meas_list, warm=starts, shape=segs[0][3], prior_mean=bryson,
                should_stop=should_stop,
            )  # fmt: skip
        else:
            # two stages: the shared-noise fit, then every segment's noise levels released
            # from it (a direct start from the per-trial median stopped on the likelihood's
            # flat ridge up to 0.09 of ‖K‖ away on synthetic ×0.5 data)
            first = fit_ml_lqr(
                plant.A, plant.B, meas_list, warm=starts, shape=segs[0][3], prior_mean=bryson,
                should_stop=should_stop,
            )  # fmt: skip
            if first.status == "cancelled":
                return {**out, "status": "cancelled", "reason": first.reason}
            if first.theta is not None:
                start = first.theta
            if start.size == bryson.size + noise0.size:
                sh = segs[0][3]  # the noise shape: its corners start the spectral fit
                corners = [sh.motor_lowpass_hz, sh.motor_highpass_hz, sh.gust_lowpass_hz]
                start = np.concatenate([start, np.log(corners)])
            ml = fit_pooled(
                plant.A, plant.B, meas_list, warm=start, shape=segs[0][3], prior_mean=bryson,
                should_stop=should_stop,
            )  # fmt: skip
    except ValueError as exc:  # e.g. segments recorded at different frame rates
        return {**out, "status": "failed", "reason": f"pooled fit: {exc}"}
    out.update(status=ml.status, reason=ml.reason, ml=ml.to_dict())
    if ml.K is None:
        return out
    rw = ml.relative_weights()
    out.update(
        K_hat=ml.K.tolist(), Q_rel=rw[0].tolist(), R_rel=rw[1].tolist(), ci=ml.intervals,
        K_rel_sd=ml.K_rel_sd, noise_sd=ml.noise_sd, plant=plant.description,
        states=list(STATE_NAMES), inputs=list(INPUT_NAMES),
    )  # fmt: skip
    if ml.segment_noise_sd:
        out["segment_noise_sd"] = ml.segment_noise_sd
    K_ref = None
    if K_trues and all(k is not None for k in K_trues):
        ref = np.asarray(K_trues[0])
        if all(np.allclose(k, ref) for k in K_trues):
            K_ref = ref
            out["K_true"] = ref.tolist()
            out["K_error"] = float(np.linalg.norm(ml.K - ref) / np.linalg.norm(ref))
    if hierarchical:
        out["hierarchical"] = _hierarchical(plant, pairs, segs, ml, K_ref, should_stop)
    return out


def _hierarchical(plant, pairs, segs, pooled, K_ref, should_stop=None) -> dict[str, Any]:
    """Per-trial estimates shrunk toward the pooled controller (empirical Bayes)."""
    from oidviz.ml_lqr import shrink_to_population

    keep = [
        (res, seg) for (_, res), seg in zip(pairs, segs, strict=True)
        if res.ml is not None and res.ml.theta is not None and res.ml.theta_cov is not None
    ]  # fmt: skip
    if not keep:
        return {"status": "no_estimate", "reason": "no trial has its own ml_lqr fit"}
    shrunk, tau = shrink_to_population(
        plant.A, plant.B, [seg[0] for _, seg in keep], pooled, [res.ml for res, _ in keep],
        shape=keep[0][1][3], should_stop=should_stop,
    )  # fmt: skip
    rows = []
    for (res, _), fit in zip(keep, shrunk, strict=True):
        row: dict[str, Any] = {"trial_id": res.trial_id, "status": fit.status}
        if fit.K is not None:
            rw = fit.relative_weights()
            row.update(
                K_hat=fit.K.tolist(), Q_rel=rw[0].tolist(), R_rel=rw[1].tolist(),
                ci=fit.intervals, K_rel_sd=fit.K_rel_sd,
            )  # fmt: skip
            if K_ref is not None:
                row["K_error"] = float(np.linalg.norm(fit.K - K_ref) / np.linalg.norm(K_ref))
        rows.append(row)
    return {
        "status": "ok",
        "tau": tau,
        "method": "each trial refitted under N(pooled log-weights, tau^2) (empirical Bayes; "
        "tau by the method of moments, DerSimonian & Laird 1986)",
        "trials": rows,
    }
