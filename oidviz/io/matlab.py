"""Importer for the Dickinson-lab tracker's MATLAB layout (``SOLN``, 15 × N).

``SOLN`` rows (one column per frame, as saved by the lab's flytracker)::

    0–2    body position x, y, z (tracker units, mm by default: ``position_scale=1e-3``)
    3–6    body quaternion, scalar LAST (x, y, z, w)
    7–10   left wing quaternion, scalar last
    11–14  right wing quaternion, scalar last

Quaternions are converted to oidviz's scalar-first order. A file holding the transposed
array (N × 15, N ≠ 15) is accepted. Optional scalar variables ``fps`` / ``frame_rate``
(Hz) and a vector ``frames`` (camera frame numbers, one per column) are used when present;
otherwise the ``frame_rate`` argument (default 7500 Hz, the lab's free-flight rate; Faruque et
al. 2018 Sect 4.2) and consecutive frames are assumed. The wing quaternions are taken as stored
(body-relative in the tracker's own model frame); that is recorded in the trial's provenance.

Only ``SOLN``, ``fps``, ``frame_rate`` and ``frames`` are read, after their declared sizes
(``scipy.io.whosmat``, which reads the variables' headers only) are checked against
:data:`~oidviz.io.limits.MAX_FRAMES` and :data:`~oidviz.io.limits.MAX_ARRAY_BYTES`: a
compressed variable cannot expand past them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from oidviz.io.errors import DatasetError
from oidviz.io.limits import (
    MAX_ARRAY_BYTES,
    MAX_FRAMES,
    MAX_MAT_BYTES,
    check_array_size,
    check_regular_file,
    memory_error,
)
from oidviz.trials import Trial, TrialError

__all__ = ["import_mat", "SOLN_ROWS", "LAB_FRAME_RATE_HZ"]

LAB_FRAME_RATE_HZ = 7500.0  # the lab's free-flight video rate (Faruque et al. 2018 Sect 4.2)
SOLN_ROWS = {
    "position": slice(0, 3),
    "q_body": slice(3, 7),
    "q_left": slice(7, 11),
    "q_right": slice(11, 15),
}


def _scalar(path, mat: dict, names: tuple[str, ...]):
    for name in names:
        if name in mat:
            v = np.asarray(mat[name])
            if v.dtype.kind not in "fiu" or v.size != 1:
                raise DatasetError(
                    path, name, f"expected a numeric scalar, got dtype {v.dtype} shape {v.shape}"
                )
            return float(v.reshape(()))
    return None


def import_mat(
    path: str | os.PathLike,
    *,
    trial_id: str | None = None,
    frame_rate: float | None = None,
    position_scale: float = 1e-3,
    species: str = "Drosophila hydei",
    notes: str = "",
) -> Trial:
    """Read a ``.mat`` file holding ``SOLN`` into a :class:`Trial`.

    Parameters
    ----------
    path : path-like
        The MATLAB file, read by :func:`scipy.io.loadmat` (formats up to v7, not the
        HDF5-based v7.3), at most ``MAX_MAT_BYTES``.
    trial_id : str, optional
        Defaults to the file stem.
    frame_rate : float, optional
        Hz; overrides a ``fps``/``frame_rate`` variable; default 7500 when neither is given.
    position_scale : float
        Factor from file units to metres (1e-3: the tracker stores mm).
    species, notes : str
        Stored on the trial as given (species name, free text).

    Returns
    -------
    Trial
        The trial with positions scaled to m and ``provenance`` naming the file.

    Raises
    ------
    DatasetError
        Unreadable file, no ``SOLN``, wrong shape or dtype, or failed Trial checks.
    """
    path = Path(path)
    check_regular_file(path, MAX_MAT_BYTES)
    try:
        return _import_mat(path, trial_id, frame_rate, position_scale, species, notes)
    except MemoryError:
        raise memory_error(path, "file") from None


_VARIABLES = ("SOLN", "fps", "frame_rate", "frames")


def _check_declared(path) -> None:
    """Check the declared shapes of the variables read, from their headers only."""
    import scipy.io

    try:
        declared = scipy.io.whosmat(path)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types for a bad file
        raise DatasetError(
            path, "file", f"not a readable MATLAB file ({type(exc).__name__})"
        ) from exc
    for name, shape, _cls in declared:
        if name not in _VARIABLES:
            continue
        n = 1
        for s in shape:
            n *= int(s)
        if name in ("SOLN", "frames") and n > 15 * MAX_FRAMES:
            raise DatasetError(
                path, name, f"declared shape {tuple(shape)} exceeds {MAX_FRAMES} frames"
            )
        if name in ("fps", "frame_rate") and n != 1:
            raise DatasetError(path, name, f"expected a numeric scalar, declared shape {shape}")
        check_array_size(path, name, tuple(shape), 8, MAX_ARRAY_BYTES)


def _import_mat(path: Path, trial_id, frame_rate, position_scale, species, notes) -> Trial:
    import scipy.io

    _check_declared(path)
    try:
        mat = scipy.io.loadmat(path, variable_names=list(_VARIABLES))
    except MemoryError:
        raise
    except Exception as exc:  # scipy raises many types (MatReadError, ValueError, OSError, ...)
        raise DatasetError(
            path, "file", f"not a readable MATLAB file ({type(exc).__name__}: {exc})"
        ) from exc
    if "SOLN" not in mat:
        vars_ = sorted(name for name, _, _ in scipy.io.whosmat(path))[:20]
        raise DatasetError(path, "SOLN", f"variable missing (file has {vars_})")
    S = np.asarray(mat["SOLN"])
    if S.dtype.kind not in "fiu":
        raise DatasetError(path, "SOLN", f"expected a numeric array, got dtype {S.dtype}")
    if S.ndim != 2 or 15 not in S.shape:
        raise DatasetError(path, "SOLN", f"expected shape (15, N), got {S.shape}")
    if S.shape[0] != 15:
        S = S.T
    S = S.astype(np.float64)
    N = S.shape[1]
    fr_file = _scalar(path, mat, ("fps", "frame_rate"))
    if frame_rate is not None:
        fr = float(frame_rate)
    else:
        fr = fr_file if fr_file is not None else LAB_FRAME_RATE_HZ
    if not (np.isfinite(fr) and fr > 0):
        raise DatasetError(path, "fps", f"frame rate must be positive, got {fr}")
    if "frames" in mat:
        frames = np.asarray(mat["frames"])
        if frames.dtype.kind not in "fiu" or frames.size != N:
            raise DatasetError(
                path, "frames", f"expected {N} numeric frame numbers, got shape {frames.shape}"
            )
        frames = frames.reshape(-1).astype(np.float64)
    else:
        frames = np.arange(N, dtype=np.float64)
    t = (frames - frames[0]) / fr if N else frames

    def sl(key):
        block = S[SOLN_ROWS[key]].T
        if key == "position":
            return block * float(position_scale)
        return block[:, [3, 0, 1, 2]]  # scalar-last -> scalar-first

    try:
        return Trial(
            t=t,
            frame_rate=fr,
            position=sl("position"),
            q_body=sl("q_body"),
            q_left=sl("q_left"),
            q_right=sl("q_right"),
            trial_id=trial_id or path.stem,
            species=species,
            notes=notes,
            provenance={
                "importer": "oidviz.io.import_mat",
                "file": str(path),
                "layout": "SOLN 15xN: position, body quat, left, right (scalar-last, converted)",
                "position_scale_to_m": float(position_scale),
                "frame_rate_source": "argument"
                if frame_rate is not None
                else ("file" if fr_file is not None else "default 7500"),
                "wing_frame": "as stored by the tracker (body-relative, tracker model frame)",
            },
        )
    except TrialError as exc:
        fname = str(exc).split(":", 1)[0]
        rows = {
            "position": "rows 0-2",
            "q_body": "rows 3-6",
            "q_left": "rows 7-10",
            "q_right": "rows 11-14",
        }
        where = (
            f"SOLN {rows[fname]} ({fname})"
            if fname in rows
            else ("frames" if fname == "t" else fname)
        )
        raise DatasetError(path, where, str(exc)) from exc
