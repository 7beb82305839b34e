"""How well each route recovers K_true, and what limits it (synthetic trials; truth only scores).

Run:  python benchmarks/bench_insect_routes.py [--trials 8] [--seed 3]

Every trial has a straight segment (``straight_fraction = 1``). Error = ‖K̂ − K_true‖_F /
‖K_true‖_F; routes "direct" (regress inputs on states) and "closed_loop" (identify A_cl,
Eq 7). Default analysis (matched filter, Eq 26 plant, max-diagonal inverse) on the direct route
(the structured ML-LQR route is benchmarked by benchmarks/bench_ml_lqr.py).

1. Against the tracking-noise scale (the generator's one factor on all tracking noise; ×1 =
   Fontaine et al. 2009 RMS errors) on straight windows of 57–70 wingbeats (≈ 0.30–0.37 s,
   the issue's "segments of ≥ 0.3 s"): median and worst error of each route, how many
   segments the better route gets within 10 %, how many give an optimal/approximate Q̂
   whose largest diagonal weight is on the same state as Q_true's (w), and the correlation
   of the matched-filtered measured inputs [Φ, β_c, φ_off] with the matched-filtered true
   inputs over the segment.
2. Identifiability floor on the same segments at ×1 and ×0: the direct regression with the
   TRUE states and inputs (matched-filtered like the data), with measured states but true
   inputs, and with true states but measured inputs. If the truth itself misses 10 %, no
   estimator on these data can meet it.
3. Against the correlation time of the body tracking error (×1; default 25 ms is the shortest
   consistent with the real tracker's frame-to-frame changes, i.e. the worst case).
4. Against segment length at ×1 (the accepted segment cropped to its first 0.1, 0.2, 0.3 s).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from oidviz.filters import apply_filter
from oidviz.insect import AnalysisSettings, _direct_gain, _rel_err, analyze, prepare_trial
from oidviz.synth import SynthConfig, generate_trial

LONG = (57, 70)  # wingbeats: ≈ 0.30–0.37 s at 188.7 Hz


def med(v):
    v = [x for x in v if x is not None and np.isfinite(x)]
    return statistics.median(v) if v else float("nan")


def worst(v):
    v = [x for x in v if x is not None and np.isfinite(x)]
    return max(v) if v else float("nan")


def run(seed, n, **cfg_kw):
    cfg = SynthConfig(straight_fraction=1.0, **cfg_kw)
    out = []
    for i in range(n):
        trial = generate_trial(seed, i, cfg, straight=True)
        prep = prepare_trial(trial)
        out.append((trial, prep, analyze(prep, AnalysisSettings(route="direct"))))
    return out


def segment_slice(prep, res):
    a, b = res.segment
    return slice(int(np.searchsorted(prep.t, a)), int(np.searchsorted(prep.t, b, side="right")))


def floors(trial, prep, res):
    """Direct-regression error with true/measured states and inputs on the analysed frames."""
    gt = trial.ground_truth
    spec = AnalysisSettings().filter_spec(prep.fs, prep.f_wingbeat)
    sl = segment_slice(prep, res)
    xt = apply_filter(spec, gt.x_true).y[sl]
    ut = apply_filter(spec, gt.u_true).y[sl]
    xm = apply_filter(spec, prep.x).y[sl]
    um = apply_filter(spec, prep.u).y[sl]
    ok = np.all(np.isfinite(xm), 1) & np.all(np.isfinite(um), 1)

    def err(x, u):
        x, u = x[ok], u[ok]
        return _rel_err(_direct_gain(x - x.mean(0), u - u.mean(0)), gt.K_true)

    cor = [
        float(np.corrcoef(um[ok, k], ut[ok, k])[0, 1]) if ok.sum() > 2 else float("nan")
        for k in range(3)
    ]
    return {"truth": err(xt, ut), "meas_x": err(xm, ut), "meas_u": err(xt, um), "cor": cor}


def largest_weight_matches(trial, res) -> bool:
    if res.Q_hat is None:
        return False
    return int(np.argmax(np.diag(res.Q_hat))) == int(np.argmax(np.diag(trial.ground_truth.Q_true)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_insect_routes.py {' '.join(sys.argv[1:])}")
    t0 = time.perf_counter()

    print(f"\n1. noise scale, straight windows {LONG[0]}–{LONG[1]} wingbeats")
    print(
        f"{'scale':<7}{'n':>3}{'len s':>7}{'direct':>8}{'worst':>7}{'cl_loop':>9}"
        f"{'≤10%':>6}{'argmaxQ':>9}{'opt/apx':>8}   corr Φ, β_c, φ_off"
    )
    by_scale = {}
    for scale in (0.0, 0.1, 0.25, 0.5, 1.0, 2.0):
        rows = run(args.seed, args.trials, tracking_noise_scale=scale, straight_wingbeats=LONG)
        by_scale[scale] = rows
        res = [r for _, _, r in rows if r.K_hat is not None]
        best = [min(r.K_error_direct, r.K_error_closed_loop or np.inf) for r in res]
        lens = [r.segment[1] - r.segment[0] for r in res]
        fl = [floors(tr, p, r) for tr, p, r in rows if r.K_hat is not None]
        cors = np.nanmedian([f["cor"] for f in fl], axis=0) if fl else [np.nan] * 3
        inv = sum(r.status in ("ok", "approximate") for r in res)
        print(
            f"×{scale:<6g}{len(res):>3}{med(lens):>7.3f}"
            f"{med([r.K_error_direct for r in res]):>8.3f}"
            f"{worst([r.K_error_direct for r in res]):>7.3f}"
            f"{med([r.K_error_closed_loop for r in res]):>9.3f}"
            f"{sum(b <= 0.10 for b in best):>4}/{len(res):<2}"
            f"{sum(largest_weight_matches(tr, r) for tr, _, r in rows):>6}/{len(rows):<2}"
            f"{inv:>6}/{len(res):<2}  " + ", ".join(f"{c:.2f}" for c in cors)
        )

    print("\n2. identifiability floor, direct regression on the same frames (median, worst)")
    print(f"{'scale':<7}{'true x,u':>16}{'meas x,true u':>18}{'true x,meas u':>18}{'pipeline':>16}")
    for scale in (0.0, 1.0):
        rows = [(tr, p, r) for tr, p, r in by_scale[scale] if r.K_hat is not None]
        fl = [floors(tr, p, r) for tr, p, r in rows]

        def mw(v):
            return f"{med(v):.3f} ({worst(v):.2f})"

        print(
            f"×{scale:<6g}{mw([f['truth'] for f in fl]):>16}{mw([f['meas_x'] for f in fl]):>18}"
            f"{mw([f['meas_u'] for f in fl]):>18}{mw([r.K_error_direct for *_, r in rows]):>16}"
        )

    print("\n3. body tracking-error correlation time, noise ×1, same windows")
    print(f"{'tau ms':<8}{'n':>3}{'direct':>8}{'worst':>7}{'≤10%':>6}{'argmaxQ':>9}")
    for tau in (0.025, 0.1, 0.4, 2.0):
        rows = run(args.seed, args.trials, tracking_tau_body_s=tau, straight_wingbeats=LONG)
        res = [r for _, _, r in rows if r.K_hat is not None]
        best = [min(r.K_error_direct, r.K_error_closed_loop or np.inf) for r in res]
        print(
            f"{tau * 1e3:<8g}{len(res):>3}{med([r.K_error_direct for r in res]):>8.3f}"
            f"{worst([r.K_error_direct for r in res]):>7.3f}"
            f"{sum(b <= 0.10 for b in best):>4}/{len(res):<2}"
            f"{sum(largest_weight_matches(tr, r) for tr, _, r in rows):>6}/{len(rows):<2}"
        )

    print("\n4. segment length, noise ×1 (crop of the accepted segment)")
    print(f"{'length s':<10}{'n':>3}{'direct':>8}{'cl_loop':>9}")
    for length in (0.1, 0.2, 0.3):
        errs_d, errs_c = [], []
        for _, p, base in by_scale[1.0]:
            if base.segment is None or base.segment[1] - base.segment[0] < length:
                continue
            r = analyze(
                p,
                AnalysisSettings(crop=(base.segment[0], base.segment[0] + length)),
                inverse=False,
            )
            errs_d.append(r.K_error_direct)
            errs_c.append(r.K_error_closed_loop)
        print(f"{length:<10g}{len(errs_d):>3}{med(errs_d):>8.3f}{med(errs_c):>9.3f}")
    print(f"\n{args.trials} trials per row, seed {args.seed}; {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
