"""Benchmark: wing kinematics of the paper's whole tracked data volume.

Target: 459,303 frames (the paper's tracked total, Faruque et al. 2018 Sect 5.5) with both
wings through :func:`oidviz.kinematics.wing_kinematics` in < 1 s and < 1 GiB peak memory,
median of 5.

Data: synthetic, 7500 fps, the reference wingbeat shape (:mod:`oidviz.wingbeat_reference`) at
188.7 Hz with slowly modulated amplitude, bias and stroke plane, plus white tracking noise of
the RMS of Fontaine et al. 2009, J Exp Biol 212:1307 (stroke 3.3, deviation 2.1, rotation
8.8 deg).

Measured in the same run, for comparison:

* the whole pipeline on one 459,303-frame record and on 92 trials of ~4,992 frames (the
  paper's 92 sequences; per-trial frequency detection);
* baseline A -- the moving-window stroke-plane fit written the obvious way, one
  ``np.linalg.eigh`` per frame in a Python loop (timed on 5,000 frames, scaled linearly);
* baseline B -- the same fit vectorised with ``np.linalg.eigh`` on all stacked 3x3 window
  matrices (the moments from the same cumulative sums).

Run:  python benchmarks/bench_wing_kinematics.py [--frames N] [--repeats R]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc

import numpy as np

from oidviz import kinematics as kin
from oidviz.filters import centred_window_integral
from oidviz.wingbeat_reference import reference_wingbeat

FS = 7500.0
F_WB = 188.7
DEG = np.pi / 180
PAPER_FRAMES = 459_303
PAPER_TRIALS = 92


def make_data(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    phase = (F_WB * t) % 1.0
    phi, theta, alpha = reference_wingbeat(phase)
    out = {}
    for side, k in (("left", 1.0), ("right", -1.0)):
        mod = np.sin(2 * np.pi * 3.0 * t + k)
        ph = (1 + 0.05 * mod) * phi + 2 * DEG * mod
        beta = kin.BETA_DEFAULT + 3 * DEG * np.sin(2 * np.pi * 2.0 * t + k)
        noise = rng.normal(0, 1, (n, 3)) * np.array([3.3, 2.1, 8.8]) * DEG
        out[side] = kin.wing_angles_to_quat(
            ph + noise[:, 0], theta + noise[:, 1], alpha + noise[:, 2], side, beta=beta
        )
    q_body = np.tile([np.cos(-47.5 * DEG / 2), 0, np.sin(-47.5 * DEG / 2), 0], (n, 1))
    valid = np.ones(n, bool)
    return q_body, out["left"], out["right"], valid


def timed(fn, repeats: int):
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus)), walls


def baseline_loop(tip: np.ndarray, frames: int) -> float:
    """Seconds per frame of the per-frame eigh loop (one wing)."""
    h = int(round(FS / F_WB / 2))
    idx = np.arange(h, h + frames)
    t0 = time.perf_counter()
    for i in idx:
        p = tip[i - h : i + h + 1]
        _, vec = np.linalg.eigh(p.T @ p / p.shape[0])
        _ = vec[:, 0]
    return (time.perf_counter() - t0) / frames


def baseline_eigh(tip: np.ndarray) -> None:
    x, y, z = tip.T
    s = centred_window_integral(
        np.column_stack([x * x, x * y, x * z, y * y, y * z, z * z]), FS / F_WB / 2
    )
    c = np.empty((tip.shape[0], 3, 3))
    c[:, 0, 0], c[:, 0, 1], c[:, 0, 2] = s[:, 0], s[:, 1], s[:, 2]
    c[:, 1, 1], c[:, 1, 2], c[:, 2, 2] = s[:, 3], s[:, 4], s[:, 5]
    c[:, 1, 0], c[:, 2, 0], c[:, 2, 1] = s[:, 1], s[:, 2], s[:, 4]
    np.linalg.eigh(c)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=PAPER_FRAMES)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    n = args.frames
    print("command:", " ".join([os.path.basename(sys.executable)] + sys.argv))
    print(
        f"numpy {np.__version__}, {os.cpu_count()} CPUs, load average before "
        f"{os.getloadavg()[0]:.2f}"
    )
    q_body, ql, qr, valid = make_data(n)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    def run():
        return kin.wing_kinematics(FS, q_body, ql, qr, valid)

    w0, c0 = time.perf_counter(), time.process_time()
    res = run()  # warm-up: first-touch page faults and the scipy.signal import
    cold = (time.perf_counter() - w0, time.process_time() - c0)
    wall, cpu, walls = timed(run, args.repeats)
    tracemalloc.start()
    run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    d = res.defined
    print(
        f"\nwing_kinematics, one record of {n:,} frames, both wings "
        f"(status {res.status}, f = {res.f_wingbeat:.3f} Hz):"
    )
    print(
        f"  median of {args.repeats}: wall {wall:.3f} s, CPU {cpu:.3f} s "
        f"(walls: {', '.join(f'{w:.3f}' for w in walls)})"
    )
    print(f"  first (cold) call: wall {cold[0]:.3f} s, CPU {cold[1]:.3f} s (not in the median)")
    print(
        f"  peak memory allocated during one call (tracemalloc): {peak / 2**20:.0f} MiB; "
        f"process max RSS {rss1:.0f} MiB (inputs and interpreter: {rss0:.0f} MiB)"
    )
    print(
        f"  defined frames {d.mean() * 100:.2f}%; mean Phi {np.rad2deg(res.Phi_mean):.2f} deg, "
        f"beta_c {np.rad2deg(res.beta_c_mean):.2f} deg, phi_off "
        f"{np.rad2deg(res.phi_off_mean):.2f} deg"
    )

    # per-trial: the paper's 92 sequences
    bounds = np.linspace(0, n, PAPER_TRIALS + 1).astype(int)

    def run_trials():
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            kin.wing_kinematics(FS, q_body[a:b], ql[a:b], qr[a:b], valid[a:b])

    run_trials()
    wall_t, cpu_t, _ = timed(run_trials, args.repeats)
    print(
        f"\n{PAPER_TRIALS} trials of ~{n // PAPER_TRIALS:,} frames ({n:,} in all), "
        f"per-trial frequency detection:"
    )
    print(f"  median of {args.repeats}: wall {wall_t:.3f} s, CPU {cpu_t:.3f} s")

    # baselines for the stroke-plane fit alone (one wing -> x2)
    tip = kin.wing_tip_body(ql, "left")
    per_frame = baseline_loop(tip, min(5000, n - 100))
    loop_total = per_frame * n * 2
    wall_b, _, _ = timed(lambda: baseline_eigh(tip), 3)
    fit_wall, _, _ = timed(lambda: kin.fit_stroke_plane(tip, FS, F_WB), args.repeats)
    print("\nstroke-plane fit only (both wings = 2 x one wing):")
    print(f"  oidviz fit_stroke_plane: {2 * fit_wall:.3f} s")
    print(
        f"  baseline A, per-frame eigh loop: {loop_total:.1f} s (extrapolated from 5,000 "
        f"frames) -> ratio {loop_total / (2 * fit_wall):.0f}x"
    )
    print(
        f"  baseline B, stacked np.linalg.eigh: {2 * wall_b:.3f} s -> ratio "
        f"{wall_b / fit_wall:.1f}x"
    )
    ok_t = wall < 1.0
    ok_m = peak < 2**30
    print(
        f"\ntarget < 1 s wall: {'met' if ok_t else 'NOT met'} ({wall:.3f} s; CPU {cpu:.3f} s); "
        f"< 1 GiB: {'met' if ok_m else 'NOT met'} ({peak / 2**20:.0f} MiB); load average "
        f"after {os.getloadavg()[0]:.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
