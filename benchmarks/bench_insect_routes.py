"""How well each route recovers K_true: median ‖K̂ − K_true‖_F/‖K_true‖_F on synthetic trials.

Run:  python benchmarks/bench_insect_routes.py [--trials 8] [--seed 3]

Against the tracking-noise scale (×0, ×0.5, ×1, ×2; the generator's one factor on all
tracking noise) with the default analysis, and against segment length (the accepted
segment cropped to its first 0.1, 0.2, 0.3 s) at the default noise. Every trial has a
straight segment (``straight_fraction = 1``); ground truth is used only to score.
Routes: "direct" (regress inputs on states) and "closed_loop" (identify A_cl, Eq 7).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.synth import SynthConfig, generate_trial


def med(v):
    v = [x for x in v if x is not None]
    return statistics.median(v) if v else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"command: python {' '.join(sys.argv)}")
    t0 = time.perf_counter()
    print(f"{'noise scale':<12}{'n':>4}{'direct':>10}{'closed_loop':>13}{'optimal':>9}")
    preps_default = None
    for scale in (0.0, 0.5, 1.0, 2.0):
        cfg = SynthConfig(straight_fraction=1.0, tracking_noise_scale=scale)
        preps = [
            prepare_trial(generate_trial(args.seed, i, cfg, straight=True))
            for i in range(args.trials)
        ]
        if scale == 1.0:
            preps_default = preps
        res = [analyze(p) for p in preps]
        ok = [r for r in res if r.K_hat is not None]
        print(
            f"×{scale:<11g}{len(ok):>4}{med([r.K_error_direct for r in ok]):>10.3f}"
            f"{med([r.K_error_closed_loop for r in ok]):>13.3f}"
            f"{sum(r.status == 'ok' for r in res):>9}"
        )
    print(f"\n{'segment s':<12}{'n':>4}{'direct':>10}{'closed_loop':>13}   (noise ×1)")
    for length in (0.1, 0.2, 0.3):
        errs_d, errs_c = [], []
        for p in preps_default:
            base = analyze(p)
            if base.segment is None or base.segment[1] - base.segment[0] < length:
                continue
            r = analyze(p, AnalysisSettings(crop=(base.segment[0], base.segment[0] + length)))
            errs_d.append(r.K_error_direct)
            errs_c.append(r.K_error_closed_loop)
        print(f"{length:<12g}{len(errs_d):>4}{med(errs_d):>10.3f}{med(errs_c):>13.3f}")
    print(
        f"\n{args.trials} trials per noise scale, seed {args.seed}; "
        f"{time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
