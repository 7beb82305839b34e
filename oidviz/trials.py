"""The trial data model: one tracked (or simulated) free-flight sequence, validated on construction.

A :class:`Trial` holds what a fly tracker delivers (paper Sect 4.2): a time base, the body
position and orientation, the two wing orientations and a per-frame validity mask, plus
metadata. Synthetic trials also carry a :class:`GroundTruth` (the plant, the true controller
``K_true`` with its design weights ``Q_true``, ``R_true`` and the true state and input series),
so every stage of the insect pipeline can be scored.

Conventions (shared across oidviz; see :mod:`oidviz.kinematics` for the wing-angle axes)
-----------------------------------------------------------------------------------------
* Quaternions are scalar-first ``(w, x, y, z)``, unit norm, shape ``(N, 4)``. A quaternion of
  frame F in frame G maps F-vectors to G-vectors, ``v_G = R(q) v_F``.
* Lab frame L: right-handed, ``z`` up (against gravity), metres.
* Body frame b: origin at the centre of mass, ``x_b`` forward along the body axis, ``y_b`` to
  the fly's left, ``z_b`` dorsal. ``q_body`` maps body -> lab.
* ``q_left`` / ``q_right`` map wing -> body (body-relative wing orientation).
* Longitudinal states ``x = [u, w, q, theta]`` (Table 1, Eq 26) in stability axes: ``u``
  forward speed along the horizontal heading (m/s), ``w`` vertical speed, positive DOWN (m/s),
  ``q`` pitch rate (rad/s, nose-up positive), ``theta`` body pitch (rad). Inputs
  ``[Phi, beta_c, phi_off]`` (rad). Ground-truth series store perturbations from the trim
  (``u0``, the reference pitch and the reference inputs), as the model uses them.
* SI units throughout: s, m, rad, Hz.

Validation
----------
Every problem raises :class:`TrialError` (a ``ValueError``) whose message starts with the
field name: wrong shapes or dtypes, non-finite, non-increasing or duplicate timestamps, a
frame rate inconsistent with the timestamps, quaternions far from unit norm (relative norm
error above :data:`QUAT_NORM_TOL`; those within it are normalised). Non-finite pose values
(NaN runs where the tracker lost the fly) do not raise: those frames are marked invalid in
``valid`` and their pose values set to NaN.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from oidviz.series import mask_runs

__all__ = [
    "TrialError",
    "Trial",
    "GroundTruth",
    "QUAT_NORM_TOL",
    "FRAME_RATE_RTOL",
    "TRIAL_ID_PATTERN",
    "nan_runs",
]

QUAT_NORM_TOL = 0.05
"""Largest accepted ``| |q| - 1 |``; quaternions within it are normalised, beyond it rejected.

Real tracker output (free-flight *D. melanogaster* sequences tracked by the automated tracker of
Fontaine et al. 2009, J Exp Biol 212:1307) has wing-quaternion norm errors up to 3.4e-3, so 5%
accepts rounding and interpolation but catches unnormalised or garbage input."""

FRAME_RATE_RTOL = 0.01
"""Largest accepted relative mismatch between ``frame_rate`` and ``1 / median(diff(t))``."""

TRIAL_ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,127}$")
"""Trial ids are also HDF5 group names, so they are restricted to a safe character set."""


class TrialError(ValueError):
    """A trial (or its ground truth) is malformed; the message starts with the field name."""


def _float_array(
    name: str, value: Any, shape_tail: tuple[int, ...], *, allow_nan: bool
) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as exc:  # e.g. ragged lists
        raise TrialError(f"{name}: cannot be read as an array ({exc})") from None
    if arr.dtype == object or arr.dtype.kind not in "fiub":
        raise TrialError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
    arr = np.array(arr, dtype=np.float64)
    want_ndim = 1 + len(shape_tail)
    if arr.ndim != want_ndim or tuple(arr.shape[1:]) != shape_tail:
        want = "(N" + "".join(f", {s}" for s in shape_tail) + (",)" if not shape_tail else ")")
        raise TrialError(f"{name}: expected shape {want}, got {arr.shape}")
    if not allow_nan and not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1))[0])
        raise TrialError(f"{name}: contains NaN or Inf (first at index {bad})")
    return arr


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def nan_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs of True in a boolean mask as ``[(start, stop), ...]`` (stop exclusive).

    Parameters
    ----------
    mask : array_like of bool, shape (N,)
        Per-frame flags (e.g. ``~trial.valid`` for the dropouts).

    Returns
    -------
    list of (int, int)
        :func:`oidviz.series.mask_runs` as a list of pairs.
    """
    starts, stops = mask_runs(mask)
    return list(zip(starts.tolist(), stops.tolist(), strict=True))


