"""Benchmark: generate the full 92-trial synthetic D. hydei set (issue 3: < 60 s, < 2 GiB).

Run:  /work/venv/bin/python benchmarks/bench_generate.py [--trials 92] [--seed 0] [--repeats 3]

Prints
* the median wall time of generating ONE trial (``--repeats`` runs), and of the same trial's
  longitudinal closed loop simulated by a plain per-frame Python loop (the baseline, measured
  in the same run) against the vectorised ``oidviz.control.simulate`` the generator uses;
* the wall time of generating all ``--trials`` trials and of saving them to HDF5, the file
  size, and the process's peak resident memory (``ru_maxrss``) at the end.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from oidviz.control import discretize, simulate
from oidviz.io import save_dataset
from oidviz.synth import SynthConfig, generate_dataset, generate_trial
from oidviz.synth.loop import true_loop


def _median(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=92)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    cfg = SynthConfig()
    print(f"command: {' '.join([Path(sys.executable).name] + sys.argv)}")

    generate_trial(args.seed, 0, cfg)  # warm-up (LQR design, imports)
    t_one = _median(lambda: generate_trial(args.seed, 0, cfg), args.repeats)

    loop = true_loop()
    n = cfg.n_frames + int(cfg.frame_rate)  # trial + 1 s burn-in, as the generator simulates
    t = np.arange(n) / cfg.frame_rate
    w = np.random.default_rng(0).standard_normal((n, loop.B_in.shape[1])) * 1e-2

    def python_loop():
        Phi, Gam = discretize(loop.A_cl, loop.B_in, 1 / cfg.frame_rate)
        x = np.zeros((n, 4))
        for k in range(n - 1):
            x[k + 1] = Phi @ x[k] + Gam @ w[k]
        return x

    dt = 1 / cfg.frame_rate
    t_py = _median(python_loop, args.repeats)
    t_ctl = _median(lambda: simulate(loop.A_cl, loop.B_in, t, w).x, args.repeats)
    t_gen = _median(lambda: loop.sim("in", dt, w), args.repeats)
    ref = python_loop()
    assert np.allclose(ref, simulate(loop.A_cl, loop.B_in, t, w).x, atol=1e-9)
    assert np.allclose(ref, loop.sim("in", dt, w), atol=1e-9)
    print(f"one trial ({cfg.n_frames} frames): median {t_one:.3f} s over {args.repeats} runs")
    print(
        f"closed-loop simulation of {n} steps (medians): per-frame Python loop (baseline) "
        f"{t_py * 1e3:.1f} ms; oidviz.control.simulate {t_ctl * 1e3:.1f} ms "
        f"(x{t_py / t_ctl:.1f}); generator's cached modal recursion {t_gen * 1e3:.1f} ms "
        f"(x{t_py / t_gen:.0f})"
    )

    t0 = time.perf_counter()
    trials = generate_dataset(args.trials, args.seed, cfg)
    t_all = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        p = save_dataset(Path(d) / "bench.h5", trials)
        t_save = time.perf_counter() - t0
        size = p.stat().st_size
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    n_str = sum(tr.ground_truth.straight_segments.shape[0] > 0 for tr in trials)
    print(
        f"{args.trials} trials: generate {t_all:.1f} s ({t_all / args.trials:.3f} s/trial), "
        f"save {t_save:.1f} s, file {size / 1e6:.0f} MB, {n_str} with a straight segment"
    )
    print(
        f"peak RSS {peak:.0f} MiB (limit 2048 MiB); time limit 60 s: "
        f"{'OK' if t_all < 60 and peak < 2048 else 'EXCEEDED'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
