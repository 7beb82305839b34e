"""Series helpers of the kinematics: validity masks, gap filling, smoothing run by run.

Per-frame series with a validity mask: short interior gaps are bridged by interpolation
(:func:`fillable_gaps`), Savitzky-Golay filters run over each run of usable frames separately,
and quaternion series are made sign-continuous before smoothing. The runs of a mask come from
the project's one helper, :func:`oidviz.series.mask_runs`.
"""

from __future__ import annotations

import numpy as np

from oidviz.kinematics.conventions import _as_quat
from oidviz.series import mask_runs

__all__ = ["fillable_gaps"]


def _check_fs(fs) -> float:
    fs = float(fs)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs: expected a positive frame rate in Hz, got {fs}")
    return fs


def _valid_mask(valid, n: int, name: str = "valid") -> np.ndarray:
    if valid is None:
        return np.ones(n, dtype=bool)
    v = np.asarray(valid)
    if v.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {v.shape}")
    if v.dtype != bool:
        if not np.all(np.isin(v, (0, 1))):
            raise ValueError(f"{name}: expected booleans (or 0/1)")
        v = v.astype(bool)
    return v


def fillable_gaps(valid: np.ndarray, max_gap: int) -> np.ndarray:
    """Frames that are invalid but inside an interior gap of at most ``max_gap`` frames.

    Gaps touching the first or last frame are never fillable (no data on one side).

    Parameters
    ----------
    valid : ndarray of bool, shape (N,)
        Per-frame validity (True where the frame was tracked).
    max_gap : int
        Longest run of consecutive invalid frames that may be bridged, in frames; ``<= 0``
        bridges nothing.

    Returns
    -------
    ndarray of bool, shape (N,)
        True on the invalid frames of every interior gap of ``1..max_gap`` frames (the frames
        a caller may interpolate across); False elsewhere, including all valid frames.

    Examples
    --------
    >>> import numpy as np
    >>> fillable_gaps(np.array([1, 0, 1, 0, 0, 0, 1, 0], dtype=bool), 2).astype(int)
    array([0, 1, 0, 0, 0, 0, 0, 0])
    """
    valid = np.asarray(valid, dtype=bool)
    out = np.zeros(valid.shape, dtype=bool)
    if max_gap <= 0:
        return out
    starts, stops = mask_runs(~valid)
    n = valid.size
    for a, b in zip(starts, stops, strict=True):
        if a > 0 and b < n and (b - a) <= max_gap:
            out[a:b] = True
    return out


def _interp_fill(x: np.ndarray, valid: np.ndarray, fill: np.ndarray) -> np.ndarray:
    """Copy of ``x`` (N,) or (N, k) with ``fill`` frames linearly interpolated from ``valid``
    frames and every other invalid frame NaN."""
    x = np.array(x, dtype=float, copy=True)
    idx = np.arange(x.shape[0])
    bad = ~valid
    if np.any(fill):
        xs = x.reshape(x.shape[0], -1)
        for j in range(xs.shape[1]):
            xs[fill, j] = np.interp(idx[fill], idx[valid], xs[valid, j])
    x[bad & ~fill] = np.nan
    return x


def _odd_window(frames: float, minimum: int) -> int:
    w = max(int(round(frames)), minimum)
    return w if w % 2 == 1 else w + 1


def _savgol_runs(
    x: np.ndarray, usable: np.ndarray, window: int, polyorder: int, deriv: int, delta: float
) -> np.ndarray:
    """Savitzky-Golay smoothing/differentiation applied to each run of usable frames.

    Runs shorter than the window give NaN (reported by the callers as undefined)."""
    from scipy.signal import savgol_filter

    out = np.full(x.shape, np.nan)
    starts, stops = mask_runs(usable)
    for a, b in zip(starts, stops, strict=True):
        if b - a >= window:
            out[a:b] = savgol_filter(
                x[a:b], window, polyorder, deriv=deriv, delta=delta, axis=0, mode="interp"
            )
    return out


def _hemisphere_continuous(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so consecutive valid samples have a non-negative dot product
    (q and -q are the same rotation; smoothing needs a continuous representative)."""
    q = q.copy()
    iv = np.flatnonzero(valid)
    if iv.size > 1:
        qv = q[iv]
        flip = np.sum(qv[1:] * qv[:-1], axis=1) < 0
        sign = np.r_[1.0, np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)]
        q[iv] = qv * sign[:, None]
    return q


def _clean_quats(q, valid: np.ndarray, name: str) -> np.ndarray:
    """Normalised quaternions; invalid frames set to identity (masked later). Non-finite or
    zero-norm quaternions on frames marked valid raise."""
    q = _as_quat(q, name)
    if q.ndim != 2:
        raise ValueError(f"{name}: expected shape (N, 4), got {q.shape}")
    if not np.all(valid):
        q = np.where(valid[:, None], q, np.array([1.0, 0, 0, 0]))
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    bad = ~np.isfinite(n) | (n < 1e-12)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name}: frame {i} is marked valid but its quaternion is {q[i]} (zero or non-finite "
            "norm); mark it invalid"
        )
    return q / n[:, None]
