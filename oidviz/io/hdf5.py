"""HDF5 trial store: one file per dataset, one group per trial (schema in ``datasets/README.md``).

Layout (schema version 1)::

    /                      attrs: schema="oidviz-trials", schema_version=1, n_trials,
                                  description, created_by
    /trials/<trial_id>/    attrs: trial_id, species, frame_rate_hz, notes, provenance_json,
                                  and the summary (n_frames, duration_s, mean_speed_m_s,
                                  valid_fraction, has_ground_truth, n_straight_segments, u0_m_s)
        t (N,) f8  position (N,3) f8  q_body, q_left, q_right (N,4) f8  valid (N,) bool
        ground_truth/      (synthetic trials only)
                           attrs: plant_json, u0, theta_ref, params_json
            K_true (p,n) Q_true (n,n) R_true (p,p) x_true (N,n) u_true (N,p)
            straight_segments (M,2) u_ref (p,)   series/<name> (N,) or (N,k)

Per-frame arrays are chunked and compressed (gzip + shuffle). The summary lives in group
attributes, so :func:`read_summary` and :func:`list_trials` never read a trial array.
Writes are atomic: the whole file is written to a temporary file in the target folder, synced,
then moved over the target with ``os.replace``.

Every malformed or unreadable file raises :class:`~oidviz.io.errors.DatasetError` naming the
file and the HDF5 path of the offending field.

Bounded reads. Every dataset's declared shape is checked before it is read: per-frame arrays
must have the ``n_frames`` rows their trial declares (at most
:data:`~oidviz.io.limits.MAX_FRAMES`), and no array may exceed
:data:`~oidviz.io.limits.MAX_ARRAY_BYTES`; attributes are bounded by
:data:`~oidviz.io.limits.MAX_TEXT_BYTES`. A trial file holds its own data: soft and external
links, datasets stored in external raw files and virtual datasets (which map other files) are
refused before they are followed (HDF5 User's Guide: "Links in HDF5", "External Storage",
"Virtual Dataset"; h5py exposes them as ``ExternalLink``, ``Dataset.external`` and
``Dataset.is_virtual``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from oidviz import __version__
from oidviz.atomic import atomic_path
from oidviz.io.errors import DatasetError
from oidviz.io.limits import (
    MAX_ARRAY_BYTES,
    MAX_FRAMES,
    MAX_TEXT_BYTES,
    check_array_size,
    check_regular_file,
    memory_error,
)
from oidviz.trials import GroundTruth, Trial, TrialError

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "save_dataset",
    "load_dataset",
    "load_trial",
    "list_trials",
    "read_summary",
    "read_header",
    "DatasetFile",
]

SCHEMA_NAME = "oidviz-trials"
SCHEMA_VERSION = 1
SUPPORTED_VERSIONS = (1,)

TRIAL_ARRAYS = {"t": (), "position": (3,), "q_body": (4,), "q_left": (4,), "q_right": (4,)}
TRIAL_MEMBERS = set(TRIAL_ARRAYS) | {"valid"}
GT_ARRAYS = ("K_true", "Q_true", "R_true", "x_true", "u_true", "straight_segments", "u_ref")
GT_MEMBERS = set(GT_ARRAYS) | {"series"}
TRIAL_ATTRS = {
    "trial_id": str,
    "species": str,
    "frame_rate_hz": float,
    "notes": str,
    "provenance_json": str,
}
SUMMARY_ATTRS = {
    "n_frames": int,
    "duration_s": float,
    "mean_speed_m_s": float,
    "valid_fraction": float,
    "has_ground_truth": bool,
    "n_straight_segments": int,
    "u0_m_s": float,
}
GT_ATTRS = {"plant_json": str, "u0": float, "theta_ref": float, "params_json": str}
CHUNK_ROWS = 8192


# ---------------------------------------------------------------------------------- helpers
@contextmanager
def _field(path, field: str):
    """Turn any low-level failure while handling ``field`` into a DatasetError."""
    try:
        yield
    except DatasetError:
        raise
    except MemoryError:
        raise memory_error(path, field) from None
    except TrialError as exc:
        raise DatasetError(path, field, str(exc)) from exc
    except (
        OSError,
        KeyError,
        ValueError,
        TypeError,
        RuntimeError,
        AttributeError,
        IndexError,
        json.JSONDecodeError,
        UnicodeDecodeError,
    ) as exc:
        raise DatasetError(path, field, f"{type(exc).__name__}: {exc}") from exc


def _open(path) -> h5py.File:
    path = Path(path)
    check_regular_file(path, max_bytes=2**62)  # a dataset file may be large; not /dev/zero
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError, RuntimeError) as exc:
        raise DatasetError(path, "file", f"not a readable HDF5 file ({exc})") from exc


def _attr(path, obj, name: str, kind):
    where = f"{obj.name.rstrip('/')}/@{name}" if obj.name != "/" else f"/@{name}"
    if name not in obj.attrs:
        raise DatasetError(path, where, "missing attribute")
    with _field(path, where):
        size = obj.attrs.get_id(name).get_storage_size()
        if size > MAX_TEXT_BYTES:
            raise DatasetError(
                path, where, f"{size} bytes exceeds the limit of {MAX_TEXT_BYTES} per attribute"
            )
        v = obj.attrs[name]
    if isinstance(v, (bytes, str)) and len(v) > MAX_TEXT_BYTES:
        # a variable-length string's storage size is that of its pointer: check its length
        # (it is stored uncompressed, so reading it cost no more than the file's own size)
        raise DatasetError(
            path, where, f"{len(v)} characters exceeds the limit of {MAX_TEXT_BYTES} per attribute"
        )
    if isinstance(v, bytes):
        v = v.decode("utf-8", errors="strict")
    if isinstance(v, np.ndarray):
        if v.shape != ():
            raise DatasetError(path, where, f"expected a scalar attribute, got shape {v.shape}")
        v = v[()]
    if kind is str:
        if not isinstance(v, str):
            raise DatasetError(path, where, f"expected a string, got {type(v).__name__}")
        return v
    if kind is bool:
        if not isinstance(v, (bool, np.bool_)) and not (isinstance(v, np.integer) and v in (0, 1)):
            raise DatasetError(path, where, f"expected a boolean, got {v!r}")
        return bool(v)
    if kind is int:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise DatasetError(path, where, f"expected an integer, got {v!r}")
        return int(v)
    if isinstance(v, (bool, np.bool_, str)) or not isinstance(
        v, (int, float, np.integer, np.floating)
    ):
        raise DatasetError(path, where, f"expected a number, got {v!r}")
    return float(v)


def _json_attr(path, obj, name: str) -> dict:
    text = _attr(path, obj, name, str)
    where = f"{obj.name}/@{name}"
    with _field(path, where):
        data = json.loads(text)
    if not isinstance(data, dict):
        raise DatasetError(path, where, "expected a JSON object")
    return data


def _member(path, grp, name: str):
    """``grp[name]`` if it is a member stored in this file (a hard link), else DatasetError."""
    where = f"{grp.name.rstrip('/')}/{name}"
    with _field(path, where):
        link = grp.get(name, getlink=True)
    if link is None:
        raise DatasetError(path, where, "missing")
    if isinstance(link, h5py.ExternalLink):
        raise DatasetError(
            path, where, "external link refused (a trial file must hold its own data)"
        )
    if isinstance(link, h5py.SoftLink):
        raise DatasetError(path, where, "soft link refused (a trial file holds no links)")
    with _field(path, where):
        return grp[name]


def _read_array(
    path,
    grp,
    name: str,
    *,
    kinds: str = "f",
    ndim: tuple[int, ...] = (1, 2),
    rows: int | None = None,
) -> np.ndarray:
    """Read dataset ``grp/name`` after checking what it declares (``rows``: required length)."""
    where = f"{grp.name}/{name}"
    if name not in grp:
        raise DatasetError(path, where, "missing dataset")
    obj = _member(path, grp, name)
    with _field(path, where):
        if not isinstance(obj, h5py.Dataset):
            raise DatasetError(path, where, "expected a dataset, found a group")
        ds = obj
        if ds.is_virtual:
            raise DatasetError(
                path, where, "virtual dataset refused (it maps data from other files)"
            )
        if ds.external:
            raise DatasetError(
                path, where, "external storage refused (the data lives in another file)"
            )
        if ds.dtype.kind not in kinds or ds.dtype.names is not None:
            raise DatasetError(path, where, f"wrong dtype {ds.dtype} (expected kind {kinds!r})")
        if ds.ndim not in ndim:
            raise DatasetError(path, where, f"expected {ndim} dimension(s), got shape {ds.shape}")
        if rows is not None and ds.shape[0] != rows:
            raise DatasetError(
                path, where, f"declares {ds.shape[0]} rows but the trial's @n_frames is {rows}"
            )
        check_array_size(path, where, ds.shape, ds.dtype.itemsize, MAX_ARRAY_BYTES)
        arr = ds[()]
    return np.asarray(arr)


def _check_members(path, grp, allowed: set, required: set) -> None:
    names = set(grp.keys())
    missing = sorted(required - names)
    if missing:
        raise DatasetError(
            path, f"{grp.name}/{missing[0]}", f"missing (required: {sorted(required)})"
        )
    extra = sorted(names - allowed)
    if extra:
        raise DatasetError(
            path, f"{grp.name}/{extra[0]}", f"unexpected member (allowed: {sorted(allowed)})"
        )


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def _dump(obj) -> str:
    return json.dumps(_jsonable(obj), sort_keys=True, allow_nan=False)


# ---------------------------------------------------------------------------------- writing
def _write_array(grp, name: str, arr: np.ndarray, compression) -> None:
    arr = np.ascontiguousarray(arr)
    kw = {}
    if arr.ndim >= 1 and arr.shape[0] > 16 and compression:
        kw = dict(
            chunks=(min(arr.shape[0], CHUNK_ROWS),) + arr.shape[1:],
            compression=compression,
            shuffle=True,
        )
        if compression == "gzip":
            kw["compression_opts"] = 4
    ds = grp.create_dataset(name, data=arr, **kw)
    # Allocate the chunks now, in creation order: left in HDF5's chunk cache they are
    # allocated when the dataset is closed, i.e. when Python frees the object, which a
    # sampling profiler holding frames (a Dask worker's) delays by chance, so the same
    # trials would be laid out differently (same arrays, different bytes).
    ds.id.flush()


def _write_trial(parent, trial: Trial, compression) -> None:
    g = parent.create_group(trial.trial_id)
    for name in TRIAL_ARRAYS:
        _write_array(g, name, getattr(trial, name), compression)
    _write_array(g, "valid", trial.valid.astype(bool), compression)
    g.attrs["trial_id"] = trial.trial_id
    g.attrs["species"] = trial.species
    g.attrs["frame_rate_hz"] = float(trial.frame_rate)
    g.attrs["notes"] = trial.notes
    g.attrs["provenance_json"] = _dump(trial.provenance)
    summ = trial.summary()
    for key in SUMMARY_ATTRS:
        g.attrs[key] = summ[key]
    gt = trial.ground_truth
    if gt is not None:
        h = g.create_group("ground_truth")
        for name in GT_ARRAYS:
            _write_array(h, name, getattr(gt, name), compression)
        s = h.create_group("series", track_order=True)
        for key, arr in gt.series.items():
            _write_array(s, key, arr, compression)
        h.attrs["plant_json"] = _dump(gt.plant)
        h.attrs["u0"] = gt.u0
        h.attrs["theta_ref"] = gt.theta_ref
        h.attrs["params_json"] = _dump(gt.params)


def save_dataset(
    path: str | os.PathLike,
    trials: Iterable[Trial],
    *,
    description: str = "",
    compression: str | None = "gzip",
) -> Path:
    """Write ``trials`` to one HDF5 file at ``path``, atomically (tmp file + ``os.replace``).

    Parameters
    ----------
    path : path-like
        Target file; its folder must exist. An existing file is replaced only once the new
        one is complete.
    trials : iterable of Trial
        Written in order; trial ids must be unique.
    description : str
        Stored in the root attribute ``description``.
    compression : {"gzip", "lzf", None}
        Filter for per-frame arrays (gzip level 4 with shuffle by default).

    Returns
    -------
    Path
        The written file (``path`` as a :class:`pathlib.Path`).

    Raises
    ------
    DatasetError
        Duplicate trial ids, a non-Trial item, or an unknown compression.
    """
    path = Path(path)
    if compression not in ("gzip", "lzf", None):
        raise DatasetError(path, "compression", f"unknown filter {compression!r} (gzip, lzf, None)")
    if not path.parent.is_dir():
        raise DatasetError(path, "file", f"folder {path.parent} does not exist")
    with atomic_path(path) as tmp:
        seen: set[str] = set()
        with h5py.File(tmp, "w", track_order=True) as f:
            f.attrs["schema"] = SCHEMA_NAME
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["description"] = str(description)
            f.attrs["created_by"] = f"oidviz {__version__}"
            grp = f.create_group("trials", track_order=True)
            for i, trial in enumerate(trials):
                if not isinstance(trial, Trial):
                    raise DatasetError(
                        path, f"trials[{i}]", f"expected a Trial, got {type(trial).__name__}"
                    )
                if trial.trial_id in seen:
                    raise DatasetError(
                        path, f"trials[{i}].trial_id", f"duplicate id {trial.trial_id!r}"
                    )
                seen.add(trial.trial_id)
                _write_trial(grp, trial, compression)
            f.attrs["n_trials"] = len(seen)
    return path


# ---------------------------------------------------------------------------------- reading
def _check_header(path, f: h5py.File) -> dict:
    schema = _attr(path, f, "schema", str) if "schema" in f.attrs else None
    if schema != SCHEMA_NAME:
        raise DatasetError(
            path, "/@schema", f"expected {SCHEMA_NAME!r}, got {schema!r}: not an oidviz dataset"
        )
    version = _attr(path, f, "schema_version", int)
    if version not in SUPPORTED_VERSIONS:
        raise DatasetError(
            path,
            "/@schema_version",
            f"unknown schema version {version}; this oidviz ({__version__}) reads "
            f"{list(SUPPORTED_VERSIONS)} — upgrade oidviz or re-export the dataset",
        )
    if "trials" not in f:
        raise DatasetError(path, "/trials", "missing group")
    if not isinstance(_member(path, f, "trials"), h5py.Group):
        raise DatasetError(path, "/trials", "missing group")
    _check_members(path, f, {"trials"}, {"trials"})
    for name in f["trials"]:
        if not isinstance(_member(path, f["trials"], name), h5py.Group):
            raise DatasetError(
                path, f"/trials/{name}", "unexpected member (only trial groups belong here)"
            )
    n = _attr(path, f, "n_trials", int)
    if n != len(f["trials"]):
        raise DatasetError(
            path, "/@n_trials", f"says {n} but /trials holds {len(f['trials'])} group(s)"
        )
    return {
        "schema": schema,
        "schema_version": version,
        "n_trials": n,
        "description": _attr(path, f, "description", str),
        "created_by": _attr(path, f, "created_by", str),
    }


def read_header(path: str | os.PathLike) -> dict:
    """Root attributes (schema, schema_version, n_trials, description, created_by).

    Parameters
    ----------
    path : str or os.PathLike
        An oidviz HDF5 dataset file.

    Returns
    -------
    dict
        ``schema`` (str), ``schema_version`` (int), ``n_trials`` (int),
        ``description`` and ``created_by`` (str).

    Raises
    ------
    DatasetError
        Not a readable HDF5 file, or not of the oidviz schema and a supported version.
    """
    with _field(path, "file"), _open(path) as f:
        return _check_header(path, f)


def _trial_group(path, f, trial_id: str):
    grp = f["trials"]
    if trial_id not in grp:
        raise DatasetError(
            path, f"/trials/{trial_id}", f"no such trial; have {list(grp.keys())[:20]}"
        )
    g = _member(path, grp, trial_id)
    if not isinstance(g, h5py.Group):
        raise DatasetError(path, g.name, "expected a group")
    return g


def _summary_of(path, g) -> dict:
    out = {k: _attr(path, g, k, kind) for k, kind in TRIAL_ATTRS.items() if k != "provenance_json"}
    out.update({k: _attr(path, g, k, kind) for k, kind in SUMMARY_ATTRS.items()})
    if out["trial_id"] != g.name.split("/")[-1]:
        raise DatasetError(
            path, f"{g.name}/@trial_id", f"{out['trial_id']!r} differs from the group name"
        )
    return out


def list_trials(path: str | os.PathLike) -> list[str]:
    """Trial ids in file order (reads only group names).

    Parameters
    ----------
    path : str or os.PathLike
        An oidviz HDF5 dataset file.

    Returns
    -------
    list of str
        The names of the groups under ``/trials``, in file order.

    Raises
    ------
    DatasetError
        Not a readable dataset file (the message names the file and the field).
    """
    with _field(path, "/trials"), _open(path) as f:
        _check_header(path, f)
        return list(f["trials"].keys())


def read_summary(path: str | os.PathLike) -> list[dict]:
    """Per-trial summary from group attributes only; no trial array is read.

    Each entry has ``trial_id, species, frame_rate_hz, notes, n_frames, duration_s,
    mean_speed_m_s, valid_fraction, has_ground_truth, n_straight_segments, u0_m_s``.

    Parameters
    ----------
    path : str or os.PathLike
        An oidviz HDF5 dataset file.

    Returns
    -------
    list of dict
        One entry per trial in file order, as :meth:`oidviz.trials.Trial.summary`
        (durations s, rates Hz, speeds m/s).

    Raises
    ------
    DatasetError
        Not a readable dataset file, or a malformed trial attribute.
    """
    with _field(path, "/trials"), _open(path) as f:
        _check_header(path, f)
        return [_summary_of(path, g) for g in f["trials"].values()]


def _read_trial(path, g) -> Trial:
    summ = _summary_of(path, g)  # the summary attributes must be well-formed too
    has_gt = summ["has_ground_truth"]
    allowed = TRIAL_MEMBERS | ({"ground_truth"} if has_gt else set())
    _check_members(path, g, allowed, allowed)
    n = summ["n_frames"]
    if not 0 <= n <= MAX_FRAMES:
        raise DatasetError(
            path, f"{g.name}/@n_frames", f"{n} is outside 0..{MAX_FRAMES} (the reader's limit)"
        )
    arrays = {}
    for name, tail in TRIAL_ARRAYS.items():
        arr = _read_array(path, g, name, kinds="f", ndim=(1 + len(tail),), rows=n)
        if arr.shape[1:] != tail:
            raise DatasetError(
                path,
                f"{g.name}/{name}",
                f"expected shape (N{''.join(', ' + str(s) for s in tail)}), got {arr.shape}",
            )
        arrays[name] = arr.astype(np.float64, copy=False)
    valid = _read_array(path, g, "valid", kinds="bu", ndim=(1,), rows=n)
    meta = {k: _attr(path, g, k, kind) for k, kind in TRIAL_ATTRS.items()}
    provenance = _json_attr(path, g, "provenance_json")
    gt = _read_ground_truth(path, _member(path, g, "ground_truth"), n) if has_gt else None
    with _field(path, g.name):
        trial = Trial(
            t=arrays["t"],
            frame_rate=meta["frame_rate_hz"],
            position=arrays["position"],
            q_body=arrays["q_body"],
            q_left=arrays["q_left"],
            q_right=arrays["q_right"],
            valid=valid,
            trial_id=meta["trial_id"],
            species=meta["species"],
            provenance=provenance,
            notes=meta["notes"],
            ground_truth=gt,
        )
    if summ["n_frames"] != trial.n_frames:
        raise DatasetError(
            path, f"{g.name}/@n_frames", f"says {summ['n_frames']} but t has {trial.n_frames}"
        )
    return trial


def _read_ground_truth(path, h, n_frames: int) -> GroundTruth:
    if not isinstance(h, h5py.Group):
        raise DatasetError(path, h.name, "expected a group")
    _check_members(path, h, GT_MEMBERS, GT_MEMBERS)
    per_frame = {"x_true": n_frames, "u_true": n_frames}
    arrs = {
        name: _read_array(path, h, name, kinds="f", ndim=(1, 2), rows=per_frame.get(name))
        for name in GT_ARRAYS
    }
    s = _member(path, h, "series")
    if not isinstance(s, h5py.Group):
        raise DatasetError(path, s.name, "expected a group")
    series = {k: _read_array(path, s, k, kinds="fiub", ndim=(1, 2)) for k in s.keys()}
    with _field(path, h.name):
        return GroundTruth(
            plant=_json_attr(path, h, "plant_json"),
            u0=_attr(path, h, "u0", float),
            theta_ref=_attr(path, h, "theta_ref", float),
            params=_json_attr(path, h, "params_json"),
            series=series,
            **arrs,
        )


def load_trial(path: str | os.PathLike, trial_id: str) -> Trial:
    """Read one trial (only its own group) from a dataset file.

    Parameters
    ----------
    path : str or os.PathLike
        An oidviz HDF5 dataset file.
    trial_id : str
        The trial's id (its group name under ``/trials``).

    Returns
    -------
    Trial
        The trial with its ground truth when the file has one.

    Raises
    ------
    DatasetError
        No such trial, or a missing or malformed member (the message names it).
    """
    with _field(path, f"/trials/{trial_id}"), _open(path) as f:
        _check_header(path, f)
        return _read_trial(path, _trial_group(path, f, trial_id))


def load_dataset(path: str | os.PathLike) -> list[Trial]:
    """Read every trial of a dataset file, in file order.

    Parameters
    ----------
    path : str or os.PathLike
        An oidviz HDF5 dataset file.

    Returns
    -------
    list of Trial
        All trials, in file order (each with its ground truth when stored).

    Raises
    ------
    DatasetError
        Not a readable dataset file, or any trial malformed.
    """
    with _field(path, "/trials"), _open(path) as f:
        _check_header(path, f)
        return [_read_trial(path, g) for g in f["trials"].values()]


class DatasetFile:
    """A dataset file opened lazily: header checked now, trials read on demand.

    Examples
    --------
    >>> ds = DatasetFile(default_dataset_path())            # doctest: +SKIP
    >>> ds.trial_ids[:2], ds.summary()[0]["duration_s"]     # doctest: +SKIP
    >>> trial = ds.load(ds.trial_ids[0])                    # doctest: +SKIP
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.header = read_header(self.path)
        self.trial_ids = list_trials(self.path)

    def __len__(self) -> int:
        return len(self.trial_ids)

    def __iter__(self) -> Iterator[Trial]:
        for tid in self.trial_ids:
            yield self.load(tid)

    def summary(self) -> list[dict]:
        """Per-trial summary from group attributes only (:func:`read_summary`).

        Returns
        -------
        list of dict
            One summary per trial, in file order.
        """
        return read_summary(self.path)

    def load(self, trial_id: str) -> Trial:
        """Read one trial of the file (:func:`load_trial`).

        Parameters
        ----------
        trial_id : str
            One of :attr:`trial_ids`.

        Returns
        -------
        Trial
            The trial, read from the file now (not cached).
        """
        return load_trial(self.path, trial_id)

    def __repr__(self) -> str:
        return f"DatasetFile({str(self.path)!r}, {len(self)} trials)"
