"""Straight-flight segments: the acceptance criteria of Sect 4.2.

The paper analyses only "periods of straight and level forward flight": a segment is accepted
when its pitch deviates by less than 12 deg from the mean pitch and its forward speed by no more
than 10% from the mean forward speed ``u0``, and the trial is terminated at the first escape
manoeuvre, a yaw (heading) rate above 650 deg/s. The means are taken over the trial's frames
before that cut-off (``reference="trial"``, the paper); ``reference="segment"`` uses each
segment's own means instead (the synthetic generator's check, :mod:`oidviz.synth.criteria`).

Every candidate -- a maximal run of frames that meet all criteria -- is returned with the
reason it was accepted or rejected and, at each end, the criterion that cut it
(:class:`SegmentCandidate`). Thresholds live in :class:`SegmentCriteria` in SI units (rad,
rad/s, fractions), with the paper's values (:mod:`oidviz.conventions`) as defaults;
:meth:`SegmentCriteria.from_degrees` converts at the edge.

Index convention: ``start`` is the first frame, ``stop`` is one past the last frame (Python
slices); ``t_start``/``t_stop`` are the times of the first and the last frame (as
``Trial.ground_truth.straight_segments``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from oidviz.conventions import MIN_WINGBEATS, PITCH_TOL_DEG, SPEED_TOL_FRAC, YAW_RATE_MAX_DEG_S
from oidviz.series import mask_runs

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from oidviz.kinematics import BodyKinematics

__all__ = [
    "SegmentCriteria",
    "SegmentCandidate",
    "Segmentation",
    "straight_segments",
    "straight_segments_from_body",
    "CAUSES",
]

#: Names of the reasons a candidate starts or ends where it does.
CAUSES = (
    "pitch",  # |theta - theta_mean| >= pitch_tol at the neighbouring frame
    "speed",  # |u - u0| > speed_tol_frac * u0 at the neighbouring frame
    "undefined",  # the neighbouring frame has no state estimate (tracking gap, edge)
    "yaw_rate_cutoff",  # the trial was terminated there (first |r| > yaw_rate_max)
    "trial_start",
    "trial_end",
    "adjacent_segment",  # per-segment reference: the frame belongs to a segment found earlier
)


@dataclass(frozen=True)
class SegmentCriteria:
    """Straight-flight thresholds (SI units).

    Attributes
    ----------
    pitch_tol : float
        Pitch deviation from the mean must be strictly less than this, rad (paper: 12 deg).
    speed_tol_frac : float
        ``|u - u0| <= speed_tol_frac * u0`` (paper: 0.10).
    yaw_rate_max : float
        The trial ends at the first frame with ``|r| > yaw_rate_max``, rad/s (paper: 650 deg/s).
    min_wingbeats : float
        Shortest accepted segment, in wingbeats (at the trial's wingbeat frequency). The paper
        gives none; the default 20 wingbeats (~0.1 s for *D. hydei*) is about the shortest
        segment on which a direct regression of the inputs on the states still recovered the
        gain of a simulated loop (Faruque et al. 2018, Eq 26) to ~25 % (~9 % on 0.3 s), and
        the length below which the synthetic generator does not guarantee an absence of
        straight windows.
    reference : {"trial", "segment"}
        Where ``u0`` and the mean pitch come from: the trial's defined frames before the cut-off
        (paper) or each segment itself.
    smooth_wingbeats : float
        Centred moving average of ``u`` and ``theta`` over this many wingbeats before the pitch
        and speed criteria (1 = the matched filter of Sect 5.2.2, which removes the
        within-wingbeat oscillation; 0 = none).
    yaw_rate_smooth_wingbeats : float
        Centred moving average of ``r`` before the cut-off test. Differentiated tracking noise
        is large (a 3.4 deg yaw error correlated over 25 ms gives a few hundred deg/s RMS of
        apparent heading rate from a 10 ms derivative, :mod:`oidviz.synth.dhydei`), while an
        escape turn peaks at 1500-5000 deg/s over several wingbeats (Muijres et al. 2014), so
        the default averages over 10 wingbeats (~85 deg/s RMS of that noise). The centred
        window moves the detected cut-off up to half a window earlier (conservative); a turn
        whose 10-wingbeat mean stays below the threshold (e.g. a 1500 deg/s raised cosine 8
        wingbeats long, mean 600 deg/s) is not caught. Measured on 30 synthetic trials (seed
        11, default noise): 10 wingbeats caught all 28 escapes 0-20 ms before the true first
        crossing, with no false cut-off in the 2 trials without one; 5 wingbeats cut 10 of 30
        trials falsely early; 15 wingbeats missed one escape's first crossing. Windows reaching
        past a run of defined frames cannot cut.
    """

    pitch_tol: float = math.radians(PITCH_TOL_DEG)
    speed_tol_frac: float = SPEED_TOL_FRAC
    yaw_rate_max: float = math.radians(YAW_RATE_MAX_DEG_S)
    min_wingbeats: float = MIN_WINGBEATS
    reference: str = "trial"
    smooth_wingbeats: float = 1.0
    yaw_rate_smooth_wingbeats: float = 10.0

    def __post_init__(self) -> None:
        for name in ("pitch_tol", "speed_tol_frac", "yaw_rate_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SegmentCriteria.{name}: expected a positive number, got {v!r}")
        if not (math.isfinite(self.min_wingbeats) and self.min_wingbeats >= 0):
            raise ValueError(
                f"SegmentCriteria.min_wingbeats: expected >= 0, got {self.min_wingbeats!r}"
            )
        for name in ("smooth_wingbeats", "yaw_rate_smooth_wingbeats"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SegmentCriteria.{name}: expected >= 0, got {v!r}")
        if self.reference not in ("trial", "segment"):
            raise ValueError(
                f"SegmentCriteria.reference: expected 'trial' or 'segment', got {self.reference!r}"
            )

    @classmethod
    def from_degrees(
        cls,
        pitch_tol_deg: float = PITCH_TOL_DEG,
        speed_tol_frac: float = SPEED_TOL_FRAC,
        yaw_rate_max_deg_s: float = YAW_RATE_MAX_DEG_S,
        min_wingbeats: float = MIN_WINGBEATS,
        reference: str = "trial",
        **kw: float,
    ) -> SegmentCriteria:
        """Build from degree-valued thresholds (CLI/UI edge); other fields via ``kw``.

        Parameters
        ----------
        pitch_tol_deg : float
            Largest pitch deviation from the mean, deg (paper: 12).
        speed_tol_frac : float
            Largest ``|u - u0| / u0``, a fraction (paper: 0.10).
        yaw_rate_max_deg_s : float
            Yaw rate that ends the trial, deg/s (paper: 650).
        min_wingbeats : float
            Shortest accepted segment, wingbeats.
        reference : {"trial", "segment"}
            Where ``u0`` and the mean pitch come from.
        **kw : float
            Further fields in their own units: ``smooth_wingbeats``,
            ``yaw_rate_smooth_wingbeats`` (wingbeats).

        Returns
        -------
        SegmentCriteria
            The thresholds converted to rad and rad/s.
        """
        return cls(
            pitch_tol=math.radians(pitch_tol_deg),
            speed_tol_frac=speed_tol_frac,
            yaw_rate_max=math.radians(yaw_rate_max_deg_s),
            min_wingbeats=min_wingbeats,
            reference=reference,
            **kw,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (SI values, plus the degree equivalents for readers).

        Returns
        -------
        dict
            Every field (``pitch_tol`` rad, ``yaw_rate_max`` rad/s, the fractions and
            wingbeat counts, ``reference``) plus ``pitch_tol_deg`` (deg) and
            ``yaw_rate_max_deg_s`` (deg/s).
        """
        d = asdict(self)
        d["pitch_tol_deg"] = math.degrees(self.pitch_tol)
        d["yaw_rate_max_deg_s"] = math.degrees(self.yaw_rate_max)
        return d


@dataclass(frozen=True)
class SegmentCandidate:
    """One run of frames that meets every criterion, and what became of it.

    Attributes
    ----------
    start, stop : int
        First frame and one past the last frame.
    t_start, t_stop : float
        Times of the first and the last frame, s.
    status : {"accepted", "rejected"}
    reason : str
        Human-readable: why accepted, or why rejected, and what cut each end.
    start_cause, end_cause : str
        One of :data:`CAUSES`: what limits the candidate before ``start`` and at ``stop``.
    n_wingbeats : float
        Length in wingbeats.
    u0 : float
        Reference forward speed used for this candidate, m/s.
    theta_mean : float
        Reference (mean) pitch used, rad.
    max_pitch_dev : float
        Largest ``|theta - theta_mean|`` inside, rad.
    max_speed_dev_frac : float
        Largest ``|u - u0| / u0`` inside.
    """

    start: int
    stop: int
    t_start: float
    t_stop: float
    status: str
    reason: str
    start_cause: str
    end_cause: str
    n_wingbeats: float
    u0: float
    theta_mean: float
    max_pitch_dev: float
    max_speed_dev_frac: float

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the candidate (JSON-ready).

        Returns
        -------
        dict
            Every field by name: frame indices, times (s), status, reason, causes, length
            in wingbeats and the reference values and deviations (m/s, rad, fraction).
        """
        return asdict(self)


@dataclass(frozen=True)
class Segmentation:
    """Straight-flight segmentation of one trial.

    Attributes
    ----------
    candidates : tuple of SegmentCandidate
        In time order.
    criteria : SegmentCriteria
    u0 : float
        Trial reference forward speed (defined frames before the cut-off), m/s.
    theta_mean : float
        Trial mean pitch over the same frames, rad.
    cutoff : int or None
        First frame with ``|r| > yaw_rate_max`` (the trial ends there), or None.
    t_cutoff : float or None
        Its time, s.
    r_cutoff : float or None
        The yaw rate there, rad/s.
    f_wingbeat : float
        Wingbeat frequency used for the minimum length, Hz.
    status : {"ok", "no_segment", "failed"}
        "ok": at least one accepted segment; "no_segment": analysed, none accepted;
        "failed": the trial could not be analysed (see ``reason``).
    reason : str
    """

    candidates: tuple[SegmentCandidate, ...]
    criteria: SegmentCriteria
    u0: float
    theta_mean: float
    cutoff: int | None
    t_cutoff: float | None
    r_cutoff: float | None
    f_wingbeat: float
    status: str
    reason: str
    mask: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))

    @property
    def accepted(self) -> tuple[SegmentCandidate, ...]:
        """The accepted candidates."""
        return tuple(c for c in self.candidates if c.accepted)

    @property
    def longest(self) -> SegmentCandidate | None:
        """The longest accepted segment (None if there is none)."""
        acc = self.accepted
        return max(acc, key=lambda c: c.stop - c.start) if acc else None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the segmentation, without the frame mask (JSON-ready).

        Returns
        -------
        dict
            ``status``, ``reason``, ``criteria`` (:meth:`SegmentCriteria.to_dict`), the
            trial references ``u0`` (m/s) and ``theta_mean`` (rad), the yaw-rate cut-off
            (``cutoff`` frame, ``t_cutoff`` s, ``r_cutoff`` rad/s, each None without
            one), ``f_wingbeat`` (Hz) and ``candidates`` (:meth:`SegmentCandidate.to_dict`
            of each, in time order).
        """
        return {
            "status": self.status,
            "reason": self.reason,
            "criteria": self.criteria.to_dict(),
            "u0": self.u0,
            "theta_mean": self.theta_mean,
            "cutoff": self.cutoff,
            "t_cutoff": self.t_cutoff,
            "r_cutoff": self.r_cutoff,
            "f_wingbeat": self.f_wingbeat,
            "candidates": [c.to_dict() for c in self.candidates],
        }


def _series(name: str, x, n: int | None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or (n is not None and a.size != n):
        want = "(N,)" if n is None else f"({n},)"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def _smooth(
    x: np.ndarray, ok: np.ndarray, fs: float, window_s: float, edges: str = "shrink"
) -> np.ndarray:
    """Centred moving average over ``window_s`` within each run of ``ok`` frames (by default
    shrinking at the run ends, so no frame is lost); NaN outside the runs."""
    from oidviz.filters import moving_average

    out = np.where(ok, x, np.nan)
    if window_s * fs <= 1.0:
        return out
    for a, b in zip(*mask_runs(ok), strict=True):
        out[a:b] = moving_average(x[a:b], fs, window_s, edges=edges)
    return out


def _deg(x: float) -> float:
    return math.degrees(x)


def _greedy_segments(lo, hi, u, theta, crit, make, cause_at, describe, out) -> None:
    """Per-segment reference: scan [lo, hi) forwards; a segment grows frame by frame while all
    its frames meet the criteria against the segment's own means, and the frame that would
    break them starts the next segment. Look-ahead doubles, so the cost is O(L log L) per
    segment of length L."""
    a = lo
    prev: tuple[str, str] | None = None
    while a < hi:
        look = 64
        while True:
            e = min(hi, a + look)
            uu, tt = u[a:e], theta[a:e]
            k = np.arange(1, e - a + 1)
            mu, mt = np.cumsum(uu) / k, np.cumsum(tt) / k
            spd = (np.maximum.accumulate(uu) - mu <= crit.speed_tol_frac * mu) & (
                mu - np.minimum.accumulate(uu) <= crit.speed_tol_frac * mu
            )
            pit = (np.maximum.accumulate(tt) - mt < crit.pitch_tol) & (
                mt - np.minimum.accumulate(tt) < crit.pitch_tol
            )
            bad = np.flatnonzero(~(spd & pit & (mu > 0)))
            if bad.size or e == hi:
                break
            look *= 2
        length = int(bad[0]) if bad.size else e - a
        if length == 0:  # the frame alone fails (u <= 0): not forward flight, skip it
            prev = ("speed", f"frame {a} with u = {u[a]:.4g} m/s <= 0")
            a += 1
            continue
        b = a + length
        if b < hi:
            j = length  # frame b, with the means including it
            cause = "pitch" if not pit[j] else "speed"
            what = (
                f"its pitch range beyond +-{math.degrees(crit.pitch_tol):.2f} deg"
                if cause == "pitch"
                else f"its speed range beyond +-{crit.speed_tol_frac * 100:.1f}%"
            )
            end = (cause, f"frame {b}, which would put {what} of the segment's own means")
        else:
            ec = cause_at(b, mu[length - 1], mt[length - 1], "end")
            end = (ec, describe(b, ec, mu[length - 1], mt[length - 1]))
        start = prev
        if start is None:
            sc = cause_at(a - 1, mu[length - 1], mt[length - 1], "start")
            start = (sc, describe(a - 1, sc, mu[length - 1], mt[length - 1]))
        out.append(
            make(a, b, float(mu[length - 1]), float(mt[length - 1]), ", per-segment reference",
                 start=start, end=end)
        )  # fmt: skip
        prev = (end[0], f"the previous segment, ended at frame {b} by {end[0]}")
        a = b


def straight_segments(
    t: ArrayLike,
    u: ArrayLike,
    theta: ArrayLike,
    r: ArrayLike,
    f_wingbeat: float,
    defined: ArrayLike | None = None,
    criteria: SegmentCriteria | None = None,
) -> Segmentation:
    """Find the straight-flight segments of one trial (Sect 4.2).

    Parameters
    ----------
    t : array_like, shape (N,)
        Frame times, s (uniform).
    u : array_like, shape (N,)
        Forward speed in the stability axes, m/s. ``u``, ``theta`` and ``r`` are smoothed as
        ``criteria`` says before the tests; reasons and deviations refer to smoothed values.
    theta : array_like, shape (N,)
        Body pitch, rad.
    r : array_like, shape (N,)
        Heading (yaw) rate, rad/s.
    f_wingbeat : float
        Wingbeat frequency, Hz (turns ``min_wingbeats`` into frames).
    defined : array_like of bool, shape (N,), optional
        Frames with valid state estimates (e.g. ``BodyKinematics.defined``); NaN states are
        undefined in any case.
    criteria : SegmentCriteria, optional
        Default: the paper's thresholds, trial reference, ``MIN_WINGBEATS`` (20) wingbeats
        minimum.

    Returns
    -------
    Segmentation
        ``status`` "failed" (with the reason) for a trial shorter than two wingbeats, with no
        defined frame before the cut-off, or with ``u0 <= 0``.

    Notes
    -----
    Trial reference: ``u0`` and ``theta_mean`` are the means over the defined frames before the
    cut-off; frames passing all criteria form runs, each run is a candidate, accepted when at
    least ``min_wingbeats`` long. Segment reference: within each run of defined frames before
    the cut-off, start from the whole run, compute its means, keep the longest sub-run whose
    frames pass against those means, recompute the means on it and repeat until it no longer
    changes (a fixed point: the segment meets the criteria against its own means); the parts of
    the run left and right of it are searched the same way.

    References
    ----------
    Faruque et al. 2018, Sect 4.2 (acceptance criteria).
    """
    crit = SegmentCriteria() if criteria is None else criteria
    t = _series("t", t, None)
    n = t.size
    u = _series("u", u, n)
    theta = _series("theta", theta, n)
    r = _series("r", r, n)
    if not (f_wingbeat > 0 and math.isfinite(f_wingbeat)):
        raise ValueError(f"f_wingbeat: expected a positive frequency in Hz, got {f_wingbeat}")
    if defined is None:
        ok = np.ones(n, dtype=bool)
    else:
        ok = np.asarray(defined, dtype=bool)
        if ok.shape != (n,):
            raise ValueError(f"defined: expected shape ({n},), got {ok.shape}")
    ok = ok & np.isfinite(u) & np.isfinite(theta) & np.isfinite(r)
    if n >= 2:
        dt = float(np.median(np.diff(t)))
    else:
        dt = float("nan")
    if n >= 2 and dt > 0:
        u = _smooth(u, ok, 1.0 / dt, crit.smooth_wingbeats / f_wingbeat)
        theta = _smooth(theta, ok, 1.0 / dt, crit.smooth_wingbeats / f_wingbeat)
        # the yaw-rate average must not shrink near the ends of a run (a few frames' average
        # of differentiated noise would trigger the cut-off): incomplete windows cannot cut
        r = _smooth(r, ok, 1.0 / dt, crit.yaw_rate_smooth_wingbeats / f_wingbeat, edges="nan")
        ok = ok & np.isfinite(u) & np.isfinite(theta)

    def fail(reason: str, **kw) -> Segmentation:
        base = dict(u0=np.nan, theta_mean=np.nan, cutoff=None, t_cutoff=None, r_cutoff=None)
        base.update(kw)
        return Segmentation(
            (), crit, f_wingbeat=float(f_wingbeat), status="failed", reason=reason,
            mask=np.zeros(n, bool), **base,
        )  # fmt: skip

    if n < 2 or not (dt > 0):
        return fail(f"trial has {n} frame(s); need a uniform time base")
    duration_wb = n * dt * f_wingbeat
    if duration_wb < 2.0:
        return fail(f"trial is {duration_wb:.2f} wingbeats long (< 2 wingbeats)")

    over = ok & np.isfinite(r) & (np.abs(r) > crit.yaw_rate_max)
    cutoff = int(np.argmax(over)) if np.any(over) else None
    n_eff = n if cutoff is None else cutoff
    before = ok.copy()
    before[n_eff:] = False
    cut_kw: dict[str, Any] = {"cutoff": cutoff}
    if cutoff is not None:
        cut_kw.update(t_cutoff=float(t[cutoff]), r_cutoff=float(r[cutoff]))
    if not np.any(before):
        where = "" if cutoff is None else f" (yaw-rate cut-off at frame {cutoff})"
        return fail(f"no defined frame before the end of the trial{where}", **cut_kw)
    u0 = float(np.mean(u[before]))
    th0 = float(np.mean(theta[before]))
    if not u0 > 0:
        return fail(f"mean forward speed u0 = {u0:.4g} m/s <= 0: not forward flight", **cut_kw)

    min_frames = crit.min_wingbeats / f_wingbeat / dt

    def passes(a: int, b: int, u_ref: float, th_ref: float) -> np.ndarray:
        return (
            before[a:b]
            & (np.abs(theta[a:b] - th_ref) < crit.pitch_tol)
            & (np.abs(u[a:b] - u_ref) <= crit.speed_tol_frac * u_ref)
        )

    def cause_at(i: int, u_ref: float, th_ref: float, side: str) -> str:
        if i < 0:
            return "trial_start"
        if cutoff is not None and i >= cutoff:
            return "yaw_rate_cutoff"
        if i >= n:
            return "trial_end"
        if not ok[i]:
            return "undefined"
        if not abs(theta[i] - th_ref) < crit.pitch_tol:
            return "pitch"
        if not abs(u[i] - u_ref) <= crit.speed_tol_frac * u_ref:
            return "speed"
        # the frame passes: only possible in the per-segment search, next to a segment found
        # earlier with other means
        return "adjacent_segment"

    def describe(i: int, cause: str, u_ref: float, th_ref: float) -> str:
        if cause == "pitch":
            return (
                f"pitch deviation {_deg(abs(theta[i] - th_ref)):.2f} deg >= "
                f"{_deg(crit.pitch_tol):.2f} deg at frame {i} (t = {t[i]:.4f} s)"
            )
        if cause == "speed":
            return (
                f"|u - u0| = {abs(u[i] - u_ref) / u_ref * 100:.3f}% of u0 > "
                f"{crit.speed_tol_frac * 100:.1f}% at frame {i} (t = {t[i]:.4f} s)"
            )
        if cause == "undefined":
            return f"no state estimate at frame {i} (t = {t[i]:.4f} s)"
        if cause == "yaw_rate_cutoff":
            return (
                f"trial terminated at frame {cutoff} (t = {t[cutoff]:.4f} s): |r| = "
                f"{_deg(abs(r[cutoff])):.1f} deg/s > {_deg(crit.yaw_rate_max):.0f} deg/s"
            )
        if cause == "adjacent_segment":
            return f"frame {i}, which belongs to a neighbouring segment with its own means"
        return "the end of the trial" if cause == "trial_end" else "the start of the trial"

    def make(
        a: int,
        b: int,
        u_ref: float,
        th_ref: float,
        note: str,
        start: tuple[str, str] | None = None,
        end: tuple[str, str] | None = None,
    ) -> SegmentCandidate:
        sc = cause_at(a - 1, u_ref, th_ref, "start") if start is None else start[0]
        ec = cause_at(b, u_ref, th_ref, "end") if end is None else end[0]
        s_txt = describe(a - 1, sc, u_ref, th_ref) if start is None else start[1]
        e_txt = describe(b, ec, u_ref, th_ref) if end is None else end[1]
        nwb = (b - a) * dt * f_wingbeat
        accepted = (b - a) >= min_frames - 1e-9
        dp = float(np.max(np.abs(theta[a:b] - th_ref)))
        ds = float(np.max(np.abs(u[a:b] - u_ref)) / u_ref)
        span = f"frames {a}-{b - 1} (t = {t[a]:.4f}-{t[b - 1]:.4f} s, {nwb:.1f} wingbeats)"
        if accepted:
            head = (
                f"accepted: {span} meet all criteria (max pitch deviation {_deg(dp):.2f} deg, "
                f"max speed deviation {ds * 100:.1f}% of u0 = {u_ref * 1e3:.0f} mm/s{note})"
            )
        else:
            head = (
                f"rejected: {span} meet all criteria but are shorter than "
                f"{crit.min_wingbeats:g} wingbeats"
            )
        reason = f"{head}; starts after {s_txt}; ends at {e_txt}"
        return SegmentCandidate(
            start=int(a), stop=int(b), t_start=float(t[a]), t_stop=float(t[b - 1]),
            status="accepted" if accepted else "rejected", reason=reason, start_cause=sc,
            end_cause=ec, n_wingbeats=float(nwb), u0=float(u_ref), theta_mean=float(th_ref),
            max_pitch_dev=dp, max_speed_dev_frac=ds,
        )  # fmt: skip

    cands: list[SegmentCandidate] = []
    if crit.reference == "trial":
        m = passes(0, n, u0, th0)
        for a, b in zip(*mask_runs(m), strict=True):
            cands.append(make(int(a), int(b), u0, th0, ""))
    else:
        for lo, hi in zip(*mask_runs(before), strict=True):
            _greedy_segments(int(lo), int(hi), u, theta, crit, make, cause_at, describe, cands)
        cands.sort(key=lambda c: c.start)

    mask = np.zeros(n, dtype=bool)
    for c in cands:
        if c.accepted:
            mask[c.start : c.stop] = True
    n_acc = sum(c.accepted for c in cands)
    ref = (
        f"u0 = {u0 * 1e3:.0f} mm/s and mean pitch {_deg(th0):.1f} deg over "
        f"{int(np.count_nonzero(before))} defined frames before "
        + ("the end of the trial" if cutoff is None else f"the yaw-rate cut-off (frame {cutoff})")
    )
    if crit.reference == "segment":
        ref = "per-segment reference; trial " + ref
    if n_acc:
        status = "ok"
        best = max((c for c in cands if c.accepted), key=lambda c: c.stop - c.start)
        reason = (
            f"{n_acc} accepted segment(s) of {len(cands)} candidate(s), longest "
            f"{best.t_start:.4f}-{best.t_stop:.4f} s ({best.n_wingbeats:.1f} wingbeats); {ref}"
        )
    else:
        status = "no_segment"
        longest = max(cands, key=lambda c: c.stop - c.start) if cands else None
        what = (
            f"longest candidate {longest.n_wingbeats:.1f} wingbeats < {crit.min_wingbeats:g}"
            if longest is not None
            else "no frame meets all criteria"
        )
        reason = f"no acceptable segment among {len(cands)} candidate(s): {what}; {ref}"
    return Segmentation(
        tuple(cands), crit, u0=u0, theta_mean=th0, f_wingbeat=float(f_wingbeat), status=status,
        reason=reason, mask=mask, **{"t_cutoff": None, "r_cutoff": None, **cut_kw},
    )  # fmt: skip


def straight_segments_from_body(
    body: BodyKinematics, f_wingbeat: float, criteria: SegmentCriteria | None = None
) -> Segmentation:
    """:func:`straight_segments` on a :class:`oidviz.kinematics.BodyKinematics` result.

    Parameters
    ----------
    body : BodyKinematics
        Body states per frame: its ``t`` (s), ``u`` (m/s), ``theta`` (rad), ``r``
        (rad/s) and ``defined`` mask are used.
    f_wingbeat : float
        Wingbeat frequency, Hz.
    criteria : SegmentCriteria, optional
        Thresholds; the paper's by default.

    Returns
    -------
    Segmentation
        As :func:`straight_segments`.
    """
    return straight_segments(
        body.t, body.u, body.theta, body.r, f_wingbeat, defined=body.defined, criteria=criteria
    )
