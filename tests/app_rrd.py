"""Helpers for the app tests: read an .rrd back with rerun's RrdReader, generate datasets."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

from oidviz.app.launch import ServeProcess, free_port  # noqa: F401 - re-exported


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
