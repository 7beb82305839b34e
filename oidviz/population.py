"""The population stage (Fig 15): relative Q̂ and R̂ per trial, and one pooled controller.

:func:`population_summary` tabulates each trial's relative diagonal weights against u0;
:func:`pooled_estimate` fits one controller to all accepted segments at once
(:func:`oidviz.ml_lqr.fit_ml_lqr` over a list of segments: shared weights and shared noise
levels, each segment its own offsets), as a population study assumes one controller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.blas import single_threaded
from oidviz.conventions import INPUT_NAMES, STATE_NAMES

if TYPE_CHECKING:
    from collections.abc import Iterable

    from oidviz.insect import PreparedTrial, TrialResult

__all__ = ["population_summary", "pooled_estimate"]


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


@single_threaded
def pooled_estimate(
    pairs: Iterable[tuple[PreparedTrial, TrialResult]], plant_spec: str = "eq26"
) -> dict[str, Any]:
    """One controller for all analysed segments (structured OID, pooled).

    Parameters
    ----------
    pairs : iterable of (PreparedTrial, TrialResult)
        Each result's analysed span (``t_seg``, filtered states ``x_seg``) is one segment;
        results without one are skipped.
    plant_spec : str
        ``"eq26"``, ``"quasi_steady"`` (at the mean u0) or a plant file.

    Returns
    -------
    dict
        ``status, reason, K_hat, Q_rel, R_rel, ci`` (90 % Cramér–Rao intervals),
        ``K_rel_sd, noise_sd, n_segments, duration_s, trials``, and ``K_true, K_error``
        when every trial carries the same true gain.

    Notes
    -----
    Weights and noise levels are shared by all segments; each segment keeps its own offsets
    (trim speed, pitch and inputs; restricted likelihood). The start is the median of the
    per-trial estimates (when the trials were analysed by the ``ml_lqr`` route), else the
    mean of the segments' Bryson-rule weights, which also centres the weak prior.
    """
    from oidviz.insect import ml_inputs, resolve_plant
    from oidviz.ml_lqr import fit_ml_lqr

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
    out: dict[str, Any] = {"n_segments": len(segs), "duration_s": dur, "trials": trials}
    if not segs:
        return {**out, "status": "no_segment", "reason": "no analysed segment to pool"}
    plant = resolve_plant(plant_spec, float(np.mean(u0s)))
    bryson = np.mean([s[1] for s in segs], axis=0)
    noise0 = np.median([s[2] for s in segs], axis=0)
    start = np.median(thetas, axis=0) if thetas else np.concatenate([bryson, noise0])
    try:
        ml = fit_ml_lqr(
            plant.A, plant.B, [s[0] for s in segs], warm=start, shape=segs[0][3],
            prior_mean=bryson,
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
    if K_trues and all(k is not None for k in K_trues):
        ref = np.asarray(K_trues[0])
        if all(np.allclose(k, ref) for k in K_trues):
            out["K_true"] = ref.tolist()
            out["K_error"] = float(np.linalg.norm(ml.K - ref) / np.linalg.norm(ref))
    return out
