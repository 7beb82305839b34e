"""Where a long app session's memory goes: rerun's native state per entity path.

Run:  nice python benchmarks/bench_app_memory.py [--analyses 300] [--calls 20000]

Each of the three measurements runs in its own child process (``--case``), so that memory
one of them freed and the allocator kept cannot hide another's growth.

1. rerun-sdk alone (a ``RecordingStream`` with a file sink only): ``--calls`` log calls to
   one entity path against the same number to as many distinct paths, static ``AnyValues``
   rows and ``send_columns`` series (100 samples); resident memory (``VmRSS``) per call after
   the first 2,000, and the ratio distinct / same.
2. The app's recompute path (``oidviz.app.pipeline.run_analysis`` with a tab's warm-start
   cache, ``--route`` direct (default) or ml_lqr, random crops of a shipped trial) into a
   live ``RerunSession`` with the file sink only and with the in-process gRPC server
   (``--rerun-history 16MiB``): VmRSS per analysis after the first 50, the Python heap's
   change over the same analyses (``tracemalloc``), and the distinct entity paths each
   analysis adds (read back from the ``.rrd``).
3. Rotation: twelve ``RecordingStream`` objects in turn, each with 1,000 distinct paths,
   flushed, disconnected and dropped: resident memory and threads after each (does a fresh
   recording per trial give the per-path state back?).

The app gives every analysis's time series new entity paths (``.../v<k>``) so that nothing
stale is drawn; if resident memory grows by about (paths per analysis) × (bytes per
distinct path) while the Python heap stays flat, the growth is rerun's native per-path
state, not the app's objects.
"""

from __future__ import annotations

