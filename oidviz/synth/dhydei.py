"""Synthetic *Drosophila hydei* free-flight trials with a known LQR controller (ground truth).

What is simulated
-----------------
Each trial mimics one of the paper's 92 tracked sequences (Faruque et al. 2018 Sect 4.2):
7500 frames/s, 5588 frames (0.745 s) with the stimulus trigger at frame 2795 (the length and
trigger frame of the Dickinson lab's free-flight recordings of Muijres et al. 2014; not stated
in a paper).

1. **Trim.** Forward speed ``u0 ~ U(150, 570) mm/s`` (the paper's 152–571 mm/s), reference body
   pitch ``theta_ref ~ N(47.5°, 1.5°)``, wingbeat frequency ``f ~ N(188.7, 5) Hz``, reference
   inputs ``u_ref = [Phi, beta_c, phi_off]`` = those of the measured wingbeat (in its -47.5°
   frame, :data:`oidviz.kinematics.BETA_DEFAULT`) as Sect 4.2 measures them: the half
   peak-to-peak (65.1°) and mid-point (14.6°) of the stroke within the least-squares stroke
   plane, and that plane's angle (+35.3° in Eq 26's beta_c sense, forward tilt positive, i.e.
   kinematic -47.5° + 12.2°; :data:`oidviz.wingbeat_reference.IN_PLANE_AMPLITUDE` and its
   neighbours), each shifted by an individual ``N(0, 2°)``.
2. **Longitudinal closed loop.** The Eq 26 plant ``x' = A x + B u + g`` with
   ``x = [u, w, q, theta]`` and the fly's inputs ``u = -K_true x + n + u_ff``:

   * ``K_true = lqr(A, B, Q_TRUE, R_TRUE)`` with ``Q_TRUE = diag(1.8e4, 3.0e4, 0.13, 1.35)``
     and ``R_TRUE = diag(26, 257, 269)`` (SI units: m/s, m/s, rad/s, rad; rad). Closed-loop
     poles −2619, −293, −59 ± 13j s⁻¹ against Eq 27's −1172, −51, −24 and −0.015; inputs
     a few degrees RMS (1–4° from the feedback alone in simulation; 3–8° before escapes
     with the voluntary pitch manoeuvres). The largest weight is on w (then u). The
     paper-like alternative (``Q = diag(Eq 31's Q̂ diagonal)``, ``R = 1e5·diag(Eq 31's R̂
     diagonal)``, largest weight on q as the paper finds) is not used because that
     controller's feedback is so weak (|K| ~ 0.02 rad per unit state; feedback ≈ motor noise
     in the inputs) that no method can recover it: regressing the TRUE inputs on the TRUE
     states over 0.3 s gives K errors of 100–400%. This one was chosen by a random search over
     diagonal (Q, R) for (a) straight flight being possible (over 0.4 s, |Δu| < 0.02 m/s and
     |Δθ| < 8° under the default disturbances) and (b) the smallest median error of that
     regression on true, matched-filtered states over 0.3 s (15%). The paper's own Q̂, R̂
     (Eq 31) are not a valid LQR weight pair (both are indefinite), so they could not serve
     as ground truth anyway.
   * ``n``: band-limited motor noise on each input, RMS ``U(0.5, 1)°``, band ``[U(5, 15),
     U(40, 90)] Hz`` -- below half the wingbeat frequency, as flies change their kinematics
     stroke by stroke (so ``u`` is never exactly ``-K x``);
   * ``g``: gusts and internal disturbances, band-limited (``U(2, 10) Hz``) accelerations on
     ``u'`` (RMS ``U(0.1, 0.3) m/s²``), ``w'`` (RMS ``U(1, 2) m/s²``) and ``q'`` (RMS
     ``U(700, 1300) rad/s²``; the pitch corrections of up to 40° in 29 ms of D. melanogaster,
     Whitehead et al. 2015 (J Exp Biol 218:3508), need ~1700 rad/s²). They dominate the
     excitation, so most of each input is feedback;
   * ``u_ff = K_true x_ref``: voluntary pitch manoeuvres as moves of the same controller's
     set-point, ``u = -K_true (x - x_ref) + n``, with ``x_ref = [0, 0, θ_r', θ_r]`` and θ_r a
     raised-cosine pitch excursion (scaled so the achieved pitch excursion is 15–30°, 20–50 ms)
     or a doublet (up then down, 40–100 ms, so the speed change is transient). Pitch
     excursions change the forward speed through ``-g theta`` (Eq 26, ``A[0, 3]``). They are
     what makes most trials fail the straight criteria before the escape. Stored as
     ``series["u_feedforward"]``; ``u_true`` includes it.

   Simulated exactly at the frame rate (ZOH discretisation by :func:`oidviz.control.discretize`,
   modal recursion as in :func:`oidviz.control.simulate`): the feedback
   ``-K_true x`` acts continuously (the loop is ``x' = A_cl x + ...`` with ``A_cl = A - B K_true``)
   while ``n``, ``u_ff`` and ``g`` are held over each frame (zero-order hold), so
   ``x[k+1] = e^{A_cl dt} x[k] + Γ_cl [n + u_ff, g][k]`` holds to rounding, and the stored
   ``u_true[k] = -K_true x[k] + n[k] + u_ff[k]`` is the exact input at frame k. A 1 s burn-in
   makes the noise-driven state stationary at frame 0.
3. **Straight segments.** A fraction ``straight_fraction`` of trials (default 1/8; the paper
   found 11 of 92) gets a window of 22–70 wingbeats (0.11–0.38 s) free of manoeuvres, before
   the escape; the generator checks it against the paper's criteria on the TRUE states (pitch
   deviation < 12°, ``|u - u0| <= 10% u0``, before the first ``|r| > 650°/s``;
   :mod:`oidviz.synth.criteria`) and redraws the trial if it fails. All other trials are
   checked to contain no straight window of 20 wingbeats or more before the escape (extra
   manoeuvres are inserted until none does). ``ground_truth.straight_segments`` rows are
   ``[t of first frame, t of last frame]``.
4. **Lateral motion.** Heading rate wander (RMS ``U(20, 60)°/s``, ≤ 6 Hz), sideslip
   ``U(2, 6) mm/s``, roll wander 1.5°; with probability ``escape_fraction`` an escape
   manoeuvre 12–35 ms after the trigger: a banked turn whose yaw rate rises (raised-cosine
   ramp over 1–2 wingbeats) to a peak of 1500–5000°/s (Muijres et al. 2014), holds, and
   decays over 2–4 wingbeats, for a heading change of 45–150°; bank ``= -k r`` (left turn,
   left wing down) with ``k`` giving 30–75° at peak; differential stroke plane
   ``beta_d = (beta_R - beta_L) / 2`` and amplitude ``Phi_d`` proportional to the roll rate.
   The longitudinal linear model is not meant to hold during the escape.
5. **Pose.** Lab velocity ``(u0 + u)`` along the heading, sideslip across it and ``-w`` up
   (``w`` is positive down, stability axes), integrated (trapezoid) from a random start;
   ``q_body = Rz(psi) · Ry(-(theta_ref + theta)) · Rx(bank)`` (body -> lab, scalar-first).
6. **Wings.** Phase ``∫ f dt`` (f wanders 0.5%); each frame's wing motion is the Fourier
   reference wingbeat expressed in its own least-squares stroke plane
   (:func:`oidviz.wingbeat_reference.reference_wingbeat_in_stroke_plane`: in-plane stroke ``gamma``,
   deviation ``xi``, rotation) with the in-plane stroke modulated per Eq 1–2,
   ``gamma = phi_off' + (Phi' / IN_PLANE_AMPLITUDE)(gamma_ref - IN_PLANE_OFFSET)``, composed in
   a frame with the plane's roll and the kinematic stroke-plane angle ``beta_{R,L} = -beta_c ±
   beta_d`` (model beta_c is Eq 26's forward-positive sense), ``Phi_{R,L} = Phi ± Phi_d``
   (:func:`_compose_wing`; quaternions only through
   :func:`oidviz.kinematics.wing_angles_to_quat`). ``Phi'``, ``phi_off'`` and a pitch
   correction of at most 2° come from :func:`oidviz.wingbeat_reference.stroke_modulation`, so that a
   steady wingbeat with these inputs has exactly the least-squares stroke plane ``beta``, the
   in-plane amplitude ``Phi`` and the mid-point ``phi_off`` that the Sect 4.2 measurement
   (:func:`oidviz.kinematics.wing_kinematics`) finds: the true inputs are the paper's
   quantities of the stored wing motion, not the angles of the frame the reference wingbeat's
   angles were given in (modulating in that frame would move the fitted plane by 0.17 and 0.16
   rad per rad of Phi and phi_off). What no wingbeat can show: the true inputs vary within a
   wingbeat (the closed loop and the manoeuvres give them content up to several hundred Hz),
   while the wing motion shows the stroke plane over a cycle and Phi, phi_off at the
   reversals (:mod:`oidviz.synth.validation` measures the difference).

7. **In-stroke loads (option ``instroke_forces``, CLI ``--instroke-forces``).** The linear
   loop carries only stroke-averaged loads; with this option the body is also driven by the
   within-wingbeat quasi-steady loads of :mod:`oidviz.aero` (Eq 23–25), superposed on the
   linear closed loop (:func:`_add_instroke`), giving q a wingbeat-frequency oscillation of
   ≈ 3–4 rad/s RMS as in the paper's Fig 13. Straight segments are certified before it is
   added (it is zero-mean over each wingbeat).

Tracking-noise model (applied to the stored poses, not to the truth)
--------------------------------------------------------------------
RMS magnitudes of Fontaine et al. 2009 (J Exp Biol 212:1307, the tracker's errors against a
human digitizer), all multiplied by ONE factor
``tracking_noise_scale`` (default 1):

* position: 4.4% of the 3.14 mm body length = 0.138 mm RMS of the 3-D error
  (0.080 mm per axis);
* body orientation: roll / pitch / yaw 6.5° / 3.2° / 3.4°, a small body-frame rotation
  ``q_obs = q_true ⊗ exp([e_roll, e_pitch, e_yaw])``;
* wing angles: stroke 3.3°, deviation 2.1°, rotation 8.8°, per wing, added before composing.

Each error is 98% (of variance) correlated -- a stationary first-order low-pass process --
and 2% white frame-to-frame jitter, because these figures are errors against ground truth, not
jitter. The split and the body time constant come from real output of the Fontaine et al.
2009 tracker on Dickinson-lab flight recordings (not shipped with this repository): there its
body angles change by only 0.2-0.8° RMS from frame to frame and deviate by 0.2-0.7° RMS from a
5 ms quadratic smooth, so the 3-6° errors must vary slowly. Body position and orientation
errors use a 25 ms correlation time (about 5 wingbeats; an AR(1) process with τ = 25 ms gives
about 0.5° of 5-ms residual at 3.4° RMS, as observed). Wing-angle errors use 2 ms (~0.4
wingbeat, an assumption: the wing's appearance changes within a stroke). Dropouts
(``valid = False``, poses NaN): Poisson, ``dropout_rate_hz`` runs per second (default 2),
each 3-40 frames; independent of the noise scale.

Consequence worth knowing: heading-rate noise. A 3.4° yaw error with τ = 25 ms differentiated
over a 10 ms window gives a few hundred °/s RMS of apparent heading rate, so the paper's
650°/s escape cut-off must be applied to a heading rate smoothed over several wingbeats.

Determinism: trial ``i`` of seed ``s`` uses ``numpy.random.default_rng([s, i, attempt])``;
which trials get a straight segment is drawn from ``default_rng([s, 0x5EED])``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from oidviz import __version__
from oidviz.noise_model import (  # the tracking-noise model (Fontaine et al. 2009 magnitudes)
    TRACK_BODY_RPY_DEG,
    TRACK_POS_RMS_M,
    TRACK_TAU_BODY_S,
    TRACK_TAU_WING_S,
    TRACK_WHITE_FRACTION,
    TRACK_WING_DEG,
)
from oidviz.synth.criteria import first_escape_index, segment_deviations
from oidviz.synth.flight import (  # the constants are re-exported for their readers
    BODY_LENGTH_M,  # noqa: F401
    BODY_PITCH_DEG,  # noqa: F401
    DEG,
    WINGBEAT_HZ,  # noqa: F401
    _simulate_attempt,
)
from oidviz.synth.loop import Q_TRUE, R_TRUE, SynthError, true_controller, true_loop
from oidviz.synth.wings import (  # _compose_wing is re-exported for its readers
    _add_instroke,
    _compose_wing,  # noqa: F401
    _dropouts,
    _pose_and_wings,
)
from oidviz.trials import GroundTruth, Trial

__all__ = [
    "Q_TRUE",
    "R_TRUE",
    "true_controller",
    "SynthConfig",
    "generate_trial",
    "generate_dataset",
    "straight_plan",
    "SynthError",
]

MAX_ATTEMPTS = 12


@dataclass(frozen=True)
class SynthConfig:
    """Generator parameters (SI units unless the name says ``_deg``).

    Attributes
    ----------
    n_frames, frame_rate, trigger_frame
        Trial length, Hz, and the stimulus frame (5588, 7500, 2795: the Dickinson lab's
        free-flight recordings, Faruque et al. 2018 Sect 4.2).
    u0_range
        Forward-speed range, m/s (paper: 0.152–0.571).
    straight_fraction
        Share of trials built with a straight segment (paper: 11/92).
    escape_fraction
        Probability that a trial contains an escape turn.
    tracking_noise_scale
        The one factor on every tracking-noise magnitude (0 = perfect tracking).
    dropout_rate_hz
        Mean number of tracking-loss runs per second.
    tracking_tau_body_s
        Correlation time of the body position/orientation tracking error, s (default 25 ms:
        the shortest consistent with the real tracker's 0.2–0.8° frame-to-frame changes,
        i.e. the worst case for identification; see the module docstring).
    straight_wingbeats
        Length range of the straight window of a straight trial, in wingbeats (inclusive;
        capped by the time before the escape, about 0.36 s).
    instroke_forces
        Also drive the body with the within-wingbeat quasi-steady loads (see
        :func:`_add_instroke`), so q carries the wingbeat-frequency oscillation of Fig 13.
    """

    n_frames: int = 5588
    frame_rate: float = 7500.0
    trigger_frame: int = 2795
    u0_range: tuple[float, float] = (0.15, 0.57)
    straight_fraction: float = 0.125
    escape_fraction: float = 0.9
    tracking_noise_scale: float = 1.0
    dropout_rate_hz: float = 2.0
    motor_noise_deg: tuple[float, float] = (0.5, 1.0)
    gust_accel: tuple[float, float] = (0.1, 0.3)
    gust_heave: tuple[float, float] = (1.0, 2.0)
    gust_pitch: tuple[float, float] = (700.0, 1300.0)
    heading_rate_rms_deg: tuple[float, float] = (20.0, 60.0)
    tracking_tau_body_s: float = TRACK_TAU_BODY_S
    straight_wingbeats: tuple[int, int] = (22, 70)
    instroke_forces: bool = False
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_frames, (int, np.integer)) and self.n_frames >= 1500):
            raise ValueError(f"n_frames: must be an integer >= 1500 (0.2 s), got {self.n_frames!r}")
        if not (math.isfinite(self.frame_rate) and self.frame_rate >= 1000):
            raise ValueError(f"frame_rate: must be >= 1000 Hz, got {self.frame_rate!r}")
        if not (0 < self.trigger_frame < self.n_frames):
            raise ValueError(
                f"trigger_frame: must lie in (0, n_frames), got {self.trigger_frame!r}"
            )
        lo, hi = self.u0_range
        if not (0 < lo <= hi < 2.0):
            raise ValueError(f"u0_range: need 0 < lo <= hi < 2 m/s, got {self.u0_range!r}")
        for name in ("straight_fraction", "escape_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name}: must be in [0, 1], got {v!r}")
        if not (math.isfinite(self.tracking_noise_scale) and self.tracking_noise_scale >= 0):
            raise ValueError(
                f"tracking_noise_scale: must be finite and >= 0, got {self.tracking_noise_scale!r}"
            )
        if not (math.isfinite(self.tracking_tau_body_s) and self.tracking_tau_body_s > 0):
            raise ValueError(
                f"tracking_tau_body_s: must be finite and > 0 s, got {self.tracking_tau_body_s!r}"
            )
        lo_wb, hi_wb = self.straight_wingbeats
        if not (22 <= lo_wb <= hi_wb):
            raise ValueError(
                "straight_wingbeats: need 22 <= lo <= hi wingbeats (the segmentation's "
                f"20-wingbeat floor plus margin), got {self.straight_wingbeats!r}"
            )
        if not (math.isfinite(self.dropout_rate_hz) and self.dropout_rate_hz >= 0):
            raise ValueError(f"dropout_rate_hz: must be >= 0, got {self.dropout_rate_hz!r}")


def straight_plan(n_trials: int, seed: int, fraction: float) -> np.ndarray:
    """Boolean mask of which trials get a straight segment: ``round(fraction * n)`` of them.

    Parameters
    ----------
    n_trials : int
        Number of trials in the dataset.
    seed : int
        Dataset seed; the same seed always picks the same trials (the draw is independent of
        the trials' own random streams).
    fraction : float
        Share of trials to make straight, in [0, 1] (``SynthConfig.straight_fraction``).

    Returns
    -------
    ndarray of bool, shape (n_trials,)
        True for the ``round(fraction * n_trials)`` trials chosen at random, or for one trial
        when that rounds to 0 but ``fraction > 0``.
    """
    k = int(round(fraction * n_trials))
    if fraction > 0 and k == 0 and n_trials > 0:
        k = 1
    rng = np.random.default_rng([int(seed), 0x5EED])
    mask = np.zeros(n_trials, dtype=bool)
    mask[rng.permutation(n_trials)[:k]] = True
    return mask


def generate_trial(
    seed: int, index: int, config: SynthConfig | None = None, *, straight: bool | None = None
) -> Trial:
    """Generate trial ``index`` of the dataset with ``seed`` (see the module docstring).

    Parameters
    ----------
    seed : int
        Dataset seed (non-negative).
    index : int
        Trial number within the dataset (non-negative).
    config : SynthConfig, optional
        Generator parameters; default :class:`SynthConfig`.
    straight : bool, optional
        Build a straight segment. Default: a Bernoulli draw with ``config.straight_fraction``
        (use :func:`generate_dataset` for an exact share).

    Returns
    -------
    Trial
        Tracked (noisy) poses with dropouts in ``valid``, and ``ground_truth`` set: the
        controller (``K_true``, ``Q_true``, ``R_true``), the true states ``[u, w, q, theta]``
        and input perturbations ``u_true`` about ``u_ref``, the straight segments (s) and the
        generator's parameters; ``provenance`` (seed, index, config) regenerates it.
    """
    cfg = SynthConfig() if config is None else config
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed, index: must be non-negative, got {seed}, {index}")
    if straight is None:
        straight = bool(
            np.random.default_rng([int(seed), int(index), 0x5EED]).random() < cfg.straight_fraction
        )
    loop = true_loop()
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed), int(index), attempt])
        s = _simulate_attempt(rng, cfg, straight, loop)
        if s is not None:
            break
    else:
        raise SynthError(f"trial {index} (seed {seed}): no valid draw in {MAX_ATTEMPTS} attempts")
    rng_state = rng.bit_generator.state
    pos, q_body, wings, phase = _pose_and_wings(rng, cfg, s)
    if cfg.instroke_forces:
        _add_instroke(s, phase, loop)
        # Same draws again (phase, tracking noise) on the updated states and inputs.
        rng.bit_generator.state = rng_state
        pos, q_body, wings, phase = _pose_and_wings(rng, cfg, s)
    N = s["t"].size
    valid = _dropouts(rng, cfg, N)
    for arr in (pos, q_body, wings["left"], wings["right"]):
        arr[~valid] = np.nan

    t = s["t"]
    r = s["r"]
    i_esc = first_escape_index(r)
    speed = s["u0"] + s["x_true"][:, 0]
    pitch = s["theta_ref"] + s["x_true"][:, 3]
    segs = np.zeros((0, 2))
    seg_info = []
    if s["seg"] is not None:
        i0, i1 = s["seg"]
        segs = np.array([[t[i0], t[i1 - 1]]])
        dp, ds = segment_deviations(speed, pitch, i0, i1)
        seg_info.append(
            {
                "frames": [i0, i1],
                "wingbeats": float((i1 - i0) / s["fs"] * s["f_wb"]),
                "max_pitch_dev_deg": dp / DEG,
                "max_speed_dev_frac": ds,
            }
        )
    trial_id = f"dhydei-s{int(seed)}-{int(index):03d}"
    params = {
        "generator": "oidviz.synth.dhydei",
        "version": __version__,
        "seed": int(seed),
        "index": int(index),
        "attempt": attempt,
        "wingbeat_hz": s["f_wb"],
        "noise": s["noise"],
        "tracking_noise_scale": cfg.tracking_noise_scale,
        "tracking_noise_rms": {
            "position_m": TRACK_POS_RMS_M,
            "body_roll_pitch_yaw_deg": list(TRACK_BODY_RPY_DEG),
            "wing_stroke_dev_rot_deg": list(TRACK_WING_DEG),
            "tau_body_s": cfg.tracking_tau_body_s,
            "tau_wing_s": TRACK_TAU_WING_S,
            "white_fraction": TRACK_WHITE_FRACTION,
        },
        "escape": s["esc_info"],
        "first_yaw_rate_above_650_s": float(t[i_esc]) if i_esc < N else None,
        "trigger_frame": cfg.trigger_frame,
        "straight_segments_check": seg_info,
        "manoeuvres": s["events"],
        "series_units": {
            "r": "rad/s",
            "heading": "rad",
            "bank": "rad",
            "beta_d": "rad",
            "Phi_d": "rad",
            "wing_phase": "cycles",
            "u_feedforward": "rad",
            "u_motor_noise": "rad",
            "gust": "[m/s^2 on u', m/s^2 on w', rad/s^2 on q'] added to x' = A x + B u",
        },
        "start_position_m": s["pos0"].tolist(),
        "segment_time_convention": "[t of first frame, t of last frame]",
    }
    gt = GroundTruth(
        plant=loop.plant.to_dict(),
        K_true=loop.K,
        Q_true=loop.Q,
        R_true=loop.R,
        x_true=s["x_true"],
        u_true=s["u_true"],
        straight_segments=segs,
        u0=s["u0"],
        theta_ref=s["theta_ref"],
        u_ref=s["u_ref"],
        series={
            "r": r,
            "heading": s["heading"],
            "bank": s["bank"],
            "beta_d": s["beta_d"],
            "Phi_d": s["Phi_d"],
            "wing_phase": phase,
            "u_feedforward": s["u_ff"],
            "u_motor_noise": s["n"],
            "gust": s["gust"],
        },
        params=params,
    )
    notes = f"synthetic D. hydei, u0 = {s['u0'] * 1e3:.0f} mm/s"
    if seg_info:
        wb = seg_info[0]["wingbeats"]
        notes += f"; straight segment {segs[0, 0]:.3f}-{segs[0, 1]:.3f} s ({wb:.0f} wingbeats)"
    else:
        notes += "; no straight segment"
    if s["esc_info"]:
        esc = s["esc_info"]
        notes += (
            f"; escape turn {esc['peak_yaw_rate_deg_s']:+.0f} deg/s at {esc['t_onset_s']:.3f} s"
        )
    else:
        notes += "; no escape"
    return Trial(
        t=t,
        frame_rate=s["fs"],
        position=pos,
        q_body=q_body,
        q_left=wings["left"],
        q_right=wings["right"],
        valid=valid,
        trial_id=trial_id,
        species="Drosophila hydei",
        provenance={
            "generator": "oidviz.synth.generate_dataset",
            "oidviz_version": __version__,
            "seed": int(seed),
            "index": int(index),
            "config": asdict(cfg),
        },
        notes=notes,
        ground_truth=gt,
    )


def generate_dataset(n_trials: int, seed: int, config: SynthConfig | None = None) -> list[Trial]:
    """``n_trials`` trials for ``seed``; exactly ``round(straight_fraction * n)`` are straight.

    (At least one when ``straight_fraction > 0``: see :func:`straight_plan`.)

    Parameters
    ----------
    n_trials : int
        Number of trials (>= 1).
    seed : int
        Dataset seed (non-negative); trial ``i`` is :func:`generate_trial` ``(seed, i)``, so
        a dataset is reproducible and any trial can be regenerated alone.
    config : SynthConfig, optional
        Generator parameters; default :class:`SynthConfig` (the paper's 7500 frames/s,
        5588-frame trials).

    Returns
    -------
    list of Trial
        Trials ``0 .. n_trials - 1``, each with tracked (noisy) poses, ``valid`` mask and
        ``ground_truth`` (true states, inputs, straight segments, generator parameters).

    Raises
    ------
    ValueError
        If ``n_trials < 1`` or ``seed`` is negative.
    """
    cfg = SynthConfig() if config is None else config
    if int(n_trials) < 1:
        raise ValueError(f"n_trials: must be >= 1, got {n_trials}")
    plan = straight_plan(int(n_trials), int(seed), cfg.straight_fraction)
    return [generate_trial(seed, i, cfg, straight=bool(plan[i])) for i in range(int(n_trials))]
