"""One trial's true flight: trim, lateral motion, the noise-driven closed loop, manoeuvres.

:func:`_simulate_attempt` draws one attempt of :func:`oidviz.synth.dhydei.generate_trial`
(items 1-4 of that module's docstring): the individual trim, the lateral motion and escape
turn, the Eq 26 closed loop driven by motor noise and gusts after a burn-in, and the
voluntary pitch manoeuvres as set-point moves, with the straight segment certified on the
true states (:mod:`oidviz.synth.criteria`). It returns ``None`` when the draw cannot meet the
design, so the caller draws again.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from oidviz.conventions import beta_c_from_stroke_plane
from oidviz.kinematics import BETA_DEFAULT
from oidviz.synth.criteria import segment_is_straight, straight_windows
from oidviz.synth.loop import TrueLoop
from oidviz.synth.noise import band_limited, raised_cosine_bump
from oidviz.wingbeat_reference import IN_PLANE_AMPLITUDE, IN_PLANE_OFFSET, STROKE_PLANE_PITCH

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from oidviz.synth.dhydei import SynthConfig

BODY_LENGTH_M = 3.14e-3  # D. hydei, Dickinson lab's body-model analysis code (unpublished)
WINGBEAT_HZ = 188.7  # D. hydei, Dickinson lab's analysis code (unpublished)
BODY_PITCH_DEG = 47.5  # D. hydei free flight, Dickinson lab's analysis code (unpublished)
DEG = math.pi / 180.0

BURN_S = 1.0


def _escape_profile(rng, t, t_on, f_wb):
    """Yaw-rate pulse (rad/s) of an escape turn and its parameters."""
    r_pk = rng.uniform(1500.0, 5000.0) * DEG * rng.choice([-1.0, 1.0])
    t_rise = rng.uniform(1.0, 2.0) / f_wb
    t_fall = rng.uniform(2.0, 4.0) / f_wb
    dpsi = rng.uniform(45.0, 150.0) * DEG
    t_hold = max(0.0, dpsi / abs(r_pk) - 0.5 * (t_rise + t_fall))
    s = t - t_on
    prof = np.zeros_like(t)
    m = (s >= 0) & (s < t_rise)
    prof[m] = 0.5 * (1 - np.cos(np.pi * s[m] / t_rise))
    m = (s >= t_rise) & (s < t_rise + t_hold)
    prof[m] = 1.0
    s2 = s - t_rise - t_hold
    m = (s2 >= 0) & (s2 < t_fall)
    prof[m] = 0.5 * (1 + np.cos(np.pi * s2[m] / t_fall))
    info = {
        "t_onset_s": float(t_on),
        "peak_yaw_rate_deg_s": float(r_pk / DEG),
        "rise_s": float(t_rise),
        "hold_s": float(t_hold),
        "fall_s": float(t_fall),
        "heading_change_deg": float(
            np.sign(r_pk) * abs(r_pk) * (0.5 * (t_rise + t_fall) + t_hold) / DEG
        ),
    }
    return r_pk * prof, info


def _event_response(loop: TrueLoop, t_ext, t0, T, kind):
    """Unit set-point trajectory (N_ext, 4) and the closed-loop state response for one manoeuvre.

    A voluntary pitch manoeuvre moves the controller's set-point: ``u = -K (x - x_ref)``, with
    ``x_ref = [0, 0, theta_ref', theta_ref]`` for a raised-cosine pitch bump (or doublet);
    the feedforward part of the input is ``K x_ref``.
    """
    dt = t_ext[1] - t_ext[0]
    if kind == "bump":
        shape = raised_cosine_bump(t_ext, t0, T)
    else:  # doublet: up then down, net pitch integral ~0 so the speed change is transient
        shape = raised_cosine_bump(t_ext, t0, T / 2) - raised_cosine_bump(t_ext, t0 + T / 2, T / 2)
    x_ref = np.zeros((t_ext.size, 4))
    x_ref[:, 2] = np.gradient(shape, dt)
    x_ref[:, 3] = shape
    i0 = max(int((t0 - t_ext[0]) / dt) - 2, 0)
    x = np.zeros((t_ext.size, 4))
    x[i0:] = loop.sim("ref", dt, x_ref[i0:])
    return x_ref, x


def _fill_events(rng, t_lo, t_hi, kinds, gap=(0.01, 0.05)):
    ev = []
    c = t_lo + rng.uniform(0.0, 0.02)
    while True:
        T = rng.uniform(0.02, 0.05)
        kind = kinds[int(rng.integers(len(kinds)))]
        if kind == "doublet":
            T *= 2.0
        if c + T > t_hi:
            break
        amp = rng.uniform(15.0, 30.0) * DEG * rng.choice([-1.0, 1.0])
        ev.append({"t0": float(c), "T": float(T), "kind": kind, "pitch_deg": float(amp / DEG)})
        c += T + rng.uniform(*gap)
    return ev


def _simulate_attempt(rng, cfg: SynthConfig, straight: bool, loop: TrueLoop):
    fs = float(cfg.frame_rate)
    N = int(cfg.n_frames)
    dt = 1.0 / fs
    t = np.arange(N) * dt
    nb = int(round(BURN_S * fs))
    t_ext = np.arange(-nb, N) * dt

    # ---- trim and individual parameters
    u0 = rng.uniform(*cfg.u0_range)
    theta_ref = (BODY_PITCH_DEG + 1.5 * rng.standard_normal()) * DEG
    f_wb = WINGBEAT_HZ + 5.0 * rng.standard_normal()
    # The reference wingbeat's own Phi, beta_c, phi_off as Sect 4.2 measures them (in-plane
    # amplitude and mid-point, least-squares stroke plane); beta_c in Eq 26's sense (forward
    # tilt positive; oidviz.conventions.BETA_C_SIGN) from the kinematic stroke-plane angle.
    u_ref = np.array(
        [
            IN_PLANE_AMPLITUDE,
            beta_c_from_stroke_plane(BETA_DEFAULT + STROKE_PLANE_PITCH),
            IN_PLANE_OFFSET,
        ]
    ) + 2.0 * DEG * rng.standard_normal(3)
    heading0 = rng.uniform(-math.pi, math.pi)
    pos0 = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02)])
    sig_m = rng.uniform(*cfg.motor_noise_deg) * DEG
    band_m = (rng.uniform(5.0, 15.0), rng.uniform(40.0, 90.0))
    sig_g = rng.uniform(*cfg.gust_accel)
    sig_gq = rng.uniform(*cfg.gust_pitch)
    sig_gw = rng.uniform(*cfg.gust_heave)
    band_g = rng.uniform(2.0, 10.0)
    sig_r = rng.uniform(*cfg.heading_rate_rms_deg) * DEG

    # ---- escape timing
    has_escape = bool(rng.random() < cfg.escape_fraction)
    t_trig = cfg.trigger_frame * dt
    t_esc = t_trig + rng.uniform(0.012, 0.035) if has_escape else None
    t_pre = t_esc if has_escape else t[-1]

    # ---- lateral motion
    r = sig_r * band_limited(rng, N, fs, rng.uniform(3.0, 6.0))[:, 0]
    esc_info = None
    if has_escape:
        r_esc, esc_info = _escape_profile(rng, t, t_esc, f_wb)
        r = r + r_esc
    heading = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * dt)])
    k_bank = rng.uniform(30.0, 75.0) / 3000.0  # deg of bank per deg/s of yaw rate
    bank = -k_bank * r + 1.5 * DEG * band_limited(rng, N, fs, 5.0)[:, 0]
    bank_rate = np.gradient(bank, dt)
    k_bd = rng.uniform(4.0, 10.0) * DEG / 100.0  # rad of beta_d per rad/s of roll rate
    k_Pd = rng.uniform(3.0, 8.0) * DEG / 100.0
    beta_d = k_bd * bank_rate + 0.3 * DEG * band_limited(rng, N, fs, 20.0)[:, 0]
    Phi_d = k_Pd * bank_rate + 0.3 * DEG * band_limited(rng, N, fs, 20.0)[:, 0]
    v_side = rng.uniform(0.002, 0.006) * band_limited(rng, N, fs, 3.0)[:, 0]

    # ---- longitudinal noise-driven loop
    n_ext = sig_m * band_limited(rng, N + nb, fs, band_m[1], 3, f_lo=band_m[0])
    g_ext = np.zeros((N + nb, 3))
    g_ext[:, :2] = np.array([sig_g, sig_gw]) * band_limited(rng, N + nb, fs, band_g, 2)
    g_ext[:, 2] = sig_gq * band_limited(rng, N + nb, fs, band_g, 1)[:, 0]
    x_ext = loop.sim("in", dt, np.hstack([n_ext, g_ext]))

    # ---- manoeuvre plan
    seg = None
    events: list[dict] = []
    guard = 0.005
    if straight:
        n_wb = int(rng.integers(cfg.straight_wingbeats[0], cfg.straight_wingbeats[1] + 1))
        L = n_wb / f_wb
        room = t_pre - 0.03
        if room < 22 / f_wb:
            return None
        L = min(L, room)
        ts = rng.uniform(0.01, room - L + 0.01)
        i0 = int(math.ceil(ts * fs))
        i1 = min(int(i0 + round(L * fs)), N)
        seg = (i0, i1)
        events += _fill_events(rng, 0.0, t[i0] - guard, ["doublet"])
        events += _fill_events(rng, t[i1 - 1] + guard, t_pre, ["bump", "doublet"])
    else:
        events += _fill_events(rng, 0.0, t_pre, ["bump", "doublet", "doublet"])
    if has_escape:
        events.append(
            {
                "t0": float(t_esc),
                "T": float(rng.uniform(0.02, 0.04)),
                "kind": "bump",
                "pitch_deg": float(rng.uniform(10.0, 30.0) * rng.choice([-1.0, 1.0])),
            }
        )
        events += _fill_events(rng, t_esc + 0.06, t[-1], ["bump", "doublet"], gap=(0.03, 0.12))

    u_ff_ext = np.zeros((N + nb, 3))
    x_man = np.zeros_like(x_ext)

    def add_event(ev):
        x_ref, xr = _event_response(loop, t_ext, ev["t0"], ev["T"], ev["kind"])
        peak = np.abs(xr[:, 3]).max()
        if not peak > 0:  # the event starts after the trial's last sample: no response
            ev["setpoint_gain"] = 0.0
            return
        a = ev["pitch_deg"] * DEG / peak
        ev["setpoint_gain"] = float(a)
        u_ff_ext[:] += a * (x_ref @ loop.K.T)
        x_man[:] += a * xr

    for ev in events:
        add_event(ev)

    speed_of = lambda x: u0 + x[nb:, 0]  # noqa: E731
    pitch_of = lambda x: theta_ref + x[nb:, 3]  # noqa: E731
    min_len = int(math.ceil(20.0 / f_wb * fs))
    step = max(int(round(fs / f_wb)), 1)
    for _ in range(10):
        x_tot = x_ext + x_man
        speed, pitch = speed_of(x_tot), pitch_of(x_tot)
        if seg is not None and not segment_is_straight(speed, pitch, r, *seg):
            return None
        wins = straight_windows(speed, pitch, r, min_len, step)
        if seg is not None:
            wins = [w for w in wins if w[1] <= seg[0] or w[0] >= seg[1]]
        if not wins:
            break
        w0, w1 = wins[0]
        c = t[(w0 + w1) // 2] - 0.02
        ev = {
            "t0": float(c),
            "T": 0.04,
            "kind": "bump",
            "pitch_deg": float(rng.uniform(18.0, 30.0) * rng.choice([-1.0, 1.0])),
            "inserted": True,
        }
        events.append(ev)
        add_event(ev)
    else:
        return None

    x_true = x_tot[nb:]
    n = n_ext[nb:]
    u_ff = u_ff_ext[nb:]
    u_true = -x_true @ loop.K.T + n + u_ff
    return dict(
        t=t,
        fs=fs,
        u0=u0,
        theta_ref=theta_ref,
        f_wb=f_wb,
        u_ref=u_ref,
        heading=heading,
        pos0=pos0,
        r=r,
        bank=bank,
        beta_d=beta_d,
        Phi_d=Phi_d,
        v_side=v_side,
        x_true=x_true,
        u_true=u_true,
        n=n,
        u_ff=u_ff,
        gust=g_ext[nb:],
        seg=seg,
        events=events,
        esc_info=esc_info,
        has_escape=has_escape,
        noise={
            "motor_rms_deg": sig_m / DEG,
            "motor_band_hz": list(band_m),
            "gust_accel_rms": sig_g,
            "gust_heave_rms": sig_gw,
            "gust_pitch_rms": sig_gq,
            "gust_band_hz": band_g,
            "heading_rate_rms_deg_s": sig_r / DEG,
            "bank_per_yaw_rate_s": k_bank,
            "beta_d_per_roll_rate_s": k_bd,
            "Phi_d_per_roll_rate_s": k_Pd,
        },
    )
