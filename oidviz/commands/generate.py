"""``oidviz generate`` (synthetic D. hydei dataset) and ``oidviz trials`` (dataset summary)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from oidviz.commands.analyze import add_executor_arguments, check_executor_args
from oidviz.io import default_dataset_path, read_header, read_summary, save_dataset
from oidviz.synth import SynthConfig, generate_dataset


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``generate`` and ``trials`` subcommands and their options to the command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parsers'
        ``func`` are :func:`run_generate` and :func:`run_trials`.
    """
    p = sub.add_parser(
        "generate",
        help="write a synthetic D. hydei dataset (known LQR controller) to an HDF5 file",
        description="Simulate N free-flight trials of D. hydei: the Eq 26 plant under a known "
        "LQR controller, process and motor noise, lateral wander and escape turns, wing "
        "kinematics and tracking noise (see oidviz.synth.dhydei), and save them with their "
        "ground truth. Deterministic for a seed.",
    )
    p.add_argument("--trials", type=int, required=True, metavar="N", help="number of trials")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="dataset seed (>= 0)")
    p.add_argument("--out", type=Path, required=True, metavar="PATH", help="output .h5 file")
    p.add_argument(
        "--straight-fraction",
        type=float,
        default=0.125,
        metavar="F",
        help="share of trials built with a straight segment (default 0.125; paper 11/92)",
    )
    p.add_argument(
        "--tracking-noise-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="factor on every tracking-noise magnitude (default 1 = Fontaine et al. 2009)",
    )
    p.add_argument(
        "--escape-fraction",
        type=float,
        default=0.9,
        metavar="F",
        help="probability of an escape turn per trial (default 0.9)",
    )
    p.add_argument(
        "--dropout-rate",
        type=float,
        default=2.0,
        metavar="HZ",
        help="mean tracking-loss runs per second (default 2)",
    )
    p.add_argument(
        "--tracking-tau-body",
        type=float,
        default=0.025,
        metavar="S",
        help="correlation time of the body tracking error, s (default 0.025: the worst case "
        "consistent with the real tracker; benchmarks/bench_insect_routes.py shows its effect)",
    )
    p.add_argument(
        "--straight-wingbeats",
        type=int,
        nargs=2,
        default=(22, 70),
        metavar=("LO", "HI"),
        help="length range of the built straight windows, wingbeats (default 22 70; capped by "
        "the time before the escape, about 0.36 s)",
    )
    p.add_argument("--frames", type=int, default=5588, help="frames per trial (default 5588)")
    p.add_argument(
        "--instroke-forces",
        action="store_true",
        help="also drive the body with the within-wingbeat quasi-steady loads (Eq 23-25), "
        "so q oscillates at the wingbeat frequency as in the paper's Fig 13",
    )
    p.add_argument(
        "--tracking",
        choices=("model", "video"),
        default="model",
        help="how the tracked poses are made: 'model' adds the tracking-error model to the "
        "truth (default); 'video' renders each trial's true poses with the default "
        "three-camera rig and tracks the video (oidviz.synth.tracked; slow, in-process "
        "only), keeping the frames of --video-window",
    )
    p.add_argument(
        "--video-window",
        choices=("straight", "all"),
        default="straight",
        help="with --tracking video: the frames rendered and tracked, the true straight "
        "segment +- 20 ms (default) or every frame; trials without a straight segment are "
        "skipped with 'straight'",
    )
    p.add_argument(
        "--video-size",
        type=int,
        default=1024,
        metavar="PX",
        help="with --tracking video: image width and height, pixels (default 1024, ~1 MP "
        "as the paper's cameras)",
    )
    p.add_argument(
        "--shards",
        type=int,
        default=1,
        metavar="K",
        help="write K files <out stem>-000.h5 ... beside --out, shard s holding trials "
        "s*N//K .. (s+1)*N//K-1 of the N-trial dataset (the same trials, ids and plan as "
        "without --shards; deterministic from seed and shard index); default 1: --out itself",
    )
    add_executor_arguments(
        p, "the shards", "--out's folder", quiet_help="no progress bar (with --shards)"
    )
    p.set_defaults(func=run_generate)

    q = sub.add_parser(
        "trials",
        help="list the trials of a dataset (summary only; no arrays are read)",
        description="Print the per-trial summary of an oidviz HDF5 dataset "
        "(default: the shipped dataset, or $OIDVIZ_DATASET).",
    )
    q.add_argument("dataset", nargs="?", type=Path, default=None, help="dataset .h5 file")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=run_trials)


