"""Benchmark: build time of the quasi-steady open-loop model (issue 5: "the whole build < 2 s").

Measures ``oidviz.aero.build_qs_plant`` (weight support + trim + 3-step linearisation study)
and one stroke average, against a baseline measured in the same run: the same stroke average
with a Python loop over phases (strips still vectorised), i.e. without the phase vectorisation.

Run:  /work/venv/bin/python benchmarks/bench_qs_model.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

from oidviz import aero
from oidviz.aero.model import _Evaluator


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _loop_stroke_average(ev: _Evaluator, U: float, wp: np.ndarray) -> np.ndarray:
    """Baseline: same loads as ``ev.forces(U, 0, 0, wp)``, one phase sample at a time."""
    m = ev.model
    Phi, beta, phi_off = wp
    gain = Phi / ev.amp_ref
    chi = m.body_pitch
    v_b = np.array([U * np.cos(chi), 0.0, -U * np.sin(chi)])
    F = np.zeros(3)
    Mo = np.zeros(3)
    for k in range(ev.phi_ref.size):
        ang = ([phi_off + gain * (ev.phi_ref[k] - ev.off_ref)], [ev.theta[k]], [ev.alpha[k]])
        rat = ([gain * ev.dphi_ref[k]], [ev.dtheta[k]], [ev.dalpha[k]])
        for side in (1, -1):
            r = aero.blade_element_forces(ang, rat, v_b, np.zeros(3), side=side, beta=beta,
                                          morph=m.morphology, strips=ev.strips, rho=m.rho,
                                          coeffs=m.coefficients, blend=m.blend)  # fmt: skip
            F += r.force[0]
            Mo += r.moment[0]
    F /= ev.phi_ref.size
    Mo /= ev.phi_ref.size
    X = F[0] * np.cos(chi) - F[2] * np.sin(chi)
    Z = -(F[0] * np.sin(chi) + F[2] * np.cos(chi))
    return np.array([X, Z, -Mo[1]])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    model = aero.QSModel()
    ev = _Evaluator(model)
    wp = aero.reference_params(model).as_array()
    # same answer from both implementations
    vec = ev.forces(0.368, 0.0, 0.0, wp)
    loop = _loop_stroke_average(ev, 0.368, wp)
    err = float(np.max(np.abs(vec - loop) / np.maximum(np.abs(vec), 1e-30)))
    aero.build_qs_plant(model, 0.368)  # warm-up (imports, caches)
    t_build = _median_time(lambda: aero.build_qs_plant(model, 0.368), args.repeats)
    t_vec = _median_time(lambda: ev.forces(0.368, 0.0, 0.0, wp), args.repeats * 5)
    t_loop = _median_time(lambda: _loop_stroke_average(ev, 0.368, wp), max(3, args.repeats // 2))
    res = aero.build_qs_plant(model, 0.368)
    n_eval = res.trim.n_evaluations + 1 + 2 * 6 * len(res.linearisation.steps)
    print(f"command: {' '.join([sys.executable, *sys.argv])}")
    print(f"model: {model.n_phases} phases x {model.n_strips} strips x 2 wings")
    print(f"build_qs_plant (weight support + trim + linearisation x{len(res.linearisation.steps)} "
          f"steps, {n_eval} stroke averages): median {t_build * 1e3:.1f} ms over "
          f"{args.repeats} runs  (issue 5 target < 2000 ms)")  # fmt: skip
    print(f"one stroke average, vectorised over phases: median {t_vec * 1e3:.3f} ms")
    print(f"one stroke average, Python loop over phases (baseline): median {t_loop * 1e3:.1f} ms")
    print(
        f"speed-up of the vectorised stroke average: {t_loop / t_vec:.1f}x "
        f"(max relative difference of X, Z, M: {err:.1e})"
    )
    print(f"estimated build with the loop baseline: {t_loop * n_eval:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
