"""Run ``oidviz serve`` in a subprocess on free loopback ports and read what it prints.

One launcher for the screenshot tool, the app benchmark and the tests: it builds the
command and parses the ``oidviz serve: <key> <value>`` lines. No viser or rerun import
here.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

__all__ = ["PortTaken", "ServeProcess", "choose_port", "free_port", "port_free", "serve_command"]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the system picks it).

    Returns
    -------
    int
        The port number; another process may take it before it is used.
    """
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PortTaken(OSError):
    """An explicitly asked port cannot be listened on; the message names the option."""


def port_free(host: str, port: int, reuse: bool = True) -> bool:
    """Whether a server could listen on ``host:port`` now (a test bind, then closed).

    Parameters
    ----------
    host : str
        Address to bind, IPv4 or IPv6 (``"127.0.0.1"``, ``"::1"``).
    port : int
        TCP port, 1-65535.
    reuse : bool, optional
        Bind with ``SO_REUSEADDR`` as viser's server does (a port in TIME_WAIT after a
        restart is free, a listening one is not); False binds as the rerun session checks
        its ports.

    Returns
    -------
    bool
        True when the bind succeeded.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family) as s:
        if reuse:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, int(port)))
        except OSError:
            return False
    return True


def choose_port(
    host: str,
    port: int,
    option: str,
    *,
    explicit: bool,
    taken: frozenset[int] | set[int] = frozenset(),
    reuse: bool = True,
    tries: int = 50,
) -> int:
    """The port to listen on for ``option``.

    Parameters
    ----------
    host : str
        Address the server will bind.
    port : int
        The port asked for, or the option's default.
    option : str
        The command-line option that sets it (``"--port"``, ``"--rerun-port"``, ...),
        named in the error.
    explicit : bool
        True when the user asked for ``port``: it is used as is, or :class:`PortTaken` is
        raised. False: a taken default is replaced by the next free port above it, else
        by one the system picks.
    taken : set of int, optional
        Ports already chosen for the other servers of the same start-up (never returned).
    reuse : bool, optional
        How the port is tested, as in :func:`port_free`.
    tries : int, optional
        How many ports above a taken default are tried before the system picks one.

    Returns
    -------
    int
        The port to listen on.

    Raises
    ------
    PortTaken
        When an explicit port cannot be listened on.
    """
    if explicit:
        if port in taken or not port_free(host, port, reuse):
            raise PortTaken(
                f"{option}: cannot listen on {host}:{port} (address already in use); "
                f"choose another {option} or leave it out to use a free one"
            )
        return port
    for p in range(port, min(port + tries, 65536)):
        if p not in taken and port_free(host, p, reuse):
            return p
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    while True:
        with socket.socket(family) as s:
            s.bind((host, 0))
            p = s.getsockname()[1]
        if p not in taken:
            return p


def serve_command(
    dataset: str | PathLike,
    sessions: str | PathLike,
    *,
    viewer: bool = True,
    extra: Iterable[object] = (),
) -> list[str]:
    """``python -m oidviz.cli serve DATASET`` on free ports with its sessions folder.

    Parameters
    ----------
    dataset : path-like
        HDF5 dataset to serve.
    sessions : path-like
        Folder of the rerun session files (``--sessions``).
    viewer : bool, optional
        False adds ``--no-rerun-viewer`` (no web viewer process).
    extra : iterable, optional
        Further command-line arguments, appended as strings.

    Returns
    -------
    list of str
        The command, with ``--port``, ``--rerun-port`` and ``--rerun-web-port`` set to
        ports free on 127.0.0.1 now.
    """
    cmd = [sys.executable, "-m", "oidviz.cli", "serve", str(dataset),
           "--port", str(free_port()), "--rerun-port", str(free_port()),
           "--rerun-web-port", str(free_port()), "--sessions", str(sessions)]  # fmt: skip
    if not viewer:
        cmd.append("--no-rerun-viewer")
    return cmd + [str(a) for a in extra]


class ServeProcess:
    """``oidviz serve`` in a subprocess on free ports; waits for "ready" and parses the
    printed URLs into ``info`` (``app``, ``rerun``, ``session``, ...).

    Raises ``RuntimeError`` with the server's output when it does not become ready within
    ``timeout`` s. Its stdout keeps being drained so the server never blocks on the pipe.
    """

    def __init__(
        self, dataset: Path, sessions: Path, *, viewer: bool = True, timeout=90.0, extra=()
    ):
        self.cmd = serve_command(dataset, sessions, viewer=viewer, extra=extra)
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
        if "ready" not in self.info:
            out = "".join(self.lines)
            self.stop()
            raise RuntimeError(f"oidviz serve did not start:\n{out}")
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

    def stop(self, sig: signal.Signals | int | None = None, timeout: float = 30.0) -> int:
        """Stop the server: send ``sig``, wait, kill it after ``timeout``.

        Parameters
        ----------
        sig : signal.Signals or int or None, optional
            Signal to send (default SIGTERM, which finalises the session file).
        timeout : float, optional
            Seconds to wait for the exit before SIGKILL.

        Returns
        -------
        int
            The server's exit code (negative: the signal that ended it).
        """
        if self.proc.poll() is None:
            self.proc.send_signal(sig or signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        return self.proc.returncode
