"""``oidviz analyze``: per-trial insect OID and the population summary (Sect 5.2.2–5.4.2)."""

from __future__ import annotations

import json
import math

import numpy as np

from oidviz.insect import (
    INPUT_NAMES,
    ROUTES,
    STATE_NAMES,
    AnalysisSettings,
    analyze,
    analyze_trial,
    population_summary,
    prepare_trial,
)
from oidviz.inverse import OBJECTIVES
from oidviz.jsonsafe import json_safe
from oidviz.population import pooled_estimate
from oidviz.segments import SegmentCriteria


def register(sub) -> None:
    p = sub.add_parser(
        "analyze",
        help="straight-flight segments, K̂ and Q̂/R̂ for every insect trial",
        description="For each trial of DATASET (default: the shipped synthetic D. hydei set): "
        "body and wing kinematics from the raw poses, straight-flight segment (paper Sect 4.2 "
        "criteria), matched filter, K̂ by the chosen route, inverse LQR; then the population "
        "table of relative Q̂ and R̂ diagonal weights against u0 (Fig 15).",
    )
    p.add_argument("dataset", nargs="?", help="HDF5 dataset (default: the shipped one)")
    p.add_argument("--trial", action="append", help="analyse only this trial id (repeatable)")
    p.add_argument("--json", action="store_true", help="print a JSON list of per-trial objects")
    p.add_argument(
        "--route",
        choices=ROUTES,
        default="ml_lqr",
        help="which K̂ is reported: ml_lqr estimates the LQR weights directly (structured "
        "OID, default); direct and closed_loop are free gains inverted by the SDP (both are "
        "always computed, with the SDP's verdict)",
    )
    p.add_argument("--plant", default="eq26", help="eq26, quasi_steady, or a JSON/TOML plant file")
    p.add_argument("--objective", choices=OBJECTIVES, default="max_diagonal")
    p.add_argument("--filter", choices=("matched", "butterworth", "none"), default="matched")
    p.add_argument("--pitch-tol-deg", type=float, default=12.0)
    p.add_argument("--speed-tol", type=float, default=0.10, help="fraction of u0")
    p.add_argument("--yaw-rate-max-deg-s", type=float, default=650.0)
    p.add_argument("--min-wingbeats", type=float, default=20.0)
    p.add_argument(
        "--bootstrap",
        type=int,
        default=100,
        help="wingbeat-block bootstrap resamples for 95%% intervals of K̂ and of the relative "
        "Q̂/R̂ weights (default 100; 0 = off)",
    )
    p.add_argument(
        "--pool",
        action="store_true",
        help="also fit one controller to all analysed segments (structured OID, shared "
        "weights and noise levels); with --json the output is {trials, pooled}",
    )
    p.add_argument(
        "--no-noise-budget",
        action="store_true",
        help="skip the tracking-noise share estimate (oidviz.noise_budget)",
    )
    p.set_defaults(func=run)


def _fmt(v, spec="{:.3g}"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return spec.format(v)


def run(args) -> int:
    from oidviz.io import DatasetFile, default_dataset_path

    path = args.dataset or default_dataset_path()
    ds = DatasetFile(path)
    ids = [s["trial_id"] for s in ds.summary()]
    if args.trial:
        missing = sorted(set(args.trial) - set(ids))
        if missing:
            raise ValueError(f"--trial: {missing} not in {path} (has {len(ids)} trials)")
        ids = [i for i in ids if i in set(args.trial)]
    settings = AnalysisSettings(
        criteria=SegmentCriteria.from_degrees(
            args.pitch_tol_deg, args.speed_tol, args.yaw_rate_max_deg_s, args.min_wingbeats
        ),
        filter_kind=args.filter,
        plant=args.plant,
        route=args.route,
        objective=args.objective,
        bootstrap=args.bootstrap,
        noise_budget=not args.no_noise_budget,
    )
    preps, results = [], []
    for i in ids:
        trial = ds.load(i)
        try:
            prep = prepare_trial(trial)
        except Exception:  # a failed preparation is a status (analyze_trial says which)
            results.append(analyze_trial(trial, settings))
            continue
        preps.append(prep)
        results.append(analyze(prep, settings))
    pop = population_summary(results)
    pooled = None
    if args.pool:
        by_id = {p.trial.trial_id: p for p in preps}
        pooled = pooled_estimate(
            [(by_id[r.trial_id], r) for r in results if r.trial_id in by_id], args.plant
        )
    if args.json:
        rows = [r.to_dict() for r in results]
        doc = rows if pooled is None else {"trials": rows, "pooled": json_safe(pooled)}
        print(json.dumps(doc, indent=1, allow_nan=False))
        return 0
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
    print(
        f"{'trial':<22}{'u0 mm/s':>8}  "
        + "".join(f"{s:>8}" for s in STATE_NAMES)
        + "  "
        + "".join(f"{s:>9}" for s in INPUT_NAMES)
        + "  status"
    )
    for row in pop["rows"]:
        print(
            f"{row['trial']:<22}{row['u0'] * 1e3:>8.0f}  "
            + "".join(f"{v:>8.3f}" for v in row["Q_rel"])
            + "  "
            + "".join(f"{v:>9.3f}" for v in row["R_rel"])
            + f"  {row['inverse_status']}"
        )
        ci = row.get("ci") or {}
        if ci.get("level") == 0.90:  # the ml_lqr route's Cramér–Rao intervals
            label = "  90% interval (CRB)"
        else:
            label = "  95% interval" + ("" if row.get("route") == "direct" else " (direct route)")
        if "Q_rel_lo" in ci:
            print(
                f"{label:<30}"
                + "".join(
                    f"{f'{a:.2f}-{b:.2f}':>8}"
                    for a, b in zip(ci["Q_rel_lo"], ci["Q_rel_hi"], strict=True)
                )
                + "  "
                + "".join(
                    f"{f'{a:.2f}-{b:.2f}':>9}"
                    for a, b in zip(ci["R_rel_lo"], ci["R_rel_hi"], strict=True)
                )
                + (
                    f"  ({ci['n_optimal']} of {ci['n_resamples']} resamples with exact weights)"
                    if "n_optimal" in ci
                    else ""
                )
            )
        elif ci.get("status") == "skipped":
            print(f"{label:<30}none: bootstrap skipped ({ci['reason']})")
        elif ci:
            print(f"{label:<30}none: {ci.get('n_optimal', 0)} resamples had exact weights")
    print(f"status counts: {pop['status_counts']}; largest Q̂ weight: {pop['largest_state_counts']}")
    if pooled is not None:
        _print_pooled(pooled)
    return 0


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
