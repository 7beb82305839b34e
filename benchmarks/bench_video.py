"""Render -> track on a shipped trial: speed, file size and tracking error against truth.

Renders a window of a shipped synthetic trial's true poses with the default three-orthogonal
camera rig (1024 x 1024 px, 40 mm field of view, as the paper's rig), tracks it body-only and
body + wings, and prints frames/s (wall-clock and per CPU core), the video size, the peak
memory, and each channel's RMS error and correlation time against truth beside the
figures Fontaine et al. (2009) report for their tracker.

    nice .venv/bin/python benchmarks/bench_video.py --trial dhydei-s2018-000 --start 1000 \
        --frames 150

The machine's other load changes the wall-clock figures; the CPU-time ones are per core.

References
----------
Fontaine, E. I., Zabala, F., Dickinson, M. H. and Burdick, J. W. (2009) J. Exp. Biol.
212:1307-1323 (RMS tracking errors: position 4.4 % of body length; body roll, pitch, yaw
6.5, 3.2, 3.4 deg; wing stroke 3.3, deviation 2.1, rotation 8.8 deg).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

FONTAINE_2009 = {
    "position_body_lengths": 0.044,
    "roll_deg": 6.5,
    "pitch_deg": 3.2,
    "yaw_deg": 3.4,
    "stroke_deg": 3.3,
    "deviation_deg": 2.1,
    "rotation_deg": 8.8,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, default=Path("datasets/dhydei-synthetic.h5"))
    ap.add_argument("--trial", default="dhydei-s2018-000")
    ap.add_argument("--start", type=int, default=1000, help="first frame")
    ap.add_argument("--frames", type=int, default=150, help="frames to render and track")
    ap.add_argument("--size", type=int, default=1024, help="image size, px")
    ap.add_argument("--fov-mm", type=float, default=40.0)
    ap.add_argument("--out", type=Path, default=None, help="render folder (default: a temp dir)")
    ap.add_argument(
        "--max-nfev",
        type=int,
        default=None,
        help="wing-fit evaluations per frame (default: TrackConfig's)",
    )
    args = ap.parse_args(argv)

    from oidviz.io import load_trial
    from oidviz.video.render import true_poses, write_render
    from oidviz.video.track import TrackConfig, open_recording, track_recording, tracking_errors

    print("command:", " ".join([Path(sys.argv[0]).name] + (argv or sys.argv[1:])))
    trial = load_trial(args.dataset, args.trial)
    t = time.perf_counter()
    clean, source = true_poses(trial)
    print(f"true poses: {source} ({time.perf_counter() - t:.1f} s)")
    out = args.out or Path(tempfile.mkdtemp(prefix="oidviz-bench-video-"))
    frames = (args.start, args.start + args.frames)
    c0 = time.process_time()
    info = write_render(out, clean, frames=frames, size=args.size, fov=args.fov_mm * 1e-3)
    c_render = time.process_time() - c0
    n = info["n_frames"]
    vb = sum(info["video_bytes"].values())
    ncam = len(info["cameras"])
    print(
        f"render: {n} frames x {ncam} cameras at {args.size}x{args.size} px in {out}: "
        f"{n / info['seconds']:.2f} frames/s wall, {n / c_render:.2f} frames/s per CPU core; "
        f"FFV1 {vb / 1e6:.1f} MB = {vb / n / ncam / 1e3:.0f} kB per camera frame"
    )
    rec = open_recording(out)
    errs = {}
    wings = TrackConfig() if args.max_nfev is None else TrackConfig(max_nfev=args.max_nfev)
    print(f"wing fit: {wings.max_nfev} evaluations per frame")
    for label, cfg in (("body only", TrackConfig(fit_wings=False)), ("body + wings", wings)):
        res = track_recording(rec, cfg)
        errs[label] = tracking_errors(res)
        print(
            f"track ({label}): {n / res.seconds:.2f} frames/s wall, "
            f"{n / res.cpu_seconds:.2f} frames/s per CPU core; a 5588-frame trial would take "
            f"{5588 / n * res.cpu_seconds:.0f} s of CPU"
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
    print(f"peak memory (max RSS): {rss:.0f} MB")
    b, e = errs["body only"], errs["body + wings"]
    print(
        f"valid {e['valid_fraction']:.1%} of frames (body measured on "
        f"{e['body_measured_fraction']:.1%})"
    )
    print("RMS error against truth (correlation time, ms); body-only tracking assumes roll 0")
    print(f"{'channel':<22}{'body only':>18}{'body + wings':>18}{'Fontaine 2009':>15}")

    def cell(d, k, fmt):
        return f"{format(d[k]['rms'], fmt)} ({d[k]['tau_s'] * 1e3:.2f})"

    ref = FONTAINE_2009["position_body_lengths"] * 3.14
    print(
        f"{'position (mm)':<22}{cell(b, 'position_mm', '.4f'):>18}"
        f"{cell(e, 'position_mm', '.4f'):>18}{ref:>15.3f}"
    )
    for k in ("roll_deg", "pitch_deg", "yaw_deg"):
        print(f"{k:<22}{cell(b, k, '.2f'):>18}{cell(e, k, '.2f'):>18}{FONTAINE_2009[k]:>15.1f}")
    for side in ("left", "right"):
        for ch in ("stroke_deg", "deviation_deg", "rotation_deg"):
            k = f"{side}_{ch}"
            print(f"{k:<22}{'-':>18}{cell(e, k, '.2f'):>18}{FONTAINE_2009[ch]:>15.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
