"""``oidviz serve``: the browser app (viser GUI + rerun web viewer), bound to loopback.

Starts the viser server, a rerun gRPC server and the rerun web viewer bundled in the
``rerun-sdk`` wheel (works offline), all on ``--host`` (default 127.0.0.1: several viser and
rerun entry points bind 0.0.0.0 unless told otherwise, facts.md). Prints the URLs (viser's real
port is read back: it moves to the next free port if the asked one is taken). With no DATASET
it opens the shipped ``datasets/dhydei-synthetic.h5``. The session is recorded to
``<sessions>/oidviz-<UTC>-<pid>.rrd`` (default ``./sessions`` in the current directory);
Ctrl-C or SIGTERM stops everything and finalises the ``.rrd`` (footer written).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="start the browser app: pick trials, curate segments, live OID, rerun sessions",
        description="Start the oidviz app (viser GUI and rerun web viewer) on loopback.",
    )
    p.add_argument("dataset", nargs="?", help="HDF5 dataset (default: the shipped one)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8080, help="viser port (default 8080)")
    p.add_argument("--rerun-port", type=int, default=9876, help="rerun gRPC port (default 9876)")
    p.add_argument(
        "--rerun-web-port", type=int, default=9090, help="rerun web viewer port (default 9090)"
    )
    p.add_argument(
        "--no-rerun-viewer", action="store_true", help="do not start the rerun web viewer"
    )
    p.add_argument(
        "--sessions",
        default="sessions",
        help="folder for the session .rrd recordings (default ./sessions)",
    )
    p.add_argument(
        "--cache", type=int, default=4, help="prepared trials kept in memory (default 4)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from oidviz.io import default_dataset_path

    path = Path(args.dataset) if args.dataset else default_dataset_path()
    if not path.is_file():
        raise ValueError(f"DATASET: {path} does not exist")
    for name in ("port", "rerun_port", "rerun_web_port"):
        v = getattr(args, name)
        if not 0 < v < 65536:
            raise ValueError(f"--{name.replace('_', '-')}: expected a port 1-65535, got {v}")

    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    # Installed before the (1–2 s) import and start-up, so a SIGTERM or Ctrl-C that arrives
    # while the servers start still ends in a clean shutdown with a finalised recording.
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    app = None
    print(f"oidviz serve: starting  (pid {os.getpid()})", flush=True)
    try:
        from oidviz.app.server import App

        app = App(
            path,
            host=args.host,
            port=args.port,
            rerun_grpc_port=args.rerun_port,
            rerun_web_port=None if args.no_rerun_viewer else args.rerun_web_port,
            sessions_dir=args.sessions,
            cache_size=args.cache,
        )
        print(f"oidviz serve: dataset   {path} ({len(app.store.ids)} trials)", flush=True)
        print(f"oidviz serve: project   {app.project.path}", flush=True)
        print(f"oidviz serve: app       {app.url}", flush=True)
        if app.session.web_url:
            print(f"oidviz serve: rerun     {app.session.web_url}", flush=True)
        print(f"oidviz serve: grpc      {app.session.grpc_uri}", flush=True)
        print(f"oidviz serve: session   {app.session.path}", flush=True)
        if app.insect_reason:
            print(f"oidviz serve: warning   {app.insect_reason}", flush=True)
        if not stop.is_set():
            print("oidviz serve: ready (Ctrl-C or SIGTERM to stop)", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        if app is not None:
            app.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if app is not None:
            print(f"oidviz serve: stopped; session recorded to {app.session.path}", flush=True)
        sys.stdout.flush()
    return 0
