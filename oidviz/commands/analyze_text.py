"""The text and JSON output of ``oidviz analyze`` (one dataset, in-process): per-trial
results, the population table (Fig 15) and the pooled controller."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

import numpy as np

from oidviz.conventions import INPUT_NAMES, STATE_NAMES
from oidviz.insect import population_summary
from oidviz.jsonsafe import json_safe
from oidviz.population import pooled_estimate

if TYPE_CHECKING:
    import argparse
    from pathlib import Path

    from oidviz.insect import PreparedTrial, TrialResult

__all__ = ["report", "print_rows_table"]


def _fmt(v, spec="{:.3g}"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return spec.format(v)


def report(
    args: argparse.Namespace,
    path: Path,
    preps: list[PreparedTrial],
    results: list[TrialResult],
) -> int:
    """Print one dataset's analysis: per-trial text, Fig 15's table, the pooled controller.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz analyze`` options; reads ``json``, ``pool``, ``pool_noise``,
        ``hierarchical``, ``plant``, ``route``, ``filter``.
    path : pathlib.Path
        The dataset file (named in the header).
    preps : list of PreparedTrial
        The prepared trials (the pooled fit needs their raw poses).
    results : list of TrialResult
        One result per trial, in the dataset's order.

    Returns
    -------
    int
        The exit code: 1 when a trial could not be analysed (status ``error`` or
        ``failed``, each reported in the text with its reason), else 0.
    """
    code = 1 if any(r.status in ("error", "failed") for r in results) else 0
    pop = population_summary(results)
    pooled = None
    if args.pool:
        by_id = {p.trial.trial_id: p for p in preps}
        pooled = pooled_estimate(
            [(by_id[r.trial_id], r) for r in results if r.trial_id in by_id],
            args.plant,
            noise=args.pool_noise,
            hierarchical=args.hierarchical,
        )
    if args.json:
        rows = [r.to_dict() for r in results]
        doc = rows if pooled is None else {"trials": rows, "pooled": json_safe(pooled)}
        print(json.dumps(doc, indent=1, allow_nan=False))
        return code
    print(
        f"dataset {path}: {len(results)} trials; route={args.route} plant={args.plant} "
        f"filter={args.filter}"
    )
    for r in results:
        seg = "—" if r.segment is None else f"{r.segment[0]:.3f}–{r.segment[1]:.3f} s"
        print(f"\n{r.trial_id}: {r.status}  segment {seg}  u0 {_fmt(r.u0 * 1e3, '{:.0f}')} mm/s")
        if r.reason:
            print(f"  reason: {r.reason}")
        if r.K_hat is None:
            continue
        if r.fit_pct is None:
            print("  fit %: — (A − BK̂ is unstable: no simulation)")
        else:
            print(
                "  fit % ("
                + ", ".join(STATE_NAMES)
                + "): "
                + ", ".join(_fmt(v, "{:.1f}") for v in r.fit_pct)
            )
        print(
            f"  K̂ ({r.route} route; rows {', '.join(INPUT_NAMES)}; cols {', '.join(STATE_NAMES)}):"
        )
        for row in np.atleast_2d(r.K_hat):
            print("    " + "  ".join(f"{v:>10.4g}" for v in row))
        if r.K_error is not None:
            print(
                f"  ‖K̂−K_true‖/‖K_true‖: reported {_fmt(r.K_error)}, direct "
                f"{_fmt(r.K_error_direct)}, closed-loop {_fmt(r.K_error_closed_loop)}"
            )
        nb = r.noise_budget or {}
        if nb.get("status") == "ok":
            share = [
                f"{n} {100 * (1 - v):.0f}%"
                for n, v in zip(
                    nb["states"] + nb["inputs"],
                    nb["state_reliability"] + nb["input_reliability"],
                    strict=True,
                )
            ]
            print("  noise budget (share of the variance that is assumed tracking noise): " +
                  ", ".join(share))  # fmt: skip
        ci = r.ci or {}
        if "K_lo" in ci:
            lo, hi = np.asarray(ci["K_lo"]), np.asarray(ci["K_hi"])
            if ci.get("level") == 0.90:
                print("  90% interval of K̂ (Cramér–Rao under the fitted model):")
            else:
                print(f"  95% bootstrap interval of the direct K̂ ({ci['n_resamples']} resamples):")
            for a, b in zip(lo, hi, strict=True):
                print(
                    "    "
                    + "  ".join(f"[{x:.3g}, {y:.3g}]".rjust(21) for x, y in zip(a, b, strict=True))
                )
        elif ci.get("status") == "skipped":
            print(f"  bootstrap skipped: {ci['reason']}")
        if r.ml is not None:
            checks = ", ".join(f"{k} {v['inverse_status']}" for k, v in r.route_checks.items())
            print(f"  weights: ML-LQR {r.ml.status}; SDP verdict on the free gains: {checks}")
        else:
            print(f"  inverse LQR: {r.inverse_status}")
        if r.Q_hat is not None:
            print(
                "  diag Q̂: "
                + "  ".join(f"{v:.4g}" for v in np.diag(r.Q_hat))
                + "   diag R̂: "
                + "  ".join(f"{v:.4g}" for v in np.diag(r.R_hat))
            )
    print("\npopulation (relative diagonal weights, Fig 15):")
    w = 11  # a column holds an interval such as "0.08–1.00"
    print(
        f"{'trial':<22}{'u0 mm/s':>8}  "
        + "".join(f"{s:>{w}}" for s in STATE_NAMES)
        + "  "
        + "".join(f"{s:>{w}}" for s in INPUT_NAMES)
        + "  status"
    )
    for row in pop["rows"]:
        print(
            f"{row['trial']:<22}{row['u0'] * 1e3:>8.0f}  "
            + "".join(f"{v:>{w}.3f}" for v in row["Q_rel"])
            + "  "
            + "".join(f"{v:>{w}.3f}" for v in row["R_rel"])
            + f"  {row['inverse_status'] or row['status']}"
        )
        ci = row.get("ci") or {}
        if ci.get("level") == 0.90:  # the ml_lqr route's Cramér–Rao intervals
            label = "  90% interval (CRB)"
        else:
            label = "  95% interval" + ("" if row.get("route") == "direct" else " (direct route)")
        if "Q_rel_lo" in ci:
            print(
                f"{label:<32}"
                + "".join(
                    f"{f'{a:.2f}–{b:.2f}':>{w}}"
                    for a, b in zip(ci["Q_rel_lo"], ci["Q_rel_hi"], strict=True)
                )
                + "  "
                + "".join(
                    f"{f'{a:.2f}–{b:.2f}':>{w}}"
                    for a, b in zip(ci["R_rel_lo"], ci["R_rel_hi"], strict=True)
                )
                + (
                    f"  ({ci['n_optimal']} of {ci['n_resamples']} resamples with exact weights)"
                    if "n_optimal" in ci
                    else ""
                )
            )
        elif ci.get("status") == "skipped":
            print(f"{label:<32}none: bootstrap skipped ({ci['reason']})")
        elif ci:
            print(f"{label:<32}none: {ci.get('n_optimal', 0)} resamples had exact weights")
    print(f"status counts: {pop['status_counts']}; largest Q̂ weight: {pop['largest_state_counts']}")
    if pooled is not None:
        _print_pooled(pooled)
    return code


def _cells(v, spec="{:.3f}") -> str:
    return "—" if v is None else " ".join(spec.format(x) for x in v)


def print_rows_table(rows: list[dict]) -> None:
    """One line per summary row, headed by the summary's keys.

    Parameters
    ----------
    rows : list of dict
        Batch summary rows (:meth:`oidviz.summary.TrialSummary.to_dict`): trial id,
        status, u0, fit %, relative Q̂ and R̂ diagonals, inverse status.
    """
    from pathlib import Path

    q_head, r_head = (f"{k} ({','.join(n)})" for k, n in (("Q_rel", STATE_NAMES),
                                                           ("R_rel", INPUT_NAMES)))  # fmt: skip
    print(
        f"{'file:trial_id':<40} {'status':<12} {'segment':<13} {'u0':>5} {'route':<11} "
        f"{q_head:<27} {r_head:<22} inverse_status"
    )
    for r in rows:
        seg = "—" if r["segment"] is None else "{:.3f}-{:.3f}".format(*r["segment"])
        u0 = "—" if r["u0"] is None else f"{r['u0'] * 1e3:.0f}"
        name = f"{Path(r['file']).name}:{r['trial_id']}"
        print(
            f"{name:<40} {r['status']:<12} {seg:<13} {u0:>5} {r['route'] or '—':<11} "
            f"{_cells(r['Q_rel']):<27} {_cells(r['R_rel']):<22} {r['inverse_status'] or '—'}"
        )
        if r["status"] == "error":
            print(f"  reason: {r['reason']}")


def _print_pooled(pooled: dict) -> None:
    print(
        f"\npooled controller ({pooled['n_segments']} segments, {pooled['duration_s']:.2f} s): "
        f"{pooled['status']} — {pooled.get('reason', '')}"
    )
    if "Q_rel" not in pooled:
        return
    ci = pooled.get("ci") or {}
    for label, key, names in (("Q̂ rel", "Q_rel", STATE_NAMES), ("R̂ rel", "R_rel", INPUT_NAMES)):
        lo, hi = ci.get(f"{key}_lo"), ci.get(f"{key}_hi")
        cells = [
            f"{n} {v:.3f}" + ("" if lo is None else f" [{a:.3f}, {b:.3f}]")
            for n, v, a, b in zip(names, pooled[key], lo or pooled[key], hi or pooled[key],
                                  strict=True)
        ]  # fmt: skip
        print(f"  {label} (90% interval): " + "; ".join(cells))
    print(f"  K̂ relative SD (Cramér–Rao): {_fmt(pooled.get('K_rel_sd'))}")
    if "K_error" in pooled:
        print(f"  ‖K̂−K_true‖/‖K_true‖: {_fmt(pooled['K_error'])}")
    hier = pooled.get("hierarchical")
    if hier:
        if hier.get("status") != "ok":
            print(f"  hierarchical: {hier.get('status')} — {hier.get('reason', '')}")
            return
        print(
            f"  hierarchical (each trial shrunk toward the pool; between-trial SD of the "
            f"log-weights τ = {hier['tau']:.3f}):"
        )
        for row in hier["trials"]:
            if "Q_rel" not in row:
                print(f"    {row['trial_id']}: {row['status']}")
                continue
            q = ", ".join(f"{n} {v:.3f}" for n, v in zip(STATE_NAMES, row["Q_rel"], strict=True))
            r = ", ".join(f"{n} {v:.3f}" for n, v in zip(INPUT_NAMES, row["R_rel"], strict=True))
            err = f"; ‖K̂−K_true‖/‖K_true‖ {_fmt(row['K_error'])}" if "K_error" in row else ""
            print(f"    {row['trial_id']}: Q̂ rel {q}; R̂ rel {r}{err}")
