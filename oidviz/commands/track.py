"""``oidviz track``: silhouettes of a rendered (or recorded) video folder -> a tracked trial."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

from oidviz.commands.render import _frame_range


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``track`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "track",
        help="track body and wings in a folder of videos (as oidviz render writes) to a trial",
        description="Background subtraction and silhouettes per camera, body position by "
        "triangulating the body centroids, body axis from the views' principal axes, roll "
        "and wing angles by fitting the projected wing model to the silhouettes (from the "
        "previous frames); frames with a wing hidden by the body, or a poor fit, are invalid. "
        "Writes one trial to FILE.h5; when the folder holds the truth of a rendered trial, "
        "the tracked trial carries it and the errors against it are printed.",
    )
    p.add_argument("folder", type=Path, help="folder with render.json, rig.yaml and videos")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.h5", help="output dataset")
    p.add_argument("--frames", default=None, metavar="START:STOP", help="frame range")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Track a rendered or recorded video folder and write the tracked trial.

    Opens the folder (``render.json``, ``rig.yaml``, one video per camera), tracks body and
    wings frame by frame, saves the one trial to ``--out`` and prints what was written (or
    one JSON object with ``--json``), with the tracking errors against the folder's truth
    when it holds one.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz track`` options: ``folder`` (Path), ``out`` (Path of a ``.h5``
        or ``.hdf5`` file), ``frames`` (``"START:STOP"`` frame indices, or None for every
        frame) and ``json`` (bool).

    Returns
    -------
    int
        The process exit code: 0 once the trial is written.

    Raises
    ------
    ValueError
        Naming the option: ``--out`` not a ``.h5``/``.hdf5`` name, or ``--frames`` not
        ``START:STOP`` (:func:`oidviz.cli.main` prints it and exits 2).
    OSError
        A file of the folder cannot be read, or ``--out`` cannot be written (exit 2).
    """
    from oidviz.io import save_dataset
    from oidviz.video.track import open_recording, track_recording, tracking_errors

    if args.out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"--out: expected a .h5 file name, got {args.out}")
    rec = open_recording(args.folder)
    res = track_recording(rec, frames=_frame_range(args.frames))
    # The recording is named relative to the output file's folder, so that moving the two
    # together keeps the trial's video (oidviz.video.overlay.video_folder reads it so).
    folder = os.path.relpath(Path(args.folder).resolve(), Path(args.out).resolve().parent)
    trial = dataclasses.replace(res.trial, provenance={**res.trial.provenance, "recording": folder})
    save_dataset(args.out, [trial], description=f"oidviz track {args.folder}")
    out = {
        "file": str(args.out),
        "trial_id": trial.trial_id,
        "n_frames": trial.n_frames,
        "valid_fraction": trial.valid_fraction,
        "seconds": res.seconds,
        "cpu_seconds": res.cpu_seconds,
        "frames_per_s": trial.n_frames / res.seconds if res.seconds > 0 else None,
    }
    if trial.ground_truth is not None and "true_position" in trial.ground_truth.series:
        out["errors"] = tracking_errors(res)
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(
        f"wrote {args.out}: {trial.trial_id}, {trial.n_frames} frames, "
        f"{trial.valid_fraction:.0%} valid; {res.seconds:.1f} s "
        f"({out['frames_per_s']:.1f} frames/s; CPU {res.cpu_seconds:.1f} s)"
    )
    for name, e in out.get("errors", {}).items():
        if isinstance(e, dict):
            print(f"  {name:<22} RMS {e['rms']:8.3f}   correlation time {e['tau_s'] * 1e3:6.2f} ms")
    return 0
