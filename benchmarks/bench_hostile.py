"""Re-run the hostile-input cases of the "Hardening" issue and print a table of outcomes.

Each case builds its hostile file in a temporary folder (HDF5 files with h5py, following the
trial layout of :mod:`oidviz.io.hdf5` and the constructions of ``tests/test_io_hostile.py``;
the ~16 MB HDF5 files are copies of the shipped ``datasets/dhydei-synthetic.h5`` with one
trial edited), then runs the command the issue names as a child process,
``python -m oidviz.cli ...``, under an address-space cap (``RLIMIT_AS`` = 4 GiB, set in
``preexec_fn``) and a timeout. While the child runs, its own peak resident set (``VmHWM`` of
``/proc/<pid>/status``) is sampled every 20 ms (not ``ru_maxrss``: Linux carries that over
exec from the parent). A secret marker, ``s3cr3t-value-xyz``, is planted in the hostile files
where they can hold one; the child's stdout and stderr must not contain it.

It prints one table (Markdown), one row per case:

    case | command / what | exit | first line of the message | traceback? | peak RSS MB |
    echo? | s (child's wall time) | note (the expectation, the verdict, remarks)

and then the totals: tracebacks, exit 0 where a refusal was expected, the largest peak RSS,
echoes of the marker (in the output, or in a rows file), and the wall time. "First line of
the message" is the first line of the child's stderr that says "error" (else its first
line, else stdout's); after a traceback it is the traceback's last line. ``$TMP`` in the
table stands for the temporary folder, which is removed at the end.

Each hostile HDF5 case runs twice: as the issue names it, and with ``--out rows.json`` (the
batch path, which writes one row per trial); the second row's note shows the row's status and
reason, and the rows file is checked for the marker too. Where stdout says more than the
first message line (``microquad``'s result, the trial a project case ran), the note quotes it.

Cases the command line cannot reproduce (no ``oidviz`` command imports a CSV file) run the
reader's Python API in the same kind of child and say so in their row. The read-only
folder case drops the child's ``CAP_DAC_OVERRIDE`` and ``CAP_DAC_READ_SEARCH`` (the
benchmark may run as root, which writes into a mode-555 folder anyway) and first checks
that a probe write there is refused.

Run from the repository root (about 2-4 minutes on a loaded 2-core machine)::

    nice python benchmarks/bench_hostile.py
    nice python benchmarks/bench_hostile.py --keep /tmp/hostile   # keep the files there
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from oidviz.io.limits import MAX_CSV_BYTES

REPO = Path(__file__).resolve().parents[1]
DATASET = REPO / "datasets" / "dhydei-synthetic.h5"
TRIAL = "dhydei-s2018-003"  # a trial with a straight segment
SECRET = "s3cr3t-value-xyz"
AS_CAP = 4 << 30  # bytes of address space a child may map
SAMPLE_S = 0.02
PEAK_RSS_MB = 500  # the bound for every hostile-input case
CLI = [sys.executable, "-m", "oidviz.cli"]
FAST = ["--route", "direct", "--quiet", "--trials", TRIAL]  # one trial, the fast route

# the CSV reader's API in a child: its refusal printed as one line, exit 1; anything but a
# DatasetError propagates (a traceback, which the table reports)
API_CHILD = """import sys
from oidviz.io import import_csv
from oidviz.io.errors import DatasetError
try:
    import_csv({path!r})
except DatasetError as exc:
    print(f"error: DatasetError: {{exc}}", file=sys.stderr)
    sys.exit(1)
print("accepted")
"""

PR_CAPBSET_DROP = 24
CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH = 1, 2


# ----------------------------------------------------------------------------- the child
def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_CAP, AS_CAP))


def _limit_no_dac() -> None:
    """The memory cap, and no permission-check bypass: root then obeys a folder's mode."""
    _limit()
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0 and os.geteuid() == 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _hwm_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return None  # gone, or a zombie (its memory is already released)


