"""App recompute latency (crop change -> new Q̂/R̂ logged) and server memory.

Run:  python benchmarks/bench_app_recompute.py [--dataset /tmp/dh92.h5] [--repeats 60]

(the dataset is generated first if missing: ``oidviz generate --trials 92 --seed 1 --out
/tmp/dh92.h5``).

1. Worker path of one crop change, exactly what ``ClientUI._job_analyze`` runs, browser
   rendering excluded: prepared trial cached -> ``compute.make_settings`` ->
   ``pipeline.run_analysis`` (``compute.analyze`` -> oidviz.insect, ``compute.result_summary``,
   ``rr_log.log_trial_result`` into a live session: ``.rrd`` file sink + loopback gRPC
   server) -> flush. Crops are 0.5 s (3750 frames at 7500 Hz).
   a. Random crops of the trial with the most straight segments, with the tab's
      ``WarmStartCache`` (the server's path: no fast-stages preview once the inverse is
      known to be fast) and without it (preview + full analysis each time); baseline in the
      same run: uncached (load the trial from HDF5 + ``prepare_trial`` + the same).
   b. A crop drag where the approximate inverse LQR runs (found by scanning the dataset for
      a 0.5 s crop with a stable closed loop and no exact weights): successive crops shifted
      by steps ~N(0, 2 ms) rounded to the GUI's 1 ms. Warm = the server's path with the
      per-tab cache (the drag starts from one solved crop, not timed); cold = the same crops
      without a warm start; uncached = load + prepare + cold. Also the warm start's
      use/rejection counts and the gain errors of warm and cold on the same crops.
   Prints p50/p95 and the ratios.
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
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from oidviz.app.launch import ServeProcess, free_port
from oidviz.app.screenshot import CHROMIUM_ARGS


def rss_mib(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024


def pct(v, q):
    return float(np.percentile(np.asarray(v), q))


def find_drag_start(store, compute, step: float = 0.02):
    """(trial id, crop start) of a 0.5 s crop whose inverse LQR takes the approximate route
    (stable closed loop, no exact weights), searched over the dataset's trials; or None."""
    ins = compute.insect()
    for info in sorted(store.summary, key=lambda s: -s["n_straight_segments"]):
        d = store.get(info["trial_id"])
        t_end = float(d.trial.t[-1])
        for a in np.arange(0.0, max(0.0, t_end - 0.5) + 1e-9, step):
            s = compute.gui_default_settings(d, (float(a), float(a) + 0.5))
            r = ins.analyze(d.prepared, s, inverse=False)
            if r.K_hat is None:
                continue
            plant = ins.resolve_plant(s.plant, r.u0)
            if np.linalg.eigvals(plant.A - plant.B @ r.K_hat).real.max() >= 0:
                continue  # the inverse stops at once at the Hurwitz check
            full = compute.analyze(d, s)
            if full.inverse is not None and full.inverse.status == "approximate":
                return info["trial_id"], float(a)
    return None


def drag_offsets(rng, a0: float, lo: float, hi: float, n: int, sigma: float = 0.002):
    """Crop starts as a slider drag produces them: steps ~ N(0, sigma) s rounded to the GUI's
    1 ms, never zero, reflected at the ends of [lo, hi]."""
    out, a = [], a0
    for _ in range(n):
        step = round(float(rng.normal(0.0, sigma)), 3) or 0.001
        a = a + step
        if a < lo or a > hi:
            a = a - 2 * step
        out.append(round(min(max(a, lo), hi), 3))
    return out


