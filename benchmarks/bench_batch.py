"""Batch throughput: `oidviz analyze` in-process vs on a Dask LocalCluster of 1 and 2 workers.

Generates a synthetic set deterministically (``oidviz generate --trials N --seed S``), then
runs the same tasks (:func:`oidviz.batch.plan.make_plan`) three ways, in one process run so
the figures share the machine's load:

* in-process (:func:`oidviz.batch.execute.iter_in_process`, what ``oidviz analyze`` runs
  without ``--workers``);
* ``--workers 1`` and ``--workers 2`` (:func:`oidviz.batch.execute.dask_client`, processes
  with one thread each; start-up and the workers' imports timed apart).

Prints trials/s of each, the speed-up of 2 workers over 1 and over in-process, the scaling
efficiency (speed-up / workers), the per-task overhead of Dask (1 worker vs in-process, per
trial) and the client's peak RSS. Rows are checked equal across the three (timings aside).

    python benchmarks/bench_batch.py                 # 24 trials, seed 7, direct route
    python benchmarks/bench_batch.py --trials 100 --route ml_lqr
    oidviz generate --trials 500 --seed 7 --shards 10 --workers 2 --out /tmp/b/set.h5
    python benchmarks/bench_batch.py --dataset '/tmp/b/set-*.h5'   # a 500-trial set
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from oidviz.batch.execute import dask_client, iter_dask, iter_in_process, warm_up
from oidviz.batch.plan import make_plan
from oidviz.batch.table import merge_rows
from oidviz.insect import AnalysisSettings

TIMING_KEYS = {"timings", "time_prepare_s", "time_analyze_s"}


def _same(a: list[dict], b: list[dict]) -> bool:
    for x, y in zip(a, b, strict=True):
        for k in x:
            if k in TIMING_KEYS:
                continue
            vx, vy = x[k], y[k]
            if isinstance(vx, list | float):
                if not np.allclose(np.array(vx, float), np.array(vy, float), rtol=1e-9,
                                   atol=0, equal_nan=True):  # fmt: skip
                    return False
            elif vx != vy:
                return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=24)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--frames", type=int, default=5588)
    ap.add_argument("--straight-fraction", type=float, default=0.5)
    ap.add_argument("--route", default="direct", choices=("direct", "closed_loop", "ml_lqr"))
    ap.add_argument(
        "--dataset",
        nargs="+",
        metavar="PATH",
        help="use these datasets (files, folders, globs: e.g. the shards of oidviz generate "
        "--shards) instead of generating one",
    )
    a = ap.parse_args()
    print("command: python " + " ".join([sys.argv[0], *sys.argv[1:]]))
    print(f"cores: {os.cpu_count()}; load average at start: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        paths = a.dataset
        if paths is None:
            ds = Path(tmp) / "bench.h5"
            paths = [str(ds)]
            gen = [sys.executable, "-m", "oidviz.cli", "generate", "--trials", str(a.trials),
                   "--seed", str(a.seed), "--frames", str(a.frames), "--straight-fraction",
                   str(a.straight_fraction), "--out", str(ds)]  # fmt: skip
            t0 = time.perf_counter()
            subprocess.run(gen, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            print(f"generated {ds.name}: {' '.join(gen[3:-2])}, {time.perf_counter() - t0:.1f} s")
        settings = AnalysisSettings(route=a.route, bootstrap=0).to_dict()
        plan = make_plan(paths, settings, use_projects=False)
        n = plan.n_rows
        runs: dict[str, tuple[float, float, list]] = {}
        t0 = time.perf_counter()
        rows = [r for _, got in iter_in_process(plan.tasks) for r in got]
        runs["in-process"] = (0.0, time.perf_counter() - t0, merge_rows(rows))
        for w in (1, 2):
            t0 = time.perf_counter()
            with dask_client(workers=w) as client:
                warm_up(client)
                t1 = time.perf_counter()
                rows = [r for _, got in iter_dask(client, plan.tasks) for r in got]
                t2 = time.perf_counter()
            runs[f"--workers {w}"] = (t1 - t0, t2 - t1, merge_rows(rows))
        statuses: dict[str, int] = {}
        for r in runs["in-process"][2]:
            statuses[r["status"]] = statuses.get(r["status"], 0) + 1
        print(f"{n} trials, route {a.route}; statuses {dict(sorted(statuses.items()))}")
        print(f"{'run':<12}{'start-up s':>11}{'analysis s':>11}{'trials/s':>10}  rows equal")
        ref = runs["in-process"][2]
        for name, (su, an, rws) in runs.items():
            print(f"{name:<12}{su:>11.1f}{an:>11.1f}{n / an:>10.3f}  {_same(ref, rws)}")
        t_in, t1w, t2w = (runs[k][1] for k in ("in-process", "--workers 1", "--workers 2"))
        print(
            f"speed-up 2 workers vs 1: {t1w / t2w:.2f} (efficiency {t1w / t2w / 2:.0%}); "
            f"vs in-process: {t_in / t2w:.2f}"
        )
        print(f"Dask per-task overhead (1 worker vs in-process): {(t1w - t_in) / n * 1e3:.0f} ms")
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"client peak RSS: {rss:.0f} MB; load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
