"""Tracker speed: rendering and tracking frames/s, per core, against a baseline tree.

Renders a window of a shipped synthetic trial with the default three-orthogonal camera rig
(1024 x 1024 px, 40 mm field of view) once, then tracks it body only and body + wings,
``--repeats`` times each, every run in a fresh interpreter (its own peak memory), the
baseline tree's runs interleaved with this tree's so that both see the same machine load.
Prints medians of frames/s wall-clock and per CPU core (process CPU time: decoding threads
included), their ratios, each run's peak resident memory, the time a 5,588-frame trial
takes at the median rate (measured when ``--frames`` covers the whole trial, else
extrapolated, and labelled so), and each channel's RMS error against truth of both trees
on the same frames beside Fontaine et al. (2009).

    git worktree add /tmp/base HEAD~4
    nice .venv/bin/python benchmarks/bench_track.py --frames 60 --repeats 3 --baseline /tmp/base

References
----------
Fontaine, E. I., Zabala, F., Dickinson, M. H. and Burdick, J. W. (2009) J. Exp. Biol.
212:1307-1323 (RMS tracking errors: position 4.4 % of body length; body roll, pitch, yaw
6.5, 3.2, 3.4 deg; wing stroke 3.3, deviation 2.1, rotation 8.8 deg).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_video import FONTAINE_2009 as _F09  # same folder: run as a script

#: Fontaine et al. (2009)'s RMS errors (bench_video's table), position in mm of a 3.14 mm body.
FONTAINE_2009 = {"position_mm": _F09["position_body_lengths"] * 3.14, **_F09}
FULL_TRIAL_FRAMES = 5588

# One tracking run in a fresh interpreter: timing, peak memory (Linux) and errors as JSON.
_RUN = r"""
import json, sys
from oidviz.video.track import TrackConfig, open_recording, track_recording, tracking_errors
rec = open_recording(sys.argv[1])
res = track_recording(rec, TrackConfig(fit_wings=sys.argv[2] == "wings"))
e = tracking_errors(res)
# VmHWM: this process's peak (getrusage's ru_maxrss would carry the parent's over the fork)
hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM")][0].split()[1]
print(json.dumps({"n": rec.n_frames, "wall": res.seconds, "cpu": res.cpu_seconds,
                  "rss_mb": int(hwm) / 1024, "errors": e}))
"""


def _track(tree: Path | None, folder: Path, mode: str) -> dict:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    out = subprocess.run(
        [sys.executable, "-c", _RUN, str(folder), mode],
        env=env,
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),
    )
    if out.returncode != 0:
        raise RuntimeError(f"tracking run failed ({tree or 'this tree'}):\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _render(args) -> Path:
    from oidviz.io import load_trial
    from oidviz.video.render import true_poses, write_render

    trial = load_trial(args.dataset, args.trial)
    clean, source = true_poses(trial)
    out = args.out or Path(tempfile.mkdtemp(prefix="oidviz-bench-track-"))
    stop = trial.n_frames if args.frames <= 0 else min(args.start + args.frames, trial.n_frames)
    c0 = time.process_time()
    info = write_render(
        out, clean, frames=(args.start, stop), size=args.size, fov=args.fov_mm * 1e-3
    )
    cpu = time.process_time() - c0
    n = info["n_frames"]
    print(
        f"render: {n} frames x {len(info['cameras'])} cameras at {args.size}x{args.size} px "
        f"({source}) in {out}: {n / info['seconds']:.2f} frames/s wall, {n / cpu:.2f} frames/s "
        "per CPU core"
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, default=Path("datasets/dhydei-synthetic.h5"))
    ap.add_argument("--trial", default="dhydei-s2018-000")
    ap.add_argument("--start", type=int, default=1000, help="first frame")
    ap.add_argument("--frames", type=int, default=60, help="frames to render (0: the whole trial)")
    ap.add_argument("--size", type=int, default=1024, help="image size, px")
    ap.add_argument("--fov-mm", type=float, default=40.0)
    ap.add_argument("--repeats", type=int, default=3, help="tracking runs per tree and mode")
    ap.add_argument("--baseline", type=Path, default=None, help="another checkout to compare")
    ap.add_argument("--out", type=Path, default=None, help="render folder (default: a temp dir)")
    ap.add_argument("--recording", type=Path, default=None, help="track this folder, no render")
    args = ap.parse_args(argv)
    print("command:", " ".join([Path(sys.argv[0]).name] + (argv or sys.argv[1:])))
    print(f"load average before: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    folder = args.recording or _render(args)
    trees = {"this tree": None}
    if args.baseline is not None:
        trees["baseline"] = args.baseline.resolve()
    runs = {(t, m): [] for t in trees for m in ("body", "wings")}
    for _ in range(args.repeats):
        for mode in ("body", "wings"):
            for name, tree in trees.items():
                runs[name, mode].append(_track(tree, folder, mode))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    n = runs["this tree", "body"][0]["n"]
    med = {}
    print(f"tracking {n} frames, medians of {args.repeats} runs (each run's frames/s per core)")
    for (name, mode), rs in runs.items():
        wall = statistics.median(r["wall"] for r in rs)
        cpu = statistics.median(r["cpu"] for r in rs)
        med[name, mode] = (n / wall, n / cpu)
        full = "measured" if n >= FULL_TRIAL_FRAMES else "extrapolated"
        print(
            f"  {name:<10} {mode:<6} {n / wall:7.2f} frames/s wall {n / cpu:7.2f} per core "
            f"{[round(n / r['cpu'], 2) for r in rs]}; peak RSS "
            f"{max(r['rss_mb'] for r in rs):.0f} MiB; {FULL_TRIAL_FRAMES} frames: "
            f"{FULL_TRIAL_FRAMES / n * wall:.0f} s wall, {FULL_TRIAL_FRAMES / n * cpu:.0f} s "
            f"CPU ({full})"
        )
    if "baseline" in trees:
        for mode in ("body", "wings"):
            a, b = med["this tree", mode], med["baseline", mode]
            print(
                f"  ratio this/baseline {mode:<6} wall {a[0] / b[0]:.2f}x, "
                f"per core {a[1] / b[1]:.2f}x"
            )
    print("RMS error against truth (correlation time, ms), body + wings tracking")
    cols = list(trees)
    print(f"{'channel':<22}" + "".join(f"{c:>18}" for c in cols) + f"{'Fontaine 2009':>15}")
    errs = {c: runs[c, "wings"][0]["errors"] for c in cols}
    keys = ["position_mm", "roll_deg", "pitch_deg", "yaw_deg"] + [
        f"{s}_{ch}_deg" for s in ("left", "right") for ch in ("stroke", "deviation", "rotation")
    ]
    for k in keys:
        ref = FONTAINE_2009.get(k, FONTAINE_2009.get(k.split("_", 1)[-1]))
        cells = "".join(
            f"{format(errs[c][k]['rms'], '.4f' if k == 'position_mm' else '.2f')}"
            f" ({errs[c][k]['tau_s'] * 1e3:.2f})".rjust(18)
            for c in cols
        )
        print(f"{k:<22}{cells}{ref:>15.3f}")
    print("valid fraction: " + ", ".join(f"{c} {errs[c]['valid_fraction']:.1%}" for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
