"""``oidviz serve``: the browser app (viser GUI + rerun web viewer), bound to loopback.

Starts the viser server, a rerun gRPC server and the rerun web viewer bundled in the
``rerun-sdk`` wheel (works offline), all on ``--host`` (default 127.0.0.1: several viser and
rerun entry points bind 0.0.0.0 unless told otherwise, e.g. viser 1.1.1's ``ViserServer`` and
rerun-sdk 0.46's ``GrpcServerSink``). Prints the URLs.

Off loopback (``--host 0.0.0.0`` or any non-loopback address), or with ``--token``, the
servers themselves stay on 127.0.0.1 and a :class:`oidviz.app.token_gate.TokenGate` listens
on ``--host`` at the app's and the web viewer's ports, forwarding only requests that carry
the access token (the rerun viewer's gRPC-web goes through the web viewer's port; the gRPC
port is not exposed). The printed URLs carry the token; a warning says the app is reachable
from other machines.

Ports: a default port (8080, 9876, 9090) that is taken is replaced by the next free one, and
the one used is printed, so a second app (or any other server) never stops this one from
starting; a port asked for with ``--port``, ``--rerun-port`` or ``--rerun-web-port`` is used
as is, and if it is taken that is an error naming the option. With no DATASET
it opens the shipped ``datasets/dhydei-synthetic.h5``. The session is recorded to
``<sessions>/oidviz-<UTC>-<pid>.rrd`` (default ``./sessions`` in the current directory);
Ctrl-C or SIGTERM stops everything and finalises the ``.rrd`` (footer written).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

#: default ports: replaced by a free one when taken (module doc)
DEFAULT_PORTS = {"port": 8080, "rerun_port": 9876, "rerun_web_port": 9090}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``serve`` subcommand and its options to the ``oidviz`` command line.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The ``oidviz`` parser's subcommand action (``add_subparsers()``); the new parser's
        ``func`` is :func:`run`.
    """
    p = sub.add_parser(
        "serve",
        help="start the browser app: pick trials, curate segments, live OID, rerun sessions",
        description="Start the oidviz app (viser GUI and rerun web viewer) on loopback.",
    )
    p.add_argument("dataset", nargs="?", help="HDF5 dataset (default: the shipped one)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="bind address (default 127.0.0.1); any other address puts a token-checking proxy "
        "in front of the app and the rerun viewer (see --token) and prints a warning",
    )
    p.add_argument(
        "--token",
        default=None,
        help="access token the app and the rerun viewer ask for (default: $OIDVIZ_TOKEN, "
        "else a new random one, printed); required off loopback, optional on it",
    )
    p.add_argument(
        "--port",
        type=int,
        default=None,
        help="app (viser) port (default 8080, or the next free one if taken)",
    )
    p.add_argument(
        "--rerun-port",
        type=int,
        default=None,
        help="rerun gRPC port (default 9876, or the next free one if taken)",
    )
    p.add_argument(
        "--rerun-web-port",
        type=int,
        default=None,
        help="rerun web viewer port (default 9090, or the next free one if taken)",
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
    p.add_argument(
        "--rerun-history",
        default="384MiB",
        help="what the rerun gRPC server keeps for viewers that connect later, e.g. 64MiB "
        "(default 384MiB; the server's memory grows up to it; the .rrd keeps everything)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Start the app on the dataset, print its URLs and serve until Ctrl-C or SIGTERM.

    The signal handlers are installed before the servers start, so a stop request during
    start-up still closes the app and finalises the session recording; the previous
    handlers are restored on the way out.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz serve`` options: ``dataset`` (path, or None for the shipped
        dataset), ``host`` (bind address), ``port``, ``rerun_port``, ``rerun_web_port``
        (int, or None for the defaults of :data:`DEFAULT_PORTS`, see
        :func:`resolve_ports`), ``no_rerun_viewer`` (bool), ``sessions`` (folder of the
        ``.rrd`` recordings), ``cache`` (prepared trials kept in memory) and
        ``rerun_history`` (what the gRPC server keeps for late viewers, e.g. ``"64MiB"``).

    Returns
    -------
    int
        The process exit code: 0 after a requested stop.

    Raises
    ------
    ValueError
        The dataset file does not exist, or a port outside 1-65535 (naming the option;
        :func:`oidviz.cli.main` prints it and exits 2).
    OSError
        A port asked for with its option is taken (naming the option; exit 2).
    """
    from oidviz.app.token_gate import is_loopback
    from oidviz.io import default_dataset_path

    path = Path(args.dataset) if args.dataset else default_dataset_path()
    if not path.is_file():
        raise ValueError(f"DATASET: {path} does not exist")
    token = getattr(args, "token", None) or os.environ.get("OIDVIZ_TOKEN") or None
    gated = token is not None or not is_loopback(args.host)
    if token is not None and not token.strip():
        raise ValueError("--token: must not be empty")
    ports = resolve_ports(args)
    # gated: the servers listen on loopback at free internal ports, the gate on --host
    inner = _internal_ports(args.no_rerun_viewer) if gated else ports
    bind = "127.0.0.1" if gated else args.host

    stop = threading.Event()

    def on_signal(signum, frame):  # noqa: ARG001
        stop.set()

    # Installed before the (1–2 s) import and start-up, so a SIGTERM or Ctrl-C that arrives
    # while the servers start still ends in a clean shutdown with a finalised recording.
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    app = gate = None
    print(f"oidviz serve: starting  (pid {os.getpid()})", flush=True)
    try:
        from oidviz.app.server import App

        app = App(
            path,
            host=bind,
            port=inner["port"],
            rerun_grpc_port=inner["rerun_port"],
            rerun_web_port=None if args.no_rerun_viewer else inner["rerun_web_port"],
            sessions_dir=args.sessions,
            cache_size=args.cache,
            rerun_history=args.rerun_history,
        )
        print(f"oidviz serve: dataset   {path} ({len(app.store.ids)} trials)", flush=True)
        print(f"oidviz serve: project   {app.project.path}", flush=True)
        if gated:
            token, gate = _open_gate(args, app, ports, inner, token)
        elif app.port != ports["port"]:  # taken between the check and viser's bind
            if args.port is not None:
                raise OSError(
                    f"--port: cannot listen on {args.host}:{args.port} (address already in use)"
                )
            _note_moved("port", ports["port"], app.port)
        print(f"oidviz serve: app       {app.url}", flush=True)
        if app.session.web_url:
            print(f"oidviz serve: rerun     {app.session.web_url}", flush=True)
        if gated:
            print(
                f"oidviz serve: grpc      {app.session.grpc_uri} (this machine only; "
                "the viewer's data go through the rerun port)",
                flush=True,
            )
        else:
            print(f"oidviz serve: grpc      {app.session.grpc_uri}", flush=True)
        print(f"oidviz serve: session   {app.session.path}", flush=True)
        print(
            f"oidviz serve: live      {app.session.live_path} (the session while it runs, "
            "without the RRD footer that rerun warns about; on exit it becomes the session "
            "file, with its footer)",
            flush=True,
        )
        if app.insect_reason:
            print(f"oidviz serve: warning   {app.insect_reason}", flush=True)
        if not stop.is_set():
            print("oidviz serve: ready (Ctrl-C or SIGTERM to stop)", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        if gate is not None:
            gate.close()
        if app is not None:
            app.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if app is not None and app.session.finalise_problem:
            print(
                f"oidviz serve: stopped; session kept as {app.session.live_path} "
                f"(not finalised: {app.session.finalise_problem})",
                flush=True,
            )
        elif app is not None and app.session.finalising_pid:
            print(
                f"oidviz serve: stopped; session recorded to {app.session.live_path}, being "
                f"finalised into {app.session.path} by process {app.session.finalising_pid}",
                flush=True,
            )
        elif app is not None:
            print(f"oidviz serve: stopped; session recorded to {app.session.path}", flush=True)
        sys.stdout.flush()
    return 0


def _internal_ports(no_viewer: bool) -> dict[str, int]:
    """Free loopback ports for the servers behind the gate (picked by the system)."""
    import socket

    out, held = {}, []
    for name in ("port", "rerun_port", "rerun_web_port"):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        held.append(s)
        out[name] = s.getsockname()[1]
    for s in held:
        s.close()
    if no_viewer:
        out["rerun_web_port"] = 0
    return out


def public_name(host: str) -> str:
    """The host name to put in printed URLs for a bind address.

    Parameters
    ----------
    host : str
        The ``--host`` bind address.

    Returns
    -------
    str
        ``host`` itself, except for the wildcard addresses (``0.0.0.0``, ``::``, empty),
        which become this machine's name (:func:`socket.gethostname`); IPv6 literals are
        bracketed.
    """
    import socket

    if host in ("", "0.0.0.0", "::", "[::]"):
        return socket.gethostname()
    if ":" in host and not host.startswith("["):
        return f"[{host}]"
    return host


def _open_gate(args, app, ports: dict, inner: dict, token: str | None):
    """Start the token gate in front of ``app``; point its printed URLs at the gate."""
    import urllib.parse

    from oidviz.app.token_gate import Route, TokenGate, is_loopback, new_token

    made = token is None
    token = token or new_token()
    routes = [Route(ports["port"], f"127.0.0.1:{app.port}")]
    if app.session.web_url:
        routes.append(
            Route(
                ports["rerun_web_port"],
                f"127.0.0.1:{inner['rerun_web_port']}",
                grpc_target=f"127.0.0.1:{inner['rerun_port']}",
            )
        )
    gate = TokenGate(args.host, token, routes)
    name = public_name(args.host)
    q = urllib.parse.quote(token, safe="")
    app.url = f"http://{name}:{ports['port']}/?token={q}"
    if app.session.web_url:
        web = f"http://{name}:{ports['rerun_web_port']}"
        data = urllib.parse.quote(f"rerun+{web}/proxy", safe="")
        app.session.web_url = f"{web}/?url={data}&token={q}"
    if not is_loopback(args.host):
        print(
            f"oidviz serve: warning   --host {args.host} is not loopback: anyone who can "
            "reach this machine and has the token can use the app (HTTP, not encrypted)",
            flush=True,
        )
    how = "generated; pass --token or $OIDVIZ_TOKEN to choose" if made else "given"
    print(f"oidviz serve: token     {token} ({how})", flush=True)
    return token, gate


def resolve_ports(args: argparse.Namespace) -> dict[str, int]:
    """The ports to listen on (module doc): asked ones checked, taken defaults replaced.

    Prints ``oidviz serve: port      8080 is taken; using 8081 (--port to choose)`` for each
    replaced default.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed ``oidviz serve`` options; read are ``host`` (the address the ports are
        checked on), ``port``, ``rerun_port``, ``rerun_web_port`` (int, or None for the
        default) and ``no_rerun_viewer`` (bool: then the web viewer's port is not checked).

    Returns
    -------
    dict of str to int
        ``port``, ``rerun_port`` and ``rerun_web_port``: the port each server listens on,
        each checked one different from the others (with ``no_rerun_viewer``,
        ``rerun_web_port`` is its default, unchecked and unused).

    Raises
    ------
    ValueError
        A port outside 1-65535, naming its option.
    OSError
        A port asked for with its option is taken, naming the option
        (:class:`oidviz.app.launch.PortTaken`).
    """
    from oidviz.app.launch import choose_port

    out: dict[str, int] = {}
    for name, default in DEFAULT_PORTS.items():
        option = "--" + name.replace("_", "-")
        asked = getattr(args, name)
        if asked is not None and not 0 < asked < 65536:
            raise ValueError(f"{option}: expected a port 1-65535, got {asked}")
        if name == "rerun_web_port" and args.no_rerun_viewer:
            continue
        port = choose_port(
            args.host,
            default if asked is None else asked,
            option,
            explicit=asked is not None,
            taken=set(out.values()),
            reuse=name == "port",  # viser binds with SO_REUSEADDR, the rerun check without
        )
        if port != (default if asked is None else asked):
            _note_moved(name, default, port)
        out[name] = port
    out.setdefault("rerun_web_port", DEFAULT_PORTS["rerun_web_port"])
    return out


def _note_moved(name: str, default: int, port: int) -> None:
    option = "--" + name.replace("_", "-")
    key = {"port": "port", "rerun_port": "grpc-port", "rerun_web_port": "rerun-port"}[name]
    print(
        f"oidviz serve: {key:<9} {default} is taken; using {port} ({option} to choose)",
        flush=True,
    )
