"""Tests for oidviz.segments (straight-flight acceptance criteria, Sect 4.2)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oidviz import segments as seg

FS = 7500.0
F = 188.7  # Hz, D. hydei wingbeat frequency (Dickinson lab analysis code, unpublished)
DEG = math.pi / 180


#: raw criteria: no smoothing and no minimum length, so constructed violations cut exactly
RAW = dict(smooth_wingbeats=0.0, yaw_rate_smooth_wingbeats=0.0)


def _raw(**kw):
    return seg.SegmentCriteria(**{**RAW, "min_wingbeats": 0.0, **kw})


def _steady(n=7500, u0=0.3, pitch=47.5 * DEG):
    t = np.arange(n) / FS
    return t, np.full(n, u0), np.full(n, pitch), np.zeros(n)


def test_each_criterion_cuts_at_its_frame():
    # constructed: every criterion violated once at a known frame (exact answers)
    t, u, th, r = _steady()
    th[2000:2100] += 13 * DEG  # pitch: 13 deg > 12 deg
    u[4000:4050] *= 1.2  # speed: 20% > 10%
    defined = np.ones(t.size, bool)
    defined[5000:5010] = False  # tracking gap
    r[6000] = 700 * DEG  # escape: the trial ends here
    u[6001:] = 5.0  # after the cut-off: must not enter u0
    res = seg.straight_segments(t, u, th, r, F, defined=defined, criteria=_raw(min_wingbeats=5))
    assert res.status == "ok"
    assert res.cutoff == 6000 and res.t_cutoff == pytest.approx(6000 / FS)
    assert res.r_cutoff == pytest.approx(700 * DEG)
    # u0 and the mean pitch: the defined frames before the cut-off only (paper)
    before = defined.copy()
    before[6000:] = False
    assert res.u0 == pytest.approx(u[before].mean())
    assert res.theta_mean == pytest.approx(th[before].mean())
    got = [(c.start, c.stop, c.start_cause, c.end_cause) for c in res.candidates]
    assert got == [
        (0, 2000, "trial_start", "pitch"),
        (2100, 4000, "pitch", "speed"),
        (4050, 5000, "speed", "undefined"),
        (5010, 6000, "undefined", "yaw_rate_cutoff"),
    ]
    assert all(c.accepted for c in res.candidates)
    first = res.candidates[0]
    assert first.t_start == 0.0 and first.t_stop == pytest.approx(1999 / FS)
    assert first.n_wingbeats == pytest.approx(2000 / FS * F)
    assert "frame 2000" in first.reason and "pitch deviation" in first.reason
    assert "650 deg/s" in res.candidates[-1].reason
    assert res.mask[:2000].all() and not res.mask[2000:2100].any()
    assert res.longest.start == 0


def test_thresholds_are_strict_and_inclusive_as_printed():
    # "deviations in pitch less than 12 deg" (strict), "not exceed 10%" (inclusive). Values are
    # chosen so the means and differences are exact in binary floating point.
    t, u, th, r = _steady(n=3000, u0=0.5, pitch=0.0)
    crit = _raw(speed_tol_frac=0.125)
    th2 = th.copy()
    th2[1000], th2[1001] = crit.pitch_tol, -crit.pitch_tol  # exactly 12 deg: cuts (strict)
    got = seg.straight_segments(t, u, th2, r, F, criteria=crit)
    assert got.theta_mean == 0.0
    assert [(c.start, c.stop) for c in got.candidates] == [(0, 1000), (1002, 3000)]
    u2 = u.copy()
    u2[1000], u2[1001] = 0.5625, 0.4375  # exactly 12.5%: passes (inclusive)
    got = seg.straight_segments(t, u2, th, r, F, criteria=crit)
    assert got.u0 == 0.5 and len(got.candidates) == 1
    r2 = r.copy()
    r2[2000] = crit.yaw_rate_max  # exactly 650 deg/s: not "greater than"
    assert seg.straight_segments(t, u, th, r2, F, criteria=crit).cutoff is None
    r2[2000] = np.nextafter(crit.yaw_rate_max, 1e9)
    assert seg.straight_segments(t, u, th, r2, F, criteria=crit).cutoff == 2000


def test_minimum_length_rejects_with_reason():
    t, u, th, r = _steady(n=3000)
    th[100] += 20 * DEG  # leaves frames 0-99 (2.5 wingbeats) and 101-2999
    res = seg.straight_segments(t, u, th, r, F, criteria=_raw(min_wingbeats=5))
    a, b = res.candidates
    assert a.status == "rejected" and "shorter than 5 wingbeats" in a.reason
    assert b.accepted and b.start == 101


def test_no_segment_and_failed_trials():
    t, u, th, r = _steady(n=3000)
    u[::2] *= 1.5  # every other frame too fast: only 1-frame candidates
    res = seg.straight_segments(t, u, th, r, F, criteria=_raw(min_wingbeats=5))
    assert res.status == "no_segment" and "no acceptable segment" in res.reason
    # shorter than two wingbeats
    t2, u2, th2, r2 = _steady(n=70)
    res = seg.straight_segments(t2, u2, th2, r2, F)
    assert res.status == "failed" and "< 2 wingbeats" in res.reason
    # escape right at the start: nothing before the cut-off
    t3, u3, th3, r3 = _steady(n=1000)
    r3[0] = 2000 * DEG
    res = seg.straight_segments(t3, u3, th3, r3, F, criteria=_raw())
    assert res.status == "failed" and "cut-off" in res.reason
    # backwards flight
    res = seg.straight_segments(t3, -u3, th3, 0 * r3, F)
    assert res.status == "failed" and "u0" in res.reason
    # nothing defined
    res = seg.straight_segments(t3, u3, th3, 0 * r3, F, defined=np.zeros(1000, bool))
    assert res.status == "failed"


def test_per_segment_reference_finds_a_segment_the_trial_mean_misses():
    # constructed: a slow straight stretch (0.2 m/s) next to a fast one (0.4 m/s): the trial
    # mean (~0.3 m/s) is >10% from both, the per-segment means are exact
    t, u, th, r = _steady(n=6000)
    u[:3000] = 0.2
    u[3000:] = 0.4
    res_t = seg.straight_segments(t, u, th, r, F, criteria=_raw())
    assert res_t.status == "no_segment" and not res_t.candidates
    res_s = seg.straight_segments(t, u, th, r, F, criteria=_raw(reference="segment"))
    assert res_s.status == "ok"
    got = [(c.start, c.stop, c.u0) for c in res_s.candidates]
    assert got == [(0, 3000, pytest.approx(0.2)), (3000, 6000, pytest.approx(0.4))]
    assert res_s.candidates[0].end_cause == "speed"
    assert "per-segment reference" in res_s.candidates[0].reason


def test_from_body_and_serialisation():
    from oidviz.kinematics import BodyKinematics

    t, u, th, r = _steady(n=2000)
    nan3 = np.full((2000, 3), np.nan)
    body = BodyKinematics(
        t=t, u=u, w=0 * u, q=0 * u, theta=th, r=r, psi=0 * u, v_lat=0 * u, velocity=nan3,
        omega_body=nan3, defined=np.ones(2000, bool), filled=np.zeros(2000, bool), fs=FS,
        method={}, status="ok", reason="",
    )  # fmt: skip
    res = seg.straight_segments_from_body(body, F)  # defaults: smoothing, 20 wingbeats
    assert res.status == "ok" and len(res.accepted) == 1
    d = json.loads(json.dumps(res.to_dict()))
    assert d["criteria"]["pitch_tol_deg"] == pytest.approx(12.0)
    assert d["candidates"][0]["start"] == 0 and d["candidates"][0]["stop"] == 2000
    crit = seg.SegmentCriteria.from_degrees(10.0, 0.05, 500.0, 3.0, smooth_wingbeats=2.0)
    assert crit.smooth_wingbeats == 2.0
    assert crit.pitch_tol == pytest.approx(10 * DEG) and crit.yaw_rate_max == pytest.approx(
        500 * DEG
    )


def test_bad_inputs_raise():
    t, u, th, r = _steady(n=100)
    with pytest.raises(ValueError, match="theta"):
        seg.straight_segments(t, u, th[:50], r, F)
    with pytest.raises(ValueError, match="f_wingbeat"):
        seg.straight_segments(t, u, th, r, 0.0)
    with pytest.raises(ValueError, match="pitch_tol"):
        seg.SegmentCriteria(pitch_tol=-1.0)
    with pytest.raises(ValueError, match="reference"):
        seg.SegmentCriteria(reference="window")
    with pytest.raises(ValueError, match="defined"):
        seg.straight_segments(t, u, th, r, F, defined=np.ones(5, bool))


@settings(max_examples=60, deadline=None)
@given(st.integers(500, 4000), st.integers(0, 4000), st.sampled_from(["pitch", "speed", "yaw"]))
def test_violation_anywhere_cuts_there(n, where, kind):
    # property: a single violating frame k splits the trial at k (pitch, speed) or ends it at k
    # (yaw rate); every frame outside the candidates is explained by its neighbours' causes
    k = where % n
    t, u, th, r = _steady(n=n)
    if kind == "pitch":
        th[k] += 30 * DEG
    elif kind == "speed":
        u[k] *= 2.0
    else:
        r[k] = -1000 * DEG
    res = seg.straight_segments(t, u, th, r, F, criteria=_raw())
    spans = [(c.start, c.stop) for c in res.candidates]
    if kind == "yaw":
        assert res.cutoff == k
        assert spans == ([(0, k)] if k > 0 else [])
        if k > 0:
            assert res.candidates[0].end_cause == "yaw_rate_cutoff"
    else:
        expected = [s for s in ((0, k), (k + 1, n)) if s[1] > s[0]]
        assert spans == expected
        causes = {c.end_cause for c in res.candidates if c.stop == k}
        causes |= {c.start_cause for c in res.candidates if c.start == k + 1}
        assert causes == {kind}


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10**6), st.sampled_from(["trial", "segment"]))
def test_every_accepted_segment_meets_the_criteria(seed, reference):
    # property over random wandering flight: each accepted segment meets all criteria against
    # its stated reference, lies before the cut-off, and is at least min_wingbeats long
    rng = np.random.default_rng(seed)
    n = 4000
    t = np.arange(n) / FS
    u = 0.3 + np.cumsum(rng.normal(0, 0.002, n))
    th = 47.5 * DEG + np.cumsum(rng.normal(0, 0.3 * DEG, n))
    r = np.zeros(n)
    if rng.random() < 0.5:
        r[rng.integers(n)] = 900 * DEG
    crit = _raw(reference=reference, min_wingbeats=3)
    res = seg.straight_segments(t, u, th, r, F, criteria=crit)
    last = n if res.cutoff is None else res.cutoff
    spans = [(c.start, c.stop) for c in res.candidates]
    assert spans == sorted(spans)
    assert all(b0 <= a1 for (_, b0), (a1, _) in zip(spans[:-1], spans[1:], strict=True))
    for c in res.accepted:
        assert c.stop <= last and c.n_wingbeats >= 3 - 1e-9
        ref_u = res.u0 if reference == "trial" else u[c.start : c.stop].mean()
        ref_t = res.theta_mean if reference == "trial" else th[c.start : c.stop].mean()
        assert c.u0 == pytest.approx(ref_u) and c.theta_mean == pytest.approx(ref_t)
        assert np.all(np.abs(th[c.start : c.stop] - ref_t) < crit.pitch_tol)
        assert np.all(np.abs(u[c.start : c.stop] - ref_u) <= crit.speed_tol_frac * ref_u + 1e-12)
        assert c.end_cause in seg.CAUSES and c.start_cause in seg.CAUSES


def test_smoothing_ignores_noise_spikes_but_catches_escapes():
    # constructed: a one-frame 3000 deg/s glitch is averaged away over 10 wingbeats (to
    # ~3000 / 397 deg/s); an escape shaped like the generator's mildest (1500 deg/s peak, rise
    # 1.5, hold 3, fall 3 wingbeats: 10-wingbeat mean ~790 deg/s) is still caught, no later
    # than the raw crossing
    t, u, th, r = _steady(n=6000)
    r[1000] = 3000 * DEG
    res = seg.straight_segments(t, u, th, r, F)
    assert res.cutoff is None and res.status == "ok"
    assert seg.straight_segments(t, u, th, r, F, criteria=_raw()).cutoff == 1000
    wb = (t - 0.5) * F  # time in wingbeats from the onset
    shape = np.clip(np.minimum(wb / 1.5, (7.5 - wb) / 3.0), 0.0, 1.0)
    r = 1500 * DEG * shape
    raw = seg.straight_segments(t, u, th, r, F, criteria=_raw()).cutoff
    smooth = seg.straight_segments(t, u, th, r, F).cutoff
    assert smooth is not None and raw is not None and smooth <= raw
    assert (raw - smooth) / FS < 5 / F  # at most half the 10-wingbeat window earlier
    # a pitch glitch of one frame does not split a segment once wingbeat-averaged
    t, u, th, r = _steady(n=6000)
    th[3000] += 20 * DEG
    assert len(seg.straight_segments(t, u, th, r, F).candidates) == 1
    assert len(seg.straight_segments(t, u, th, r, F, criteria=_raw()).candidates) == 2
