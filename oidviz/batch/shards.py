"""Synthetic archives in shards: what ``oidviz generate --trials N --shards K`` runs.

Shard ``s`` of ``K`` holds the trials with the dataset indices ``[s N // K, (s + 1) N // K)``
(contiguous blocks whose sizes differ by at most one), each made by
:func:`oidviz.synth.generate_trial` with the dataset seed and its own index, and with the
straight/not-straight plan of the whole ``N``-trial dataset
(:func:`oidviz.synth.straight_plan`). A trial depends only on (seed, index, config,
straight), so the union of the shards' trials is the unsharded ``--trials N`` dataset, trial
ids (``dhydei-s<seed>-<index>``) are unique across shards, and the same seed and shard count
give bit-identical files wherever each shard runs.

The shards are written ``<out stem>-000<suffix>``, ``-001``, ... beside ``--out`` (three
digits, more when ``K`` > 1000), so that ``oidviz analyze 'archive-*.h5'`` or the folder
reads them all. A shard is a plain dict (path, seed, index range, plan, config,
description): :func:`write_shard` runs it in any process (a Dask worker) and writes the file
atomically (:func:`oidviz.io.save_dataset`: temporary file, then rename), one trial in
memory at a time.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import TYPE_CHECKING

from oidviz.blas import single_threaded

if TYPE_CHECKING:
    from oidviz.synth import SynthConfig

__all__ = ["shard_paths", "shard_ranges", "shard_tasks", "stale_shards", "write_shard"]


def shard_ranges(n_trials: int, n_shards: int) -> list[tuple[int, int]]:
    """``[(lo, hi), ...]``: the dataset indices ``lo <= i < hi`` of each shard.

    Parameters
    ----------
    n_trials : int
        Trials in the whole dataset (N).
    n_shards : int
        Number of shards (K), 1 ≤ K ≤ N.

    Returns
    -------
    list of tuple of int
        K contiguous ranges ``(s N // K, (s + 1) N // K)`` covering 0 … N − 1, their
        sizes differing by at most one.

    Raises
    ------
    ValueError
        ``n_shards`` outside 1 … ``n_trials`` (named as ``--shards``).
    """
    if not 1 <= n_shards <= n_trials:
        raise ValueError(f"--shards: expected 1 to {n_trials} (--trials), got {n_shards}")
    return [(s * n_trials // n_shards, (s + 1) * n_trials // n_shards) for s in range(n_shards)]


def shard_paths(out: str | Path, n_shards: int) -> list[Path]:
    """``<stem>-000<suffix>`` ... beside ``out``; ``[out]`` itself for one shard.

    Parameters
    ----------
    out : str or Path
        The ``--out`` path of the whole archive (e.g. ``archive.h5``).
    n_shards : int
        Number of shards; the index has three digits, more above 1000 shards.

    Returns
    -------
    list of Path
        One path per shard, in shard order, in ``out``'s directory.
    """
    out = Path(out)
    if n_shards == 1:
        return [out]
    width = max(3, len(str(n_shards - 1)))
    return [out.with_name(f"{out.stem}-{s:0{width}d}{out.suffix}") for s in range(n_shards)]


def stale_shards(out: str | Path, paths: list[Path]) -> list[Path]:
    """Files named like shards of ``out`` that are not in ``paths`` (an earlier run's).

    Parameters
    ----------
    out : str or Path
        The ``--out`` path of the archive.
    paths : list of Path
        The shard files of this run (:func:`shard_paths`).

    Returns
    -------
    list of Path
        Existing files ``<stem>-<3 or more digits><suffix>`` beside ``out`` that are not
        in ``paths``, sorted.
    """
    out = Path(out)
    pat = re.compile(rf"{re.escape(out.stem)}-\d{{3,}}{re.escape(out.suffix)}")
    keep = {p.resolve() for p in paths}
    return sorted(
        p
        for p in out.parent.glob(f"{out.stem}-*{out.suffix}")
        if pat.fullmatch(p.name) and p.resolve() not in keep
    )


def shard_tasks(
    n_trials: int,
    seed: int,
    n_shards: int,
    out: str | Path,
    config: SynthConfig,
    description: str = "",
) -> list[dict]:
    """One task per shard (plain, picklable: no arrays), for :func:`write_shard`.

    Parameters
    ----------
    n_trials : int
        Trials in the whole dataset.
    seed : int
        Dataset seed; trial ``i`` is generated from ``(seed, i)``.
    n_shards : int
        Number of shards, 1 … ``n_trials``.
    out : str or Path
        The ``--out`` path; shard files are named by :func:`shard_paths`.
    config : SynthConfig
        Generator configuration; its ``straight_fraction`` sets the dataset's
        straight/not-straight plan (:func:`oidviz.synth.straight_plan`).
    description : str
        Dataset description written into each file; with several shards it is
        followed by which shard and trial range the file holds.

    Returns
    -------
    list of dict
        Per shard: ``path``, ``seed``, ``shard``, ``lo``, ``hi`` (index range, hi
        exclusive), ``straight`` (list of bool, one per trial), ``config`` and
        ``description``.
    """
    from oidviz.synth import straight_plan

    plan = straight_plan(int(n_trials), int(seed), config.straight_fraction)
    tasks = []
    ranges = shard_ranges(int(n_trials), int(n_shards))
    for s, ((lo, hi), path) in enumerate(zip(ranges, shard_paths(out, n_shards), strict=True)):
        desc = description
        if n_shards > 1:
            desc += f" --shards {n_shards}: shard {s} of {n_shards}, trials {lo}..{hi - 1}"
        tasks.append(
            {
                "path": str(path),
                "seed": int(seed),
                "shard": s,
                "lo": lo,
                "hi": hi,
                "straight": [bool(v) for v in plan[lo:hi]],
                "config": config,
                "description": desc,
            }
        )
    return tasks


@single_threaded  # a Dask worker's task: parallel across shards, one BLAS thread inside
def write_shard(task: dict) -> dict:
    """Generate and write one shard; returns ``{path, shard, n_trials, n_straight, bytes,
    seconds}``.

    Parameters
    ----------
    task : dict
        One entry of :func:`shard_tasks`.

    Returns
    -------
    dict
        ``path`` (str) of the written HDF5 file, ``shard`` index, ``n_trials`` in it,
        ``n_straight`` (trials with at least one straight segment), ``bytes`` (file
        size) and ``seconds`` (wall time of generating and writing).
    """
    from oidviz.io import save_dataset
    from oidviz.synth import generate_trial

    tic = time.perf_counter()
    n_straight = 0

    def trials():
        nonlocal n_straight
        for i, straight in zip(range(task["lo"], task["hi"]), task["straight"], strict=True):
            tr = generate_trial(task["seed"], i, task["config"], straight=straight)
            n_straight += tr.ground_truth.straight_segments.shape[0] > 0
            yield tr

    path = save_dataset(task["path"], trials(), description=task["description"])
    return {
        "path": str(path),
        "shard": task["shard"],
        "n_trials": task["hi"] - task["lo"],
        "n_straight": int(n_straight),
        "bytes": path.stat().st_size,
        "seconds": time.perf_counter() - tic,
    }
