"""Helpers for the app tests: read an .rrd back with rerun's RrdReader, generate datasets."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path


def read_rrd(path) -> dict[str, dict[str, list]]:
    """``{entity_path: {column: [values...]}}`` of every data column (index columns skipped).

    Uses ``rerun.chunk.RrdReader(path).stream()`` (rerun-sdk 0.41); chunks of one entity are
    concatenated in file order.
    """
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        ent = str(chunk.entity_path)
        for name, field in zip(batch.schema.names, batch.schema, strict=True):
            meta = field.metadata or {}
            if meta.get(b"rerun:kind") != b"data":
                continue
            out[ent][name].extend(batch.column(name).to_pylist())
    return out


def settings_versions(rrd: dict, trial_id: str) -> dict[int, dict]:
    """Per analysis version of a trial: the logged ``oid/settings`` values (decoded JSON)."""
    prefix = f"/trial/{trial_id}/v"
    found = {}
    for ent, cols in rrd.items():
        if ent.startswith(prefix) and ent.endswith("/oid/settings"):
            v = int(ent[len(prefix) :].split("/")[0])

            def last(name, cols=cols):
                vals = [x for x in cols.get(name, []) if x is not None]
                return (
                    vals[-1][0]
                    if vals and isinstance(vals[-1], list)
                    else (vals[-1] if vals else None)
                )

            found[v] = {
                "crop": [last("crop_start"), last("crop_stop")],
                "status": last("status"),
                "QR": json.loads(last("QR_json")),
                "K_hat": json.loads(last("K_hat_json")),
                "segment": json.loads(last("segment_json")),
            }
    return found


def generate(
    path: Path, trials: int = 2, seed: int = 1, tracking_noise: float = 1.0, dropouts: float = 2.0
) -> Path:
    """A small synthetic dataset with straight segments and no escapes (``oidviz generate``)."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "oidviz.cli",
            "generate",
            "--trials",
            str(trials),
            "--seed",
            str(seed),
            "--straight-fraction",
            "1",
            "--escape-fraction",
            "0",
            "--tracking-noise-scale",
            str(tracking_noise),
            "--dropout-rate",
            str(dropouts),
            "--out",
            str(path),
        ],
        check=True,
        capture_output=True,
    )
    return path


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServeProcess:
    """``oidviz serve`` in a subprocess on free ports; parses the URLs it prints."""

    def __init__(self, dataset: Path, sessions: Path, *, viewer: bool = True, timeout=90.0):
        import os
        import time

        self.cmd = [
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
            str(sessions),
        ]
        if not viewer:
            self.cmd.append("--no-rerun-viewer")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            self.cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        self.lines: list[str] = []
        self.info: dict[str, str] = {}
        deadline = time.time() + timeout
        while time.time() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            if line.startswith("oidviz serve: "):
                key, _, val = line[len("oidviz serve: ") :].partition(" ")
                self.info[key] = val.strip()
            if "ready" in line:
                break
        else:
            self.stop()
        if "ready" not in self.info:
            out = "".join(self.lines)
            self.stop()
            raise RuntimeError(f"oidviz serve did not start:\n{out}")
        import threading

        # Keep draining stdout so the server never blocks on a full pipe.
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def url(self) -> str:
        return self.info["app"]

    @property
    def session_path(self) -> Path:
        return Path(self.info["session"])

    def stop(self, sig=None, timeout: float = 30.0) -> int:
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(sig or signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        return self.proc.returncode
