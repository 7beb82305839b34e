"""Micro-quadrotor: the structured estimate (ML-LQR, output error over the LQR family)
beside the paper's OID chain (output-error identification of A_cl, Eq 7, SDP), same data.

Run:  python benchmarks/bench_microquad_ml.py [--seeds 10] [--noise 0.01]

Per seed: Eq 21 simulated with the Fig 7 reference, states measured with white noise of
``--noise`` × each state's SD (oidviz.microquad.run_microquad); both estimators on the same
samples. Prints the mean Q̂/R̂ error of each (the paper's figure: 2.1 %, Sect 5.4.1), how
often the ML-LQR 90 % intervals contain the design weights, and wall times (medians and
their ratio; the load average is printed because these 2-core machines are shared).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from oidviz.control import position_tracking_E
from oidviz.microquad import PAPER, run_microquad
from oidviz.ml_lqr.output_error import fit_lqr_output_error
from oidviz.plants import microquad_position


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--noise", type=float, default=0.01)
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_microquad_ml.py {' '.join(sys.argv[1:])}")
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
    plant = microquad_position()
    E = position_tracking_E(plant.n)
    e_oid, e_ml, t_oid, t_ml, covered = [], [], [], [], []
    for seed in range(args.seeds):
        tic = time.perf_counter()
        case = run_microquad(noise=args.noise, seed=seed)
        t_oid.append(time.perf_counter() - tic)
        tic = time.perf_counter()
        ml = fit_lqr_output_error(plant.A, plant.B, E, case.t, case.x_meas, case.r)
        t_ml.append(time.perf_counter() - tic)
        eo = case.QR_error_pct
        em = 100 * np.abs(ml.QR_rel - case.QR_design) / case.QR_design
        e_oid.append(np.nan if eo is None else float(eo.mean()))
        e_ml.append(float(em.mean()))
        inside = (ml.QR_lo <= case.QR_design) & (case.QR_design <= ml.QR_hi)
        covered.append(inside)
        print(
            f"  seed {seed}: OID mean Q̂/R̂ error {e_oid[-1]:.2f} % ({t_oid[-1]:.1f} s), "
            f"ML-LQR {e_ml[-1]:.2f} % ({t_ml[-1]:.1f} s, {ml.n_sim} simulations), "
            f"intervals contain the design {int(inside.sum())}/5",
            flush=True,
        )
    cov = np.array(covered)
    print(
        f"\nmean Q̂/R̂ error over {args.seeds} seeds at {100 * args.noise:g} % noise: "
        f"OID chain {np.nanmean(e_oid):.2f} %, ML-LQR {np.mean(e_ml):.2f} % "
        f"(paper, OID: {PAPER['QR_mean_error_pct']} %)"
    )
    print(f"ML-LQR 90 % intervals contain the design weight: {cov.mean():.2f} of {cov.size}")
    mo, mm = statistics.median(t_oid), statistics.median(t_ml)
    print(f"median time: OID chain {mo:.1f} s, ML-LQR {mm:.1f} s, ratio ML/OID {mm / mo:.2f}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
