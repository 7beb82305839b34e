"""HDF5 store and importers (oidviz.io): round trips, lazy summary, malformed inputs, real data."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import oidviz.io as oio
from oidviz.io import (
    DatasetError,
    export_csv,
    import_csv,
    import_fontaine_npz,
    import_mat,
    list_trials,
    load_dataset,
    load_trial,
    read_summary,
    save_dataset,
)
from oidviz.io.csvfile import CSV_COLUMNS
from oidviz.trials import GroundTruth, Trial

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
FONTAINE = (
    sorted((DATA / "fontaine-tracks").glob("*.npz")) if (DATA / "fontaine-tracks").is_dir() else []
)
needs_data = pytest.mark.skipif(not FONTAINE, reason="../shared/data/fontaine-tracks not present")

N = 64


def make_trial(trial_id="tr-0", seed=0, truth=True, n=N, dropout=True) -> Trial:
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((3, n, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    pos = np.cumsum(rng.standard_normal((n, 3)), axis=0) * 1e-4
    if dropout:
        pos[5:8] = np.nan  # a dropout run
    gt = None
    if truth:
        gt = GroundTruth(
            plant={"A": np.eye(4).tolist(), "B": np.ones((4, 3)).tolist(), "description": "test"},
            K_true=rng.standard_normal((3, 4)),
            Q_true=np.diag(rng.uniform(1, 2, 4)),
            R_true=np.diag(rng.uniform(1, 2, 3)),
            x_true=rng.standard_normal((n, 4)),
            u_true=rng.standard_normal((n, 3)),
            straight_segments=[[0.001, 0.02]],
            u0=0.3,
            theta_ref=0.83,
            u_ref=rng.standard_normal(3),
            series={"r": rng.standard_normal(n), "u_feedforward": rng.standard_normal((n, 3))},
            params={"seed": seed, "nested": {"a": [1, 2]}},
        )
    return Trial(
        t=np.arange(n) / 7500.0,
        frame_rate=7500.0,
        position=pos,
        q_body=q[0],
        q_left=q[1],
        q_right=q[2],
        trial_id=trial_id,
        species="Drosophila hydei",
        provenance={"test": True, "seed": seed},
        notes=f"note {seed}",
        ground_truth=gt,
    )


# ------------------------------------------------------------------------------ round trips
def test_hdf5_round_trip_identical(tmp_path):
    trials = [make_trial("a", 0), make_trial("b", 1, truth=False), make_trial("c", 2)]
    p = save_dataset(tmp_path / "d.h5", trials, description="round trip")
    back = load_dataset(p)
    assert [t.trial_id for t in back] == ["a", "b", "c"]  # file order kept
    for a, b in zip(trials, back, strict=True):
        assert a.equals(b)  # every array bit-identical, metadata equal
    assert list_trials(p) == ["a", "b", "c"]
    assert load_trial(p, "b").equals(trials[1])
    assert oio.read_header(p)["description"] == "round trip"


def test_hdf5_is_chunked_and_compressed(tmp_path):
    p = save_dataset(tmp_path / "d.h5", [make_trial()])
    with h5py.File(p) as f:
        ds = f["trials/tr-0/q_left"]
        assert ds.chunks is not None and ds.compression == "gzip"
        assert f.attrs["schema_version"] == oio.SCHEMA_VERSION


def test_summary_reads_no_arrays(tmp_path, monkeypatch):
    trials = [make_trial("a", 0), make_trial("b", 1, truth=False)]
    p = save_dataset(tmp_path / "d.h5", trials)

    def boom(*args, **kwargs):
        raise AssertionError("a dataset was read")

    monkeypatch.setattr(h5py.Dataset, "__getitem__", boom)
    monkeypatch.setattr(h5py.Dataset, "read_direct", boom)
    summ = read_summary(p)
    assert [s["trial_id"] for s in summ] == ["a", "b"]
    assert summ[0]["has_ground_truth"] and not summ[1]["has_ground_truth"]
    assert summ[0]["n_frames"] == N and summ[0]["frame_rate_hz"] == 7500.0
    assert summ[0]["mean_speed_m_s"] == pytest.approx(trials[0].mean_speed())
    assert list_trials(p) == ["a", "b"]
    with pytest.raises((AssertionError, DatasetError)):  # the patch really blocks array reads
        load_trial(p, "a")


def test_unknown_schema_version_is_clear(tmp_path):
    p = save_dataset(tmp_path / "d.h5", [make_trial()])
    with h5py.File(p, "r+") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(DatasetError, match=r"schema_version: unknown schema version 99"):
        read_summary(p)


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    p = save_dataset(tmp_path / "d.h5", [make_trial("old")])
    before = p.read_bytes()
    with pytest.raises(DatasetError, match="duplicate id"):
        save_dataset(p, [make_trial("x"), make_trial("x")])
    assert p.read_bytes() == before
    assert [f.name for f in tmp_path.iterdir()] == ["d.h5"]  # no temporary left behind


def test_csv_round_trip(tmp_path):
    tr = make_trial(truth=False)
    back = import_csv(export_csv(tr, tmp_path / "tr-0.csv"), frame_rate=7500.0)
    for name in ("t", "position", "q_body", "q_left", "q_right", "valid"):
        assert np.array_equal(getattr(back, name), getattr(tr, name), equal_nan=True), name


def test_mat_import_converts_scalar_last(tmp_path):
    tr = make_trial(truth=False)

    def sl(q):
        return q[:, [1, 2, 3, 0]]

    soln = np.vstack([tr.position.T * 1e3, sl(tr.q_body).T, sl(tr.q_left).T, sl(tr.q_right).T])
    scipy.io.savemat(tmp_path / "seq.mat", {"SOLN": soln, "fps": 7500.0})
    back = import_mat(tmp_path / "seq.mat")
    assert back.frame_rate == 7500.0
    assert np.allclose(back.position, tr.position, equal_nan=True, rtol=0, atol=1e-15)
    for name in ("q_body", "q_left", "q_right"):
        assert np.allclose(getattr(back, name), getattr(tr, name), equal_nan=True, atol=1e-15)
    assert back.provenance["position_scale_to_m"] == 1e-3


def test_default_dataset_path(monkeypatch):
    monkeypatch.delenv("OIDVIZ_DATASET", raising=False)
    p = oio.default_dataset_path()
    assert p.name == "dhydei-synthetic.h5" and p.parent.name == "datasets"
    monkeypatch.setenv("OIDVIZ_DATASET", "/x/y.h5")
    assert oio.default_dataset_path() == Path("/x/y.h5")


# ------------------------------------------------------------------------------ malformed HDF5
_BASE_DIR = Path(tempfile.mkdtemp(prefix="oidviz-io-test-"))
_BASE = save_dataset(
    _BASE_DIR / "base.h5", [make_trial("tr-0", 0), make_trial("tr-1", 1, truth=False)]
)
_BASE_BYTES = _BASE.read_bytes()


def _members():
    out = []
    with h5py.File(_BASE) as f:
        f.visit(lambda name: out.append(name))
    # series members are free-form (any name is allowed), so deleting one is not malformed
    return sorted(m for m in out if "/series/" not in m and m != "trials")


MEMBERS = _members()
DATASETS = [
    m for m in MEMBERS if m.split("/")[-1] not in ("ground_truth", "series") and m.count("/") >= 2
]
TRIAL_ATTRS = [
    "trial_id",
    "species",
    "frame_rate_hz",
    "notes",
    "provenance_json",
    "n_frames",
    "has_ground_truth",
]

mutation = st.one_of(
    st.tuples(st.just("truncate"), st.integers(0, len(_BASE_BYTES) - 1)),
    st.tuples(st.just("delete"), st.sampled_from(MEMBERS)),
    st.tuples(
        st.just("extra"),
        st.sampled_from(["", "trials", "trials/tr-0", "trials/tr-1", "trials/tr-0/ground_truth"]),
    ),
    st.tuples(
        st.just("dtype"), st.sampled_from(DATASETS), st.sampled_from(["int64", "S8", "complex128"])
    ),
    st.tuples(
        st.just("shape"),
        st.sampled_from(DATASETS),
        st.sampled_from(["drop_row", "drop_col", "add_dim"]),
    ),
    st.tuples(st.just("t_nan"), st.sampled_from(["tr-0", "tr-1"]), st.integers(0, N - 1)),
    st.tuples(st.just("t_repeat"), st.sampled_from(["tr-0", "tr-1"]), st.integers(1, N - 1)),
    st.tuples(st.just("attr_del"), st.sampled_from(["tr-0", "tr-1"]), st.sampled_from(TRIAL_ATTRS)),
    st.tuples(
        st.just("attr_type"), st.sampled_from(["tr-0", "tr-1"]), st.sampled_from(TRIAL_ATTRS)
    ),
    st.tuples(st.just("root"), st.sampled_from(["version", "schema", "n_trials", "no_version"])),
)


def _apply(path: Path, mut) -> str:
    """Write a mutated copy of the base file at ``path``; return a substring the field must hold."""
    kind = mut[0]
    if kind == "truncate":
        path.write_bytes(_BASE_BYTES[: mut[1]])
        return "file"
    shutil.copyfile(_BASE, path)
    with h5py.File(path, "r+") as f:
        if kind == "delete":
            del f[mut[1]]
            # a whole trial group gone: the header's trial count no longer matches
            return "n_trials" if mut[1].count("/") == 1 else mut[1].split("/")[-1]
        if kind == "extra":
            grp = f[mut[1]] if mut[1] else f
            grp.create_dataset("surplus", data=np.zeros(3))
            return "surplus"
        if kind in ("dtype", "shape"):
            name = mut[1]
            old = f[name][()]
            if kind == "dtype":
                new = np.zeros(old.shape, dtype=mut[2])
            elif mut[2] == "drop_row" and name.endswith("straight_segments"):
                new = old[:, :1]  # (M, 0 rows is legal) -> break the column count instead
            elif mut[2] == "drop_row":
                if old.shape[0] <= 1:
                    new = np.zeros((0,) + old.shape[1:])
                else:
                    new = old[:-1]
            elif mut[2] == "drop_col":
                new = old[..., :-1] if old.ndim == 2 else old[:, None][:, :0]
            else:
                new = old[..., None]
            del f[name]
            f.create_dataset(name, data=new)
            return name.split("/")[-1] if name.count("/") >= 1 else name
        if kind in ("t_nan", "t_repeat"):
            ds = f[f"trials/{mut[1]}/t"]
            t = ds[()]
            t[mut[2]] = np.nan if kind == "t_nan" else t[mut[2] - 1]
            ds[...] = t
            return "t"
        if kind == "attr_del":
            del f[f"trials/{mut[1]}"].attrs[mut[2]]
            return mut[2]
        if kind == "attr_type":
            g = f[f"trials/{mut[1]}"]
            bad = {
                "trial_id": 5,
                "species": 1.5,
                "frame_rate_hz": "fast",
                "notes": 3,
                "provenance_json": "{not json",
                "n_frames": "many",
                "has_ground_truth": "yes",
            }
            g.attrs[mut[2]] = bad[mut[2]]
            return mut[2]
        if kind == "root":
            if mut[1] == "version":
                f.attrs["schema_version"] = 2
            elif mut[1] == "schema":
                f.attrs["schema"] = "something-else"
            elif mut[1] == "n_trials":
                f.attrs["n_trials"] = 7
            else:
                del f.attrs["schema_version"]
            return {
                "version": "schema_version",
                "schema": "schema",
                "n_trials": "n_trials",
                "no_version": "schema_version",
            }[mut[1]]
    raise AssertionError(kind)


@pytest.mark.slow
@settings(max_examples=140, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mut=mutation)
def test_malformed_hdf5_raises_dataset_error(mut):
    d = Path(tempfile.mkdtemp(prefix="oidviz-bad-"))
    try:
        path = d / "bad.h5"
        must = _apply(path, mut)
        with pytest.raises(DatasetError) as ei:
            load_dataset(path)  # reads the header, summary attributes and every array
        msg = str(ei.value)
        assert msg.startswith(str(path) + ": "), msg
        # the field named must point at what was broken (or its container)
        assert must in msg or must in ei.value.field, (mut, msg)
    finally:
        shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------ malformed CSV
_CSV_TRIAL = make_trial(truth=False, n=20)


def _csv_text() -> str:
    d = Path(tempfile.mkdtemp())
    try:
        return export_csv(_CSV_TRIAL, d / "x.csv").read_text()
    finally:
        shutil.rmtree(d)


_CSV = _csv_text()

csv_mutation = st.one_of(
    st.tuples(st.just("drop"), st.sampled_from(CSV_COLUMNS)),
    st.tuples(
        st.just("rename"), st.sampled_from(CSV_COLUMNS), st.sampled_from(["X", "time", "q_w", "T "])
    ),
    st.tuples(st.just("dup"), st.sampled_from(CSV_COLUMNS)),
    st.tuples(st.just("t_nan"), st.integers(0, 19)),
    st.tuples(st.just("t_repeat"), st.integers(1, 19)),
    st.tuples(st.just("garbage"), st.sampled_from(CSV_COLUMNS), st.integers(0, 19)),
    st.tuples(st.just("short_row"), st.integers(0, 19)),
    st.tuples(st.just("quat_scale"), st.sampled_from(["qb", "ql", "qr"]), st.integers(0, 19)),
    st.tuples(st.just("valid_bad"), st.integers(0, 19)),
    st.tuples(st.just("empty"), st.sampled_from(["", "# only a comment\n", "t,x\n"])),
)


def _csv_apply(mut) -> tuple[str, str]:
    lines = _CSV.splitlines()
    comment, header, rows = lines[0], lines[1].split(","), [r.split(",") for r in lines[2:]]
    kind = mut[0]
    if kind == "empty":
        return mut[1], "column" if mut[1].startswith("t,") else "header"
    if kind == "drop":
        j = header.index(mut[1])
        header.pop(j)
        for r in rows:
            r.pop(j)
        want = mut[1]
    elif kind == "rename":
        header[header.index(mut[1])] = mut[2]
        want = mut[1]
    elif kind == "dup":
        header.append(mut[1])
        for r in rows:
            r.append("0")
        want = mut[1]
    elif kind == "t_nan":
        rows[mut[1]][0] = "nan"
        want = "'t'"
    elif kind == "t_repeat":
        rows[mut[1]][0] = rows[mut[1] - 1][0]
        want = "t"
    elif kind == "garbage":
        rows[mut[2]][header.index(mut[1])] = "1.2.3"
        want = mut[1]
    elif kind == "short_row":
        rows[mut[1]] = rows[mut[1]][:-2]
        want = f"row {mut[1] + 2}"
    elif kind == "quat_scale":
        j = header.index(f"{mut[1]}_w")
        i = mut[2] if not 5 <= mut[2] <= 7 else mut[2] + 3  # rows 5-7 are a dropout (not checked)
        for k in range(4):
            rows[i][j + k] = "3.0"
        want = f"{mut[1]}_w"
    else:  # valid_bad
        rows[mut[1]][-1] = "7"
        want = "valid"
    text = "\n".join([comment, ",".join(header)] + [",".join(r) for r in rows]) + "\n"
    return text, want


@settings(max_examples=70, deadline=None)
@given(mut=csv_mutation)
def test_malformed_csv_raises_dataset_error(mut):
    text, want = _csv_apply(mut)
    d = Path(tempfile.mkdtemp(prefix="oidviz-bad-"))
    try:
        path = d / "bad.csv"
        path.write_text(text)
        with pytest.raises(DatasetError) as ei:
            import_csv(path)
        msg = str(ei.value)
        assert msg.startswith(str(path) + ": ") and want in msg, (mut, msg)
    finally:
        shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------ malformed MAT / NPZ
def _good_soln(n=20):
    tr = make_trial(truth=False, n=n, dropout=False)
    return np.vstack(
        [
            tr.position.T,
            tr.q_body[:, [1, 2, 3, 0]].T,
            tr.q_left[:, [1, 2, 3, 0]].T,
            tr.q_right[:, [1, 2, 3, 0]].T,
        ]
    )


mat_mutation = st.one_of(
    st.tuples(st.just("no_soln"), st.sampled_from(["soln", "SOL", "data"])),
    st.tuples(st.just("shape"), st.sampled_from([(14, 20), (16, 20), (15, 20, 2), (3, 5)])),
    st.tuples(st.just("dtype"), st.sampled_from(["str", "bool_cells"])),
    st.tuples(st.just("frames_dup"), st.integers(1, 19)),
    st.tuples(st.just("fps"), st.sampled_from([-1.0, 0.0, "fast"])),
    st.tuples(st.just("quat"), st.integers(3, 14), st.integers(0, 19)),
    st.tuples(st.just("bytes"), st.integers(0, 300)),
)


@settings(max_examples=45, deadline=None)
@given(mut=mat_mutation)
def test_malformed_mat_raises_dataset_error(mut):
    d = Path(tempfile.mkdtemp(prefix="oidviz-bad-"))
    try:
        path = d / "bad.mat"
        S = _good_soln()
        kind = mut[0]
        if kind == "no_soln":
            scipy.io.savemat(path, {mut[1]: S})
            want = "SOLN"
        elif kind == "shape":
            scipy.io.savemat(path, {"SOLN": np.zeros(mut[1])})
            want = "SOLN"
        elif kind == "dtype":
            val = (
                np.array([["a"] * 20] * 15) if mut[1] == "str" else np.empty((15, 20), dtype=object)
            )
            if mut[1] == "bool_cells":
                val[:] = "x"
            scipy.io.savemat(path, {"SOLN": val})
            want = "SOLN"
        elif kind == "frames_dup":
            fr = np.arange(20.0)
            fr[mut[1]] = fr[mut[1] - 1]
            scipy.io.savemat(path, {"SOLN": S, "frames": fr})
            want = "frames"
        elif kind == "fps":
            scipy.io.savemat(path, {"SOLN": S, "fps": mut[1]})
            want = "fps"
        elif kind == "quat":
            S = S.copy()
            S[mut[1], mut[2]] += 5.0
            scipy.io.savemat(path, {"SOLN": S})
            want = "SOLN"
        else:
            scipy.io.savemat(path, {"SOLN": S})
            b = path.read_bytes()
            path.write_bytes(b[: mut[1]])
            want = "file"
        with pytest.raises(DatasetError) as ei:
            import_mat(path)
        msg = str(ei.value)
        assert msg.startswith(str(path) + ": ") and want in msg, (mut, msg)
    finally:
        shutil.rmtree(d, ignore_errors=True)


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(["missing", "shape", "rows", "dtype", "truncate", "dup_frame"]),
    key=st.sampled_from(["fps", "frame", "position_mm", "quat_body", "quat_left", "quat_right"]),
    k=st.integers(0, 400),
)
def test_malformed_npz_raises_dataset_error(kind, key, k):
    tr = make_trial(truth=False, n=20, dropout=False)
    good = {
        "fps": np.array(6000.0),
        "frame": np.arange(20),
        "position_mm": tr.position * 1e3,
        "quat_body": tr.q_body[:, [1, 2, 3, 0]],
        "quat_left": tr.q_left[:, [1, 2, 3, 0]],
        "quat_right": tr.q_right[:, [1, 2, 3, 0]],
    }
    d = Path(tempfile.mkdtemp(prefix="oidviz-bad-"))
    try:
        path = d / "bad.npz"
        want = key
        if kind == "missing":
            good.pop(key)
        elif kind == "shape":
            good[key] = np.zeros((3, 3, 3))
        elif kind == "rows":
            good[key] = good[key][:-1] if good[key].ndim else np.zeros(2)
        elif kind == "dtype":
            good[key] = np.full(np.shape(good[key]), "x")
        elif kind == "dup_frame":
            good["frame"] = np.concatenate([[0], np.arange(19)])
            want = "frame"
        np.savez(path, **good)
        if kind == "truncate":
            path.write_bytes(path.read_bytes()[:k])
            want = "file"
        with pytest.raises(DatasetError) as ei:
            import_fontaine_npz(path)
        msg = str(ei.value)
        assert msg.startswith(str(path) + ": ") and want in msg, (kind, key, msg)
    finally:
        shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------ real sequences
def _peak_hz(x: np.ndarray, fs: float) -> float:
    x = x - x.mean()
    n = 1 << 15  # zero-padding refines the peak location; resolution itself is fs / len(x)
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size), n))
    f = np.fft.rfftfreq(n, 1 / fs)
    band = (f > 50) & (f < 1000)
    return float(f[band][np.argmax(spec[band])])


@needs_data
@pytest.mark.parametrize("path", FONTAINE, ids=lambda p: p.stem)
def test_fontaine_sequences_import(path, tmp_path):
    tr = import_fontaine_npz(path)
    assert tr.frame_rate == 6000.0  # shared/data/README.md
    for name in ("q_body", "q_left", "q_right"):
        assert np.allclose(np.linalg.norm(getattr(tr, name), axis=1), 1.0, atol=1e-12)
    assert tr.valid.all()
    assert "model frame" in tr.provenance["wing_frame"]
    # Wingbeat frequency from the quaternions, independent of the tracker's frame convention:
    # the right wing's span (+y of the tracker's wing frame, README) sweeps back and forth; the
    # projection of its body-frame path on its first principal direction oscillates at the
    # wingbeat.
    from oidviz.kinematics import quat_rotate

    span = quat_rotate(tr.q_right, np.array([0.0, 1.0, 0.0]))
    span = span - span.mean(axis=0)
    pc1 = np.linalg.svd(span, full_matrices=False)[2][0]
    f_q = _peak_hz(span @ pc1, tr.frame_rate)
    assert 150.0 <= f_q <= 300.0  # issue 3 / README: ~220–270 Hz
    with np.load(path) as z:
        f_tracker = _peak_hz(np.asarray(z["tracker_phi_right"]), 6000.0)
    # Convention-free quantity: must agree with the tracker's own stroke angle (README).
    assert abs(f_q - f_tracker) < 15.0
    # and the whole trial survives the HDF5 round trip bit for bit
    p = save_dataset(tmp_path / "f.h5", [tr])
    assert load_trial(p, tr.trial_id).equals(tr)


@needs_data
def test_fontaine_through_mat_layout(tmp_path):
    """A real sequence written in the SOLN layout imports to the same trial (scalar-last, mm)."""
    tr = import_fontaine_npz(FONTAINE[0])
    with np.load(FONTAINE[0]) as z:
        soln = np.vstack(
            [z["position_mm"].T, z["quat_body"].T, z["quat_left"].T, z["quat_right"].T]
        )
    scipy.io.savemat(tmp_path / "s.mat", {"SOLN": soln, "fps": 6000.0})
    m = import_mat(tmp_path / "s.mat")
    assert np.allclose(m.position, tr.position, atol=1e-15)
    assert np.allclose(m.q_right, tr.q_right, atol=1e-15)


def teardown_module(module):
    shutil.rmtree(_BASE_DIR, ignore_errors=True)
    os.environ.pop("OIDVIZ_DATASET_TEST", None)
