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
from scipy import signal
from scipy.spatial.transform import Rotation

from oidviz import __version__
from oidviz.control import closed_loop, discretize, lqr, simulate
from oidviz.conventions import beta_c_from_stroke_plane
from oidviz.kinematics import BETA_DEFAULT, quat_to_wing_angles, wing_angles_to_quat
from oidviz.noise_model import (  # the tracking-noise model (Fontaine et al. 2009 magnitudes)
    TRACK_BODY_RPY_DEG,
    TRACK_POS_RMS_M,
    TRACK_TAU_BODY_S,
    TRACK_TAU_WING_S,
    TRACK_WHITE_FRACTION,
    TRACK_WING_DEG,
    correlated_error,
)
from oidviz.plants import drosophila_hydei
from oidviz.synth.criteria import (
    first_escape_index,
    segment_deviations,
    segment_is_straight,
    straight_windows,
)
from oidviz.synth.noise import band_limited, raised_cosine_bump
from oidviz.trials import GroundTruth, Trial
from oidviz.wingbeat_reference import (
    IN_PLANE_AMPLITUDE,
    IN_PLANE_OFFSET,
    STROKE_PLANE_PITCH,
    STROKE_PLANE_ROLL,
    reference_wingbeat_in_stroke_plane,
    stroke_modulation,
)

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

Q_TRUE = np.diag([1.8e4, 3.0e4, 0.13, 1.35])
R_TRUE = np.diag([26.0, 257.0, 269.0])
BODY_LENGTH_M = 3.14e-3  # D. hydei, Dickinson lab's body-model analysis code (unpublished)
WINGBEAT_HZ = 188.7  # D. hydei, Dickinson lab's analysis code (unpublished)
BODY_PITCH_DEG = 47.5  # D. hydei free flight, Dickinson lab's analysis code (unpublished)
DEG = math.pi / 180.0

BURN_S = 1.0
MAX_ATTEMPTS = 12


class SynthError(RuntimeError):
    """The generator could not build a trial meeting its design (should not happen)."""


