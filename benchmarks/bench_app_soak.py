"""Soak test of ``oidviz serve``: threads and memory of the server under continuous use.

Run:  nice python benchmarks/bench_app_soak.py [--minutes 10] [--trials 4] [--viewer]

The real app (``oidviz serve`` in a subprocess on free loopback ports, the bundled rerun web
viewer started as usual) on a small generated dataset (``oidviz generate --trials N --seed 3
--straight-fraction 1 --escape-fraction 0 --tracking-noise-scale 0 --dropout-rate 0``, the
browser tests' dataset), driven in headless Chromium (Debian's ``/usr/bin/chromium`` through
playwright, the browser tests' helpers): crop-thumb drags to random positions one after
another, and a switch to the next trial every ``--switch-s`` seconds. Every ``--interval``
seconds the server process's ``Threads`` and ``VmRSS`` (``/proc/<pid>/status``) are recorded,
with those of the rerun web-viewer child and the analysis version the page shows.

Prints every sample, then the means of the first and the last minute and their difference
(goal: threads constant, RSS growth after the first minute <= 50 MB). With ``--viewer`` a
second page keeps the rerun web viewer open (a live gRPC client; heavy under software
rendering on a small machine).
"""

from __future__ import annotations

import argparse
import collections
import random
import re
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oidviz.app.launch import ServeProcess  # noqa: E402
from oidviz.app.screenshot import CHROMIUM_ARGS  # noqa: E402
from tests.app_rrd import generate  # noqa: E402
from tests.integration.test_browser import drag_thumb, open_app, pick_trial  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
VERSION = re.compile(r"version: v(\d+) \(rerun trial/")