def run_generate(args: argparse.Namespace) -> int:
    """Simulate the synthetic D. hydei trials and write them to ``--out`` (or its shards).

    Without ``--shards``, ``--workers`` or ``--scheduler`` the whole dataset is generated and
    saved in-process; otherwise the shard files are written one after another or on Dask
    (a failed shard is reported and the others are still written). Prints what was written.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz generate`` options: ``trials`` (N >= 1), ``seed`` (>= 0),
        ``out`` (Path of a ``.h5``/``.hdf5`` file in an existing folder), the
        :class:`oidviz.synth.SynthConfig` options ``frames`` (frames per trial),
        ``straight_fraction``, ``tracking_noise_scale``, ``escape_fraction``,
        ``dropout_rate`` (Hz), ``tracking_tau_body`` (s), ``straight_wingbeats`` (LO, HI)
        and ``instroke_forces`` (bool), ``tracking`` (``"model"`` or ``"video"``: the
        tracked poses from :func:`oidviz.synth.tracked.render_track_trial`, with
        ``video_window`` and ``video_size``), ``shards`` (1 to N) and the
        :func:`~oidviz.commands.analyze.add_executor_arguments` options.

    Returns
    -------
    int
        The process exit code: 0 when every file is written, 1 when a shard failed.

    Raises
    ------
    ValueError
        Naming the option: ``--trials`` below 1, ``--seed`` negative, ``--out`` not a
        ``.h5`` name or in a missing folder, ``--shards`` outside 1 to ``--trials``,
        ``--tracking video`` with shards or an executor or ``--video-size`` below 64, or a
        bad executor option (:func:`~oidviz.commands.analyze.check_executor_args`);
        :func:`oidviz.cli.main` prints it and exits 2.
    """
    if args.trials < 1:
        raise ValueError(f"--trials: must be >= 1, got {args.trials}")
    if args.seed < 0:
        raise ValueError(f"--seed: must be >= 0, got {args.seed}")
    if args.out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"--out: expected a .h5 file name, got {args.out}")
    if not 1 <= args.shards <= args.trials:
        raise ValueError(f"--shards: expected 1 to {args.trials} (--trials), got {args.shards}")
    check_executor_args(args)
    if not args.out.parent.is_dir():
        raise ValueError(f"--out: folder {args.out.parent} does not exist")
    cfg = SynthConfig(
        n_frames=args.frames,
        straight_fraction=args.straight_fraction,
        tracking_noise_scale=args.tracking_noise_scale,
        escape_fraction=args.escape_fraction,
        dropout_rate_hz=args.dropout_rate,
        instroke_forces=args.instroke_forces,
        tracking_tau_body_s=args.tracking_tau_body,
        straight_wingbeats=tuple(args.straight_wingbeats),
    )
    desc = (
        f"synthetic Drosophila hydei, oidviz generate --trials {args.trials} --seed {args.seed} "
        f"--straight-fraction {args.straight_fraction} --tracking-noise-scale "
        f"{args.tracking_noise_scale}"
        + (
            f" --tracking-tau-body {args.tracking_tau_body}"
            if args.tracking_tau_body != 0.025
            else ""
        )
        + (
            " --straight-wingbeats {} {}".format(*args.straight_wingbeats)
            if tuple(args.straight_wingbeats) != (22, 70)
            else ""
        )
        + (" --instroke-forces" if args.instroke_forces else "")
    )
    if args.tracking == "video":
        if args.shards > 1 or args.workers is not None or args.scheduler:
            raise ValueError("--tracking video: runs in-process only (no --shards or executor)")
        if args.video_size < 64:
            raise ValueError(f"--video-size: must be >= 64 pixels, got {args.video_size}")
    elif args.shards > 1 or args.workers is not None or args.scheduler:
        return _run_shards(args, cfg, desc)
    t0 = time.perf_counter()
    trials = generate_dataset(args.trials, args.seed, cfg)
    if args.tracking == "video":
        trials = _render_track(trials, args)
        desc += f" --tracking video --video-window {args.video_window}"
        desc += f" --video-size {args.video_size}" if args.video_size != 1024 else ""
    t1 = time.perf_counter()
    save_dataset(args.out, trials, description=desc)
    t2 = time.perf_counter()
    n_straight = sum(tr.ground_truth.straight_segments.shape[0] > 0 for tr in trials)
    size = args.out.stat().st_size
    print(
        f"wrote {args.out}: {len(trials)} trials ({n_straight} with a straight segment), "
        f"{size / 1e6:.1f} MB; generate {t1 - t0:.1f} s, save {t2 - t1:.1f} s"
    )
    return 0


def _render_track(trials: list, args: argparse.Namespace) -> list:
    """Each trial's tracked poses from tracking its rendered video (``--tracking video``)."""
    from oidviz.synth.tracked import render_track_trial

    out = []
    for k, tr in enumerate(trials):
        if args.video_window == "straight" and tr.ground_truth.straight_segments.shape[0] == 0:
            print(f"generate: {tr.trial_id}: no straight segment, skipped", file=sys.stderr)
            continue
        res = render_track_trial(tr, window=args.video_window, size=args.video_size, seed=k)
        e = res.errors
        print(
            f"generate: {tr.trial_id}: frames {res.frames[0]}:{res.frames[1]} rendered in "
            f"{res.render_s:.0f} s, tracked in {res.track_s:.0f} s; valid "
            f"{e['valid_fraction']:.0%}, position RMS {e['position_mm']['rms']:.3f} mm",
            file=sys.stderr,
            flush=True,
        )
        out.append(res.trial)
    if not out:
        raise ValueError("--tracking video: no trial had a straight segment to track")
    return out


