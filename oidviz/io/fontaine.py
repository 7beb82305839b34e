"""Importer for the shared ``fontaine-tracks/*.npz`` layout (Fontaine et al. 2009 tracker output).

Keys (as exported from the tracker): ``fps`` (), ``frame`` (N,), ``position_mm`` (N, 3),
``quat_body``, ``quat_left``, ``quat_right`` (N, 4) scalar-LAST, plus the tracker's own angles
(``tracker_*``, ignored here). Positions are converted mm -> m, quaternions to scalar-first,
``t = (frame - frame[0]) / fps``. The wing quaternions are body-relative **in the tracker's
own model frame**, whose axis conventions (span along the wing's y axis, a nominal 62° body
pitch offset) differ from oidviz's wing frame; the trial's provenance and notes say so, and
callers must not decompose them with :func:`oidviz.kinematics.quat_to_wing_angles` as if they
were oidviz wing frames. Frame-convention-free quantities (wingbeat frequency, unit norms,
stroke peak-to-peak in a fitted plane) are valid.

Each member's declared size (the ``.npy`` header, read alone) is checked against
:data:`~oidviz.io.limits.MAX_FRAMES` and :data:`~oidviz.io.limits.MAX_ARRAY_BYTES` before
the member is decompressed.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from oidviz.io.errors import DatasetError
from oidviz.io.limits import (
    MAX_ARRAY_BYTES,
    MAX_FRAMES,
    check_array_size,
    check_regular_file,
    memory_error,
)
from oidviz.trials import Trial, TrialError

__all__ = ["import_fontaine_npz", "FONTAINE_KEYS"]

FONTAINE_KEYS = {
    "fps": (),
    "frame": (None,),
    "position_mm": (None, 3),
    "quat_body": (None, 4),
    "quat_left": (None, 4),
    "quat_right": (None, 4),
}
WING_FRAME_NOTE = (
    "wing quaternions are body-relative in the Fontaine et al. 2009 tracker's model frame "
    "(span = wing y axis), not oidviz's wing frame"
)


def _check_member(path, z, key: str) -> None:
    """Read the ``.npy`` header of member ``key`` and check its declared shape."""
    names = set(z.zip.namelist())
    with z.zip.open(key + ".npy" if key + ".npy" in names else key) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        else:
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    if shape and shape[0] > MAX_FRAMES:
        raise DatasetError(path, key, f"declared {shape[0]} rows exceeds {MAX_FRAMES} frames")
    check_array_size(path, key, shape, dtype.itemsize, MAX_ARRAY_BYTES)


def import_fontaine_npz(path: str | os.PathLike, *, trial_id: str | None = None) -> Trial:
    """Read one ``fontaine-tracks`` sequence into a :class:`Trial` (species D. melanogaster).

    Parameters
    ----------
    path : str or os.PathLike
        An ``.npz`` archive with ``fps``, ``frame``, ``position_mm`` (N, 3) and the
        scalar-last quaternions ``quat_body``, ``quat_left``, ``quat_right`` (N, 4)
        (Fontaine et al. 2009 tracker output).
    trial_id : str, optional
        Trial id; default the file stem.

    Returns
    -------
    Trial
        Times from the first frame (s), position in m and scalar-first quaternions; the
        wing quaternions stay in the tracker's wing frame (see ``notes``).

    Raises
    ------
    DatasetError
        Unreadable file, a missing key, wrong shape/dtype, or failed Trial checks.
    """
    path = Path(path)
    check_regular_file(path, 2**62)  # sizes are checked per member below
    try:
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                if k in FONTAINE_KEYS:
                    _check_member(path, z, k)
            data = {k: np.asarray(z[k]) for k in z.files if k in FONTAINE_KEYS}
    except DatasetError:
        raise
    except MemoryError:
        raise memory_error(path, "file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise DatasetError(
            path, "file", f"not a readable .npz ({type(exc).__name__}: {exc})"
        ) from exc
    for key, shape in FONTAINE_KEYS.items():
        if key not in data:
            raise DatasetError(path, key, "missing array")
        a = data[key]
        if a.dtype.kind not in "fiu":
            raise DatasetError(path, key, f"expected numbers, got dtype {a.dtype}")
        if a.ndim != len(shape) or any(
            s is not None and a.shape[i] != s for i, s in enumerate(shape)
        ):
            raise DatasetError(path, key, f"expected shape {shape}, got {a.shape}")
    fps = float(data["fps"])
    frame = data["frame"].astype(np.float64)
    n = frame.shape[0]
    for key in ("position_mm", "quat_body", "quat_left", "quat_right"):
        if data[key].shape[0] != n:
            raise DatasetError(path, key, f"has {data[key].shape[0]} rows but frame has {n}")
    if not (np.isfinite(fps) and fps > 0):
        raise DatasetError(path, "fps", f"must be positive, got {fps}")

    def sf(q):
        return q.astype(np.float64)[:, [3, 0, 1, 2]]

    try:
        return Trial(
            t=(frame - frame[0]) / fps if n else frame,
            frame_rate=fps,
            position=data["position_mm"].astype(np.float64) * 1e-3,
            q_body=sf(data["quat_body"]),
            q_left=sf(data["quat_left"]),
            q_right=sf(data["quat_right"]),
            trial_id=trial_id or path.stem,
            species="Drosophila melanogaster",
            notes=f"Fontaine et al. 2009 automated tracker; {WING_FRAME_NOTE}.",
            provenance={
                "importer": "oidviz.io.import_fontaine_npz",
                "file": str(path),
                "source": "Fontaine, Zabala, Dickinson, Burdick 2009 (J Exp Biol 212:1307), "
                "flytracker_original/results/WingAngles_exp*c.mat",
                "first_frame": float(frame[0]) if n else None,
                "position_units_in_file": "mm (converted to m)",
                "quaternion_order_in_file": "scalar-last (converted to scalar-first)",
                "wing_frame": WING_FRAME_NOTE,
            },
        )
    except TrialError as exc:
        fname = str(exc).split(":", 1)[0]
        key = {
            "t": "frame",
            "position": "position_mm",
            "q_body": "quat_body",
            "q_left": "quat_left",
            "q_right": "quat_right",
            "frame_rate": "fps",
        }.get(fname, fname)
        raise DatasetError(path, key, str(exc)) from exc
