"""``oidviz render``: a trial's true poses as synthetic backlit three-camera video."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _frame_range(text: str | None):
    if text is None:
        return None
    try:
        a, b = text.split(":")
        return int(a), int(b)
    except ValueError:
        raise ValueError(f"--frames: expected START:STOP (frame indices), got {text!r}") from None


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``render`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "render",
        help="render a trial's true body and wing poses as three-camera backlit video",
        description="Draw the trial's true poses (a synthetic trial is regenerated from its "
        "provenance without tracking noise; other trials render their stored poses) as the "
        "silhouettes of a backlit three-orthogonal-camera rig (body ellipsoid, wing "
        "planforms, motion blur, optical blur, sensor noise), and write OUT/<camera>.mkv "
        "(FFV1, lossless), OUT/rig.yaml (OpenCV calibration), OUT/background_<camera>.png, "
        "OUT/render.json and, for trials with ground truth, OUT/truth.h5. "
        "`oidviz track OUT` reads the folder.",
    )
    p.add_argument("dataset", type=Path, help="dataset .h5 file")
    p.add_argument("--trial", required=True, metavar="ID", help="trial id")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument("--frames", default=None, metavar="START:STOP", help="frame range")
    p.add_argument(
        "--fov-mm",
        type=float,
        default=40.0,
        help="field of view at the rig centre, mm (default 40); the rig is centred on the "
        "fly at the middle rendered frame",
    )
    p.add_argument("--size", type=int, default=1024, help="image width and height, px")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--noise", type=float, default=2.0, help="sensor noise SD, grey levels")
    p.add_argument("--blur", type=float, default=0.8, help="optical blur SD, pixels")
    p.add_argument("--exposure-us", type=float, default=50.0, help="exposure, microseconds")
    p.add_argument("--sub", type=int, default=3, help="poses integrated over the exposure")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Render a trial's true poses as three-camera backlit video into ``--out``.

    Prints what was written (frames, cameras, image size, pose source, time and video size),
    or the render's ``render.json`` contents without the model as one JSON object with
    ``--json``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz render`` options: ``dataset`` (Path of the ``.h5`` file),
        ``trial`` (trial id), ``out`` (output folder), ``frames`` (``"START:STOP"`` or
        None), ``fov_mm`` (field of view at the rig centre, mm, > 0), ``size`` (image width
        and height, px, >= 8), ``seed`` (sensor-noise seed), ``noise`` (sensor noise SD,
        grey levels), ``blur`` (optical blur SD, px), ``exposure_us`` (exposure, µs),
        ``sub`` (poses integrated over the exposure) and ``json`` (bool).

    Returns
    -------
    int
        The process exit code: 0 once the folder is written.

    Raises
    ------
    ValueError
        Naming the option: ``--fov-mm`` not positive, ``--size`` below 8, ``--frames`` not
        ``START:STOP``; or a dataset without that trial or malformed
        (:class:`oidviz.io.DatasetError` names the file). :func:`oidviz.cli.main` prints it
        and exits 2.
    OSError
        The output folder cannot be written (exit 2).
    """
    from oidviz.io import load_trial
    from oidviz.video.render import RenderConfig, true_poses, write_render

    if not (args.fov_mm > 0):
        raise ValueError(f"--fov-mm: must be positive, got {args.fov_mm}")
    if args.size < 8:
        raise ValueError(f"--size: must be >= 8 pixels, got {args.size}")
    frames = _frame_range(args.frames)
    cfg = RenderConfig(
        noise_sd=args.noise,
        blur_sigma_px=args.blur,
        exposure_s=args.exposure_us * 1e-6,
        n_sub=args.sub,
    )
    trial = load_trial(args.dataset, args.trial)
    truth, source = true_poses(trial)
    info = write_render(
        args.out,
        truth,
        frames=frames,
        config=cfg,
        seed=args.seed,
        fov=args.fov_mm * 1e-3,
        size=args.size,
        source={"dataset": str(args.dataset), "trial_id": args.trial, "poses": source},
    )
    total = sum(info["video_bytes"].values())
    if args.json:
        print(json.dumps({k: v for k, v in info.items() if k != "model"}, indent=1))
        return 0
    print(
        f"wrote {args.out}: {info['n_frames']} frames x {len(info['cameras'])} cameras "
        f"({', '.join(info['cameras'])}), {args.size}x{args.size} px, poses: {source}; "
        f"{info['seconds']:.1f} s ({info['frames_per_s']:.1f} frames/s, all cameras), "
        f"video {total / 1e6:.1f} MB ({total / info['n_frames'] / len(info['cameras']) / 1e3:.0f} "
        "kB per camera frame)"
    )
    return 0
