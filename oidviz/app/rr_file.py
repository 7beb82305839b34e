"""The session file on disk: written without its footer, finalised by ``rerun rrd optimize``.

A session is recorded to ``<name>.live.rrd`` while the app runs (no RRD footer: a footed file
sink keeps a manifest entry per chunk in memory until it closes). Finalising reads that
stream with the rerun CLI of the installed wheel (``rerun rrd optimize``), which writes an
``.rrd`` with the footer and compacted chunks; the result replaces ``<name>.rrd`` atomically
and the live file is removed. A lock file beside the live file (``<name>.live.rrd.lock``,
holding the finaliser's process id) keeps two finalisers off the same file. A live file whose
server has died (the process id is the last ``-`` field of its name) is an orphan, finalised
by the next session in the same folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

__all__ = [
    "FINALISE_INLINE_BYTES",
    "FINALISE_INLINE_TIMEOUT_S",
    "FINALISE_TIMEOUT_S",
    "LIVE_SUFFIX",
    "finalise_in_background",
    "finalise_orphans",
    "finalise_session_file",
    "orphaned_live_files",
    "rerun_cli_binary",
]

#: Suffix of the footerless session file written while the app runs.
LIVE_SUFFIX = ".live.rrd"
#: Longest wait for ``rerun rrd optimize`` in the detached finaliser, s.
FINALISE_TIMEOUT_S = 1800.0
#: Longest wait for it before the session's ``close`` returns, s (files up to
#: :data:`FINALISE_INLINE_BYTES`); past it the live file stays for the next session.
FINALISE_INLINE_TIMEOUT_S = 60.0
#: Largest live file finalised before the session's ``close`` returns, bytes; a larger one is
#: finalised by a detached process (measured at an idle moment: 23.5 MB in 1.5 s, 130 MB in
#: 3.4 s with a 473 MB peak).
FINALISE_INLINE_BYTES = 64 * 2**20


def rerun_cli_binary() -> str:
    """Path of the rerun viewer binary shipped in the ``rerun-sdk`` wheel.

    Returns
    -------
    str
        The ``rerun`` executable beside the ``rerun_cli`` package.

    Raises
    ------
    FileNotFoundError
        When the wheel has no such binary.
    """
    import rerun_cli

    exe = Path(rerun_cli.__file__).with_name("rerun")
    if not exe.is_file():
        raise FileNotFoundError(f"rerun viewer binary not found at {exe}")
    return str(exe)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _lock_path(live: Path) -> Path:
    return live.with_name(live.name + ".lock")


def _lock_holder(live: Path) -> int | None:
    """The live process holding ``live``'s lock, or None (no lock, or a stale one)."""
    try:
        text = _lock_path(live).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() and _pid_alive(int(text)) else None


def _take_lock(live: Path) -> bool:
    lock = _lock_path(live)
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            if _lock_holder(live) is not None:
                return False
            lock.unlink(missing_ok=True)  # stale: its finaliser died
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True
    return False


def finalise_session_file(
    live: str | os.PathLike, final: str | os.PathLike, timeout: float = FINALISE_TIMEOUT_S
) -> str | None:
    """Write the footerless ``live`` recording as ``final`` with its footer, then remove it.

    ``rerun rrd optimize live -o <tmp>`` reads the stream, compacts its chunks and writes an
    ``.rrd`` with the footer; the temporary file is renamed onto ``final`` only when the
    optimiser succeeded, so a crash or failure leaves the live file as it was (still a valid
    stream for the viewer). Static entities keep their latest value only, which is what the
    viewer shows of them.

    Parameters
    ----------
    live : path-like
        The footerless recording (``*.live.rrd``).
    final : path-like
        Where the finalised recording goes (replaced atomically).
    timeout : float
        Longest wait for the optimiser, s.

    Returns
    -------
    str or None
        None when ``final`` was written and ``live`` removed; otherwise why not (the live
        file is then kept untouched).
    """
    live, final = Path(live), Path(final)
    if not _take_lock(live):
        return f"{live.name} is being finalised by process {_lock_holder(live)}"
    tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
    try:
        done = subprocess.run(
            [rerun_cli_binary(), "rrd", "optimize", str(live), "-o", str(tmp)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            timeout=timeout,
        )
        if done.returncode != 0:
            last = (done.stderr or "").strip().splitlines()[-1:] or ["no message"]
            return f"rerun rrd optimize exited {done.returncode}: {last[0][:300]}"
        os.replace(tmp, final)
        live.unlink()
        return None
    except subprocess.TimeoutExpired:
        return f"rerun rrd optimize took more than {timeout:.0f} s"
    except OSError as exc:
        return f"could not finalise {live.name}: {exc.strerror or exc}"
    finally:
        tmp.unlink(missing_ok=True)
        _lock_path(live).unlink(missing_ok=True)


def finalise_in_background(live: str | os.PathLike, final: str | os.PathLike) -> int:
    """Start a detached process that finalises ``live`` into ``final``; its process id.

    It runs ``python -m oidviz.app.rr_file LIVE FINAL`` in a new session, so it outlives the
    server that starts it (and a signal to the server's process group).

    Parameters
    ----------
    live, final : path-like
        As :func:`finalise_session_file`.

    Returns
    -------
    int
        The finaliser's process id.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "oidviz.app.rr_file", str(live), str(final)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        close_fds=True,
    )
    return proc.pid


def orphaned_live_files(sessions_dir: str | os.PathLike) -> list[Path]:
    """Live session files in ``sessions_dir`` whose server no longer runs and that no
    finaliser holds.

    Parameters
    ----------
    sessions_dir : path-like
        The sessions folder.

    Returns
    -------
    list of pathlib.Path
        Names ``oidviz-<UTC time>-<pid>.live.rrd`` whose ``pid`` is not a running process
        (and not this one).
    """
    out = []
    for live in sorted(Path(sessions_dir).glob(f"oidviz-*{LIVE_SUFFIX}")):
        pid = live.name[: -len(LIVE_SUFFIX)].rpartition("-")[2]
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if _lock_holder(live) is None:
            out.append(live)
    return out


def finalise_orphans(paths: list[Path]) -> None:
    """Finalise each orphaned live file (:func:`orphaned_live_files`), saying so on stderr.

    Parameters
    ----------
    paths : list of pathlib.Path
        Live files; each becomes the ``.rrd`` of the same name.
    """
    for live in paths:
        final = live.with_name(live.name[: -len(LIVE_SUFFIX)] + ".rrd")
        why = finalise_session_file(live, final)
        msg = (
            f"finalised {live.name} -> {final.name}" if why is None else f"kept {live.name}: {why}"
        )
        print(
            f"oidviz serve: session   left by a stopped server: {msg}", file=sys.stderr, flush=True
        )


def main(argv: list[str] | None = None) -> int:
    """``python -m oidviz.app.rr_file LIVE FINAL``: finalise one live file (exit 1 if not)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m oidviz.app.rr_file LIVE.live.rrd FINAL.rrd", file=sys.stderr)
        return 2
    why = finalise_session_file(args[0], args[1])
    if why:
        print(f"oidviz: session file not finalised: {why}", file=sys.stderr)
    return 1 if why else 0


if __name__ == "__main__":
    sys.exit(main())