def _run_shards(args, cfg, desc) -> int:
    """The shards (:mod:`oidviz.batch.shards`), in-process one after another or on Dask."""
    from tqdm import tqdm

    from oidviz.batch.execute import dask_client, iter_dask
    from oidviz.batch.shards import shard_tasks, stale_shards, write_shard

    tasks = shard_tasks(args.trials, args.seed, args.shards, args.out, cfg, desc)
    paths = [Path(t["path"]) for t in tasks]
    t0 = time.perf_counter()
    done: list[dict] = []
    failed: list[str] = []
    bar = tqdm(total=args.trials, unit="trial", disable=args.quiet, file=sys.stderr,
               mininterval=0.5, dynamic_ncols=True, desc="generate")  # fmt: skip

    def on_error(task, exc):
        return {"error": f"{task['path']}: {type(exc).__name__}: {exc}", "task": task}

    def record(task, got):
        if "error" in got:
            failed.append(got["error"])
        else:
            done.append(got)
        bar.update(task["hi"] - task["lo"])

    try:
        if args.workers is None and not args.scheduler:
            where = "in-process"
            for task in tasks:
                try:
                    got = write_shard(task)
                except Exception as exc:  # noqa: BLE001 - the other shards are still written
                    got = on_error(task, exc)
                record(task, got)
        else:
            with dask_client(args.workers, args.scheduler, args.scheduler_timeout) as client:
                n = sum(client.nthreads().values())
                where = (
                    f"on {args.workers} local workers" if args.workers else f"on {args.scheduler}"
                ) + f" ({n} threads; start-up {time.perf_counter() - t0:.1f} s)"
                for task, got in iter_dask(client, tasks, fn=write_shard, on_error=on_error):
                    record(task, got)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    n_trials = sum(d["n_trials"] for d in done)
    n_straight = sum(d["n_straight"] for d in done)
    size = sum(d["bytes"] for d in done)
    names = paths[0].name if len(paths) == 1 else f"{paths[0].name} .. {paths[-1].name}"
    print(
        f"wrote {len(done)} of {len(tasks)} shard file(s) {names} in {args.out.parent}: "
        f"{n_trials} trials ({n_straight} with a straight segment), {size / 1e6:.1f} MB; "
        f"{wall:.1f} s {where}"
    )
    for msg in failed:
        print(f"oidviz generate: shard failed: {msg}", file=sys.stderr)
    stale = stale_shards(args.out, paths)
    if stale:
        print(
            f"oidviz generate: note: {len(stale)} other file(s) named like shards of {args.out} "
            f"(e.g. {stale[0].name}) are from an earlier run, not this archive",
            file=sys.stderr,
        )
    return 1 if failed else 0


def _fmt(v, spec):
    return "-" if isinstance(v, float) and math.isnan(v) else format(v, spec)


def run_trials(args: argparse.Namespace) -> int:
    """Print a dataset's per-trial summary (no arrays are read).

    One line per trial: id, frames, duration, frame rate, mean speed, valid fraction,
    whether it has ground truth and how many straight segments that holds, and its notes;
    with ``--json``, the file, its header and the summary rows as one JSON object.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz trials`` options: ``dataset`` (Path, or None for
        :func:`oidviz.io.default_dataset_path`) and ``json`` (bool).

    Returns
    -------
    int
        The process exit code: 0.

    Raises
    ------
    ValueError
        The file is not a readable oidviz dataset (:class:`oidviz.io.DatasetError`, naming
        the file; :func:`oidviz.cli.main` prints it and exits 2).
    """
    path = args.dataset or default_dataset_path()
    head = read_header(path)
    rows = read_summary(path)
    if args.json:
        print(
            json.dumps({"file": str(path), "header": head, "trials": rows}, indent=2, default=str)
        )
        return 0
    print(
        f"{path}: {head['n_trials']} trials (schema v{head['schema_version']}); "
        f"{head['description']}"
    )
    print(
        f"{'trial_id':<22}{'frames':>7}{'dur s':>7}{'fps':>7}{'speed mm/s':>11}{'valid':>7}"
        f"{'truth':>6}{'straight':>9}  notes"
    )
    for r in rows:
        print(
            f"{r['trial_id']:<22}{r['n_frames']:>7d}{r['duration_s']:>7.3f}{r['frame_rate_hz']:>7.0f}"
            f"{_fmt(r['mean_speed_m_s'] * 1e3, '.0f'):>11}{r['valid_fraction']:>7.2f}"
            f"{('yes' if r['has_ground_truth'] else 'no'):>6}"
            f"{(str(r['n_straight_segments']) if r['has_ground_truth'] else '-'):>9}  {r['notes']}"
        )
    return 0
