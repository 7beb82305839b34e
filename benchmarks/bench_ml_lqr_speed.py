"""How long the structured (ML-LQR) estimate takes: cold, warm-started from the previous
crop, pooled; beside today's other routes in the same run.

Run:  python benchmarks/bench_ml_lqr_speed.py [--trials 4] [--seed 3] [--steps 5]
      [--pool-segments 12]

Synthetic trials at the default tracking noise (×1), a 0.3 s crop of each straight window.
Per trial: the cold fit (trial switch: both starts, noise stage, refinement), then
``--steps`` crops each moved by 1 ms and warm-started from the previous crop's parameters
(a crop drag), and, as the baseline in the same run, the direct route with its inverse-LQR
SDP (the fast stages plus the approximate inverse when K̂ has no exact weights). Then one
pooled fit over all crops (``--pool-segments N``: over N crops, from further trials that
get only their cold fit, which counts in the cold median). Medians; the machine's load is
printed because these 2-core machines are shared, and beside each wall-clock figure the
process's CPU time (the numerics run on one BLAS thread; the CPU time is less affected by
the other processes than the wall-clock time, though not immune: it still grows with the
load through the shared caches).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.population import pooled_estimate
from oidviz.synth import SynthConfig, generate_trial


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument(
        "--pool-segments",
        type=int,
        default=0,
        help="pool this many crops (default: one per trial); trials beyond --trials get "
        "their cold fit only",
    )
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_ml_lqr_speed.py {' '.join(sys.argv[1:])}")
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
    cfg = SynthConfig(straight_fraction=1.0, straight_wingbeats=(57, 70))
    base = AnalysisSettings(noise_budget=False)
    cold, warm, direct, pairs = [], [], [], []
    cold_cpu, warm_cpu = [], []
    for i in range(max(args.trials, args.pool_segments)):
        prep = prepare_trial(generate_trial(args.seed, i, cfg, straight=True))
        seg = analyze(prep, base.replace(route="direct"), inverse=False).segment
        a = seg[0]
        s = base.replace(crop=(a, a + 0.3))
        tic, cpu = time.perf_counter(), time.process_time()
        res = analyze(prep, s)
        cold.append(time.perf_counter() - tic)
        cold_cpu.append(time.process_time() - cpu)
        pairs.append((prep, res))
        if i >= args.trials:  # a further crop for the pool: its cold fit only
            print(f"  trial {i}: cold {cold[-1]:.2f} s (K̂ error {res.K_error:.3f})", flush=True)
            continue
        theta = res.ml.theta
        for k in range(1, args.steps + 1):
            sk = base.replace(crop=(a + 1e-3 * k, a + 0.3 + 1e-3 * k))
            tic, cpu = time.perf_counter(), time.process_time()
            rk = analyze(prep, sk, warm_start=theta)
            warm.append(time.perf_counter() - tic)
            warm_cpu.append(time.process_time() - cpu)
            theta = rk.ml.theta if rk.ml is not None else theta
        tic = time.perf_counter()
        analyze(prep, s.replace(route="direct"))
        direct.append(time.perf_counter() - tic)
        print(
            f"  trial {i}: cold {cold[-1]:.2f} s (K̂ error {res.K_error:.3f}), warm median "
            f"{statistics.median(warm[-args.steps :]) * 1e3:.0f} ms, direct route + SDP "
            f"{direct[-1] * 1e3:.0f} ms",
            flush=True,
        )
    tic, cpu = time.perf_counter(), time.process_time()
    pooled = pooled_estimate(pairs)
    t_pool, cpu_pool = time.perf_counter() - tic, time.process_time() - cpu
    med = statistics.median
    print(
        f"\nML-LQR cold fit of a 0.3 s crop, {len(cold)} trials: median {med(cold):.2f} s "
        f"(max {max(cold):.2f} s; the issue's prototype: 38 s); CPU median {med(cold_cpu):.2f} s"
    )
    print(f"ML-LQR warm-started, 1 ms crop steps: median {med(warm) * 1e3:.0f} ms "
          f"(p95 {np.percentile(warm, 95) * 1e3:.0f} ms); "
          f"CPU median {med(warm_cpu) * 1e3:.0f} ms")  # fmt: skip
    print(f"direct route + inverse-LQR SDP, same crops: median {med(direct) * 1e3:.0f} ms")
    print(f"ratio cold ML-LQR / direct route: {med(cold) / med(direct):.1f}")
    print(
        f"pooled fit over {pooled['n_segments']} crops ({pooled['duration_s']:.2f} s of flight): "
        f"{t_pool:.1f} s (CPU {cpu_pool:.1f} s), K̂ error {pooled.get('K_error', float('nan')):.3f}"
    )
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