def true_controller(plant=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K_true, Q_TRUE, R_TRUE)`` for the Eq 26 plant (or ``plant``), by :func:`lqr`."""
    plant = drosophila_hydei() if plant is None else plant
    K, _ = lqr(plant.A, plant.B, Q_TRUE, R_TRUE)
    return K, Q_TRUE.copy(), R_TRUE.copy()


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
    """Boolean mask of which trials get a straight segment: ``round(fraction * n)`` of them."""
    k = int(round(fraction * n_trials))
    if fraction > 0 and k == 0 and n_trials > 0:
        k = 1
    rng = np.random.default_rng([int(seed), 0x5EED])
    mask = np.zeros(n_trials, dtype=bool)
    mask[rng.permutation(n_trials)[:k]] = True
    return mask


# -------------------------------------------------------------------------------------------
class _Loop:
    """Closed-loop matrices shared by all trials (computed once)."""

    def __init__(self):
        plant = drosophila_hydei()
        self.plant = plant
        self.K, self.Q, self.R = true_controller(plant)
        self.A_cl = closed_loop(plant.A, plant.B, self.K)
        self.B = plant.B
        self.B_in = np.hstack([plant.B, np.eye(4)[:, :3]])
        self._disc: dict[float, tuple] = {}

    def sim(self, which: str, dt: float, u: np.ndarray) -> np.ndarray:
        """Exact ZOH simulation from x0 = 0 of ``x' = A_cl x + G u`` (G = B_in or B K_true).

        Same maths as :func:`oidviz.control.simulate` (modal form of the discretised loop),
        with the matrix exponential and eigen-decomposition computed once per frame rate.
        """
        if dt not in self._disc:
            Phi, Gam_in = discretize(self.A_cl, self.B_in, dt)
            _, Gam_ref = discretize(self.A_cl, self.B @ self.K, dt)
            lam, V = np.linalg.eig(Phi)
            if np.linalg.cond(V) > 1e8:  # pragma: no cover - the loop has distinct poles
                raise SynthError("closed-loop transition matrix is nearly defective")
            self._disc[dt] = (lam, V, np.linalg.inv(V), {"in": Gam_in, "ref": Gam_ref})
        lam, V, Vinv, gams = self._disc[dt]
        wz = u[:-1] @ (Vinv @ gams[which]).T
        z = np.zeros((u.shape[0], lam.size), dtype=complex)
        for i, li in enumerate(lam):
            z[1:, i] = signal.lfilter([1.0], [1.0, -li], wz[:, i])
        return (z @ V.T).real


_LOOP: _Loop | None = None


def _loop() -> _Loop:
    global _LOOP
    if _LOOP is None:
        _LOOP = _Loop()
    return _LOOP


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


def _event_response(loop: _Loop, t_ext, t0, T, kind):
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


def _simulate_attempt(rng, cfg: SynthConfig, straight: bool, loop: _Loop):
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


def _pose_and_wings(rng, cfg: SynthConfig, s: dict):
    t, fs = s["t"], s["fs"]
    N = t.size
    dt = 1.0 / fs
    x = s["x_true"]
    psi = s["heading"]
    speed = s["u0"] + x[:, 0]
    c, sn = np.cos(psi), np.sin(psi)
    vel = np.column_stack([speed * c - s["v_side"] * sn, speed * sn + s["v_side"] * c, -x[:, 1]])
    pos = s["pos0"] + np.concatenate(
        [np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt, axis=0)]
    )
    pitch = s["theta_ref"] + x[:, 3]
    rot_true = Rotation.from_euler("ZYX", np.column_stack([psi, -pitch, s["bank"]]))

    phase = rng.uniform() + np.cumsum(
        np.full(N, s["f_wb"] * dt) * (1 + 0.005 * band_limited(rng, N, fs, 2.0)[:, 0])
    )
    ref = reference_wingbeat_in_stroke_plane(np.mod(phase, 1.0))
    u_abs = s["u_ref"] + s["u_true"]
    Phi, beta_c, phi_off = u_abs[:, 0], u_abs[:, 1], u_abs[:, 2]

    k = cfg.tracking_noise_scale

    def err(rms, tau):
        # Always draw (then scale), so trials differing only in the noise scale share truth,
        # dropouts and noise realisation.
        return k * correlated_error(rng, N, fs, np.asarray(rms, float), tau, TRACK_WHITE_FRACTION)

    tau_b = cfg.tracking_tau_body_s
    pos_obs = pos + err(np.full(3, TRACK_POS_RMS_M / math.sqrt(3.0)), tau_b)
    e_body = err(np.asarray(TRACK_BODY_RPY_DEG) * DEG, tau_b)
    q_body = (rot_true * Rotation.from_rotvec(e_body)).as_quat(scalar_first=True)
    wings = {}
    for side, sgn in (("left", -1.0), ("right", 1.0)):
        Phi_s = Phi + sgn * s["Phi_d"]
        # Model beta_c is Eq 26's sense (positive = stroke plane tilted forward, X_beta ~ +g);
        # kinematics measures stroke-plane angles nose-up positive (oidviz.conventions.
        # BETA_C_SIGN; WingKinematics.inputs maps them back).
        beta_s = beta_c_from_stroke_plane(beta_c) + sgn * s["beta_d"]
        e_w = err(np.asarray(TRACK_WING_DEG) * DEG, TRACK_TAU_WING_S)
        wings[side] = _compose_wing(ref, Phi_s, beta_s, phi_off, side, e_w)
    return pos_obs, q_body, wings, phase


def _compose_wing(ref, Phi, beta, phi_off, side, angle_error=None) -> np.ndarray:
    """Wing -> body quaternions of the wingbeat whose Sect 4.2 measures are the inputs.

    ``ref`` = (gamma, xi, alpha) of :func:`reference_wingbeat_in_stroke_plane` at each
    frame's phase; ``Phi``, ``phi_off`` the in-plane amplitude and offset and ``beta`` the
    kinematic stroke-plane angle (nose-up positive) to realise, rad, per frame. The in-plane
    stroke is scaled and shifted per Eq 1-2 with the parameters of
    :func:`oidviz.wingbeat_reference.stroke_modulation` and the frame pitched so that the
    least-squares plane sits at ``beta``. ``angle_error`` (N, 3): tracking error added to
    the three angles before composing.
    """
    g_ref, xi, alpha = ref
    Phi_c, off_c, d_pitch = stroke_modulation(Phi, phi_off)
    gamma = off_c + (Phi_c / IN_PLANE_AMPLITUDE) * (g_ref - IN_PLANE_OFFSET)
    if angle_error is not None:
        gamma, xi, alpha = (gamma + angle_error[:, 0], xi + angle_error[:, 1],
                            alpha + angle_error[:, 2])  # fmt: skip
    return wing_angles_to_quat(gamma, xi, alpha, side, beta=beta - d_pitch, roll=STROKE_PLANE_ROLL)


def _add_instroke(s: dict, phase: np.ndarray, loop: _Loop) -> None:
    """Superpose the closed loop's response to the within-wingbeat quasi-steady loads.

    The Eq 26 loop carries the stroke-AVERAGED loads; real bodies also feel the load
    oscillation at the wingbeat frequency and its harmonics (paper Fig 13). We evaluate the
    blade-element model (:func:`oidviz.aero.instroke_forces`, Eq 23–25) frame by frame on this
    trial's true wing motion (the same Eq 1–2 modulation as the stored wings) and body state,
    convert (X, Z, M) to accelerations (mass and I_yy of :class:`oidviz.aero.Morphology`),
    remove their one-wingbeat moving average (the part the linear model already holds), and
    add the closed loop's ZOH response to that zero-mean oscillation to ``x_true``; the
    feedback then acts on it too (``u_true -= K_true x_osc``). One pass: the loads are
    computed from the motion before the oscillation is added (the oscillation changes the
    loads by second-order terms).
    """
    from oidviz.aero import QSModel
    from oidviz.aero.instroke import instroke_forces, longitudinal_body_state, longitudinal_loads
    from oidviz.filters import moving_average

    model = QSModel()
    t, x, fs = s["t"], s["x_true"], s["fs"]
    u_abs = s["u_ref"] + s["u_true"]
    ref = reference_wingbeat_in_stroke_plane(np.mod(phase, 1.0))
    Phi, beta_c, phi_off = u_abs[:, 0], u_abs[:, 1], u_abs[:, 2]
    # the aero module's angles have no stroke-plane roll: the same (symmetric) wing motion as
    # the stored wings, decomposed in the frame of the measured wingbeat's angles
    beta_kin = beta_c_from_stroke_plane(beta_c)  # the map is its own inverse
    q = _compose_wing(ref, Phi, beta_kin, phi_off, "left")
    beta_frame = beta_kin - STROKE_PLANE_PITCH
    phi, th, al = quat_to_wing_angles(q, "left", beta=beta_frame)
    al = np.unwrap(al)
    pitch = s["theta_ref"] + x[:, 3]
    v_b, w_b = longitudinal_body_state(s["u0"] + x[:, 0], x[:, 1], x[:, 2], pitch)
    loads = instroke_forces(t, (v_b, w_b), np.stack([phi, th, al]), beta=beta_frame, model=model)
    X, Z, M = longitudinal_loads(loads, pitch)
    m, Iyy = model.morphology.mass, model.morphology.I_yy
    acc = np.column_stack([X / m, Z / m, M / Iyy])
    acc_osc = acc - moving_average(acc, fs, 1.0 / s["f_wb"], edges="shrink")
    x_osc = simulate(loop.A_cl, np.eye(4)[:, :3], t, acc_osc)
    s["x_true"] = x + x_osc
    s["u_true"] = s["u_true"] - x_osc @ loop.K.T
    s["noise"]["instroke_forces"] = {
        "q_osc_rms_rad_s": float(np.sqrt(np.mean(x_osc[:, 2] ** 2))),
        "accel_osc_rms": np.sqrt(np.mean(acc_osc**2, axis=0)).tolist(),
    }


def _dropouts(rng, cfg: SynthConfig, N: int) -> np.ndarray:
    valid = np.ones(N, dtype=bool)
    n_runs = rng.poisson(cfg.dropout_rate_hz * N / cfg.frame_rate)
    for _ in range(n_runs):
        L = int(rng.integers(3, 41))
        i = int(rng.integers(0, max(N - L, 1)))
        valid[i : i + L] = False
    return valid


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
    straight : bool, optional
        Build a straight segment. Default: a Bernoulli draw with ``config.straight_fraction``
        (use :func:`generate_dataset` for an exact share).

    Returns
    -------
    Trial with ``ground_truth`` set.
    """
    cfg = SynthConfig() if config is None else config
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed, index: must be non-negative, got {seed}, {index}")
    if straight is None:
        straight = bool(
            np.random.default_rng([int(seed), int(index), 0x5EED]).random() < cfg.straight_fraction
        )
    loop = _loop()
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
    """``n_trials`` trials for ``seed``; exactly ``round(straight_fraction * n)`` are straight."""
    cfg = SynthConfig() if config is None else config
    if int(n_trials) < 1:
        raise ValueError(f"n_trials: must be >= 1, got {n_trials}")
    plan = straight_plan(int(n_trials), int(seed), cfg.straight_fraction)
    return [generate_trial(seed, i, cfg, straight=bool(plan[i])) for i in range(int(n_trials))]
