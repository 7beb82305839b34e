"""Fuzz suite of every reader: hypothesis-generated files, under a memory cap.

Whatever the file holds, a reader returns its result or raises its one documented error type
(:class:`DatasetError` for trial files, :class:`PlantFileError` for plant files,
:class:`ProjectError` for project files) with a one-line message naming the file; never
another exception, and never more memory than the cap allows.

The cap: ``RLIMIT_AS`` is lowered to the process's current address space + 1.5 GiB while
this module runs (restored after), so a reader that allocated what a file declares fails
with ``MemoryError`` -- which the readers must turn into their error, and the size checks
must prevent in the first place (the messages say "exceeds", see test_io_hostile.py).

Profiles: the default run is short (``OIDVIZ_FUZZ_EXAMPLES``, default 40 per reader);
``OIDVIZ_FUZZ_EXAMPLES=1000`` is the long profile for a benchmark run.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import tempfile
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from oidviz.app.project import Project, ProjectError
from oidviz.io import (
    DatasetError,
    import_csv,
    import_fontaine_npz,
    import_mat,
    load_dataset,
    save_dataset,
)
from oidviz.io.csvfile import CSV_COLUMNS
from oidviz.plants import PlantFileError, load_plant

from .test_io import make_trial

EXAMPLES = int(os.environ.get("OIDVIZ_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _vm_size() -> int:
    text = Path("/proc/self/status").read_text()
    return int(re.search(r"VmSize:\s+(\d+) kB", text).group(1)) * 1024


@pytest.fixture(scope="module", autouse=True)
def memory_cap():
    if not Path("/proc/self/status").exists():
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = _vm_size() + (3 << 29)
    if hard != resource.RLIM_INFINITY:
        cap = min(cap, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.fixture(scope="module")
def workdir():
    d = Path(tempfile.mkdtemp(prefix="oidviz-fuzz-"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def _one_line(exc: BaseException, path: Path) -> None:
    msg = str(exc)
    assert msg.startswith(str(path)), msg
    assert "\n" not in msg, msg


# ----------------------------------------------------------------------------------- HDF5
_BASE = None


def _base_file(d: Path) -> Path:
    global _BASE
    if _BASE is None:
        _BASE = save_dataset(d / "base.h5", [make_trial("tr-0", truth=True)])
    return _BASE


MEMBERS = ["t", "position", "q_body", "valid", "ground_truth/x_true", "ground_truth/series/a"]
shapes = st.one_of(
    st.tuples(st.integers(0, 2**44)),
    st.tuples(st.integers(0, 2**31), st.integers(0, 2**20)),
    st.tuples(st.integers(0, 100), st.integers(0, 6)),
)
h5_edit = st.one_of(
    st.tuples(st.just("shape"), st.sampled_from(MEMBERS), shapes, st.sampled_from(["f8", "u1"])),
    st.tuples(st.just("external_link"), st.sampled_from(MEMBERS + ["", "ground_truth"])),
    st.tuples(st.just("soft_link"), st.sampled_from(MEMBERS)),
    st.tuples(st.just("external_storage"), st.sampled_from(MEMBERS)),
    st.tuples(st.just("virtual"), st.sampled_from(MEMBERS)),
    st.tuples(
        st.just("attr"),
        st.sampled_from(["n_frames", "frame_rate_hz", "provenance_json", "has_ground_truth"]),
        st.one_of(st.integers(-(2**62), 2**62), st.floats(), st.text(max_size=20), st.booleans()),
    ),
)


def _apply_h5(path: Path, edits, d: Path) -> None:
    other = d / "other.h5"
    if not other.exists():
        with h5py.File(other, "w") as f:
            f["data"] = np.arange(64.0)
    raw = d / "raw.bin"
    if not raw.exists():
        raw.write_bytes(b"\x01" * 4096)
    with h5py.File(path, "r+") as f:
        g = f["trials/tr-0"]
        for e in edits:
            kind, name = e[0], e[1]
            if kind == "attr":
                g.attrs[name] = e[2]
                continue
            if name in ("", "ground_truth"):
                target = "tr-x" if name == "" else "ground_truth"
                parent = f["trials"] if name == "" else g
                if target in parent:
                    del parent[target]
                parent[target] = h5py.ExternalLink(str(other), "/")
                continue
            if name in g:
                del g[name]
            if kind == "shape":
                g.create_dataset(name, shape=e[2], dtype=e[3], chunks=True if all(e[2]) else None)
            elif kind == "external_link":
                g[name] = h5py.ExternalLink(str(other), "/data")
            elif kind == "soft_link":
                g[name] = h5py.SoftLink("/trials/tr-0/position")
            elif kind == "external_storage":
                g.create_dataset(name, shape=(64,), dtype="f8", external=[(str(raw), 0, 512)])
            elif kind == "virtual":
                lay = h5py.VirtualLayout(shape=(64,), dtype="f8")
                lay[:] = h5py.VirtualSource(str(other), "data", shape=(64,))
                g.create_virtual_dataset(name, lay)


@FUZZ
@given(edits=st.lists(h5_edit, min_size=1, max_size=3))
def test_fuzz_hdf5(workdir, edits):
    path = workdir / "fuzz.h5"
    shutil.copyfile(_base_file(workdir), path)
    try:
        _apply_h5(path, edits, workdir)
    except (ValueError, TypeError, OSError, OverflowError):
        return  # h5py cannot even write this file: nothing to read
    try:
        load_dataset(path)
    except DatasetError as exc:
        _one_line(exc, path)


# ----------------------------------------------------------------------------------- CSV
csv_cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "nan", "x", "1e999", '"', "#", "\0"]),
)


@FUZZ
@given(
    header=st.one_of(
        st.just(list(CSV_COLUMNS)),
        st.lists(st.sampled_from(list(CSV_COLUMNS) + ["valid", "zz", ""]), max_size=20),
    ),
    rows=st.lists(st.lists(csv_cells, max_size=18), max_size=12),
    junk=st.binary(max_size=40),
)
def test_fuzz_csv(workdir, header, rows, junk):
    path = workdir / "fuzz.csv"
    text = ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows)
    path.write_bytes(text.encode("utf-8", "surrogatepass") + junk)
    try:
        import_csv(path)
    except DatasetError as exc:
        _one_line(exc, path)


# ----------------------------------------------------------------------------------- .mat
mat_value = st.one_of(
    st.integers(-5, 5).map(float),
    st.tuples(st.integers(0, 16), st.integers(0, 40)).map(lambda s: np.zeros(s)),
    st.text(max_size=5),
)


@FUZZ
@given(
    variables=st.dictionaries(
        st.sampled_from(["SOLN", "fps", "frame_rate", "frames", "other"]), mat_value, max_size=4
    ),
    compress=st.booleans(),
    cut=st.none() | st.integers(0, 400),
)
def test_fuzz_mat(workdir, variables, compress, cut):
    import scipy.io

    path = workdir / "fuzz.mat"
    try:
        scipy.io.savemat(path, variables, do_compression=compress)
    except Exception:  # noqa: BLE001 - scipy cannot write it: nothing to read
        return
    if cut is not None:
        path.write_bytes(path.read_bytes()[:cut])
    try:
        import_mat(path)
    except DatasetError as exc:
        _one_line(exc, path)


# ----------------------------------------------------------------------------------- .npz
npz_shapes = st.one_of(
    st.just(()),
    st.tuples(st.integers(0, 30)),
    st.tuples(st.integers(0, 30), st.integers(0, 5)),
    st.tuples(st.integers(0, 2**40), st.integers(1, 4)),  # declared only (header, no data)
)


@FUZZ
@given(
    members=st.dictionaries(
        st.sampled_from(
            ["fps", "frame", "position_mm", "quat_body", "quat_left", "quat_right", "x"]
        ),
        st.tuples(npz_shapes, st.sampled_from(["<f8", "<i4", "|b1", "<U3"])),
        max_size=7,
    )
)
def test_fuzz_npz(workdir, members):
    path = workdir / "fuzz.npz"
    with zipfile.ZipFile(path, "w") as z:
        for key, (shape, descr) in members.items():
            with z.open(key + ".npy", "w") as f:
                np.lib.format.write_array_header_1_0(
                    f, {"descr": descr, "fortran_order": False, "shape": shape}
                )
                n = int(np.prod(shape)) if shape else 1
                if n < 10_000:
                    f.write(np.zeros(n, dtype=descr).tobytes())
    try:
        import_fontaine_npz(path)
    except DatasetError as exc:
        _one_line(exc, path)


# ------------------------------------------------------------------------------ plant files
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=4), inner),
    max_leaves=20,
)
plant_docs = st.one_of(
    json_values,
    st.fixed_dictionaries(
        {"A": json_values, "B": json_values},
        optional={"states": json_values, "inputs": json_values, "name": json_values},
    ),
)


@FUZZ
@given(doc=plant_docs, toml=st.booleans(), junk=st.binary(max_size=20))
def test_fuzz_plant(workdir, doc, toml, junk):
    path = workdir / ("fuzz.toml" if toml else "fuzz.json")
    if toml:
        text = (
            "\n".join(f"{k} = {json.dumps(v)}" for k, v in (doc or {}).items())
            if isinstance(doc, dict)
            else json.dumps(doc)
        )
        path.write_bytes(text.encode("utf-8", "surrogatepass") + junk)
    else:
        path.write_bytes(json.dumps(doc).encode() + junk)
    try:
        load_plant(path)
    except PlantFileError as exc:
        assert "\n" not in str(exc), str(exc)
        assert str(exc).startswith(str(path)) or str(path) in str(exc), str(exc)


# ---------------------------------------------------------------------------- project files
entry_values = st.fixed_dictionaries(
    {},
    optional={
        "curated": json_values,
        "segment": json_values,
        "settings": json_values,
        "last": st.one_of(json_values, st.dictionaries(st.sampled_from(
            ["u0", "status", "QR_diag_rel", "ci", "Q_rel", "Q_rel_lo", "n_accepted", "K_hat",
             "segment", "trial_id"]), json_values)),
        "draft": json_values,
        "saved": json_values,
        "other": json_values,
    },
)  # fmt: skip


@FUZZ
@given(
    trials=st.one_of(json_values, st.dictionaries(st.text(max_size=5), entry_values, max_size=4)),
    version=st.sampled_from([1, 2, 3, "2"]),
)
def test_fuzz_project(workdir, trials, version):
    path = workdir / "fuzz.oidviz.json"
    doc = {"schema": "oidviz-project", "version": version, "trials": trials}
    path.write_text(json.dumps(doc))
    try:
        pr = Project(path)
    except ProjectError as exc:
        _one_line(exc, path)
        return
    for p in pr.problems:
        assert p.startswith(str(path)) and "\n" not in p
    # whatever loaded is usable and survives a write and a re-read
    for tid in pr.trials():
        pr.saved(tid), pr.draft(tid)
    pr.save()
    again = Project(path)
    assert again.trials() == pr.trials()
