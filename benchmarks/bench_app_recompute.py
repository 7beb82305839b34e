"""App recompute latency (crop change -> new Q̂/R̂ logged) and server memory.

Run:  python benchmarks/bench_app_recompute.py [--dataset /tmp/dh92.h5] [--repeats 60]

(the dataset is generated first if missing: ``oidviz generate --trials 92 --seed 1 --out
/tmp/dh92.h5``).

1. Worker path of one crop change, exactly what ``ClientUI._job_analyze`` runs, browser
   rendering excluded: prepared trial cached -> ``compute.make_settings`` ->
   ``compute.analyze`` (oidviz.insect) -> ``compute.result_summary`` -> ``rr_log.
   log_trial_result`` into a live session (``.rrd`` file sink + loopback gRPC server) -> flush.
   Crops are 0.5 s (3750 frames at 7500 Hz) at random offsets. Baseline in the same run: the
   uncached path (load the trial from HDF5 + ``prepare_trial`` + the same), i.e. what a
   recompute would cost without the cache. Prints p50/p95 and the ratio.
2. Memory: ``oidviz serve DATASET`` as a subprocess with the 92-trial dataset open (trials
   load lazily: only the summary is read), its resident set (VmRSS of the server and of the
   rerun web-viewer child); and, in this process, the peak RSS after loading and preparing
   every trial once through the app's LRU cache (4 trials kept).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_mib(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024


def pct(v, q):
    return float(np.percentile(np.asarray(v), q))


def bench_recompute(dataset: Path, repeats: int, seed: int = 0) -> dict:
    from oidviz.app import compute
    from oidviz.app.rr_log import RerunSession, log_trial_kinematics
    from oidviz.app.server import run_analysis
    from oidviz.io import load_trial

    store = compute.TrialStore(dataset)
    # A trial with a straight segment (as a user would curate); longest one wins.
    infos = sorted(store.summary, key=lambda s: -s["n_straight_segments"])
    tid = infos[0]["trial_id"]
    tmp = tempfile.mkdtemp(prefix="oidviz-bench-")
    session = RerunSession(tmp, grpc_port=free_port(), web_port=None)
    data = store.get(tid)
    log_trial_kinematics(session, data)
    t_end = float(data.trial.t[-1])
    rng = np.random.default_rng(seed)
    fast_times: list[float] = []

    def one(d, crop):
        s = compute.gui_default_settings(d, crop)
        t_start = time.perf_counter()
        fast = {}

        def on_preview(preview, psum, version, t_fast):
            session.rec.flush(timeout_sec=10.0)
            fast["s"] = time.perf_counter() - t_start

        _, r, _, _ = run_analysis(session, d, s, on_preview=on_preview)
        session.rec.flush(timeout_sec=10.0)
        fast_times.append(fast.get("s", float("nan")))
        return r

    for _ in range(3):  # warm-up (imports, cvxpy problem cache)
        one(data, (0.05, 0.55))
    fast_times.clear()
    cached, stages, statuses = [], [], {}
    for _ in range(repeats):
        a = float(rng.uniform(0.0, max(0.0, t_end - 0.5)))
        t0 = time.perf_counter()
        r = one(data, (a, a + 0.5))
        cached.append(time.perf_counter() - t0)
        stages.append(sum(r.timings.values()))
        statuses[r.status] = statuses.get(r.status, 0) + 1
    cached_fast = list(fast_times)
    uncached = []
    for _ in range(max(5, repeats // 6)):
        a = float(rng.uniform(0.0, max(0.0, t_end - 0.5)))
        t0 = time.perf_counter()
        d = compute._prepare(load_trial(dataset, tid))
        one(d, (a, a + 0.5))
        uncached.append(time.perf_counter() - t0)
    # The slow case: a trial whose inverse really solves (the approximate inverse of Priess
    # et al. 2015, or the exact LMI), automatic segment, so the inverse runs each time.
    slow, slow_tid, slow_status = [], None, None
    for info in store.summary:
        d = store.get(info["trial_id"])
        r0 = compute.analyze(d, compute.default_settings(d))
        if r0.inverse is not None and r0.Q_hat is not None:
            slow_tid, slow_status = info["trial_id"], r0.status
            log_trial_kinematics(session, d)
            fast_times.clear()
            for _ in range(max(5, repeats // 6)):
                t0 = time.perf_counter()
                one(d, None)
                slow.append(time.perf_counter() - t0)
            break
    session.close()
    return {
        "slow_trial": slow_tid,
        "slow_status": slow_status,
        "slow_p50_ms": 1e3 * pct(slow, 50) if slow else float("nan"),
        "slow_p95_ms": 1e3 * pct(slow, 95) if slow else float("nan"),
        "slow_n": len(slow),
        "slow_fast_p95_ms": 1e3 * pct(fast_times, 95) if slow else float("nan"),
        "cached_fast_p95_ms": 1e3 * np.nanpercentile(cached_fast, 95)
        if np.isfinite(cached_fast).any()
        else float("nan"),
        "trial": tid,
        "fs": data.trial.frame_rate,
        "crop_frames": int(round(0.5 * data.trial.frame_rate)),
        "cached_p50_ms": 1e3 * pct(cached, 50),
        "cached_p95_ms": 1e3 * pct(cached, 95),
        "analyze_stages_p50_ms": 1e3 * pct(stages, 50),
        "uncached_p50_ms": 1e3 * pct(uncached, 50),
        "ratio_uncached_over_cached": statistics.median(uncached) / statistics.median(cached),
        "statuses": statuses,
        "rrd_mib": session.path.stat().st_size / 2**20,
    }


def url_of(lines) -> str:
    for line in lines:
        if line.startswith("oidviz serve: app"):
            return line.split()[-1]
    raise RuntimeError("no app URL printed:\n" + "".join(lines))


def browse(url: str, n: int, dataset: Path) -> int:
    """Pick ``n`` trials one after another in headless chromium (each fully analysed)."""
    import re as _re

    from playwright.sync_api import sync_playwright

    from oidviz.io import list_trials

    args = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
    ]
    ids = list_trials(dataset)[:n]
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=args)
        page = b.new_page(viewport={"width": 1400, "height": 1000})
        page.set_default_timeout(60_000)
        page.goto(url)
        for tid in ids:
            page.get_by_role("combobox", name="trial").click()
            page.get_by_role("option", name=_re.compile(_re.escape(tid))).click()
            page.get_by_text(_re.compile(rf"rerun trial/{_re.escape(tid)}/v")).wait_for()
        b.close()
    return len(ids)


def bench_memory(dataset: Path, browse_n: int = 0) -> dict:
    from oidviz.app import compute

    tmp = tempfile.mkdtemp(prefix="oidviz-bench-serve-")
    cmd = [
        sys.executable,
        "-m",
        "oidviz.cli",
        "serve",
        str(dataset),
        "--port",
        str(free_port()),
        "--rerun-port",
        str(free_port()),
        "--rerun-web-port",
        str(free_port()),
        "--sessions",
        tmp,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = []
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            line = proc.stdout.readline()
            out.append(line)
            if "ready" in line or not line:
                break
        time.sleep(2.0)
        server_rss = rss_mib(proc.pid)
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        viewer_rss = sum(rss_mib(int(p)) for p in kids.stdout.split())
        browsed = browse(url_of(out), browse_n, dataset) if browse_n else 0
        server_rss_browsed = rss_mib(proc.pid) if browse_n else float("nan")
    finally:
        proc.terminate()
        proc.wait(30)
    # In-process: every trial loaded + prepared once through the app's LRU cache.
    store = compute.TrialStore(dataset, cache_size=4)
    t0 = time.perf_counter()
    for tid in store.ids:
        store.get(tid)
    load_all_s = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "serve_cmd": " ".join(cmd[2:]),
        "server_rss_mib": server_rss,
        "viewer_rss_mib": viewer_rss,
        "n_trials": len(store.ids),
        "load_all_s": load_all_s,
        "peak_rss_after_all_trials_mib": peak,
        "serve_exit": proc.returncode,
        "browsed": browsed,
        "server_rss_browsed_mib": server_rss_browsed,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", default="/tmp/dh92.h5")
    ap.add_argument("--repeats", type=int, default=60)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument(
        "--browse",
        type=int,
        default=20,
        help="trials to pick in headless chromium before the 2nd RSS reading (0 = none)",
    )
    args = ap.parse_args()
    dataset = Path(args.dataset)
    if not dataset.exists():
        gen = [
            sys.executable,
            "-m",
            "oidviz.cli",
            "generate",
            "--trials",
            "92",
            "--seed",
            "1",
            "--out",
            str(dataset),
        ]
        print("generating:", " ".join(gen[2:]), flush=True)
        subprocess.run(gen, check=True)
    print(
        f"command: python benchmarks/bench_app_recompute.py --dataset {dataset} "
        f"--repeats {args.repeats} --browse {args.browse}"
    )
    r = bench_recompute(dataset, args.repeats)
    print(
        f"recompute on {r['trial']} ({r['fs']:.0f} Hz, 0.5 s crops = {r['crop_frames']} "
        f"frames), {args.repeats} crop changes:"
    )
    print(
        f"  cached worker path (settings -> analyze -> log -> flush): "
        f"p50 {r['cached_p50_ms']:.1f} ms, p95 {r['cached_p95_ms']:.1f} ms "
        f"(target p95 < 100 ms); its fast stages logged after p95 "
        f"{r['cached_fast_p95_ms']:.1f} ms"
    )
    print(
        f"  of which oidviz.insect.analyze stages (its timings): p50 "
        f"{r['analyze_stages_p50_ms']:.1f} ms"
    )
    print(
        f"  baseline uncached (load + prepare + same): p50 {r['uncached_p50_ms']:.1f} ms; "
        f"ratio uncached/cached {r['ratio_uncached_over_cached']:.1f}x"
    )
    print(f"  statuses: {r['statuses']}; session .rrd {r['rrd_mib']:.1f} MiB")
    if r["slow_trial"]:
        print(
            f"  trial with Q̂/R̂ ({r['slow_trial']}, status {r['slow_status']}), automatic "
            f"segment, {r['slow_n']} recomputes: p50 {r['slow_p50_ms']:.0f} ms, p95 "
            f"{r['slow_p95_ms']:.0f} ms (the inverse-LQR solve dominates); fast stages "
            f"(segment, filter, K̂, simulation) logged first: p95 {r['slow_fast_p95_ms']:.1f} ms"
        )
    else:
        print("  no trial of this dataset gave Q̂/R̂ (every inverse short-circuited)")
    if not args.skip_memory:
        import shutil

        browse_n = (
            args.browse if shutil.which("chromium") or Path("/usr/bin/chromium").exists() else 0
        )
        m = bench_memory(dataset, browse_n)
        print(
            f"memory: `{m['serve_cmd']}`: server RSS {m['server_rss_mib']:.0f} MiB, rerun "
            f"web viewer {m['viewer_rss_mib']:.0f} MiB (limit 1536 MiB)"
        )
        if m["browsed"]:
            print(
                f"  after picking {m['browsed']} trials in headless chromium (each loaded, "
                f"analysed, logged; 4 kept in the cache): server RSS "
                f"{m['server_rss_browsed_mib']:.0f} MiB"
            )
        print(
            f"  in-process: all {m['n_trials']} trials loaded+prepared through the 4-trial "
            f"cache in {m['load_all_s']:.1f} s; peak RSS {m['peak_rss_after_all_trials_mib']:.0f}"
            f" MiB"
        )
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