def proc_status(pid: int) -> tuple[int, float] | None:
    """(threads, VmRSS in MiB) of a process, or None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    threads = int(re.search(r"Threads:\s+(\d+)", text).group(1))
    rss = int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024
    return threads, rss


def thread_census(pid: int) -> collections.Counter:
    """Thread names (``/proc/<pid>/task/*/comm``) of a process, counted."""
    names = collections.Counter()
    for comm in Path(f"/proc/{pid}/task").glob("*/comm"):
        try:
            names[comm.read_text().strip()] += 1
        except OSError:
            pass
    return names


def children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


class Sampler(threading.Thread):
    """Every ``interval`` s: (elapsed s, server threads, server RSS, viewer RSS, version)."""

    def __init__(self, pid: int, interval: float, version_of):
        super().__init__(daemon=True)
        self.pid, self.interval, self.version_of = pid, interval, version_of
        self.samples: list[tuple[float, int, float, float, int]] = []
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self.census: list[collections.Counter] = []

    def sample(self) -> None:
        got = proc_status(self.pid)
        if got is None:
            return
        viewer = sum((proc_status(c) or (0, 0.0))[1] for c in children(self.pid))
        row = (time.monotonic() - self.t0, got[0], got[1], viewer, self.version_of())
        self.samples.append(row)
        self.census.append(thread_census(self.pid))
        print(
            f"  t={row[0]:6.0f} s  threads={row[1]:4d}  server RSS={row[2]:7.1f} MiB  "
            f"viewer RSS={row[3]:7.1f} MiB  version=v{row[4]}",
            flush=True,
        )

    def run(self) -> None:
        self.t0 = time.monotonic()
        self.sample()
        while not self.stop.wait(self.interval):
            self.sample()


def summary(samples, minute: float = 60.0) -> None:
    start, end = samples[0][0], samples[-1][0]
    first = [s for s in samples if s[0] <= start + minute]
    last = [s for s in samples if s[0] >= end - minute]

    def mean(rows, i):
        return statistics.fmean(r[i] for r in rows)

    print(
        f"\nsamples: {len(samples)} over {end - start:.0f} s; "
        f"first minute {len(first)}, last {len(last)}"
    )
    print(f"{'':22s} {'first min':>10s} {'last min':>10s} {'change':>9s}")
    for name, i in (("server threads", 1), ("server RSS MiB", 2), ("viewer RSS MiB", 3)):
        a, b = mean(first, i), mean(last, i)
        print(f"{name:22s} {a:10.1f} {b:10.1f} {b - a:+9.1f}")
    print(f"{'server threads max':22s} {max(s[1] for s in samples):10d}")
    print(f"{'server RSS max MiB':22s} {max(s[2] for s in samples):10.1f}")
    print(f"analyses shown: v{samples[0][4]} -> v{samples[-1][4]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the run (default 10)")
    ap.add_argument("--trials", type=int, default=4, help="trials in the generated dataset")
    ap.add_argument("--interval", type=float, default=10.0, help="sampling interval, s")
    ap.add_argument("--switch-s", type=float, default=60.0, help="switch trial every ... s")
    ap.add_argument("--viewer", action="store_true", help="also keep the rerun viewer open")
    ap.add_argument("--seed", type=int, default=0, help="seed of the drag positions")
    ap.add_argument("--rerun-history", default=None, help="passed to oidviz serve")
    args = ap.parse_args(argv)
    if args.minutes <= 0 or args.interval <= 0 or args.trials < 1:
        ap.error("--minutes and --interval must be > 0 and --trials >= 1")
    print("command: python " + " ".join([sys.argv[0], *sys.argv[1:]]), flush=True)

    from playwright.sync_api import sync_playwright

    from oidviz.io import read_summary

    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="oidviz-soak-") as tmp:
        dataset = generate(
            Path(tmp) / "soak.h5", trials=args.trials, seed=3, tracking_noise=0.0, dropouts=0.0
        )
        tids = [s["trial_id"] for s in read_summary(dataset)]
        extra = ["--rerun-history", args.rerun_history] if args.rerun_history else []
        srv = ServeProcess(dataset, Path(tmp) / "sessions", extra=extra)
        print(f"server pid {srv.proc.pid}: {srv.url}", flush=True)
        shown = [0]
        drags = switches = errors = 0
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                ctx, page = open_app(browser, srv.url)
                # The server is measured, not the browser: do not software-render the 3D
                # scene (it takes most of a small machine's CPU and slows every drag).
                page.add_style_tag(content="canvas { display: none !important; }")
                if args.viewer and srv.info.get("rerun"):
                    vpage = ctx.new_page()
                    vpage.goto(srv.info["rerun"])

                def version_now() -> int:
                    return shown[0]

                sampler = Sampler(srv.proc.pid, args.interval, version_now)
                pick_trial(page, tids[0])
                sampler.start()
                end = time.monotonic() + args.minutes * 60
                next_switch = time.monotonic() + args.switch_s
                k = 0
                while time.monotonic() < end and srv.proc.poll() is None:
                    try:
                        if time.monotonic() >= next_switch and len(tids) > 1:
                            k = (k + 1) % len(tids)
                            pick_trial(page, tids[k])
                            switches += 1
                            next_switch = time.monotonic() + args.switch_s
                        # end thumb in the right half, start thumb in the left: a valid crop
                        drag_thumb(page, 1, rng.uniform(0.55, 0.9))
                        drag_thumb(page, 0, rng.uniform(0.05, 0.4))
                        drags += 2
                        page.wait_for_timeout(rng.uniform(300, 1500))
                        m = VERSION.search(page.locator("body").inner_text())
                        if m:
                            shown[0] = int(m.group(1))
                    except Exception as exc:  # noqa: BLE001 - a soak keeps going; counted
                        errors += 1
                        print(f"  driver error ({type(exc).__name__}): {exc}"[:300], flush=True)
                sampler.stop.set()
                sampler.join(args.interval + 5)
                sampler.sample()
                ctx.close()
                browser.close()
        finally:
            alive = srv.proc.poll() is None
            code = srv.stop()
        print(f"\ndrags {drags}, trial switches {switches}, driver errors {errors}")
        print(f"server alive at the end: {alive}; exit code after SIGTERM: {code}")
        if not sampler.samples:
            print("no samples")
            return 1
        summary(sampler.samples)
        first, last = sampler.census[0], sampler.census[-1]
        print("\nserver threads by name (first sample -> last):")
        for name in sorted(set(first) | set(last)):
            if first[name] != last[name] or first[name] > 1:
                print(f"  {name:20s} {first[name]:4d} -> {last[name]:4d}")
        return 0 if alive and code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
