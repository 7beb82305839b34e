"""Measured wing inputs against the true ones on noise-free synthetic trials (issue 10 item 2).

Run:  python benchmarks/bench_input_crosstalk.py [--trials 92] [--seed 2018]
      [--straight-fraction 0.125] [--skip-shipped]

Prints, with the command that produced it:

1. the static map of a steady generated wingbeat (constant inputs, central differences of
   3 deg about the reference inputs): measured [Phi, beta_c, phi_off] per rad of each true
   input, for the default exact in-plane decomposition and for the paper's printed Eq 22;
2. the gain of a sinusoidal input against the method's own sampling kernels (analytic:
   sinc(f / f_wb) for the one-wingbeat plane fit, cos(pi f / 2 f_wb) sinc^2(f / 2 f_wb) for the
   reversal pairs of Phi and phi_off) and the largest response of the other inputs;
3. for the shipped dataset (12 trials, seed 2018, straight fraction 0.5) and for ``--trials``
   trials, regenerated with ``tracking_noise_scale = 0``:

   * ``steady``: :func:`oidviz.synth.validation.steady_input_regression` (steady wingbeats at
     8 operating points per trial: the geometry alone);
   * ``trial``: :func:`oidviz.synth.validation.input_regression` (the stored trials, both
     sides one-wingbeat means over the same frames: geometry and temporal resolution);
   * ``trial, raw``: the measured series as returned against the one-wingbeat mean of the
     truth (the measure quoted in issue 10);

   each as the mean coefficient matrix (rows: measured Phi, beta_c, phi_off; columns: true) and
   the worst |coefficient - identity| over the trials, and the number of trials meeting the
   issue's criterion (own coefficient within 1 +- 0.02, cross terms below 0.02).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from oidviz.filters import moving_average
from oidviz.kinematics import BETA_DEFAULT, wing_kinematics
from oidviz.synth import SynthConfig, generate_dataset
from oidviz.synth.criteria import first_escape_index
from oidviz.synth.dhydei import _compose_wing
from oidviz.synth.validation import input_regression, steady_input_regression
from oidviz.wingbeat_reference import (
    IN_PLANE_AMPLITUDE,
    IN_PLANE_OFFSET,
    STROKE_PLANE_PITCH,
    reference_wingbeat_in_stroke_plane,
)

FS, F_WB = 7500.0, 188.7
U_REF = np.array([IN_PLANE_AMPLITUDE, -(BETA_DEFAULT + STROKE_PLANE_PITCH), IN_PLANE_OFFSET])


def _measure(u, in_plane="refit"):
    """Measured inputs of the generator's wingbeat with inputs u, shape (n, 3) (Eq 26 beta_c)."""
    n = u.shape[0]
    ref = reference_wingbeat_in_stroke_plane(np.mod(np.arange(n) * F_WB / FS, 1.0))
    ql, qr = (_compose_wing(ref, u[:, 0], -u[:, 1], u[:, 2], s) for s in ("left", "right"))
    wk = wing_kinematics(FS, None, ql, qr, f_wingbeat=F_WB, in_plane=in_plane)
    return np.column_stack([wk.Phi, -wk.beta_c, wk.phi_off])


def static_map() -> None:
    print("1. steady wingbeat, d(measured)/d(true) at the reference inputs (rad/rad):")
    h = np.deg2rad(3.0)
    for ip in ("refit", "eq22"):

        def steady(u, ip=ip):
            m = _measure(np.tile(u, (400, 1)), ip)
            return np.nanmean(m, axis=0)

        J = np.column_stack(
            [(steady(U_REF + h * e) - steady(U_REF - h * e)) / (2 * h) for e in np.eye(3)]
        )
        off = np.rad2deg(steady(U_REF) - U_REF)
        print(f"   in_plane={ip!r}: level error {np.round(off, 3)} deg")
        for name, row in zip(("Phi", "beta_c", "phi_off"), J, strict=True):
            print(f"     {name:8s} {np.array2string(row, precision=4, suppress_small=True)}")


