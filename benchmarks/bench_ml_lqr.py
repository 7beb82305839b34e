"""Structured OID (ML-LQR) against the paper's route and the direct regression, on synthetic
trials with a known controller (the truth only scores).

Run:  python benchmarks/bench_ml_lqr.py [--trials 12] [--seed 3] [--pool 8]

Every trial has a straight window of 57–70 wingbeats (≈ 0.30–0.37 s); the default analysis
(paper criteria, matched filter, Eq 26 plant). Per cell (tracking-noise scale × body-error
correlation time): median and worst ‖K̂ − K_true‖_F / ‖K_true‖_F of each route; the ML-LQR
median error over its own Cramér–Rao floor (the fitted model's relative SD of K̂); the error
of the weight shares — the u/w split ``Q_u / (Q_u + Q_w)`` and the largest |R̂_rel − R_rel|;
how many fits were flagged and how many unflagged ones lie beyond twice their floor
("bad ok"); the coverage of the 90 % intervals (relative Q̂, R̂ diagonals
and K̂ entries, all pooled); the median fit time. Then pooled fits over the first
``--pool`` segments of the ×0.5 and ×1 cells: shared noise levels, per-segment noise levels,
and the hierarchical per-trial estimates against the individual fits.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from bench_insect_routes import med, worst  # same folder: run as a script

from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.population import pooled_estimate
from oidviz.synth import SynthConfig, generate_trial
from oidviz.synth.dhydei import Q_TRUE, R_TRUE

LONG = (57, 70)
QT, RT = np.diag(Q_TRUE), np.diag(R_TRUE)


def cell(seed, n, scale, tau):
    cfg = SynthConfig(
        straight_fraction=1.0,
        tracking_noise_scale=scale,
        tracking_tau_body_s=tau,
        straight_wingbeats=LONG,
    )
    out = []
    for i in range(n):
        trial = generate_trial(seed, i, cfg, straight=True)
        prep = prepare_trial(trial)
        tic = time.perf_counter()
        res = analyze(prep, AnalysisSettings(noise_budget=False))
        out.append((prep, res, time.perf_counter() - tic))
    return out


def shares(res):
    q, r = res.relative_weights()
    split = q[0] / (q[0] + q[1])
    split_t = QT[0] / (QT[0] + QT[1])
    return abs(split - split_t), float(np.max(np.abs(r - RT / RT.sum())))


def covered(res):
    """Truth inside the 90 % intervals: relative Q, R diagonals and K entries."""
    ci = res.ci
    if "Q_rel_lo" not in ci:
        return []
    qt, rt = QT / QT.sum(), RT / RT.sum()
    Kt = res.K_true
    hits = []
    for key, truth in (("Q_rel", qt), ("R_rel", rt), ("K", Kt.ravel())):
        lo, hi = np.ravel(ci[f"{key}_lo"]), np.ravel(ci[f"{key}_hi"])
        hits += list((lo <= truth) & (truth <= hi))
    return hits


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--pool", type=int, default=8)
    ap.add_argument(
        "--cells",
        default="0:25,0.5:25,1:25,2:25,1:2,1:100",
        help="noise scale:tau ms pairs (default: the full table)",
    )
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_ml_lqr.py {' '.join(sys.argv[1:])}")
    t0 = time.perf_counter()
    print(
        f"{'noise':<6}{'tau ms':>7}{'n':>3}{'ML med':>8}{'worst':>8}{'÷floor':>7}"
        f"{'direct':>8}{'worst':>7}{'paper':>7}{'u/w split':>10}{'R̂ rel':>7}"
        f"{'flag':>6}{'bad ok':>7}{'cover90':>8}{'fit s':>7}"
    )
    keep, groups = {}, {}
    cells = [tuple(float(v) for v in c.split(":")) for c in args.cells.split(",")]
    for scale, tau in ((a, b / 1e3) for a, b in cells):
        rows = cell(args.seed, args.trials, scale, tau)
        keep[(scale, tau)] = rows
        res = [r for _, r, _ in rows if r.K_hat is not None and r.route == "ml_lqr"]
        e_ml = [r.K_error for r in res]
        ratio = [r.K_error / r.ml.K_rel_sd for r in res if np.isfinite(r.ml.K_rel_sd)]
        sh = [shares(r) for r in res]
        cov = sum((covered(r) for r in res), [])
        print(
            f"×{scale:<5g}{tau * 1e3:>7g}{len(res):>3}{med(e_ml):>8.3f}{worst(e_ml):>8.2f}"
            f"{med(ratio):>7.2f}{med([r.K_error_direct for r in res]):>8.3f}"
            f"{worst([r.K_error_direct for r in res]):>7.2f}"
            f"{med([r.K_error_closed_loop for r in res]):>7.2f}"
            f"{med([s[0] for s in sh]):>10.3f}{med([s[1] for s in sh]):>7.3f}"
            f"{sum(r.status == 'flagged' for r in res):>4}/{len(res):<2}"
            f"{sum(r.status == 'ok' and r.K_error > 2 * r.ml.K_rel_sd for r in res):>5}  "
            f"{(np.mean(cov) if cov else float('nan')):>7.2f}"
            f"{med([dt for *_, dt in rows]):>7.1f}",
            flush=True,
        )
        groups[(scale, tau)] = [covered(r) for r in res]
    print("\ncoverage of the 90 % intervals by entry (Q̂ rel u w q θ | R̂ rel Φ β_c φ_off | K̂):")
    for (scale, tau), hits in groups.items():
        hits = np.array([h for h in hits if len(h) == 19], float)
        if hits.size:
            c = hits.mean(axis=0)
            print(
                f"  ×{scale:g} {tau * 1e3:g} ms, {len(hits)} segments: "
                + " ".join(f"{v:.2f}" for v in c[:4]) + " | "
                + " ".join(f"{v:.2f}" for v in c[4:7]) + " | "
                + " ".join(f"{v:.2f}" for v in c[7:])
            )  # fmt: skip
    if args.pool > 0:
        print(f"\npooled over the first {args.pool} segments (one controller)")
        for scale in (0.5, 1.0):
            if (scale, 0.025) not in keep:
                continue
            rows = keep[(scale, 0.025)][: args.pool]
            indiv = [r.K_error for _, r, _ in rows if r.K_error is not None]
            for mode in ("shared", "per_segment"):
                tic = time.perf_counter()
                pooled = pooled_estimate(
                    [(p, r) for p, r, _ in rows], noise=mode, hierarchical=mode == "per_segment"
                )
                dt = time.perf_counter() - tic
                q, r = np.array(pooled["Q_rel"]), np.array(pooled["R_rel"])
                split = abs(q[0] / (q[0] + q[1]) - QT[0] / (QT[0] + QT[1]))
                ke = pooled.get("K_error", float("nan"))
                extra = " (with the hierarchical refits)" if mode == "per_segment" else ""
                print(
                    f"×{scale:g}, {mode} noise: {pooled['n_segments']} segments, "
                    f"{pooled['duration_s']:.2f} s; K̂ error {ke:.3f} "
                    f"(CRB relative SD {pooled['K_rel_sd']:.3f}); u/w split error {split:.3f}; "
                    f"R̂ rel error {np.max(np.abs(r - RT / RT.sum())):.3f}; {pooled['status']}; "
                    f"{dt:.1f} s{extra}",
                    flush=True,
                )
                hier = pooled.get("hierarchical", {})
                if hier.get("trials"):
                    errs = [t["K_error"] for t in hier["trials"] if "K_error" in t]
                    print(
                        f"    hierarchical (tau {hier['tau']:.2f}): per-trial K̂ error median "
                        f"{med(errs):.3f} (worst {worst(errs):.2f}) vs individual fits "
                        f"{med(indiv):.3f} ({worst(indiv):.2f})",
                        flush=True,
                    )
    print(f"\n{args.trials} trials per row, seed {args.seed}; {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
