"""Hostile input files: every reader refuses them with a one-line DatasetError, in bounded memory.

The files are small but declare huge sizes, point at other files (HDF5 external links,
external raw storage, virtual datasets, soft links) or are not regular files (``/dev/zero``).
Each case runs in one child process under an address-space cap (``RLIMIT_AS``, 4 GiB: a
reader that allocated what a file declares fails there instead of swapping the machine), and
the child's peak resident set is checked after every case (``VmHWM`` of /proc/self/status
only grows, so the last value bounds them all; not ``ru_maxrss``, which Linux carries over
from the parent across exec, so it reported the pytest process's 520 MB in a full run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from oidviz.io import save_dataset
from oidviz.io.limits import MAX_FRAMES

from .test_io import make_trial

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc, /dev/zero")

PEAK_RSS_MB = 500  # issue 12: every hostile-input case <= 500 MB
SECRET = "s3cr3t-value-xyz"


def _base(path: Path) -> Path:
    save_dataset(path, [make_trial("tr-0", truth=True)])
    return path


def _secret_h5(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(64, dtype=float)
        f["trial"] = np.arange(64, dtype=float)
    return path


def build_cases(d: Path) -> dict[str, tuple[str, str, list[str]]]:
    """name -> (reader, path, substrings the message must hold)."""
    cases: dict[str, tuple[str, str, list[str]]] = {}
    secret = _secret_h5(d / "secret.h5")
    passwd = d / "passwd.txt"
    passwd.write_text(("root:x:0:0:" + SECRET + "\n") * 100)

    def variant(name: str, edit, must: list[str], reader: str = "load_dataset"):
        p = _base(d / f"{name}.h5")
        with h5py.File(p, "r+") as f:
            edit(f, f["trials/tr-0"])
        cases[name] = (reader, str(p), must)

    def huge_t(n):
        def edit(f, g):
            del g["t"]
            g.create_dataset("t", shape=(n,), dtype="f8", chunks=(8192,))

        return edit

    variant("h5_t_3.2GB", huge_t(400_000_000), ["/trials/tr-0/t", "declares 400000000 rows"])
    variant("h5_t_8TiB", huge_t(2**40), ["/trials/tr-0/t", "rows"])

    def huge_n_frames(f, g):
        g.attrs["n_frames"] = 400_000_000
        del g["t"]
        g.create_dataset("t", shape=(400_000_000,), dtype="f8", chunks=(8192,))

    variant("h5_n_frames_huge", huge_n_frames, ["@n_frames", f"outside 0..{MAX_FRAMES}"])

    def huge_series(f, g):
        g["ground_truth/series"].create_dataset(
            "big", shape=(2_000_000_000,), dtype="f8", chunks=(8192,)
        )

    variant("h5_series_16GB", huge_series, ["series/big", "exceeds the reader's limit"])

    def ext_link(f, g):
        del g["t"]
        g["t"] = h5py.ExternalLink(str(secret), "/data")

    variant("h5_external_link", ext_link, ["/trials/tr-0/t", "external link refused"])

    def ext_trial(f, g):
        f["trials"]["tr-x"] = h5py.ExternalLink(str(secret), "/")

    variant("h5_external_link_trial", ext_trial, ["/trials/tr-x", "external link refused"])

    def ext_storage(f, g):
        n = g["t"].shape[0]
        del g["t"]
        g.create_dataset("t", shape=(n,), dtype="f8", external=[(str(passwd), 0, 8 * n)])

    variant("h5_external_storage", ext_storage, ["/trials/tr-0/t", "external storage refused"])

    def virtual(f, g):
        n = g["t"].shape[0]
        layout = h5py.VirtualLayout(shape=(n,), dtype="f8")
        layout[:] = h5py.VirtualSource(str(secret), "data", shape=(64,))[:n]
        del g["t"]
        g.create_virtual_dataset("t", layout)

    variant("h5_virtual_dataset", virtual, ["/trials/tr-0/t", "virtual dataset refused"])

    def soft(f, g):
        del g["t"]
        g["t"] = h5py.SoftLink("/trials/tr-0/valid")

    variant("h5_soft_link", soft, ["/trials/tr-0/t", "soft link refused"])

    def big_attr(f, g):
        g.attrs["provenance_json"] = json.dumps({"x": "y" * (8 << 20)})

    variant("h5_attr_8MB", big_attr, ["@provenance_json", "exceeds the limit"])

    for ext, reader in (
        ("h5", "load_dataset"),
        ("csv", "import_csv"),
        ("mat", "import_mat"),
        ("npz", "import_fontaine_npz"),
        ("json", "load_plant"),
    ):
        link = d / f"zero.{ext}"
        link.symlink_to("/dev/zero")
        cases[f"{ext}_symlink_dev_zero"] = (reader, str(link), ["not a regular file"])

    for name, reader, size in (
        ("csv_2GB_sparse", "import_csv", 2 << 30),
        ("plant_200MB_sparse", "load_plant", 200 << 20),
        ("mat_1GB_sparse", "import_mat", 1 << 30),
    ):
        ext = {"import_csv": "csv", "load_plant": "json", "import_mat": "mat"}[reader]
        p = d / f"{name}.{ext}"
        with open(p, "wb") as f:
            f.truncate(size)  # sparse: no disk used, the size is what a reader sees
        cases[name] = (reader, str(p), ["exceeds"])

    # .mat whose SOLN header declares 15 x 100 000 000 doubles (12 GB): patch the dimensions
    # of a small uncompressed matrix (MAT-file v5 format: int32 dims after the array flags)
    import scipy.io

    p = d / "mat_declared_12GB.mat"
    scipy.io.savemat(p, {"SOLN": np.zeros((15, 4))}, do_compression=False)
    raw = p.read_bytes()
    dims = np.array([15, 4], dtype="<i4").tobytes()
    assert raw.count(dims) == 1
    p.write_bytes(raw.replace(dims, np.array([15, 100_000_000], dtype="<i4").tobytes()))
    cases["mat_declared_12GB"] = ("import_mat", str(p), ["SOLN", "exceeds"])

    # .npz whose member header declares (1e9, 4) doubles (32 GB) with no data behind it
    import zipfile

    p = d / "npz_declared_32GB.npz"
    with zipfile.ZipFile(p, "w") as z:
        for key, shape in (
            ("fps", ()),
            ("frame", (10,)),
            ("position_mm", (10, 3)),
            ("quat_body", (1_000_000_000, 4)),
            ("quat_left", (10, 4)),
            ("quat_right", (10, 4)),
        ):
            with z.open(key + ".npy", "w") as f:
                np.lib.format.write_array_header_1_0(
                    f, {"descr": "<f8", "fortran_order": False, "shape": shape}
                )
                if np.prod(shape) < 1000:
                    f.write(np.zeros(shape).tobytes())
    cases["npz_declared_32GB"] = (
        "import_fontaine_npz",
        str(p),
        [": quat_body: declared", "exceeds"],
    )
    return cases


CHILD = textwrap.dedent(
    """
    import json, resource, sys
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    from oidviz.io import load_dataset, import_csv, import_mat, import_fontaine_npz
    from oidviz.plants import load_plant
    readers = dict(load_dataset=load_dataset, import_csv=import_csv, import_mat=import_mat,
                   import_fontaine_npz=import_fontaine_npz, load_plant=load_plant)
    for line in sys.stdin:
        name, reader, path = json.loads(line)
        try:
            readers[reader](path)
            out = {"name": name, "type": None, "message": "accepted"}
        except BaseException as exc:  # noqa: BLE001 - the test judges the type
            out = {"name": name, "type": type(exc).__name__, "message": str(exc)}
        with open("/proc/self/status") as f:
            hwm = next(ln for ln in f if ln.startswith("VmHWM:"))
        out["maxrss_mb"] = int(hwm.split()[1]) / 1024
        print(json.dumps(out), flush=True)
    """
)


def run_cases(cases) -> list[dict]:
    lines = "".join(json.dumps([k, r, p]) + "\n" for k, (r, p, _) in cases.items())
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    res = subprocess.run(
        [sys.executable, "-c", CHILD], input=lines, capture_output=True, text=True, env=env,
        timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-3000:]
    return [json.loads(ln) for ln in res.stdout.splitlines()]


def test_hostile_files_refused_in_bounded_memory(tmp_path):
    cases = build_cases(tmp_path)
    got = run_cases(cases)
    assert [g["name"] for g in got] == list(cases)
    for g in got:
        reader, path, must = cases[g["name"]]
        want_type = "PlantFileError" if reader == "load_plant" else "DatasetError"
        msg = g["message"]
        assert g["type"] == want_type, g
        assert msg.startswith(path + ": "), g  # names the file first
        assert "\n" not in msg, g  # one line
        for m in must:
            assert m in msg, (m, g)
        assert SECRET not in msg and "root:x" not in msg, g  # no content of other files
    assert got[-1]["maxrss_mb"] <= PEAK_RSS_MB, got[-1]