def run_child(argv: list[str], cwd: Path, timeout: float, preexec=_limit) -> dict:
    """Run ``argv``; exit code, output, peak VmHWM (MB), whether it was killed, seconds."""
    out_f = tempfile.TemporaryFile(dir=cwd)
    err_f = tempfile.TemporaryFile(dir=cwd)
    env = {k: v for k, v in os.environ.items() if not k.startswith("OIDVIZ_")}
    t0 = time.monotonic()
    p = subprocess.Popen(
        argv, cwd=cwd, stdin=subprocess.DEVNULL, stdout=out_f, stderr=err_f, env=env,
        preexec_fn=preexec, start_new_session=True,
    )  # fmt: skip
    peak, killed = 0.0, False
    while p.poll() is None:
        hwm = _hwm_mb(p.pid)
        if hwm is not None:
            peak = max(peak, hwm)
        if time.monotonic() - t0 > timeout:
            killed = True
            for sig in (signal.SIGTERM, signal.SIGKILL):  # the child's own process group
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    p.wait(5)
                    break
                except subprocess.TimeoutExpired:
                    pass
        time.sleep(SAMPLE_S)
    p.wait()
    secs = time.monotonic() - t0
    out_f.seek(0)
    err_f.seek(0)
    out = out_f.read().decode("utf-8", "replace")
    err = err_f.read().decode("utf-8", "replace")
    out_f.close()
    err_f.close()
    return dict(rc=p.returncode, out=out, err=err, peak=peak, killed=killed, secs=secs)


def first_line(out: str, err: str) -> str:
    lines = [ln.strip() for ln in err.splitlines() if ln.strip() and "%|" not in ln]  # no bars
    if "Traceback (most recent call last)" in err:
        return lines[-1]
    for ln in lines:
        if "error" in ln.lower():
            return ln
    if lines:
        return lines[0]
    lines = [ln.strip() for ln in out.splitlines() if ln.strip()]
    return lines[0] if lines else "(no output)"


# ----------------------------------------------------------------------------- the files
def _copy(d: Path, name: str) -> Path:
    p = d / name
    shutil.copyfile(DATASET, p)
    return p


def h5_huge_t(d: Path, name: str, n: int) -> Path:
    """The shipped dataset with trial TRIAL's ``t`` declaring ``n`` rows (chunked, unwritten)."""
    p = _copy(d, name)
    with h5py.File(p, "r+") as f:
        g = f["trials"][TRIAL]
        del g["t"]
        ds = g.create_dataset("t", shape=(n,), dtype="f8", chunks=(8192,))
        ds.attrs["note"] = SECRET  # never read by the reader: an echo would be a leak
    return p


def h5_external_link(d: Path) -> Path:
    secret = d / "secret.h5"
    with h5py.File(secret, "w") as f:
        f["data"] = np.arange(5588, dtype=float)
        f["data"].attrs["note"] = SECRET
        f["secret"] = SECRET
    p = _copy(d, "ext_link.h5")
    with h5py.File(p, "r+") as f:
        g = f["trials"][TRIAL]
        del g["t"]
        g["t"] = h5py.ExternalLink(str(secret), "/data")
    return p


def h5_external_storage(d: Path) -> Path:
    passwd = d / "passwd.txt"
    passwd.write_text(("root:x:0:0:" + SECRET + "\n") * 2000)
    p = _copy(d, "ext_storage.h5")
    with h5py.File(p, "r+") as f:
        g = f["trials"][TRIAL]
        n = g["t"].shape[0]
        del g["t"]
        g.create_dataset("t", shape=(n,), dtype="f8", external=[(str(passwd), 0, 8 * n)])
    return p


def sparse(p: Path, size: int, head: str = "") -> Path:
    """A file of ``size`` bytes: ``head`` then a hole (no disk used)."""
    with open(p, "wb") as f:
        f.write(head.encode())
        f.truncate(size)
    return p