import argparse
import gc
import re
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mib() -> float:
    text = Path("/proc/self/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024


def per_path(calls: int) -> None:
    import rerun as rr

    print(f"1. rerun-sdk {rr.__version__}, file sink only, {calls} log calls")
    results = {}
    for kind in ("static", "columns"):
        for paths in ("same", "distinct"):
            rec = rr.RecordingStream("bench", recording_id=f"{kind}-{paths}")
            tmp = tempfile.NamedTemporaryFile(suffix=".rrd", delete=False)
            rec.set_sinks(rr.FileSink(tmp.name))

            def one(i, rec=rec, kind=kind, paths=paths):
                path = f"a/v{i}/x" if paths == "distinct" else "a/x"
                if kind == "static":
                    rec.log(path, rr.AnyValues(version=i, text="x" * 50), static=True)
                else:
                    rec.send_columns(
                        path,
                        indexes=[rr.TimeColumn("time", duration=np.arange(100) * 1e-3)],
                        columns=rr.Scalars.columns(scalars=np.zeros(100)),
                    )

            for i in range(2000):
                one(i)
            rec.flush(timeout_sec=30)
            r0 = rss_mib()
            for i in range(2000, calls):
                one(i)
            rec.flush(timeout_sec=30)
            kib = 1024 * (rss_mib() - r0) / (calls - 2000)
            results[(kind, paths)] = kib
            print(f"   {kind:8s} {paths:9s} paths: {kib:6.2f} KiB per call")
            rec.disconnect()
            Path(tmp.name).unlink(missing_ok=True)
    for kind in ("static", "columns"):
        same = max(results[(kind, "same")], 1e-3)
        print(f"   {kind}: distinct / same = {results[(kind, 'distinct')] / same:.1f}")


def app_path(n: int, grpc_server: bool, route: str = "direct") -> None:
    from oidviz.app import compute
    from oidviz.app.launch import free_port
    from oidviz.app.pipeline import run_analysis
    from oidviz.app.rr_session import RerunSession
    from oidviz.blas import limit_process
    from oidviz.io import default_dataset_path, load_trial
    from tests.app_rrd import read_rrd

    limit_process()
    data = compute._prepare(load_trial(default_dataset_path(), "dhydei-s2018-003"))
    base = compute.gui_default_settings(data).replace(route=route)
    sink = "file + gRPC server (16MiB history)" if grpc_server else "file only"
    print(f"2. run_analysis, {route} route, {n} random crops of dhydei-s2018-003, {sink}")
    # the server's path: a tab's warm-start cache (ml_lqr: each crop refined from the last)
    cache = compute.WarmStartCache()
    with tempfile.TemporaryDirectory() as tmp:
        grpc = free_port() if grpc_server else 0
        session = RerunSession(tmp, grpc_port=grpc, web_port=None, grpc_memory_limit="16MiB")
        _, r, _, _ = run_analysis(session, data, base, warm_cache=cache)
        a, b = r.segment
        rng = np.random.default_rng(0)
        tracemalloc.start()
        for i in range(n):
            lo, hi = rng.uniform(-0.01, 0.01, 2)
            crop = (round(a + lo, 3), round(b + hi, 3))
            run_analysis(session, data, base.replace(crop=crop), warm_cache=cache)
            if i == 49:
                session.rec.flush(timeout_sec=30)
                gc.collect()
                r0, py0 = rss_mib(), tracemalloc.get_traced_memory()[0]
        session.rec.flush(timeout_sec=30)
        gc.collect()
        r1, py1 = rss_mib(), tracemalloc.get_traced_memory()[0]
        tracemalloc.stop()
        session.close()
        paths = len(read_rrd(session.path))
        m = n - 50
        print(
            f"   {sink}: VmRSS {r0:.1f} -> {r1:.1f} MiB = {1024 * (r1 - r0) / m:.1f} KiB "
            f"per analysis; Python heap {(py1 - py0) / 1024 / m:+.2f} KiB per analysis; "
            f"{paths} entity paths in the .rrd = {paths / (n + 1):.1f} per analysis"
        )


def rotated_streams(rounds: int = 12, paths: int = 1000) -> None:
    """Would a fresh ``RecordingStream`` per trial (or every N analyses) free the per-path
    state? Each round makes a stream with a file sink, logs a static row and a 1,500-sample
    series to ``paths`` distinct paths, flushes, disconnects and drops it."""
    import os

    import rerun as rr

    print(f"3. {rounds} rotated RecordingStreams, {paths} distinct paths each, dropped after")
    t = np.arange(1500) / 7500.0
    rss, threads = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            rec = rr.RecordingStream("bench", recording_id=f"round-{r}")
            rec.set_sinks(rr.FileSink(f"{tmp}/round-{r}.rrd"))
            for i in range(paths):
                rec.log(f"a/v{i}/settings", rr.AnyValues(version=i, text="x" * 50), static=True)
                rec.send_columns(
                    f"a/v{i}/series",
                    indexes=[rr.TimeColumn("time", duration=t)],
                    columns=rr.Scalars.columns(scalars=np.sin(t + i)),
                )
            rec.flush(timeout_sec=30)
            rec.disconnect()
            del rec
            gc.collect()
            rss.append(rss_mib())
            threads.append(len(os.listdir("/proc/self/task")))
    print("   VmRSS MiB after each round: " + " ".join(f"{v:.1f}" for v in rss))
    print(
        f"   {1024 * (rss[-1] - rss[1]) / (rounds - 2):.0f} KiB per dropped stream after the "
        f"second; threads {threads[0]} -> {threads[-1]} "
        f"(+{(threads[-1] - threads[0]) / (rounds - 1):.1f} per stream)"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--analyses", type=int, default=300)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--case", choices=("all", "paths", "file", "grpc", "rotate"), default="all")
    ap.add_argument("--route", choices=("direct", "ml_lqr"), default="direct")
    args = ap.parse_args(argv)
    if args.analyses <= 50 or args.calls <= 2000:
        ap.error("--analyses must be > 50 and --calls > 2000")
    if args.case == "paths":
        per_path(args.calls)
    elif args.case in ("file", "grpc"):
        app_path(args.analyses, grpc_server=args.case == "grpc", route=args.route)
    elif args.case == "rotate":
        rotated_streams()
    else:
        print("command: python " + " ".join([sys.argv[0], *sys.argv[1:]]), flush=True)
        for case in ("paths", "file", "grpc", "rotate"):
            cmd = [sys.executable, __file__, "--case", case, "--analyses", str(args.analyses)]
            cmd += ["--route", args.route]
            subprocess.run([*cmd, "--calls", str(args.calls)], check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
