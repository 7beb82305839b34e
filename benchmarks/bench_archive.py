"""An archive end to end: ``oidviz generate --shards`` then ``oidviz analyze --out`` on Dask.

Runs the two commands a lab would run, as subprocesses, and samples every ``--every``
seconds the client process's resident memory (``VmRSS`` of ``/proc/PID/status``) and the
summed memory of its children (the Dask workers and nanny processes). During the analysis
it also counts the rows already written to the output's crash-safe part files, so the
client's memory can be read against the number of trials finished: the client keeps one
summary row per trial (:mod:`oidviz.summary`) and nothing else should grow with the trials.

Prints, for each command, its wall time, trials/s, the client's peak RSS and its RSS at
10/25/50/75/100 % of the trials done, the workers' peak, and the size of the result rows
(the Parquet table in memory and on disk), then the load average.

    python benchmarks/bench_archive.py --trials 10000 --shards 100 --workers 2 --dir /tmp/arch
    python benchmarks/bench_archive.py --trials 200 --shards 4 --dir /tmp/arch   # a quick run

The generated files stay in ``--dir`` (about 1.3 MB per trial); ``--keep`` is implied.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path


def _rss_mb(pid: int) -> float:
    """Resident memory of one process in MB (0 when it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return 0.0


def _children(pid: int) -> list[int]:
    """Every descendant process id of ``pid`` (read from each thread's /proc children list)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = []
        for task in Path(f"/proc/{p}/task").glob("*"):  # a child belongs to the thread that made it
            try:
                kids += [int(c) for c in (task / "children").read_text().split()]
            except (FileNotFoundError, ProcessLookupError, PermissionError):
                pass
        out += kids
        todo += kids
    return out


class _Sampler(threading.Thread):
    """Sample (seconds, client MB, children MB, rows done) until the process exits."""

    def __init__(self, proc: subprocess.Popen, every: float, parts: Path | None):
        super().__init__(daemon=True)
        self.proc, self.every, self.parts = proc, every, parts
        self.samples: list[tuple[float, float, float, int]] = []
        self._seen: dict[str, int] = {}

    def _rows_done(self) -> int:
        if self.parts is None or not self.parts.is_dir():
            return sum(self._seen.values())
        for p in self.parts.glob("part-*.json"):
            if p.name not in self._seen:
                try:
                    self._seen[p.name] = len(json.loads(p.read_text())["rows"])
                except (OSError, ValueError, KeyError):
                    pass  # being written or already compacted: counted next time
        return sum(self._seen.values())

    def run(self) -> None:
        t0 = time.perf_counter()
        while self.proc.poll() is None:
            kids = sum(_rss_mb(k) for k in _children(self.proc.pid))
            self.samples.append(
                (time.perf_counter() - t0, _rss_mb(self.proc.pid), kids, self._rows_done())
            )
            time.sleep(self.every)


def _run(cmd: list[str], every: float, parts: Path | None = None) -> tuple[float, _Sampler]:
    print("$ " + " ".join(cmd[2:] if cmd[1] == "-m" else cmd), flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    s = _Sampler(proc, every, parts)
    s.start()
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    s.join()
    if proc.returncode != 0:
        sys.exit(f"{cmd[3]} failed (exit {proc.returncode}):\n{err[-2000:]}")
    return wall, s


def _report(name: str, wall: float, s: _Sampler, n: int, by_rows: bool) -> None:
    client = [c for _, c, _, _ in s.samples]
    kids = [k for _, _, k, _ in s.samples]
    print(f"{name}: {wall:.1f} s wall, {n / wall:.2f} trials/s; {len(s.samples)} samples")
    print(f"  client peak RSS {max(client, default=0):.0f} MB; "
          f"workers (children) peak {max(kids, default=0):.0f} MB summed")  # fmt: skip
    marks = []
    for frac in (0.10, 0.25, 0.50, 0.75, 1.00):
        if by_rows:
            hit = [x for x in s.samples if x[3] >= frac * n]
            at = hit[0] if hit else (s.samples[-1] if s.samples else None)
            label = f"{frac:.0%} rows"
        else:
            at = next((x for x in s.samples if x[0] >= frac * s.samples[-1][0]), None)
            label = f"{frac:.0%} time"
        if at is not None:
            marks.append(f"{label} ({at[3]} done, {at[0]:.0f} s): {at[1]:.0f} MB")
    for m in marks:
        print("  client RSS at " + m)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--shards", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--route", default="direct", choices=("direct", "closed_loop", "ml_lqr"))
    ap.add_argument("--dir", required=True, help="folder for the shards and the results")
    ap.add_argument("--every", type=float, default=2.0, help="sampling period, s")
    ap.add_argument("--skip-generate", action="store_true",
                    help="the shards are already in --dir")  # fmt: skip
    a = ap.parse_args()
    print("command: python " + " ".join([sys.argv[0], *sys.argv[1:]]))
    print(f"cores: {os.cpu_count()}; load average at start: {os.getloadavg()[0]:.2f}")
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    py = [sys.executable, "-m", "oidviz.cli"]
    if not a.skip_generate:
        gen = [*py, "generate", "--trials", str(a.trials), "--seed", str(a.seed),
               "--shards", str(a.shards), "--workers", str(a.workers), "--quiet",
               "--out", str(d / "set.h5")]  # fmt: skip
        wall, s = _run(gen, a.every)
        _report("generate", wall, s, a.trials, by_rows=False)
    shards = sorted(d.glob("set-*.h5"))
    size = sum(p.stat().st_size for p in shards)
    print(f"  {len(shards)} shards, {size / 1e9:.2f} GB on disk")
    out = d / "results.parquet"
    ana = [*py, "analyze", *map(str, shards), "--route", a.route, "--workers", str(a.workers),
           "--quiet", "--out", str(out)]  # fmt: skip
    wall, s = _run(ana, a.every, parts=d / f".{out.name}.parts")
    _report("analyze", wall, s, a.trials, by_rows=True)
    import pyarrow.parquet as pq

    table = pq.read_table(out)
    statuses: dict[str, int] = {}
    for v in table.column("status").to_pylist():
        statuses[v] = statuses.get(v, 0) + 1
    print(f"  {table.num_rows} rows; statuses {dict(sorted(statuses.items()))}")
    print(f"  result rows: {table.nbytes / 1e6:.1f} MB as an Arrow table, "
          f"{out.stat().st_size / 1e6:.1f} MB as Parquet")  # fmt: skip
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
