"""Trials for the app: the dataset's summary at start, trials loaded and prepared on demand.

:class:`TrialStore` keeps an LRU cache of prepared trials (:func:`oidviz.insect.prepare_trial`,
the expensive kinematics) so a crop change only re-runs :func:`oidviz.insect.analyze`;
:func:`criteria_signals` gives the signals the straight-flight criteria test, for the plots.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.app.compute.core import InsectUnavailable, insect
from oidviz.io import load_trial, read_summary
from oidviz.kinematics import (
    BodyKinematics,
    WingKinematics,
    body_kinematics,
    wing_kinematics,
)
from oidviz.summary import file_sha256
from oidviz.trials import Trial

if TYPE_CHECKING:
    from oidviz.segments import SegmentCriteria

__all__ = ["TrialData", "TrialStore", "criteria_signals"]


@dataclass(frozen=True, eq=False)
class TrialData:
    """One loaded trial with its kinematics and (if available) the prepared insect analysis.

    Attributes
    ----------
    trial : Trial
    body : BodyKinematics
    wings : WingKinematics
    prepared : object or None
        :func:`oidviz.insect.prepare_trial` output; None while the module is unavailable.
    prepare_error : str
        Why ``prepared`` is None ("" otherwise).
    file : str
        The dataset file it was read from (absolute path; "" when not read from one).
    file_sha256 : str
        SHA-256 of that file's bytes (:func:`oidviz.summary.file_sha256`; "" when not
        read from one): with ``file`` the identity of every summary of this trial.
    """

    trial: Trial
    body: BodyKinematics
    wings: WingKinematics
    prepared: Any
    prepare_error: str
    file: str = ""
    file_sha256: str = ""

    @property
    def f_wingbeat(self) -> float:
        f = getattr(self.prepared, "f_wingbeat", None) if self.prepared is not None else None
        return float(f) if f is not None else float(self.wings.f_wingbeat)


def _prepare(trial: Trial) -> TrialData:
    prepared, err = None, ""
    try:
        prepared = insect().prepare_trial(trial)
    except InsectUnavailable as exc:
        err = str(exc)
    except Exception as exc:  # noqa: BLE001 - shown in the UI
        err = f"prepare_trial failed: {type(exc).__name__}: {exc}"
    body = getattr(prepared, "body", None)
    wings = getattr(prepared, "wings", None)
    if not isinstance(body, BodyKinematics):
        body = body_kinematics(trial.position, trial.q_body, trial.frame_rate, trial.valid)
    if not isinstance(wings, WingKinematics):
        wings = wing_kinematics(
            trial.frame_rate, trial.q_body, trial.q_left, trial.q_right, trial.valid
        )
    return TrialData(trial, body, wings, prepared, err)


class TrialStore:
    """Dataset access for the app: summary at start, trials on demand, small LRU cache.

    Parameters
    ----------
    path : path-like
        HDF5 dataset (:mod:`oidviz.io.hdf5`).
    cache_size : int
        Prepared trials kept in memory (each ~ tens of MB at 7500 Hz); bounds the resident
        size however many trials the dataset holds.
    """

    def __init__(self, path: str | Path, cache_size: int = 4):
        self.path = Path(path)
        self.summary: list[dict] = read_summary(self.path)
        self.ids = [s["trial_id"] for s in self.summary]
        self._by_id = {s["trial_id"]: s for s in self.summary}
        self._cache: OrderedDict[str, TrialData] = OrderedDict()
        self._cache_size = max(1, int(cache_size))
        self._lock = threading.Lock()
        self._loading: dict[str, threading.Lock] = {}
        self._hash_lock = threading.Lock()
        self._hash: tuple[tuple[int, int], str] | None = None  # ((size, mtime_ns), digest)
        self.n_hashed = 0  # how many times the file's bytes were read to hash them

    def file_sha256(self) -> str:
        """SHA-256 of the dataset file, read once and cached (datasets reach hundreds of MB).

        The file is hashed again only when its size or modification time changed since it
        was last hashed (one ``stat`` per call otherwise).

        Returns
        -------
        str
            64 lower-case hexadecimal characters (:func:`oidviz.summary.file_sha256`).
        """
        with self._hash_lock:
            st = self.path.stat()
            stamp = (st.st_size, st.st_mtime_ns)
            if self._hash is None or self._hash[0] != stamp:
                self._hash = (stamp, file_sha256(self.path))
                self.n_hashed += 1
            return self._hash[1]

    def info(self, trial_id: str) -> dict:
        """The dataset summary row of one trial (read at start, no trial data loaded).

        Parameters
        ----------
        trial_id : str
            Trial id as the dataset names it.

        Returns
        -------
        dict
            The row :func:`oidviz.io.read_summary` gave for it (``trial_id``,
            ``frame_rate_hz``, ``n_frames``, ``duration_s``, ``mean_speed_m_s`` in m/s,
            ``notes``, ...).

        Raises
        ------
        KeyError
            When the dataset has no such trial.
        """
        if trial_id not in self._by_id:
            raise KeyError(f"trial_id: {trial_id!r} is not in {self.path}")
        return self._by_id[trial_id]

    def get(self, trial_id: str) -> TrialData:
        """Load and prepare a trial (cached); thread-safe, one load per trial at a time.

        Parameters
        ----------
        trial_id : str
            Trial id as the dataset names it.

        Returns
        -------
        TrialData
            The trial, its body and wing kinematics and, when ``oidviz.insect`` imports,
            the prepared analysis, with the dataset's path and SHA-256
            (:meth:`file_sha256`); the same object while it stays in the LRU cache.

        Raises
        ------
        KeyError
            When the dataset has no such trial.
        """
        self.info(trial_id)
        with self._lock:
            if trial_id in self._cache:
                self._cache.move_to_end(trial_id)
                return self._cache[trial_id]
            lock = self._loading.setdefault(trial_id, threading.Lock())
        with lock:
            with self._lock:
                if trial_id in self._cache:
                    return self._cache[trial_id]
            data = _prepare(load_trial(self.path, trial_id))
            data = dataclasses.replace(
                data, file=str(self.path.resolve()), file_sha256=self.file_sha256()
            )
            with self._lock:
                self._cache[trial_id] = data
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
            return data

    def cached_ids(self) -> list[str]:
        """Trials held in the cache of prepared trials.

        Returns
        -------
        list of str
            Their ids, least recently used first.
        """
        with self._lock:
            return list(self._cache)


def criteria_signals(
    body: BodyKinematics, f_wingbeat: float, criteria: SegmentCriteria
) -> dict[str, np.ndarray]:
    """The signals the straight-flight criteria are applied to, SI units, shape (N,).

    ``u`` and ``theta`` averaged over ``criteria.smooth_wingbeats`` wingbeats and ``r`` over
    ``criteria.yaw_rate_smooth_wingbeats`` (NaN where the window is incomplete), within each
    run of defined frames, exactly as :func:`oidviz.segments.straight_segments` smooths them
    before its tests; NaN outside the runs.

    Parameters
    ----------
    body : BodyKinematics
        ``t, u, theta, r, defined``.
    f_wingbeat : float
        Wingbeat frequency used by the segmentation, Hz (``Segmentation.f_wingbeat``).
    criteria : SegmentCriteria
        The criteria whose smoothing windows (wingbeats) apply.

    Returns
    -------
    dict
        ``{"u": m/s, "theta": rad, "r": rad/s}``.

    References
    ----------
    Faruque et al. 2018, Sect 4.2.
    """
    # the segmentation's own smoothing helper, so the plot is what the tests see
    from oidviz.segments import _smooth

    t = np.asarray(body.t, float)
    u = np.asarray(body.u, float)
    th = np.asarray(body.theta, float)
    r = np.asarray(body.r, float)
    defined = getattr(body, "defined", None)
    ok = np.ones(t.size, bool) if defined is None else np.asarray(defined, bool)
    ok = ok & np.isfinite(u) & np.isfinite(th) & np.isfinite(r)
    out = {"u": np.where(ok, u, np.nan), "theta": np.where(ok, th, np.nan)}
    out["r"] = np.where(ok, r, np.nan)
    if t.size < 2 or not (f_wingbeat > 0):
        return out
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return out
    fs = 1.0 / dt
    win = criteria.smooth_wingbeats / f_wingbeat
    out["u"] = _smooth(u, ok, fs, win)
    out["theta"] = _smooth(th, ok, fs, win)
    out["r"] = _smooth(r, ok, fs, criteria.yaw_rate_smooth_wingbeats / f_wingbeat, edges="nan")
    return out
