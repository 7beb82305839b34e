"""The app's rerun session: one recording, an ``.rrd`` file and a loopback gRPC server.

:class:`RerunSession` owns one :class:`rerun.RecordingStream` written to two sinks at once:
an ``.rrd`` file in the sessions folder (``<sessions>/oidviz-<UTC time>.rrd``) and a gRPC
server bound to loopback (``rr.GrpcServerSink(bind_ip="127.0.0.1", port=...)``). The web
viewer is the one bundled in the rerun wheel, started as ``rerun --web-viewer --bind
127.0.0.1`` (``rr.serve_web_viewer`` binds 0.0.0.0), so it works offline.

While the app runs the recording goes to ``<name>.live.rrd``, written without the RRD footer:
a file sink that writes a footer keeps a manifest entry of every chunk in memory until it
closes (rerun-sdk 0.46 ``FileSink``: "grows linearly with the number of chunks logged. Pass
``write_footer=False`` for long-running streaming sessions"; measured 1.52 KiB per logging
round with the footer, 0.40 without). :meth:`RerunSession.close` flushes, disconnects and
finalises the file with ``rerun rrd optimize`` into ``<name>.rrd``, which has the footer and
compacted chunks (:mod:`oidviz.app.rr_file`): before it returns for a file up to
:data:`~oidviz.app.rr_file.FINALISE_INLINE_BYTES`, in a detached process beyond, so a long
session's server still stops at once. A live file left by a server that died is finalised by
the next session that opens the same folder; until then the viewer reads it as a stream.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from oidviz.app.blueprint import session_blueprint
from oidviz.app.compute import criteria_signals
from oidviz.app.rr_file import (
    FINALISE_INLINE_BYTES,
    FINALISE_INLINE_TIMEOUT_S,
    LIVE_SUFFIX,
    finalise_in_background,
    finalise_orphans,
    finalise_session_file,
    orphaned_live_files,
    rerun_cli_binary,
)

if TYPE_CHECKING:
    from oidviz.app.compute import TrialData
    from oidviz.segments import Segmentation

__all__ = ["RerunSession", "rerun_cli_binary", "send_blueprint"]

#: Logged static on a bar chart, tensor or text entity: it shows nothing (and leaves the
#: legend) until its next static row. An empty archetype instead keeps a legend entry, and
#: an empty tensor is an error in the viewer.
_CLEAR = rr.Clear(recursive=False)


def _check_port_free(host: str, port: int, option: str) -> None:
    """Raise ``OSError`` naming the option if ``host:port`` cannot be bound.

    rerun's gRPC server sink reports a taken port only on its own thread (the SDK would then
    silently log nowhere), so check first.
    """
    import socket

    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as sock:
        try:
            sock.bind((host, int(port)))
        except OSError as exc:
            raise OSError(f"{option}: cannot listen on {host}:{port} ({exc.strerror})") from None


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    # Linux: the web viewer gets SIGTERM when the server dies, even by SIGKILL.
    try:
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except Exception:  # noqa: BLE001 - best effort on other platforms
        pass


def send_blueprint(rec: rr.RecordingStream, blueprint: rrb.Blueprint) -> None:
    """Send ``blueprint`` on ``rec`` (active and default) and release what sending allocated.

    ``RecordingStream.send_blueprint`` (rerun-sdk 0.46) logs the blueprint into a new
    blueprint stream with a memory sink, and that sink's storage holds the stream itself
    (``MemorySinkStorage { rec: RecordingStream, .. }`` in ``re_sdk/src/log_sink.rs``): the
    cycle is never dropped, so each call left the stream's two batcher threads and its
    buffers behind for the life of the process (measured: 200 calls, 8 -> 408 threads).
    This is the same sequence (``rerun.blueprint.api.create_in_memory_blueprint`` and
    ``rerun.sinks.send_blueprint``), then the blueprint stream is disconnected (its memory
    sink is swapped out, which breaks the cycle) and rerun's sweep of orphaned recordings
    (``flush_and_cleanup_orphaned_recordings``, what ``rr.init`` runs) frees it.

    Parameters
    ----------
    rec : rerun.RecordingStream
        The recording whose viewers get the blueprint.
    blueprint : rerun.blueprint.Blueprint
        The layout to send (made the active and the default blueprint).
    """
    from rerun_bindings import rerun_bindings as bindings

    stream = rr.RecordingStream._from_native(
        bindings.new_blueprint(
            application_id=rec.get_application_id(),
            make_default=False,
            make_thread_default=False,
            default_enabled=True,
        )
    )
    try:
        stream.set_time("blueprint", sequence=0)
        blueprint.to_blueprint()._log_to_stream(stream)
        storage = stream.memory_recording().storage
        bindings.send_blueprint(storage, True, True, recording=rec.to_native())
        del storage
    finally:
        stream.disconnect()
        del stream
        bindings.flush_and_cleanup_orphaned_recordings()


class RerunSession:
    """One recording: ``.rrd`` file + loopback gRPC server (+ optional bundled web viewer).

    Parameters
    ----------
    sessions_dir : path-like
        Folder for the ``.rrd`` files (created).
    grpc_port : int
        Port of the gRPC server (0 = no gRPC server, file only).
    web_port : int or None
        Port of the web viewer (None = do not start one).
    host : str
        Bind address of the gRPC server and the web viewer (loopback by default).
    application_id : str
        rerun application id (the viewer keeps one active blueprint per application id).
    grpc_memory_limit : str
        Buffer of the gRPC server for late-joining viewers (rerun's default is 1 GiB).

    Attributes
    ----------
    path : pathlib.Path
        The finalised session file, written by :meth:`close`.
    live_path : pathlib.Path
        The footerless file the session is written to while it runs.
    finalise_problem : str or None
        Why :meth:`close` could not finalise the live file (None when it did, or handed it
        to a background process).
    finalising_pid : int or None
        The detached process finalising a large live file after :meth:`close`, if any.
    focused : str or None
        The trial the blueprint shows.
    cameras : dict of str to list of str
        Camera names of the trials that have video (:meth:`set_cameras`); the blueprint of
        such a trial has a "video" tab.
    blueprints_sent : int
        How many blueprints this session has sent (one at start, one per change of focus).
    """

    def __init__(
        self,
        sessions_dir: str | os.PathLike,
        grpc_port: int = 9876,
        web_port: int | None = 9090,
        host: str = "127.0.0.1",
        application_id: str = "oidviz",
        grpc_memory_limit: str = "384MiB",
    ):
        if grpc_port:
            _check_port_free(host, grpc_port, "--rerun-port")
        if web_port is not None and grpc_port:
            _check_port_free(host, web_port, "--rerun-web-port")
        self.sessions_dir = Path(sessions_dir)
        self.sessions_dir.mkdir(parents=True, exist_ok=True)
        orphans = orphaned_live_files(self.sessions_dir)
        if orphans:
            threading.Thread(
                target=finalise_orphans, args=(orphans,), name="oidviz-finalise", daemon=True
            ).start()
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        name = f"oidviz-{stamp}-{os.getpid()}"
        self.path = self.sessions_dir / f"{name}.rrd"
        self.live_path = self.sessions_dir / f"{name}{LIVE_SUFFIX}"
        self.finalise_problem: str | None = None
        self.finalising_pid: int | None = None
        self.rec = rr.RecordingStream(application_id, recording_id=name)
        sinks: list = [rr.FileSink(str(self.live_path), write_footer=False)]
        self.grpc_uri: str | None = None
        if grpc_port:
            # The gRPC server buffers the whole stream for late-joining viewers, 1 GiB by
            # default; cap it so a long session cannot grow the server past its budget
            # (late viewers then miss the oldest data; the .rrd file keeps everything).
            grpc = rr.GrpcServerSink(
                bind_ip=host, port=int(grpc_port), server_memory_limit=grpc_memory_limit
            )
            sinks.append(grpc)
            self.grpc_uri = grpc.uri
        self.rec.set_sinks(*sinks)
        self.viewer: subprocess.Popen | None = None
        self.web_url: str | None = None
        if web_port is not None and self.grpc_uri:
            env = dict(os.environ, BROWSER="true")  # never open a desktop browser
            self.viewer = subprocess.Popen(
                [
                    rerun_cli_binary(),
                    "--web-viewer",
                    "--bind",
                    host,
                    "--web-viewer-port",
                    str(int(web_port)),
                    "--hide-welcome-screen",
                    self.grpc_uri,
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                stdin=subprocess.DEVNULL,
                env=env,
                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
            )
            self.web_url = (
                f"http://{host}:{int(web_port)}/?url={urllib.parse.quote(self.grpc_uri, safe='')}"
            )
        self.versions: dict[str, int] = {}
        self.cameras: dict[str, list[str]] = {}  # trial id -> camera names, trials with video
        self._video_frames: dict[str, set[int]] = {}  # trial id -> frames logged
        self.focused: str | None = None
        self.blueprints_sent = 0
        self.closed = False
        self._lock = threading.RLock()
        # (trial id, group) -> (token of what was drawn, the live temporal leaves)
        self._leaves: dict[tuple[str, str], tuple[str, list[str]]] = {}
        self._shown: set[str] = set()  # static entities that show data (see hide)
        # (trial id, criteria token) -> criteria_signals(...), the few most recent
        self._signals: dict[tuple[str, str], dict[str, np.ndarray]] = {}
        self.rec.log(
            "welcome",
            rr.TextDocument(
                "# oidviz\n\nPick a trial in the oidviz app: its kinematics, criteria, model "
                "fit and K̂ Q̂ R̂ open here.",
                media_type=rr.MediaType.MARKDOWN,
            ),
            static=True,
        )
        self._send_blueprint()

    # -- blueprint -------------------------------------------------------------------------

    def _send_blueprint(self) -> None:
        cams = self.cameras.get(self.focused, ()) if self.focused else ()
        send_blueprint(self.rec, session_blueprint(self.focused, cams))
        self.blueprints_sent += 1

    def focus(self, trial_id: str) -> bool:
        """Show ``trial_id`` in the viewer; sends a blueprint only when the trial changes.

        Parameters
        ----------
        trial_id : str
            The trial the blueprint's trial tabs show.

        Returns
        -------
        bool
            True when a blueprint was sent (the focused trial changed).
        """
        with self._lock:
            if trial_id == self.focused:
                return False
            self.focused = trial_id
            self._send_blueprint()
            return True

    def set_cameras(self, trial_id: str, cameras: list[str]) -> None:
        """Record that a trial has video from these cameras (before it is focused).

        Parameters
        ----------
        trial_id : str
            Trial id.
        cameras : list of str
            Camera names, in the recording's order.
        """
        with self._lock:
            self.cameras[trial_id] = list(cameras)
            if trial_id == self.focused:
                self._send_blueprint()

    def claim_video_frame(self, trial_id: str, frame: int) -> bool:
        """True the first time a trial's video frame is claimed: log it then, once.

        Parameters
        ----------
        trial_id : str
            Trial id.
        frame : int
            Trial frame index.

        Returns
        -------
        bool
            Whether the caller should log the frame (False: already in the recording).
        """
        with self._lock:
            got = self._video_frames.setdefault(trial_id, set())
            if frame in got:
                return False
            got.add(frame)
            return True

    def show(self, path: str, archetype: rr.AsComponents) -> None:
        """Log ``archetype`` static on ``path``: it replaces what the entity showed.

        Parameters
        ----------
        path : str
            Entity path (e.g. ``trial/<id>/oid/K_hat``).
        archetype : rerun.AsComponents
            What it shows now (a ``BarChart``, ``Tensor``, ``TextDocument``, ...).
        """
        self.rec.log(path, archetype, static=True)
        self._shown.add(path)

    def hide(self, path: str) -> None:
        """Clear a static entity (a static ``rr.Clear``); nothing is sent if it shows nothing.

        Parameters
        ----------
        path : str
            Entity path shown with :meth:`show`.
        """
        if path in self._shown:
            self.rec.log(path, _CLEAR, static=True)
            self._shown.discard(path)

    def next_version(self, key: str) -> int:
        """The next version number of ``key``: 1, 2, ... (one counter per key).

        Parameters
        ----------
        key : str
            A trial id, ``"microquad"`` or ``"population"``.

        Returns
        -------
        int
            The new number (the first call per key gives 1).
        """
        with self._lock:
            self.versions[key] = self.versions.get(key, 0) + 1
            return self.versions[key]

    # -- temporal leaves -------------------------------------------------------------------

    def live_token(self, trial_id: str, group: str) -> str | None:
        """Token of what the live leaves of ``group`` show.

        Parameters
        ----------
        trial_id : str
            Trial id.
        group : str
            Group of leaves: ``"criteria"``, ``"segment"`` or ``"fit"``.

        Returns
        -------
        str or None
            The token given to :meth:`replace_leaves` (the criteria as JSON, or the
            analysis' leaf suffix), or None when nothing was drawn yet.
        """
        with self._lock:
            hit = self._leaves.get((trial_id, group))
            return None if hit is None else hit[0]

    def live_leaves(self, trial_id: str, group: str) -> list[str]:
        """Entity paths of the live temporal leaves of ``group`` for a trial.

        Parameters
        ----------
        trial_id : str
            Trial id.
        group : str
            Group of leaves: ``"criteria"``, ``"segment"`` or ``"fit"``.

        Returns
        -------
        list of str
            The paths (empty when nothing was drawn yet).
        """
        with self._lock:
            hit = self._leaves.get((trial_id, group))
            return [] if hit is None else list(hit[1])

    def replace_leaves(self, trial_id: str, group: str, token: str, paths: list[str]) -> None:
        """Make ``paths`` the live leaves of ``group`` and retire the previous ones.

        Retiring sends an empty ``Scalars`` static on the leaf: static data shadows the leaf's
        temporal data, so its plot line and legend entry are gone (see the module docstring).
        It goes out with ``send_columns``, as the new leaves do, so the viewer gets the two in
        the order they are sent (rows of ``log`` wait in the SDK's batcher, whose flush does
        not keep the order across entities).

        Parameters
        ----------
        trial_id : str
            Trial id.
        group : str
            Group of leaves: ``"criteria"``, ``"segment"`` or ``"fit"``.
        token : str
            What the new leaves show (returned by :meth:`live_token`).
        paths : list of str
            The new live leaves; previous leaves not among them are retired.
        """
        with self._lock:
            old = self._leaves.get((trial_id, group), ("", []))[1]
            keep = set(paths)
            for path in old:
                if path not in keep:
                    self.rec.send_columns(
                        path, indexes=[], columns=rr.Scalars.columns(scalars=np.zeros((1, 0)))
                    )
            self._leaves[(trial_id, group)] = (token, list(paths))

    def signals(self, data: TrialData, seg: Segmentation, token: str) -> dict[str, np.ndarray]:
        """:func:`criteria_signals` of a trial for a segmentation, cached per criteria.

        Parameters
        ----------
        data : TrialData
            The trial (its body states).
        seg : Segmentation
            The segmentation whose wingbeat frequency (Hz) and criteria set the smoothing.
        token : str
            Cache key of the criteria (their JSON): equal tokens share the signals.

        Returns
        -------
        dict of str to ndarray
            ``{"u": m/s, "theta": rad, "r": rad/s}``, smoothed as the criteria test them
            (the eight most recent are kept).
        """
        key = (data.trial.trial_id, token)
        with self._lock:
            hit = self._signals.get(key)
            if hit is None:
                hit = criteria_signals(data.body, seg.f_wingbeat, seg.criteria)
                self._signals[key] = hit
                while len(self._signals) > 8:
                    self._signals.pop(next(iter(self._signals)))
            return hit

    def close(self) -> None:
        """Flush, stop the gRPC server and the web viewer, finalise the ``.rrd`` file.

        The live file becomes :attr:`path` (:func:`oidviz.app.rr_file.finalise_session_file`)
        before this returns when it is at most :data:`FINALISE_INLINE_BYTES`; a larger one
        is handed to a detached process (:attr:`finalising_pid`): optimising grows with the
        file (a 130 MB one took 3.4 s and 473 MB at an idle moment, longer under load), and
        a server asked to stop must stop. When
        finalising fails, :attr:`finalise_problem` says why and the live file is kept.
        """
        if self.closed:
            return
        self.closed = True
        try:
            self.rec.flush(timeout_sec=10.0)
        finally:
            self.rec.disconnect()
            if self.viewer is not None and self.viewer.poll() is None:
                self.viewer.terminate()
                try:
                    self.viewer.wait(5)
                except subprocess.TimeoutExpired:
                    self.viewer.kill()
                    self.viewer.wait(5)
            try:
                size = self.live_path.stat().st_size
            except OSError:
                size = 0
            if size <= FINALISE_INLINE_BYTES:
                self.finalise_problem = finalise_session_file(
                    self.live_path, self.path, timeout=FINALISE_INLINE_TIMEOUT_S
                )
            else:
                try:
                    self.finalising_pid = finalise_in_background(self.live_path, self.path)
                except OSError as exc:
                    self.finalise_problem = f"could not start the finaliser: {exc}"
