"""Render -> track -> identify: K̂ from tracked video beside K̂ from the tracking-error model.

Run:  nice python benchmarks/bench_render_track_identify.py [--trials 2] [--seed 3]
      [--size 1024] [--margin-s 0.02]

The same synthetic trials (``oidviz.synth.generate_dataset(N, seed)`` with every trial
straight, windows of 57–70 wingbeats as benchmarks/bench_ml_lqr.py) analysed twice with the
default ML-LQR analysis, both on the same frames: once with the generator's tracked poses
(its tracking-error model: Fontaine et al. 2009 RMS magnitudes, first-order Gauss–Markov
with τ = 25 ms), once with the
poses :func:`oidviz.synth.tracked.render_track_trial` measures by rendering the trial's true
poses (default three-camera rig, ``--size`` px, 40 mm field of view) and tracking the video,
over the true straight segment ± ``--margin-s``. Per trial: the K̂ error ‖K̂ − K_true‖_F /
‖K_true‖_F of both, the tracked error's RMS and correlation time per channel against truth
(beside the model's), and the render and track times. Slow: the tracker's speed sets it
(``benchmarks/bench_video.py`` measures it).

References
----------
Fontaine E. I., Zabala F., Dickinson M. H., Burdick J. W. (2009), J. Exp. Biol.
212:1307–1323.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.noise_budget import TrackingNoise
from oidviz.synth import SynthConfig, generate_dataset
from oidviz.synth.tracked import render_track_trial
from oidviz.video.render import slice_trial

LONG = (57, 70)


def k_error(trial) -> tuple[float, str]:
    res = analyze(prepare_trial(trial), AnalysisSettings(noise_budget=False))
    if res.K_hat is None:
        return float("nan"), res.status
    return float(np.linalg.norm(res.K_hat - res.K_true) / np.linalg.norm(res.K_true)), res.status


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--size", type=int, default=1024, help="image size, px")
    ap.add_argument("--margin-s", type=float, default=0.02)
    args = ap.parse_args(argv)
    print(f"command: python benchmarks/bench_render_track_identify.py {' '.join(sys.argv[1:])}")
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
    track = TrackingNoise()
    print(
        f"tracking-error model: position {track.position_rms_m * 1e3:.3f} mm RMS (3-D), body "
        f"roll/pitch/yaw {track.body_rpy_deg} deg, tau {track.tau_body_s * 1e3:.0f} ms"
    )
    trials = generate_dataset(args.trials, args.seed, SynthConfig(
        straight_fraction=1.0, straight_wingbeats=LONG))  # fmt: skip
    rows = []
    for k, trial in enumerate(trials):
        tic = time.perf_counter()
        rt = render_track_trial(trial, margin_s=args.margin_s, size=args.size, seed=k)
        # the same frames with the model's tracked poses (segments, filters and the trial
        # mean speed of the criteria then see the same window)
        e_model, st_model = k_error(slice_trial(trial, *rt.frames))
        e_video, st_video = k_error(rt.trial)
        e = rt.errors
        rows.append((e_model, e_video))
        print(
            f"{trial.trial_id}: frames {rt.frames[0]}:{rt.frames[1]}, render {rt.render_s:.0f} s, "
            f"track {rt.track_s:.0f} s (total {time.perf_counter() - tic:.0f} s); valid "
            f"{e['valid_fraction']:.1%}; K̂ error model {e_model:.3f} ({st_model}), video "
            f"{e_video:.3f} ({st_video})",
            flush=True,
        )
        for ch in ("position_mm", "pitch_deg", "roll_deg", "yaw_deg", "left_stroke_deg",
                   "left_deviation_deg", "left_rotation_deg"):  # fmt: skip
            print(f"    {ch:<20} RMS {e[ch]['rms']:8.4f}   tau {e[ch]['tau_s'] * 1e3:7.2f} ms")
    a = np.array(rows, float)
    fin = np.isfinite(a).all(axis=1)
    if fin.any():
        m_model, m_video = (statistics.median(a[fin, j]) for j in (0, 1))
        print(
            f"median K̂ error over {int(fin.sum())} trial(s): model {m_model:.3f}, "
            f"render -> track {m_video:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