def bench_recompute(dataset: Path, repeats: int, seed: int = 0) -> dict:
    from oidviz.app import compute
    from oidviz.app.pipeline import run_analysis
    from oidviz.app.rr_log import log_trial_kinematics
    from oidviz.app.rr_session import RerunSession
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

    def one(d, crop, cache=None):
        """One recompute as ClientUI._job_analyze runs it; returns (seconds, result, times)."""
        s = compute.gui_default_settings(d, crop)
        t0 = time.perf_counter()
        _, r, _, times = run_analysis(session, d, s, warm_cache=cache)
        session.rec.flush(timeout_sec=10.0)
        return time.perf_counter() - t0, r, times

    for _ in range(3):  # warm-up (imports, cvxpy problem cache)
        one(data, (0.05, 0.55))
    out: dict = {"trial": tid, "fs": data.trial.frame_rate}
    out["crop_frames"] = int(round(0.5 * data.trial.frame_rate))

    # 1. Random 0.5 s crops of the most-curated trial, with the tab's cache (as the server
    #    runs) and without it (preview + full analysis every time, as before the cache).
    crops = [float(rng.uniform(0.0, max(0.0, t_end - 0.5))) for _ in range(repeats)]
    for name, cache in (("random_cache", compute.WarmStartCache()), ("random_nocache", None)):
        ts, statuses = [], {}
        for a in crops:
            dt, r, _ = one(data, (a, a + 0.5), cache)
            ts.append(dt)
            statuses[r.status] = statuses.get(r.status, 0) + 1
        out[name] = ts
        out[name + "_statuses"] = statuses
    uncached = []
    for a in crops[: max(5, repeats // 6)]:
        t0 = time.perf_counter()
        d = compute._prepare(load_trial(dataset, tid))
        one(d, (a, a + 0.5))
        uncached.append(time.perf_counter() - t0)
    out["random_uncached"] = uncached

    # 2. A crop drag where the approximate inverse runs: successive 0.5 s crops shifted by
    #    small random steps. warm = the server's path (per-tab WarmStartCache); cold = the
    #    same sequence without a cache; uncached = load + prepare + cold.
    found = find_drag_start(store, compute)
    out["drag"] = None
    if found is not None:
        dtid, a0 = found
        d = store.get(dtid)
        log_trial_kinematics(session, d)
        hi = float(d.trial.t[-1]) - 0.5
        offs = drag_offsets(rng, a0, 0.0, hi, repeats)
        cache = compute.WarmStartCache()
        one(d, (a0, a0 + 0.5), cache)  # the drag starts from a solved crop (cold, not timed)
        warm, cold, ws_used, ws_rej, st_w, errs = [], [], 0, 0, {}, []
        for a in offs:
            dt, r, _ = one(d, (a, a + 0.5), cache)
            warm.append(dt)
            st_w[r.status] = st_w.get(r.status, 0) + 1
            info = compute.warm_start_info(r)
            ws_used += bool(info.get("used"))
            ws_rej += bool(info) and not info.get("used")
            dt_c, rc, _ = one(d, (a, a + 0.5))
            cold.append(dt_c)
            if r.inverse is not None and rc.inverse is not None and r.Q_hat is not None:
                if rc.Q_hat is not None:
                    errs.append((r.inverse.gain_error, rc.inverse.gain_error))
        unc = []
        for a in offs[: max(5, repeats // 6)]:
            t0 = time.perf_counter()
            d2 = compute._prepare(load_trial(dataset, dtid))
            one(d2, (a, a + 0.5))
            unc.append(time.perf_counter() - t0)
        e = np.array(errs) if errs else np.zeros((0, 2))
        out["drag"] = {
            "trial": dtid,
            "a0": a0,
            "span": (min(offs), max(offs)),
            "warm": warm,
            "cold": cold,
            "uncached": unc,
            "statuses": st_w,
            "ws_used": ws_used,
            "ws_rejected": ws_rej,
            "n_both": len(errs),
            "err_warm_med": float(np.median(e[:, 0])) if len(e) else float("nan"),
            "err_cold_med": float(np.median(e[:, 1])) if len(e) else float("nan"),
            "err_diff_max": float(np.max(e[:, 0] - e[:, 1])) if len(e) else float("nan"),
            "err_diff_min": float(np.min(e[:, 0] - e[:, 1])) if len(e) else float("nan"),
        }
    session.close()
    out["rrd_mib"] = session.path.stat().st_size / 2**20
    return out


def bench_kinds(dataset: Path, steps: int, trials: int | None, mq_seeds: int) -> None:
    """Per trial and route: pick (load + prepare + first analysis) and a crop drag.

    What a user waits for, per trial of ``dataset``: the trial switch (load + prepare + the
    first analysis of the default segment: preview on screen, then the final Q̂/R̂) and a
    crop drag of ``steps`` crops moved by 1 ms each, warm-started from the previous crop
    (the server path, one ``WarmStartCache`` per tab) and cold (the same crops, no cache).
    Both routes: ``ml_lqr`` (the app's default) and ``direct`` (the paper's two-step route,
    the baseline in the same run). Trials are grouped by the direct route's inverse-LQR
    kind on the picked segment (optimal, approximate, infeasible) and by the route's own
    status. Then the micro-quadrotor tab's computation at 1 % noise (Eq 19 weights).
    """
    from oidviz.app import compute
    from oidviz.app.pipeline import run_analysis
    from oidviz.app.rr_log import log_trial_kinematics
    from oidviz.app.rr_session import RerunSession
    from oidviz.blas import limit_process
    from oidviz.io import list_trials, load_trial

    limit_process()  # as the app's server runs (oidviz.blas)
    ids = list_trials(dataset)[: trials or None]
    tmp = tempfile.mkdtemp(prefix="oidviz-bench-kinds-")
    session = RerunSession(tmp, grpc_port=free_port(), web_port=None)

    def one(d, s, cache=None):
        t0 = time.perf_counter()
        _, r, _, times = run_analysis(session, d, s, warm_cache=cache)
        session.rec.flush(timeout_sec=10.0)
        return times["fast_s"], time.perf_counter() - t0, r

    rows = []
    warm_up = compute._prepare(load_trial(dataset, ids[0]))
    one(warm_up, compute.gui_default_settings(warm_up).replace(route="direct"))
    for tid in ids:
        t0 = time.perf_counter()
        d = compute._prepare(load_trial(dataset, tid))
        t_load = time.perf_counter() - t0
        log_trial_kinematics(session, d)
        kind = None
        for route in ("direct", "ml_lqr"):
            base = compute.gui_default_settings(d).replace(route=route)
            cache = compute.WarmStartCache()
            fast, final, r = one(d, base, cache)
            row = dict(trial=tid, route=route, load=t_load, pick_fast=fast, pick_final=final)
            row["status"] = r.status
            if route == "direct":
                kind = r.inverse_status or r.status
            row["kind"] = kind
            warm_fast, warm_final, cold_final = [], [], []
            if r.segment is not None and r.K_hat is not None:
                a, b = r.segment
                for k in range(1, steps + 1):
                    s = base.replace(crop=(round(a + 1e-3 * k, 3), round(b + 1e-3 * k, 3)))
                    f, tot, _ = one(d, s, cache)
                    warm_fast.append(f)
                    warm_final.append(tot)
                    cold_final.append(one(d, s)[1])
            row.update(warm_fast=warm_fast, warm_final=warm_final, cold_final=cold_final)
            rows.append(row)
        print(
            f"  {tid}: {kind:>11s}; load+prepare {t_load:.2f} s; "
            + "; ".join(
                f"{x['route']} pick {x['pick_final']:.2f} s"
                + (f", warm p50 {1e3 * statistics.median(x['warm_final']):.0f} ms"
                   if x["warm_final"] else "")
                for x in rows[-2:]
            ),
            flush=True,
        )  # fmt: skip
    session.close()

    def q(v, p):
        v = [x for x in v if np.isfinite(x)]
        return f"{1e3 * pct(v, p):7.0f}" if v else "      —"

    print(
        "\nms, p50/p95 per route and the direct route's kind (preview = segment, filtered "
        "signals, K̂ and fits on screen; final = Q̂/R̂ with intervals); switch = load + prepare"
        " + the first analysis"
    )
    print(
        f"{'route':7s} {'kind':11s} {'n':>3s} | {'switch p50':>10s} {'p95':>7s} | "
        f"{'warm preview p50':>16s} {'p95':>7s} | {'warm final p50':>14s} {'p95':>7s} | "
        f"{'cold final p50':>14s} {'p95':>7s}"
    )
    for route in ("ml_lqr", "direct"):
        for kind in sorted({r["kind"] for r in rows}):
            g = [r for r in rows if r["route"] == route and r["kind"] == kind]
            if not g:
                continue
            sw = [r["load"] + r["pick_final"] for r in g]
            wf = [x for r in g for x in r["warm_fast"]]
            wt = [x for r in g for x in r["warm_final"]]
            ct = [x for r in g for x in r["cold_final"]]
            print(
                f"{route:7s} {kind:11s} {len(g):3d} | {q(sw, 50):>10s} {q(sw, 95)} | "
                f"{q(wf, 50):>16s} {q(wf, 95)} | {q(wt, 50):>14s} {q(wt, 95)} | "
                f"{q(ct, 50):>14s} {q(ct, 95)}"
            )
    for route in ("ml_lqr", "direct"):
        st = {}
        for r in rows:
            if r["route"] == route:
                st[r["status"]] = st.get(r["status"], 0) + 1
        print(f"{route} statuses at the picked segment: {st}")
    ml = [x for r in rows if r["route"] == "ml_lqr" for x in r["warm_final"]]
    dr = [x for r in rows if r["route"] == "direct" for x in r["warm_final"]]
    if ml and dr:
        ratio = statistics.median(ml) / statistics.median(dr)
        print(f"ratio warm final p50 ml_lqr / direct: {ratio:.1f}")
    compute.run_microquad_case([10, 10, 5, 1, 1], 20.0, 0.01, 99)  # imports, cvxpy compile
    times = []
    for seed in range(mq_seeds):
        t0 = time.perf_counter()
        compute.run_microquad_case([10, 10, 5, 1, 1], 20.0, 0.01, seed)
        times.append(time.perf_counter() - t0)
    print(
        f"micro-quadrotor tab, Eq 19 weights, 1 % noise (compute.run_microquad_case): "
        f"median {statistics.median(times):.2f} s, max {max(times):.2f} s over seeds "
        f"0-{mq_seeds - 1}"
    )


def fmt(ts) -> str:
    return f"p50 {1e3 * pct(ts, 50):.1f} ms, p95 {1e3 * pct(ts, 95):.1f} ms (n={len(ts)})"


def browse(url: str, n: int, dataset: Path) -> int:
    """Pick ``n`` trials one after another in headless chromium (each fully analysed)."""
    import re as _re

    from playwright.sync_api import sync_playwright

    from oidviz.io import list_trials

    ids = list_trials(dataset)[:n]
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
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
    srv = ServeProcess(dataset, Path(tmp), timeout=60.0)
    proc = srv.proc
    try:
        time.sleep(2.0)
        server_rss = rss_mib(proc.pid)
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        viewer_rss = sum(rss_mib(int(p)) for p in kids.stdout.split())
        browsed = browse(srv.url, browse_n, dataset) if browse_n else 0
        server_rss_browsed = rss_mib(proc.pid) if browse_n else float("nan")
    finally:
        srv.stop()
    # In-process: every trial loaded + prepared once through the app's LRU cache.
    store = compute.TrialStore(dataset, cache_size=4)
    t0 = time.perf_counter()
    for tid in store.ids:
        store.get(tid)
    load_all_s = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "serve_cmd": " ".join(srv.cmd[2:]),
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
    ap.add_argument(
        "--kinds",
        action="store_true",
        help="per trial and route: switch, warm and cold drag times by kind (then stop)",
    )
    ap.add_argument("--steps", type=int, default=5, help="crops per drag (--kinds)")
    ap.add_argument("--trials", type=int, default=None, help="first N trials only (--kinds)")
    ap.add_argument("--mq-seeds", type=int, default=3, help="micro-quadrotor runs (--kinds)")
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
    if args.kinds:
        print(f"command: python benchmarks/bench_app_recompute.py {' '.join(sys.argv[1:])}")
        print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
        bench_kinds(dataset, args.steps, args.trials, args.mq_seeds)
        print(f"load average at end: {os.getloadavg()[0]:.2f}")
        return 0
    print(
        f"command: python benchmarks/bench_app_recompute.py --dataset {dataset} "
        f"--repeats {args.repeats} --browse {args.browse}"
    )
    r = bench_recompute(dataset, args.repeats)
    med = statistics.median
    print(
        f"recompute on {r['trial']} ({r['fs']:.0f} Hz, 0.5 s crops = {r['crop_frames']} "
        f"frames), {args.repeats} random crop changes; worker path = settings -> analyze "
        f"-> log -> flush (target p95 < 100 ms):"
    )
    rc, rn, ru = r["random_cache"], r["random_nocache"], r["random_uncached"]
    print(f"  with the tab's cache (server path): {fmt(rc)}; statuses {r['random_cache_statuses']}")
    print(f"  no cache (preview + full analysis): {fmt(rn)}; ratio p50 {med(rn) / med(rc):.2f}x")
    print(
        f"  baseline uncached (load + prepare + no cache): {fmt(ru)}; ratio p50 "
        f"{med(ru) / med(rc):.1f}x"
    )
    dr = r["drag"]
    if dr is None:
        print("  no 0.5 s crop of this dataset takes the approximate inverse: no drag measured")
    else:
        w, c, u = dr["warm"], dr["cold"], dr["uncached"]
        print(
            f"crop drag on {dr['trial']} from {dr['a0']:.3f} s (starts within "
            f"{dr['span'][0]:.3f}-{dr['span'][1]:.3f} s, steps ~N(0, 2 ms) rounded to 1 ms), "
            f"{len(w)} steps; statuses {dr['statuses']}:"
        )
        print(
            f"  warm start (server path, per-tab cache): {fmt(w)}; warm start used "
            f"{dr['ws_used']}, rejected (full multi-start) {dr['ws_rejected']}"
        )
        print(
            f"  cold (no warm start, preview + full): {fmt(c)}; ratio cold/warm p50 "
            f"{med(c) / med(w):.1f}x, p95 {pct(c, 95) / pct(w, 95):.1f}x"
        )
        print(
            f"  baseline uncached (load + prepare + cold): {fmt(u)}; ratio p50 "
            f"{med(u) / med(w):.1f}x"
        )
        print(
            f"  gain error ‖K_opt − K̂‖/‖K̂‖ over {dr['n_both']} steps with both approximate: "
            f"median warm {dr['err_warm_med']:.4f}, cold {dr['err_cold_med']:.4f}; warm − cold "
            f"from {dr['err_diff_min']:+.4f} to {dr['err_diff_max']:+.4f}"
        )
    print(f"  session .rrd {r['rrd_mib']:.1f} MiB")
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