def project_file(d: Path, name: str, entry_extra: dict) -> tuple[Path, Path]:
    ds = _copy(d, f"{name}.h5")
    proj = ds.with_name(ds.name + ".oidviz.json")
    entry = {"curated": True, "segment": [0.06, 0.21], "saved": time.time(), **entry_extra}
    doc = {"schema": "oidviz-project", "version": 2, "trials": {TRIAL: entry}}
    proj.write_text(json.dumps(doc))
    return ds, proj


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- the cases
def build_cases(d: Path) -> list[dict]:
    """Each case: id, what, argv, expect ("refuse", "ok" or "either"), note, options."""
    cases: list[dict] = []

    def add(cid, what, argv, expect, note="", **kw):
        cases.append(dict(id=cid, what=what, argv=argv, expect=expect, note=note, **kw))

    api = "no oidviz command imports a CSV (oidviz --help); the reader's API in a child: "

    def h5_case(cid, what, p):
        add(cid, f"analyze FILE ({what}) {' '.join(FAST)}", [*CLI, "analyze", str(p), *FAST],
            "refuse")  # fmt: skip
        out = d / "cwd" / f"rows_{cid}.json"
        add(f"{cid}o", "same with --out rows.json (the batch path; the row's reason shown)",
            [*CLI, "analyze", str(p), *FAST, "--out", str(out)], "refuse", rows=out)  # fmt: skip

    h5_case("1", "16 MB, t declares (400000000,) f8 = 3.2 GB",
            h5_huge_t(d, "t_3.2GB.h5", 400_000_000))  # fmt: skip
    h5_case("2", "16 MB, t declares (2**40,) f8 = 8 TiB", h5_huge_t(d, "t_8TiB.h5", 2**40))

    csv = sparse(d / "big.csv", MAX_CSV_BYTES + 1, f"# {SECRET}\n")
    code = API_CHILD.format(path=str(csv))
    add("3", f"import_csv(FILE): sparse CSV of MAX_CSV_BYTES+1 = {MAX_CSV_BYTES + 1} bytes",
        [sys.executable, "-c", code], "refuse", api + "import_csv")  # fmt: skip
    add("3b", "analyze big.csv (closest CLI: analyze reads any named file as HDF5)",
        [*CLI, "analyze", str(csv), *FAST], "refuse")  # fmt: skip
    zcsv = d / "zero.csv"
    zcsv.symlink_to("/dev/zero")
    code = API_CHILD.format(path=str(zcsv))
    add("4", "import_csv(LINK), LINK -> /dev/zero",
        [sys.executable, "-c", code], "refuse", api + "import_csv")  # fmt: skip
    add("4b", "analyze zero.csv (closest CLI), LINK -> /dev/zero",
        [*CLI, "analyze", str(zcsv), *FAST], "refuse")  # fmt: skip

    zplant = d / "zero_plant.json"
    zplant.symlink_to("/dev/zero")
    add("5", "analyze --plant LINK (-> /dev/zero) --route direct",
        [*CLI, "analyze", "--plant", str(zplant), *FAST], "refuse")  # fmt: skip
    big = sparse(d / "plant_200MB.json", 200 << 20, '{"A": "' + SECRET + '", ')
    add("6", "analyze --plant FILE (200 MB sparse JSON) --route direct",
        [*CLI, "analyze", "--plant", str(big), *FAST], "refuse")  # fmt: skip

    h5_case("7a", "t is an HDF5 external link to secret.h5:/data", h5_external_link(d))
    h5_case("7b", "t has external raw storage in passwd.txt, which holds the marker",
            h5_external_storage(d))  # fmt: skip

    plant = d / "plant_secret.json"
    plant.write_text(json.dumps({"A": SECRET}))
    add("8", 'analyze --plant FILE ({"A": "<marker>"})',
        [*CLI, "analyze", "--plant", str(plant), *FAST], "refuse")  # fmt: skip
    plant = d / "plant_secret_b.json"  # B present, so the reader gets as far as A's value
    plant.write_text(json.dumps({"A": SECRET, "B": [[1.0]]}))
    add("8b", 'analyze --plant FILE ({"A": "<marker>", "B": [[1.0]]})',
        [*CLI, "analyze", "--plant", str(plant), *FAST], "refuse")  # fmt: skip
    plant = d / "plant_secret_c.json"
    plant.write_text('{"A": ' + SECRET + "}")
    add("8c", "analyze --plant FILE ({\"A\": <marker>}: not JSON, the marker unquoted)",
        [*CLI, "analyze", "--plant", str(plant), *FAST], "refuse")  # fmt: skip

    for cid, extra, shown in (
        ("9a", {"last": "oops"}, '"last": "oops"'),
        ("9b", {"last": {"u0": "fast", "reason": SECRET}}, '"last": {"u0": "fast"}'),
    ):
        ds, proj = project_file(d, f"project_{cid}", extra)
        add(cid, f"analyze COPY --project PROJECT (entry {TRIAL}: {shown}) {' '.join(FAST)}",
            [*CLI, "analyze", str(ds), "--project", str(proj), *FAST], "either",
            "CLI side only; the app side is tested elsewhere (tests/test_app_project*)",
            show=(f"{TRIAL}:",))  # fmt: skip

    ro = d / "readonly"
    ro.mkdir()
    shutil.copyfile(DATASET, ro / DATASET.name)
    ro.chmod(0o555)
    add("10", f"analyze RO/{DATASET.name} (folder mode 555) --route direct --trials {TRIAL}",
        [*CLI, "analyze", str(ro / DATASET.name), "--route", "direct", "--trials", TRIAL],
        "ok", "", preexec=_limit_no_dac, readonly=ro)  # fmt: skip

    add("11", "analyze --plant missing.json",
        [*CLI, "analyze", "--plant", str(d / "missing.json"), *FAST], "refuse")  # fmt: skip
    add("12", "analyze --pitch-tol-deg -5",
        [*CLI, "analyze", "--pitch-tol-deg", "-5", *FAST], "refuse")  # fmt: skip

    port, app_port = free_port(), free_port()
    add("13", f"serve --rerun-web-port P --rerun-port P (P = {port}; killed after 30 s)",
        [*CLI, "serve", "--port", str(app_port), "--rerun-web-port", str(port),
         "--rerun-port", str(port), "--sessions", str(d / "sessions")],
        "refuse", "", timeout=30)  # fmt: skip
    add("14", "microquad --noise 1e6", [*CLI, "microquad", "--noise", "1e6"], "either",
        "the issue names no expected outcome; --noise refuses only negative or non-finite "
        "values (oidviz/commands/microquad.py)", show=("K̂ deviation %", "inverse LQR"))  # fmt: skip
    add("15", "analyze --bootstrap 1000000",
        [*CLI, "analyze", "--bootstrap", "1000000", *FAST], "refuse")  # fmt: skip
    return cases


