"""Inverse-LQR solve times: DPP re-solve vs building the cvxpy problem afresh.

Run:  python benchmarks/bench_inverse.py [--repeats 30]

For the 5-state micro-quadrotor and the 4-state/3-input insect, in one run:
re-solve = ``InverseLQRProblem.solve`` on a problem built once (new parameter values,
no re-canonicalisation: cvxpy DPP); fresh = build the problem and solve it; and the
whole ``inverse_lqr`` call (necessary conditions, cached re-solve, verifying forward
LQR). Medians, and the ratio fresh / re-solve.

Then the approximate inverse of the paper's own K̂ (Eq 27 → Eq 7): the cold solve's time,
and how soon a cold solve running on another thread stops after its
``should_stop`` event is set 200 ms in (what the app relies on to abandon an
at-rest re-solve when the crop moves again); ratio against the full solve.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from oidviz.control import lqr
from oidviz.inverse import InverseLQRProblem, inverse_lqr
from oidviz.plants import drosophila_hydei, microquad_position


def cases():
    mq = microquad_position()
    K_mq, _ = lqr(mq.A, mq.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)  # Eq 19
    dh = drosophila_hydei()
    # A feasible insect gain: Bryson-style weights (1 cm/s, 1 cm/s, 1 rad/s, 0.1 rad; 5°).
    Qd = np.diag([1 / 0.01**2, 1 / 0.01**2, 1.0, 1 / 0.1**2])
    Rd = np.eye(3) / np.deg2rad(5) ** 2
    K_dh, _ = lqr(dh.A, dh.B, Qd, Rd)
    return {"microquad 5x1": (mq.A, mq.B, K_mq), "insect 4x3": (dh.A, dh.B, K_dh)}


def timeit(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args(argv)
    print(f"command: python {' '.join(sys.argv)}")
    print(
        f"{'case':<16}{'status':<10}{'re-solve ms':>12}{'fresh ms':>10}{'ratio':>8}"
        f"{'inverse_lqr ms':>16}{'clarabel ms':>13}"
    )
    for name, (A, B, K) in cases().items():
        n, p = B.shape
        res = inverse_lqr(A, B, K)
        prob = InverseLQRProblem(n, p)
        prob.solve(A, B, K)
        resolve = timeit(lambda A=A, B=B, K=K, prob=prob: prob.solve(A, B, K), args.repeats)

        def fresh(A=A, B=B, K=K, n=n, p=p):
            InverseLQRProblem(n, p).solve(A, B, K)

        fresh_t = timeit(fresh, max(5, args.repeats // 3))
        full = timeit(lambda A=A, B=B, K=K: inverse_lqr(A, B, K), args.repeats)
        r_med, f_med = statistics.median(resolve), statistics.median(fresh_t)
        solve_ms = 1e3 * (res.solver_stats.get("solve_time_s") or float("nan"))
        print(
            f"{name:<16}{res.status:<10}{1e3 * r_med:>12.2f}{1e3 * f_med:>10.2f}"
            f"{f_med / r_med:>8.1f}{1e3 * statistics.median(full):>16.2f}{solve_ms:>13.2f}"
        )
    print("Medians over --repeats runs (fresh: repeats/3, at least 5).")
    bench_cancel(max(3, args.repeats // 10))
    return 0


def bench_cancel(repeats: int) -> None:
    import threading

    from oidviz.extract import extract_gain
    from oidviz.plants import EQ27_A_CL as A_CL_EQ27  # the paper's printed closed loop

    dh = drosophila_hydei()
    K = extract_gain(dh.A, dh.B, A_CL_EQ27).K
    full = timeit(lambda: inverse_lqr(dh.A, dh.B, K), repeats)
    lat = []
    for _ in range(repeats):
        ev, done = threading.Event(), {}

        def run(ev=ev, done=done):
            res = inverse_lqr(dh.A, dh.B, K, should_stop=ev.is_set)
            done["status"] = "cancelled" if res.status == "cancelled" else "finished"
            done["t"] = time.perf_counter()

        th = threading.Thread(target=run)
        th.start()
        time.sleep(0.2)
        t_set = time.perf_counter()
        ev.set()
        th.join()
        if done["status"] == "cancelled":
            lat.append(done["t"] - t_set)
    f_med = statistics.median(full)
    msg = f"median {1e3 * statistics.median(lat):.2f} ms" if lat else "none cancelled"
    print(
        f"approximate inverse of Eq 27's K̂: cold solve median {1e3 * f_med:.0f} ms; "
        f"cancelled 200 ms in, stops after {msg} ({len(lat)}/{repeats} cancelled; "
        f"ratio {f_med / statistics.median(lat):.0f}x)"
        if lat
        else f"approximate inverse: cold solve {1e3 * f_med:.0f} ms; {msg}"
    )


if __name__ == "__main__":
    sys.exit(main())