def _check_time(t: np.ndarray) -> None:
    if t.shape[0] < 2:
        raise TrialError(f"t: needs at least 2 samples, got {t.shape[0]}")
    dt = np.diff(t)
    if np.any(dt == 0):
        i = int(np.flatnonzero(dt == 0)[0])
        raise TrialError(f"t: duplicate timestamp {t[i]!r} at indices {i} and {i + 1}")
    if np.any(dt < 0):
        i = int(np.flatnonzero(dt < 0)[0])
        raise TrialError(
            f"t: timestamps must increase; t[{i + 1}] = {t[i + 1]!r} < t[{i}] = {t[i]!r}"
        )


def _check_quat(name: str, q: np.ndarray, finite_rows: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1)
    err = np.abs(norm - 1.0)
    bad = finite_rows & (err > QUAT_NORM_TOL)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise TrialError(
            f"{name}: quaternion at index {i} has norm {norm[i]:.6g}; expected unit norm "
            f"(tolerance {QUAT_NORM_TOL}); {int(bad.sum())} frame(s) affected"
        )
    # Renormalise only rows measurably off unit norm, so that normalisation is idempotent
    # (a stored, already-normalised trial reloads bit-for-bit).
    fix = finite_rows & (err > 1e-12)
    out = q.copy()
    out[fix] /= norm[fix, None]
    return out


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What the generator knows and a scorer needs: plant, controller, true series.

    Attributes
    ----------
    plant : dict
        The open-loop plant, :meth:`oidviz.plants.LinearPlant.to_dict` form (Eq 26).
    K_true : ndarray, shape (p, n)
        The feedback gain the simulated fly uses, ``u = -K_true x + noise`` (3 × 4).
    Q_true, R_true : ndarray, shapes (n, n), (p, p)
        LQR weights that produced ``K_true`` (``oidviz.control.lqr``).
    x_true : ndarray, shape (N, n)
        True state perturbations ``[u, w, q, theta]`` at each frame (m/s, m/s, rad/s, rad).
    u_true : ndarray, shape (N, p)
        True input perturbations ``[Phi, beta_c, phi_off]`` (rad), including motor noise
        and voluntary (feedforward) commands.
    straight_segments : ndarray, shape (M, 2)
        ``[t_start, t_stop]`` (s) of each straight-flight segment built to meet the paper's
        acceptance criteria (Sect 4.2); ``M = 0`` when the trial has none.
    u0 : float
        Trim forward speed, m/s (the model's operating point).
    theta_ref : float
        Reference (trim) body pitch, rad; body pitch = ``theta_ref + x_true[:, 3]``.
    u_ref : ndarray, shape (p,)
        Reference wing inputs ``[Phi, beta_c, phi_off]`` (rad) about which ``u_true`` is a
        perturbation.
    series : dict of str -> ndarray, each shape (N,) or (N, k)
        Further true time series (e.g. yaw rate ``r``, heading, bank, differential stroke plane
        ``beta_d``, feedforward commands, motor noise); names and units in ``params``.
    params : dict
        JSON-able generator parameters and notes (seed, noise amplitudes, units of ``series``).
    """

    plant: dict
    K_true: np.ndarray
    Q_true: np.ndarray
    R_true: np.ndarray
    x_true: np.ndarray
    u_true: np.ndarray
    straight_segments: np.ndarray
    u0: float
    theta_ref: float
    u_ref: np.ndarray
    series: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, dict) or "A" not in self.plant or "B" not in self.plant:
            raise TrialError(
                "ground_truth.plant: expected a LinearPlant.to_dict() mapping with A, B"
            )
        A = np.asarray(self.plant["A"], dtype=float)
        B = np.asarray(self.plant["B"], dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
            raise TrialError(
                f"ground_truth.plant: A {A.shape} and B {B.shape} are not an (n, n), (n, p) pair"
            )
        n, p = B.shape
        for name, shape in (("K_true", (p, n)), ("Q_true", (n, n)), ("R_true", (p, p))):
            arr = _float_array(
                f"ground_truth.{name}", getattr(self, name), shape[1:], allow_nan=False
            )
            if arr.shape != shape:
                raise TrialError(f"ground_truth.{name}: expected shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, _frozen(arr))
        x = _float_array("ground_truth.x_true", self.x_true, (n,), allow_nan=False)
        u = _float_array("ground_truth.u_true", self.u_true, (p,), allow_nan=False)
        if x.shape[0] != u.shape[0]:
            raise TrialError(f"ground_truth.u_true: {u.shape[0]} rows but x_true has {x.shape[0]}")
        object.__setattr__(self, "x_true", _frozen(x))
        object.__setattr__(self, "u_true", _frozen(u))
        if np.size(self.straight_segments) == 0:
            seg = np.zeros((0, 2))
        else:
            seg = _float_array(
                "ground_truth.straight_segments", self.straight_segments, (2,), allow_nan=False
            )
            if np.any(seg[:, 1] <= seg[:, 0]):
                raise TrialError(
                    "ground_truth.straight_segments: each row must be [t_start < t_stop]"
                )
        object.__setattr__(self, "straight_segments", _frozen(seg))
        ur = _float_array("ground_truth.u_ref", self.u_ref, (), allow_nan=False)
        if ur.shape != (p,):
            raise TrialError(f"ground_truth.u_ref: expected shape ({p},), got {ur.shape}")
        object.__setattr__(self, "u_ref", _frozen(ur))
        for name in ("u0", "theta_ref"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise TrialError(f"ground_truth.{name}: expected a number, got {v!r}") from None
            if not math.isfinite(v):
                raise TrialError(f"ground_truth.{name}: must be finite, got {v}")
            object.__setattr__(self, name, v)
        if not isinstance(self.series, dict):
            raise TrialError("ground_truth.series: expected a dict of arrays")
        series = {}
        for key, val in self.series.items():
            arr = np.asarray(val)
            if arr.dtype.kind not in "fiub" or arr.ndim not in (1, 2) or arr.shape[0] != x.shape[0]:
                raise TrialError(
                    f"ground_truth.series[{key!r}]: expected a numeric (N,) or (N, k) array with "
                    f"N = {x.shape[0]}, got dtype {arr.dtype} shape {arr.shape}"
                )
            series[str(key)] = _frozen(np.array(arr, dtype=np.float64))
        object.__setattr__(self, "series", series)
        if not isinstance(self.params, dict):
            raise TrialError("ground_truth.params: expected a dict")

    @property
    def n_frames(self) -> int:
        return self.x_true.shape[0]

    def equals(self, other: GroundTruth) -> bool:
        """Exact equality of every array and field (for round-trip checks).

        Parameters
        ----------
        other : GroundTruth
            The ground truth to compare with (any other type compares unequal).

        Returns
        -------
        bool
            True when every array has the same shape and values (NaN ≠ NaN here), the
            ``series`` hold the same keys and arrays, the plants match and every other
            field is equal.
        """
        if not isinstance(other, GroundTruth):
            return False
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if f.name == "series":
                if a.keys() != b.keys() or not all(np.array_equal(a[k], b[k]) for k in a):
                    return False
            elif isinstance(a, np.ndarray):
                if a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif f.name == "plant":
                if not _plant_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


def _plant_equal(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for k in a:
        if k in ("A", "B"):
            if not np.array_equal(np.asarray(a[k], float), np.asarray(b[k], float)):
                return False
        elif _listify(a[k]) != _listify(b[k]):
            return False
    return True


def _listify(v):
    if isinstance(v, (list, tuple)):
        return [_listify(x) for x in v]
    if isinstance(v, dict):
        return {k: _listify(x) for k, x in v.items()}
    return v


@dataclass(frozen=True, eq=False)
class Trial:
    """One free-flight sequence.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Timestamps, s, strictly increasing (gaps allowed, e.g. dropped frames).
    frame_rate : float
        Camera frame rate, Hz (must agree with the median timestamp step within 1%).
    position : ndarray, shape (N, 3)
        Body centre-of-mass position in the lab frame, m.
    q_body : ndarray, shape (N, 4)
        Body -> lab orientation, scalar-first unit quaternions.
    q_left, q_right : ndarray, shape (N, 4)
        Left / right wing -> body orientation, scalar-first unit quaternions.
    valid : ndarray of bool, shape (N,), optional
        False where tracking was lost. Defaults to all True; frames with any non-finite pose
        value are always set False (and their pose values to NaN).
    trial_id : str
        Identifier, also the HDF5 group name (:data:`TRIAL_ID_PATTERN`).
    species : str
        e.g. ``"Drosophila hydei"``.
    provenance : dict
        JSON-able record of where the data came from (file, tracker, generator, seed).
    notes : str
        Free text.
    ground_truth : GroundTruth or None
        Present for synthetic trials.
    """

    t: np.ndarray
    frame_rate: float
    position: np.ndarray
    q_body: np.ndarray
    q_left: np.ndarray
    q_right: np.ndarray
    valid: np.ndarray | None = None
    trial_id: str = "trial"
    species: str = ""
    provenance: dict = field(default_factory=dict)
    notes: str = ""
    ground_truth: GroundTruth | None = None

    def __post_init__(self) -> None:
        t = _float_array("t", self.t, (), allow_nan=False)
        _check_time(t)
        N = t.shape[0]
        try:
            fr = float(self.frame_rate)
        except (TypeError, ValueError):
            raise TrialError(f"frame_rate: expected a number, got {self.frame_rate!r}") from None
        if not (math.isfinite(fr) and fr > 0):
            raise TrialError(f"frame_rate: must be positive and finite, got {fr}")
        med = float(np.median(np.diff(t)))
        if abs(1.0 / med - fr) > FRAME_RATE_RTOL * fr:
            raise TrialError(
                f"frame_rate: {fr:g} Hz disagrees with the timestamps (median step {med:.6g} s "
                f"= {1.0 / med:.6g} Hz)"
            )
        arrays = {}
        for name, tail in (
            ("position", (3,)),
            ("q_body", (4,)),
            ("q_left", (4,)),
            ("q_right", (4,)),
        ):
            arr = _float_array(name, getattr(self, name), tail, allow_nan=True)
            if arr.shape[0] != N:
                raise TrialError(f"{name}: has {arr.shape[0]} rows but t has {N}")
            arrays[name] = arr
        if self.valid is None:
            valid = np.ones(N, dtype=bool)
        else:
            v = np.asarray(self.valid)
            if v.shape != (N,):
                raise TrialError(f"valid: expected shape ({N},), got {v.shape}")
            if v.dtype != bool:
                if v.dtype.kind not in "iu" or not np.all((v == 0) | (v == 1)):
                    raise TrialError(f"valid: expected booleans (or 0/1), got dtype {v.dtype}")
            valid = v.astype(bool)
        finite = np.ones(N, dtype=bool)
        for arr in arrays.values():
            finite &= np.all(np.isfinite(arr), axis=1)
        valid = valid & finite
        for name in ("q_body", "q_left", "q_right"):
            arrays[name] = _check_quat(name, arrays[name], finite)
        for name, arr in arrays.items():
            arr[~finite] = np.nan
            object.__setattr__(self, name, _frozen(arr))
        object.__setattr__(self, "t", _frozen(t))
        object.__setattr__(self, "frame_rate", fr)
        object.__setattr__(self, "valid", _frozen(valid))
        if not isinstance(self.trial_id, str) or not TRIAL_ID_PATTERN.match(self.trial_id):
            raise TrialError(
                f"trial_id: {self.trial_id!r} must match {TRIAL_ID_PATTERN.pattern} "
                "(letters, digits, '_', '.', '-'; it names an HDF5 group)"
            )
        for name in ("species", "notes"):
            if not isinstance(getattr(self, name), str):
                raise TrialError(
                    f"{name}: expected a string, got {type(getattr(self, name)).__name__}"
                )
        if not isinstance(self.provenance, dict):
            raise TrialError("provenance: expected a dict")
        gt = self.ground_truth
        if gt is not None:
            if not isinstance(gt, GroundTruth):
                raise TrialError("ground_truth: expected a GroundTruth or None")
            if gt.n_frames != N:
                raise TrialError(f"ground_truth.x_true: has {gt.n_frames} rows but t has {N}")

    # ------------------------------------------------------------------ derived quantities
    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]``, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def valid_fraction(self) -> float:
        """Fraction of frames with valid tracking."""
        return float(np.mean(self.valid))

    def velocity(self) -> np.ndarray:
        """Lab-frame velocity by central differences over the timestamps, m/s, shape (N, 3).

        NaN where a neighbouring frame is invalid.

        Returns
        -------
        ndarray, shape (N, 3)
            d(position)/dt, m/s (second-order differences in the interior, one-sided at
            the ends, :func:`numpy.gradient` on the possibly uneven timestamps).
        """
        return np.gradient(self.position, self.t, axis=0)

    def mean_speed(self, baseline_s: float = 0.005) -> float:
        """Mean speed over ``baseline_s``-long chords of the path, m/s (NaN if none defined).

        ``|p[i + k] - p[i]| / (t[i + k] - t[i])`` with ``k`` frames spanning ``baseline_s``
        (5 ms ≈ one wingbeat by default), averaged over pairs of valid frames. A chord rather
        than a frame-to-frame difference keeps white tracking jitter from inflating the speed.

        Parameters
        ----------
        baseline_s : float
            Chord duration, s; rounded to a whole number of frames between 1 and N − 1.

        Returns
        -------
        float
            Mean speed, m/s, or NaN when no chord joins two valid frames.
        """
        k = max(1, min(int(round(baseline_s * self.frame_rate)), self.n_frames - 1))
        d = np.linalg.norm(self.position[k:] - self.position[:-k], axis=1) / (
            self.t[k:] - self.t[:-k]
        )
        d = d[np.isfinite(d)]
        return float(d.mean()) if d.size else float("nan")

    def dropout_runs(self) -> list[tuple[int, int]]:
        """Runs of invalid frames as ``[(start, stop), ...]`` (stop exclusive).

        Returns
        -------
        list of tuple of int
            Frame-index ranges of consecutive invalid frames, in time order.
        """
        return nan_runs(~self.valid)

    def summary(self) -> dict:
        """Small JSON-able summary (what :func:`oidviz.io.read_summary` returns per trial).

        Returns
        -------
        dict
            ``trial_id``, ``species``, ``n_frames``, ``duration_s`` (s),
            ``frame_rate_hz`` (Hz), ``mean_speed_m_s`` (m/s, :meth:`mean_speed`),
            ``valid_fraction``, ``notes``, ``has_ground_truth`` and, from the ground
            truth, ``n_straight_segments`` (−1 without one) and ``u0_m_s`` (m/s, NaN
            without one).
        """
        gt = self.ground_truth
        return {
            "trial_id": self.trial_id,
            "species": self.species,
            "n_frames": self.n_frames,
            "duration_s": self.duration,
            "frame_rate_hz": self.frame_rate,
            "mean_speed_m_s": self.mean_speed(),
            "valid_fraction": self.valid_fraction,
            "notes": self.notes,
            "has_ground_truth": gt is not None,
            "n_straight_segments": int(gt.straight_segments.shape[0]) if gt is not None else -1,
            "u0_m_s": gt.u0 if gt is not None else float("nan"),
        }

    def equals(self, other: Trial) -> bool:
        """Exact equality of every array (NaN == NaN) and metadata field.

        Parameters
        ----------
        other : Trial
            The trial to compare with (any other type compares unequal).

        Returns
        -------
        bool
            True when every array has the same shape, dtype and values (NaN equal to
            NaN), the provenance matches after lists and tuples are unified, the ground
            truths are :meth:`GroundTruth.equals` and every other field is equal.
        """
        if not isinstance(other, Trial):
            return False
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if (
                    a.shape != b.shape
                    or a.dtype != b.dtype
                    or not np.array_equal(a, b, equal_nan=True)
                ):
                    return False
            elif f.name == "ground_truth":
                if (a is None) != (b is None) or (a is not None and not a.equals(b)):
                    return False
            elif f.name == "provenance":
                if _listify(a) != _listify(b):
                    return False
            elif a != b:
                return False
        return True