def sinusoid_gains() -> None:
    print(
        "2. sinusoidal input (5 deg), gain of one-wingbeat means, and the other inputs' response:"
    )
    n = 5000
    t = np.arange(n) / FS
    for f in (5.0, 10.0, 20.0, 40.0, 60.0):
        plane = np.sinc(f / F_WB)
        peaks = np.cos(np.pi * f / (2 * F_WB)) * np.sinc(f / (2 * F_WB)) ** 2
        gains, cross = [], 0.0
        for j in range(3):
            u = np.tile(U_REF, (n, 1))
            u[:, j] += np.deg2rad(5.0) * np.sin(2 * np.pi * f * t + 0.3 * j)
            m = moving_average(_measure(u), FS, 1 / F_WB)
            x = moving_average(u[:, j], FS, 1 / F_WB)
            ok = np.all(np.isfinite(m), axis=1) & np.isfinite(x)
            g = np.linalg.lstsq(np.column_stack([x[ok], np.ones(ok.sum())]), m[ok], rcond=None)[0][
                0
            ]
            gains.append(g[j])
            cross = max(cross, float(np.max(np.abs(np.delete(g, j)))))
        print(
            f"   {f:4.0f} Hz: Phi {gains[0]:.4f}, beta_c {gains[1]:.4f}, phi_off {gains[2]:.4f}"
            f" (analytic: peaks {peaks:.4f}, plane {plane:.4f}); largest cross {cross:.4f}"
        )


def _raw_regression(tr, wk):
    gt = tr.ground_truth
    fs, w = tr.frame_rate, 1.0 / gt.params["wingbeat_hz"]
    meas = np.column_stack([wk.Phi, -wk.beta_c, wk.phi_off])
    true = moving_average(gt.u_ref + gt.u_true, fs, w)
    use = np.all(np.isfinite(meas), 1) & np.all(np.isfinite(true), 1)
    use[first_escape_index(gt.series["r"]) - int(np.ceil(0.5 * w * fs)) :] = False
    X = np.column_stack([true[use], np.ones(use.sum())])
    return np.linalg.lstsq(X, meas[use], rcond=None)[0][:3].T


def _summary(name, coefs) -> None:
    C = np.asarray(coefs)
    dev = np.abs(C - np.eye(3))
    off = ~np.eye(3, dtype=bool)
    ok = [(np.all(d[~off] <= 0.02) and np.all(d[off] < 0.02)) for d in dev]
    print(f"   {name}: {sum(ok)}/{len(C)} trials within 1 +- 0.02 and cross < 0.02")
    mean = np.array2string(C.mean(0), precision=3, suppress_small=True).replace(
        "\n", "\n" + " " * 14
    )
    worst = np.array2string(dev.max(0), precision=3, suppress_small=True).replace(
        "\n", "\n" + " " * 14
    )
    print(f"     mean     {mean}")
    print(f"     worst|C-I| {worst}")


def trial_sets(sets) -> None:
    for label, n, seed, sf in sets:
        t0 = time.perf_counter()
        trials = generate_dataset(
            n, seed, SynthConfig(tracking_noise_scale=0.0, straight_fraction=sf)
        )
        t1 = time.perf_counter()
        steady, trial, raw = [], [], []
        for tr in trials:
            wk = wing_kinematics(tr.frame_rate, tr.q_body, tr.q_left, tr.q_right, tr.valid)
            r = input_regression(tr, wk)
            if r.status != "ok":
                continue
            trial.append(r.coef)
            raw.append(_raw_regression(tr, wk))
            steady.append(steady_input_regression(tr).coef)
        print(
            f"3. {label}: {n} trials, seed {seed}, straight fraction {sf}, noise-free "
            f"({len(trial)} regressed; generated in {t1 - t0:.0f} s, analysed in "
            f"{time.perf_counter() - t1:.0f} s)"
        )
        _summary("steady (geometry)", steady)
        _summary("trial, one-wingbeat means both sides", trial)
        _summary("trial, raw measured vs one-wingbeat-mean truth", raw)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=92)
    ap.add_argument("--seed", type=int, default=2018)
    ap.add_argument("--straight-fraction", type=float, default=0.125)
    ap.add_argument("--skip-shipped", action="store_true")
    args = ap.parse_args(argv)
    print(
        "command: python benchmarks/bench_input_crosstalk.py "
        + " ".join(sys.argv[1:] if argv is None else argv)
    )
    static_map()
    sinusoid_gains()
    sets = [] if args.skip_shipped else [("shipped dataset regenerated", 12, 2018, 0.5)]
    if args.trials > 0:
        sets.append((f"{args.trials}-trial set", args.trials, args.seed, args.straight_fraction))
    trial_sets(sets)
    return 0


if __name__ == "__main__":
    sys.exit(main())
