"""What BLAS threads cost oidviz's small-matrix numerics (the reason for ``oidviz.blas``).

Run:  python benchmarks/bench_blas_threads.py [--repeats 3] [--expm 200]

In one run, alternating so that both see the same machine load: ``scipy.linalg.expm`` of
6 × 6, 11 × 11 and 24 × 24 matrices (the micro-quadrotor's ZOH block, and the insect
ML-LQR model's augmented state) and ``oidviz.microquad.run_microquad(noise=0.01)`` (the
micro-quadrotor tab's computation), each with the BLAS libraries' default thread count
(the baseline) and with one thread (:func:`oidviz.blas.one_blas_thread`). Prints medians and
the ratio one-thread / default, and checks that both give the same Q̂/R̂.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_info

from oidviz.blas import one_blas_thread


def _timed(fn, single: bool) -> float:
    tic = time.perf_counter()
    if single:
        with one_blas_thread():
            fn()
    else:
        fn()
    return time.perf_counter() - tic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--expm", type=int, default=200, help="expm calls per timing")
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_blas_threads.py {' '.join(sys.argv[1:])}")
    print(f"load average at start: {os.getloadavg()[0]:.2f}, cores: {os.cpu_count()}")
    libs = [(i["internal_api"], i["num_threads"]) for i in threadpool_info()]
    print(f"BLAS libraries (default threads): {libs}")
    rng = np.random.default_rng(0)
    for n in (6, 11, 24):
        M = 0.01 * rng.standard_normal((n, n))

        def run(M=M):
            for _ in range(args.expm):
                sla.expm(M)

        t = {False: [], True: []}
        for _ in range(args.repeats):
            for single in (False, True):
                t[single].append(_timed(run, single) / args.expm)
        d, s = statistics.median(t[False]), statistics.median(t[True])
        print(
            f"expm {n:2d}x{n:<2d}: default {1e6 * d:8.0f} us, one thread {1e6 * s:6.0f} us, "
            f"ratio {s / d:.3f}"
        )
    from oidviz.microquad import run_microquad

    unwrapped = run_microquad.__wrapped__  # without its own one-thread limit
    unwrapped(0.01, 0)  # imports, cvxpy's first compile
    t = {False: [], True: []}
    answers = {}
    for _ in range(args.repeats):
        for single in (False, True):
            out = {}
            t[single].append(_timed(lambda out=out: out.update(c=unwrapped(0.01, 1)), single))
            answers[single] = out["c"].to_dict()["QR_hat"]
    d, s = statistics.median(t[False]), statistics.median(t[True])
    same = np.allclose(answers[False], answers[True], rtol=1e-9, atol=0)
    print(
        f"run_microquad(noise=0.01): default {d:.2f} s, one thread {s:.2f} s, ratio {s / d:.3f}"
        f" (medians of {args.repeats}); same Q̂/R̂: {same}"
    )
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