def check_readonly(ro: Path, cwd: Path) -> str:
    """Whether a child with the same limits is refused a write into ``ro``."""
    code = f"open({str(ro / 'probe')!r}, 'w')"
    r = run_child([sys.executable, "-c", code], cwd, 60, _limit_no_dac)
    if r["rc"] != 0 and "PermissionError" in r["err"]:
        return "a probe write into the folder was refused (so the folder is read-only to it)"
    return "WARNING: a probe write into the folder succeeded: the case proves nothing"


# ----------------------------------------------------------------------------- the table
def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", metavar="DIR", help="build the files in DIR and keep them")
    ap.add_argument("--timeout", type=float, default=300, help="seconds per case (default 300)")
    args = ap.parse_args()
    t_start = time.monotonic()
    if args.keep:
        d = Path(args.keep).resolve()
        d.mkdir(parents=True, exist_ok=False)
    else:
        d = Path(tempfile.mkdtemp(prefix="oidviz-hostile-"))
    work = d / "cwd"  # the children's working folder (serve's sessions, stray files)
    work.mkdir()
    rows = []
    try:
        for case in build_cases(d):
            note = case["note"]
            if case.get("readonly"):
                note = check_readonly(case["readonly"], work)
            r = run_child(case["argv"], work, case.get("timeout", args.timeout),
                          case.get("preexec", _limit))  # fmt: skip
            text = r["out"] + r["err"]
            tb = "Traceback (most recent call last)" in text
            echo = SECRET in text
            msg = first_line(r["out"], r["err"])
            rc = "killed (timeout)" if r["killed"] else str(r["rc"])
            for key in case.get("show", ()):  # stdout lines worth seeing beside the message
                hit = next((ln.strip() for ln in r["out"].splitlines() if key in ln), None)
                note = "; ".join(filter(None, (note, hit and f"stdout: {hit}")))
            if case.get("rows"):  # the --out file's rows: their status and reason
                try:
                    text_rows = case["rows"].read_text()
                    got = json.loads(text_rows)
                    note = "; ".join(f"row: {g.get('status')}: {g.get('reason')}" for g in got)
                    echo_rows = SECRET in text_rows
                except (OSError, ValueError) as exc:
                    note, echo_rows = f"no rows file ({exc})", False
                if echo_rows:
                    note += "; MARKER IN THE ROWS FILE"
            problems = []
            if tb:
                problems.append("TRACEBACK")
            if case["expect"] == "refuse" and r["rc"] == 0:
                problems.append("EXIT 0 ON FAILURE")
            if case["expect"] == "ok" and r["rc"] != 0:
                problems.append("FAILED (expected exit 0)")
            if r["killed"]:
                problems.append(f"STILL RUNNING after {case.get('timeout', args.timeout):.0f} s")
            if r["peak"] > PEAK_RSS_MB:
                problems.append(f"RSS > {PEAK_RSS_MB} MB")
            if echo:
                problems.append("MARKER ECHOED")
            if case.get("rows") and "MARKER IN THE ROWS FILE" in note:
                problems.append("MARKER IN THE ROWS FILE")
            if case.get("readonly"):
                words = ("tmp", "temp", "permission", "read-only", "errno")
                bad = [ln for ln in r["err"].replace(str(d), "$D").splitlines()
                       if any(w in ln.lower() for w in words)]  # fmt: skip
                if bad:
                    problems.append(f"temp/permission message: {bad[0].strip()}")
                left = [p.name for p in case["readonly"].iterdir() if p.name != DATASET.name]
                if left:
                    problems.append(f"files left in the folder: {left}")
            if case["id"] == "4b" and "no such file" in msg:
                note = "misleading message: the link exists (its target is not a regular file)"
            verdict = "; ".join(problems) if problems else "ok"
            rows.append(
                dict(
                    case=case["id"],
                    what=case["what"],
                    rc=rc,
                    msg=msg,
                    tb=tb,
                    peak=r["peak"],
                    echo=echo,
                    marker=SECRET in _planted(case),
                    secs=r["secs"],
                    note=f"expect {case['expect']}: {verdict}" + (f"; {note}" if note else ""),
                    bad=bool(problems),
                    expect=case["expect"],
                    rc_raw=r["rc"],
                )
            )
            print(f"  case {case['id']}: exit {rc} in {r['secs']:.1f} s", file=sys.stderr)
    finally:
        if d.joinpath("readonly").exists():
            d.joinpath("readonly").chmod(0o755)
        if not args.keep:
            shutil.rmtree(d, ignore_errors=True)

    def cell(s) -> str:
        return str(s).replace(str(d), "$TMP").replace(sys.executable, "python").replace("|", "\\|")

    print("| case | command / what | exit | first line of the message | traceback? "
          "| peak RSS MB | echo? | s | note |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        echo = ("yes" if r["echo"] else "no") if r["marker"] else "n/a (no marker)"
        print(f"| {r['case']} | {cell(r['what'])} | {r['rc']} | {cell(r['msg'])} | "
              f"{'yes' if r['tb'] else 'no'} | {r['peak']:.0f} | {echo} | {r['secs']:.1f} | "
              f"{cell(r['note'])} |")  # fmt: skip
    n_tb = sum(r["tb"] for r in rows)
    n_exit0 = sum(r["expect"] == "refuse" and r["rc_raw"] == 0 for r in rows)
    peak = max(rows, key=lambda r: r["peak"])
    n_echo = sum(r["echo"] or "MARKER IN THE ROWS FILE" in r["note"] for r in rows)
    print()
    print(f"totals: {len(rows)} cases; tracebacks {n_tb}; exit 0 on failure {n_exit0}; "
          f"max peak RSS {peak['peak']:.0f} MB (case {peak['case']}); echoes {n_echo}; "
          f"cases with a problem {sum(r['bad'] for r in rows)}; "
          f"wall time {time.monotonic() - t_start:.0f} s")  # fmt: skip
    return 0


def _planted(case: dict) -> str:
    """The marker if this case's hostile input holds it (else "")."""
    if case["id"].rstrip("o") in ("1", "2", "3", "3b", "6", "7a", "7b", "8", "8b", "8c", "9b"):
        return SECRET
    return ""


if __name__ == "__main__":
    if not sys.platform.startswith("linux"):
        sys.exit("bench_hostile.py: needs Linux (/proc, /dev/zero, prctl)")
    sys.exit(main())
