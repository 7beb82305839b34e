"""Stroke-averaged quasi-steady flight model: forces, trim and linearisation (Sect 3.1, 5.1.2).

Stability axes (paper Fig 4; oidviz convention): attached to the body, x_s along the trim
flight velocity (horizontal at trim), z_s down. States ``[u, w, q, theta]``: forward speed
perturbation (m/s), downward speed (m/s, positive DOWN), pitch rate (rad/s, positive nose-up),
body pitch perturbation (rad). Inputs ``[Phi, beta_c, phi_off]`` (rad): stroke amplitude
(Eq 1-2; half peak-to-peak), stroke-plane angle and stroke offset (mid-point), as perturbations
from trim. ``phi_off > 0`` moves the stroke forward.

Sign of beta_c: **Eq 26's beta_c is positive when the stroke plane (and the mean force) tilts
forward**, i.e. nose-down relative to the body: its X_beta = +10.01 ~ +g (the weight-supporting
force tilting forward) and its M_beta < 0 (that force acting above the centre of mass) both say
so. :mod:`oidviz.kinematics` measures the stroke-plane angle ``beta`` the other way (positive
nose-up, default -47.5 deg). Internally (``WingbeatParams.beta``, ``QSModel.beta0``) this module
uses the kinematics convention; the input column is ``beta_c = -(beta - beta_trim)`` so that the
returned B is comparable with Eq 26. Inputs extracted with :mod:`oidviz.kinematics` must be
negated before use with either model.

Equations of motion (small perturbations about level flight at ``u0``)::

    m u'    = X(u0 + u, w, q, wing) - m g theta
    m w'    = Z(u0 + u, w, q, wing) + m g        [+ m u0 q with kinematic_coupling]
    I_yy q' = M(u0 + u, w, q, wing)
    theta'  = q

with X, Z the stroke-averaged aerodynamic forces along x_s, z_s (Eq 23-25 averaged over one
wingbeat, ``F_bar = (1/T) int F dt``, Sect 5.1.2) and M the nose-up pitch moment about the
centre of mass. Aerodynamic forces depend on the body-relative air velocity, so theta enters
through gravity only, which gives Eq 3/26's ``A[0, 3] = -g``, ``A[1, 3] = A[2, 3] = 0``. The
body-axis kinematic term ``u0 q`` in the w equation is left out by default: Eq 26 has
``A[1, 2] = 0.0227`` rather than ``u0 + Z_q / m ~ 0.37``, so the paper left it out too.

Wing motion: the reference wingbeat (:mod:`oidviz.wingbeat_reference`, measured mean wingbeat)
with the stroke rescaled about its mid-point to amplitude Phi and offset phi_off; deviation and
rotation follow the measured profile in phase; both wings move symmetrically.

Trim at u0 (:func:`trim`), mode "full" (default): solved for Phi, beta (stroke-plane angle) and
phi_off so that X = 0, Z = -m g, M = 0 with w = q = 0. Mode "forces": Phi and beta for X = 0,
Z = -m g, with phi_off held at the measured value and the pitch moment left unbalanced.
Held in both: body pitch (47.5 deg, from the Dickinson lab's analysis code, unpublished),
wingbeat frequency, the deviation and rotation profiles, morphology and mass.

Signs against Eq 26 (measured by ``benchmarks/qs_sign_study.py``): "full" gives 10 of the 13
free Eq 3 signs, "forces" 11. None of the sign conventions explains the differences (hinge
height, the beta_c, phi_off and w signs, Phi as amplitude or peak-to-peak, mirrored wingbeat
data and body pitch were all tried; each flip fixes at most one entry and breaks others). The
linearisation point does:

* X_phioff and M_Phi follow the pitch moment left at that point. At M = 0 the stroke sits at
  phi_off ~ 0 and both are small residues (X_phioff = -0.004, M_Phi = -1844 from the
  centre-of-pressure shift alone). Both take Eq 26's sign once phi_off is about 4 deg ahead
  of the moment trim. At the measured offset (14.6 deg ahead, a nose-up moment of
  0.13 mg L_body) they are +0.61 and +5212. Eq 26's M_Phi / M_phioff = 0.53 rad implies
  (M_Phi ~ 2 M0 / Phi) a point about 17 deg ahead, so the paper apparently linearised about
  the measured reference kinematics (Sect 3.1: "the ensemble average of all recorded wing
  kinematics") without balancing the moment.
* Z_u depends on the speed: +0.15 at hover (Eq 26: +0.119), zero at u0 ~ 0.05 m/s, -0.84 at
  0.368 m/s. At speed, the extra dynamic pressure on the forward stroke outweighs the lift lost
  to the inflow through the forward-tilted stroke plane. Only a w-up convention would flip
  Z_u, and Eq 26's Z_Phi < 0 and Z_w < 0 rule that out (w is positive down there, as here).

At the D. hydei defaults (u0 = 0.368 m/s) the measured wingbeat gives 0.85 of body weight, a
backward force of 0.32 mg and a nose-up moment of 0.20 mg L_body; full trim needs
Phi = 69.5 deg (measured 64.0), beta = -68.4 deg (stroke plane tilted 20.9 deg forward of the
measured -47.5) and phi_off = 0.06 deg (measured 14.7).

Linearisation (:func:`linearise`): central differences of (X, Z, M) in (u, w, q, Phi, beta,
phi_off) about the trim, repeated at steps spanning a decade to show step insensitivity.

References
----------
Faruque et al. 2018, Eq 1-3, 23-26; Dickinson, Lehmann & Sane 1999.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import optimize

from oidviz import wingbeat_reference as wb
from oidviz.aero.blade import DEFAULT_BLEND, blade_element_forces
from oidviz.aero.coefficients import DLS1999, AeroCoefficients
from oidviz.aero.morphology import Morphology, wing_strips
from oidviz.conventions import BETA_C_SIGN, INPUT_NAMES, STATE_NAMES
from oidviz.kinematics import BETA_DEFAULT

__all__ = [
    "G",
    "QSModel",
    "WingbeatParams",
    "StrokeAverage",
    "TrimResult",
    "Linearisation",
    "QSPlantResult",
    "reference_params",
    "stroke_averaged",
    "weight_support_ratio",
    "trim",
    "linearise",
    "build_qs_plant",
    "TRIM_MODES",
    "STATE_NAMES",
    "INPUT_NAMES",
    "EQ3_FREE_A",
    "EQ3_FREE_B",
]

G = 9.81  # m/s^2, as in Eq 26
# Free parameters of Eq 3 (Sect 3.3): (X_u, Z_u, Z_w, M_u, M_w, M_q) and
# (X_phi, X_phioff, M_beta, Z_phi, Z_phioff, M_phi, M_phioff), with phi read as the amplitude
# Phi; the printed Eq 3 B matrix places these in columns inconsistent with its own input order,
# so the parameter list (13 names, as the paper counts) is used.
EQ3_FREE_A = {"X_u": (0, 0), "Z_u": (1, 0), "Z_w": (1, 1), "M_u": (2, 0), "M_w": (2, 1),
              "M_q": (2, 2)}  # fmt: skip
EQ3_FREE_B = {"X_Phi": (0, 0), "X_phioff": (0, 2), "M_beta": (2, 1), "Z_Phi": (1, 0),
              "Z_phioff": (1, 2), "M_Phi": (2, 0), "M_phioff": (2, 2)}  # fmt: skip


@dataclass(frozen=True)
class QSModel:
    """Configuration of the quasi-steady model (SI units, rad).

    Attributes
    ----------
    morphology : Morphology
        Body and wing morphology (D. hydei defaults with sources).
    coefficients : AeroCoefficients
        Lift/drag/rotational coefficients (Dickinson et al. 1999).
    rho : float
        Air density, kg/m^3: 1.204 (dry air, 20 C, 101.325 kPa, ideal gas; the ISA sea-level
        value is 1.225).
    f_hz : float
        Wingbeat frequency, Hz: 188.7 (D. hydei, from the Dickinson lab's analysis code,
        unpublished; Faruque et al. 2018 Sect 5.1.2 rounds it to 200 Hz).
    body_pitch : float
        Body pitch at trim (elevation of x_b above x_s), rad: 47.5 deg (free-flight body
        pitch from the Dickinson lab's analysis code, unpublished). Held.
    beta0 : float
        Reference stroke-plane angle relative to the body axis, rad, positive nose-up
        (oidviz.kinematics convention): -47.5 deg (from the Dickinson lab's analysis code,
        unpublished), a horizontal stroke plane at the reference body pitch.
    wingbeat : dict or None
        Fourier coefficients of the reference wing motion in the form of
        :data:`oidviz.wingbeat_reference.COEFFICIENTS` (e.g. a dataset's ensemble average
        fitted with :func:`oidviz.wingbeat_reference.fit_wingbeat`); None uses the measured
        mean wingbeat.
    n_strips : int
        Spanwise blade elements (20 is a common choice in blade-element models).
    n_phases : int
        Uniform phase samples per wingbeat for the stroke average.
    rotational : bool
        Include the rotational force (the paper does not).
    blend : float
        Half-width, rad, of the lift-side blend at 0 and 90 deg angle of attack (see
        :mod:`oidviz.aero.blade`).
    kinematic_coupling : bool
        Add the body-axis term ``u0 q`` to the w equation (not in Eq 26).
    """

    morphology: Morphology = field(default_factory=Morphology)
    coefficients: AeroCoefficients = DLS1999
    rho: float = 1.204
    f_hz: float = 188.7
    body_pitch: float = float(np.deg2rad(47.5))
    beta0: float = BETA_DEFAULT
    wingbeat: dict | None = None
    n_strips: int = 20
    n_phases: int = 200
    rotational: bool = False
    blend: float = float(DEFAULT_BLEND)
    kinematic_coupling: bool = False

    def __post_init__(self) -> None:
        for name in ("rho", "f_hz"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"QSModel.{name}: must be positive and finite, got {v}")
        if int(self.n_strips) < 1:
            raise ValueError(f"QSModel.n_strips: must be >= 1, got {self.n_strips}")
        if int(self.n_phases) < 8:
            raise ValueError(f"QSModel.n_phases: must be >= 8, got {self.n_phases}")
        if not 0 <= float(self.blend) < np.pi / 4:
            raise ValueError(f"QSModel.blend: must lie in [0, pi/4), got {self.blend}")
        if self.wingbeat is not None:
            for k in ("phi", "theta", "alpha"):
                if k not in self.wingbeat or not {"a0", "a", "b"} <= set(self.wingbeat[k]):
                    raise ValueError(f"QSModel.wingbeat: needs '{k}' with keys a0, a, b")

    def coefficients_of(self, name: str) -> tuple[float, np.ndarray, np.ndarray]:
        """Fourier coefficients of one wing angle of the model's reference wingbeat.

        Parameters
        ----------
        name : {"phi", "theta", "alpha"}
            Stroke, deviation or rotation angle (:mod:`oidviz.kinematics.conventions`).

        Returns
        -------
        a0 : float
            Mean of the angle over the wingbeat, rad.
        a, b : ndarray, shape (n_harmonics,)
            Cosine and sine coefficients of harmonics 1..n, rad, in the phase (0 to 1 per
            wingbeat) of :func:`oidviz.wingbeat_reference.fourier_eval`. From
            :attr:`wingbeat`, or :data:`oidviz.wingbeat_reference.COEFFICIENTS` when None.

        Raises
        ------
        KeyError
            If ``name`` is not one of the three angles.
        """
        c = (self.wingbeat or wb.COEFFICIENTS)[name]
        return float(c["a0"]), np.asarray(c["a"], float), np.asarray(c["b"], float)

    def parameters(self) -> dict:
        """Every parameter of the model as plain numbers (for ``LinearPlant.source``).

        Returns
        -------
        dict
            JSON-serialisable: the morphology (:meth:`Morphology.to_dict`), the aerodynamic
            coefficients, ``rho`` (kg/m^3), ``f_hz`` (Hz), ``body_pitch_deg`` and
            ``beta0_deg`` (degrees, for reading), the blade-element options, and a
            ``*_source`` note for each default.
        """
        return {
            "morphology": self.morphology.to_dict(),
            "coefficients": asdict(self.coefficients),
            "rho": self.rho,
            "rho_source": "dry air at 20 C, 101.325 kPa (ideal gas)",
            "f_hz": self.f_hz,
            "f_hz_source": "D. hydei wingbeat frequency, Dickinson lab analysis code (unpublished)",
            "body_pitch_deg": float(np.rad2deg(self.body_pitch)),
            "body_pitch_source": "D. hydei free-flight body pitch, Dickinson lab analysis code "
            "(unpublished); held at trim",
            "beta0_deg": float(np.rad2deg(self.beta0)),
            "beta0_source": "stroke plane -47.5 deg from the body axis (nose-up +), Dickinson "
            "lab analysis code (unpublished)",
            "beta_c_sign": "Eq 26 sense: beta_c > 0 tilts the stroke plane forward (nose-down), "
            "= -(beta - beta_trim) in the oidviz.kinematics convention",
            "wingbeat": "oidviz.wingbeat_reference.COEFFICIENTS (steady-wingbeat.csv, "
            "Dickinson lab)"
            if self.wingbeat is None
            else "user-supplied Fourier coefficients",
            "n_strips": int(self.n_strips),
            "n_phases": int(self.n_phases),
            "rotational": bool(self.rotational),
            "blend_deg": float(np.rad2deg(self.blend)),
            "kinematic_coupling": bool(self.kinematic_coupling),
        }


@dataclass(frozen=True)
class WingbeatParams:
    """Gross wingstroke parameters (Eq 1-2), rad: amplitude Phi (half peak-to-peak),
    stroke-plane angle beta (relative to the body axis, positive nose-up as in
    :mod:`oidviz.kinematics`) and stroke offset phi_off (mid-point)."""

    Phi: float
    beta: float
    phi_off: float

    def as_array(self) -> np.ndarray:
        """The parameters as a vector.

        Returns
        -------
        ndarray, shape (3,)
            ``[Phi, beta, phi_off]``, rad, with ``beta`` in the kinematics convention
            (relative to the body axis, positive nose-up), not Eq 26's ``beta_c``.
        """
        return np.array([self.Phi, self.beta, self.phi_off])


def _stroke_summary(model: QSModel) -> tuple[float, float]:
    p = np.arange(4096) / 4096
    phi = wb.fourier_eval(p, *model.coefficients_of("phi"))
    lo, hi = float(phi.min()), float(phi.max())
    return 0.5 * (hi - lo), 0.5 * (hi + lo)


def reference_params(model: QSModel) -> WingbeatParams:
    """The reference (measured) Phi and phi_off of the model's wingbeat, with ``beta0``.

    Parameters
    ----------
    model : QSModel
        Supplies the reference wingbeat (:meth:`QSModel.coefficients_of`) and ``beta0``.

    Returns
    -------
    WingbeatParams
        ``Phi``: half the peak-to-peak of the stroke angle over the wingbeat (sampled at 4096
        phases), rad; ``phi_off``: the mid-point of its extremes, rad; ``beta``:
        ``model.beta0``, rad (kinematics convention). These are the stroke-angle extremes in
        the reference stroke plane, not the in-plane values of the least-squares plane.
    """
    amp, off = _stroke_summary(model)
    return WingbeatParams(Phi=amp, beta=model.beta0, phi_off=off)


class _Evaluator:
    """Caches the phase grid, reference angles and strips of a model."""

    def __init__(self, model: QSModel):
        self.model = model
        self.strips = wing_strips(model.morphology, model.n_strips)
        p = np.arange(model.n_phases) / model.n_phases
        f = model.f_hz
        self.phi_ref = wb.fourier_eval(p, *model.coefficients_of("phi"))
        self.dphi_ref = f * wb.fourier_derivative(p, *model.coefficients_of("phi"))
        self.theta = wb.fourier_eval(p, *model.coefficients_of("theta"))
        self.dtheta = f * wb.fourier_derivative(p, *model.coefficients_of("theta"))
        self.alpha = wb.fourier_eval(p, *model.coefficients_of("alpha"))
        self.dalpha = f * wb.fourier_derivative(p, *model.coefficients_of("alpha"))
        self.amp_ref, self.off_ref = _stroke_summary(model)

    def forces(self, U: float, W: float, q: float, wp: np.ndarray, about=None) -> np.ndarray:
        """Stroke-averaged (X, Z, M) in stability axes; M about ``about`` (body frame, m)."""
        m = self.model
        Phi, beta, phi_off = wp
        gain = Phi / self.amp_ref
        phi = phi_off + gain * (self.phi_ref - self.off_ref)
        dphi = gain * self.dphi_ref
        chi = m.body_pitch
        cx, sx = np.cos(chi), np.sin(chi)
        # air-relative CoM velocity (X fwd, Z up in stability axes) -> body frame
        V = np.array([U, 0.0, -W])
        v_b = np.array([V[0] * cx + V[2] * sx, 0.0, -V[0] * sx + V[2] * cx])
        w_b = np.array([0.0, -q, 0.0])  # nose-up pitch is about -y_b
        F = np.zeros(3)
        Mo = np.zeros(3)
        for side in (1, -1):
            r = blade_element_forces(
                (phi, self.theta, self.alpha),
                (dphi, self.dtheta, self.dalpha),
                v_b,
                w_b,
                side=side,
                beta=beta,
                morph=m.morphology,
                strips=self.strips,
                coeffs=m.coefficients,
                rho=m.rho,
                rotational=m.rotational,
                blend=m.blend,
            )
            f_mean = r.force.mean(axis=0)
            F += f_mean
            Mo += r.moment.mean(axis=0)
        if about is not None:
            Mo = Mo - np.cross(np.asarray(about, float), F)
        X = F[0] * cx - F[2] * sx
        Z_up = F[0] * sx + F[2] * cx
        return np.array([X, -Z_up, -Mo[1]])


@dataclass(frozen=True)
class StrokeAverage:
    """Wingbeat-averaged aerodynamic loads.

    Attributes
    ----------
    X, Z : float
        Force along x_s (forward) and z_s (down), N.
    M : float
        Pitch moment, nose-up positive, N m (about the centre of mass unless stated).
    weight : float
        Body weight m g, N.
    """

    X: float
    Z: float
    M: float
    weight: float

    @property
    def vertical_over_weight(self) -> float:
        """Upward force over body weight (-Z / m g)."""
        return -self.Z / self.weight


def stroke_averaged(
    model: QSModel,
    u: float,
    w: float = 0.0,
    q: float = 0.0,
    params: WingbeatParams | None = None,
    *,
    about: np.ndarray | None = None,
) -> StrokeAverage:
    """Stroke-averaged X, Z, M for a body state and wing motion (Sect 5.1.2).

    Parameters
    ----------
    model : QSModel
        Morphology, coefficients, body pitch and reference wingbeat of the model.
    u, w : float
        Air-relative velocity of the centre of mass along x_s (forward) and z_s (down), m/s.
    q : float
        Pitch rate, rad/s, nose-up.
    params : WingbeatParams, optional
        Stroke parameters (default :func:`reference_params`).
    about : array_like (3,), optional
        Moment reference point in the body frame, m (default: centre of mass). E.g.
        ``model.morphology.hinge_position(1) * [1, 0, 1]`` is on the hinge line.

    Returns
    -------
    StrokeAverage
        Wingbeat-averaged X (forward) and Z (down) forces along the stability axes, N, the
        nose-up pitch moment about ``about``, N m, and the body weight, N.
    """
    ev = _Evaluator(model)
    wp = (params or reference_params(model)).as_array()
    X, Z, M = ev.forces(float(u), float(w), float(q), wp, about=about)
    return StrokeAverage(X=float(X), Z=float(Z), M=float(M), weight=model.morphology.weight)


def weight_support_ratio(model: QSModel, u0: float = 0.368) -> float:
    """Mean vertical force over body weight at the reference kinematics, level flight at u0.

    Parameters
    ----------
    model : QSModel
        The quasi-steady model; its reference wingbeat (:func:`reference_params`) and body
        pitch are used, untrimmed.
    u0 : float
        Forward air speed along x_s, m/s (default 0.368), with ``w = q = 0``.

    Returns
    -------
    float
        Stroke-averaged upward force divided by ``m g`` (1 = the weight is supported;
        about 0.85 at the *D. hydei* defaults).
    """
    return stroke_averaged(model, u0).vertical_over_weight


@dataclass(frozen=True)
class TrimResult:
    """Trim for steady level flight.

    Attributes
    ----------
    status : str
        "ok" or "failed".
    reason : str
        Why it failed (empty when ok).
    params : WingbeatParams
        Solved Phi, beta, phi_off (rad).
    residual : ndarray, shape (3,)
        (X / mg, (Z + mg) / mg, M / (mg L_body)) at the solution.
    u0 : float
        Trim speed, m/s.
    solved, held : tuple of str
        Which quantities were solved for and which were held.
    n_evaluations : int
        Stroke-average evaluations used.
    """

    status: str
    reason: str
    params: WingbeatParams
    residual: np.ndarray
    u0: float
    solved: tuple[str, ...] = ("Phi", "beta", "phi_off")
    held: tuple[str, ...] = (
        "body_pitch", "f_hz", "deviation profile", "rotation profile", "w = 0", "q = 0",
        "morphology", "mass",
    )  # fmt: skip
    n_evaluations: int = 0


TRIM_MODES = ("full", "forces")


def trim(
    model: QSModel, u0: float = 0.368, *, mode: str = "full", tol: float = 1e-10
) -> TrimResult:
    """Trim for level flight at forward speed ``u0``.

    Parameters
    ----------
    model : QSModel
        The quasi-steady model; its reference wingbeat gives the starting point and the
        held phi_off of mode "forces".
    u0 : float
        Forward speed, m/s (>= 0).
    mode : {"full", "forces"}
        "full": solve Phi, beta, phi_off for X = 0, Z = -m g, M = 0 (an equilibrium).
        "forces": solve Phi, beta for X = 0, Z = -m g; phi_off is held at the measured value
        and the pitch moment is left unbalanced (reported in ``residual[2]``).
    tol : float
        Tolerance on the non-dimensional residual of the solved equations.

    Returns
    -------
    TrimResult
        ``status == "failed"`` with a reason when the solver does not converge or the solution
        is outside physical bounds (0 < Phi < 90 deg, |phi_off| < 90 deg).
    """
    u0 = float(u0)
    if not np.isfinite(u0) or u0 < 0:
        raise ValueError(f"u0: must be a finite forward speed >= 0, got {u0}")
    if mode not in TRIM_MODES:
        raise ValueError(f"mode: must be one of {TRIM_MODES}, got {mode!r}")
    ev = _Evaluator(model)
    mg = model.morphology.weight
    L = model.morphology.body_length
    scale = np.array([mg, mg, mg * L])
    count = [0]
    x_ref = reference_params(model).as_array()
    k = 3 if mode == "full" else 2

    def full(xs):
        x = x_ref.copy()
        x[:k] = xs
        return x

    def resid_all(xs):
        count[0] += 1
        X, Z, M = ev.forces(u0, 0.0, 0.0, full(xs))
        return np.array([X, Z + mg, M]) / scale

    sol = optimize.root(lambda xs: resid_all(xs)[:k], x_ref[:k], method="hybr",
                        options={"xtol": 1e-12})  # fmt: skip
    r = resid_all(sol.x)
    wp = WingbeatParams(*map(float, full(sol.x)))
    status, reason = "ok", ""
    if not np.all(np.isfinite(r)) or np.max(np.abs(r[:k])) > max(tol, 1e-8):
        status, reason = "failed", f"trim did not converge: {sol.message} (residual {r})"
    elif not (0 < wp.Phi < np.pi / 2 and abs(wp.phi_off) < np.pi / 2):
        status, reason = "failed", f"trim outside physical bounds: {wp}"
    solved = ("Phi", "beta", "phi_off")[:k]
    held = (("phi_off (measured)",) if k == 2 else ()) + TrimResult.held
    return TrimResult(status=status, reason=reason, params=wp, residual=r, u0=u0,
                      solved=solved, held=held, n_evaluations=count[0])  # fmt: skip


@dataclass(frozen=True)
class Linearisation:
    """Small-perturbation model ``x' = A x + B u`` and its step-size study.

    Attributes
    ----------
    A : ndarray, shape (4, 4)
        States [u, w, q, theta].
    B : ndarray, shape (4, 3)
        Inputs [Phi, beta_c, phi_off].
    steps : ndarray, shape (k,)
        Relative step factors used (the base steps times these).
    base_steps : ndarray, shape (6,)
        Base steps for (u, w, q, Phi, beta, phi_off) in m/s, m/s, rad/s, rad, rad, rad.
    A_by_step, B_by_step : ndarray, shape (k, 4, 4) / (k, 4, 3)
        The matrices at each step.
    max_rel_change : float
        Largest relative change of any aerodynamic entry across the steps.
    rel_change_A, rel_change_B : ndarray
        Per-entry max relative change across the steps (0 for structural entries).
    """

    A: np.ndarray
    B: np.ndarray
    steps: np.ndarray
    base_steps: np.ndarray
    A_by_step: np.ndarray
    B_by_step: np.ndarray
    max_rel_change: float
    rel_change_A: np.ndarray
    rel_change_B: np.ndarray


BASE_STEPS = np.array([1e-4, 1e-4, 1e-2, 1e-5, 1e-5, 1e-5])  # u, w (m/s), q (rad/s), angles


def linearise(
    model: QSModel,
    u0: float,
    params: WingbeatParams,
    *,
    steps: tuple[float, ...] = (0.1, 0.316, 1.0),
    base_steps: np.ndarray = BASE_STEPS,
) -> Linearisation:
    """Central-difference Jacobian of the stroke-averaged dynamics about (u0, params).

    The Jacobian is evaluated once per factor in ``steps`` (default a decade, 0.1x to 1x the
    base steps); ``A``/``B`` are those at the middle factor.

    Parameters
    ----------
    model : QSModel
        The quasi-steady model (mass and ``I_yy`` scale the forces and moment).
    u0 : float
        Forward air speed of the linearisation point, m/s (``w = q = 0`` there).
    params : WingbeatParams
        Wing parameters of the linearisation point (usually ``trim(...).params``), rad,
        ``beta`` in the kinematics convention.
    steps : tuple of float
        Factors on ``base_steps``, one Jacobian per factor; the middle one (by index) gives
        ``A`` and ``B``, the spread across them the step sensitivity.
    base_steps : array_like, shape (6,)
        Finite-difference half-steps for ``(u, w, q, Phi, beta, phi_off)``: m/s, m/s,
        rad/s, rad, rad, rad (default ``1e-4, 1e-4, 1e-2, 1e-5, 1e-5, 1e-5``).

    Returns
    -------
    Linearisation
        ``A`` (4, 4) with states ``[u, w, q, theta]`` and the structural entries
        ``A[0, 3] = -g``, ``A[3, 2] = 1`` (plus ``u0`` in ``A[1, 2]`` with
        ``kinematic_coupling``); ``B`` (4, 3) with inputs ``[Phi, beta_c, phi_off]``, the
        beta column sign-flipped to Eq 26's forward-tilt ``beta_c``
        (:data:`oidviz.conventions.BETA_C_SIGN`); the matrices at every step and their
        relative spread.
    """
    ev = _Evaluator(model)
    m, Iyy = model.morphology.mass, model.morphology.I_yy
    x0 = np.array([u0, 0.0, 0.0, *params.as_array()])
    base_steps = np.asarray(base_steps, float)
    As, Bs = [], []
    for k in steps:
        J = np.empty((3, 6))
        for j in range(6):
            h = base_steps[j] * k
            xp, xm = x0.copy(), x0.copy()
            xp[j] += h
            xm[j] -= h
            J[:, j] = (ev.forces(xp[0], xp[1], xp[2], xp[3:]) -
                       ev.forces(xm[0], xm[1], xm[2], xm[3:])) / (2 * h)  # fmt: skip
        J = J / np.array([m, m, Iyy])[:, None]
        A = np.zeros((4, 4))
        A[:3, :3] = J[:, :3]
        A[0, 3] = -G
        A[3, 2] = 1.0
        if model.kinematic_coupling:
            A[1, 2] += u0
        B = np.zeros((4, 3))
        B[:3, :] = J[:, 3:]
        B[:3, 1] *= BETA_C_SIGN  # beta_c = -(beta - beta_trim): Eq 26's forward-tilt sense
        As.append(A)
        Bs.append(B)
    As, Bs = np.array(As), np.array(Bs)
    mid = len(steps) // 2

    def rel(M):
        ref = np.abs(M[mid])
        spread = M.max(axis=0) - M.min(axis=0)
        return np.where(ref > 0, spread / np.where(ref > 0, ref, 1.0), 0.0)

    rA, rB = rel(As), rel(Bs)
    rA[0, 3] = rA[3, 2] = 0.0
    return Linearisation(
        A=As[mid], B=Bs[mid], steps=np.asarray(steps, float), base_steps=base_steps,
        A_by_step=As, B_by_step=Bs, max_rel_change=float(max(rA.max(), rB.max())),
        rel_change_A=rA, rel_change_B=rB,
    )  # fmt: skip


@dataclass(frozen=True)
class QSPlantResult:
    """The open-loop model built from the quasi-steady wing model.

    Attributes
    ----------
    status, reason : str
        "ok", or "failed" with the failing stage (trim) and why.
    A, B : ndarray
        Eq 3-structured model (states [u, w, q, theta], inputs [Phi, beta_c, phi_off]).
    eigenvalues : ndarray, shape (4,), complex
        Open-loop eigenvalues of A.
    trim : TrimResult
    linearisation : Linearisation
    weight_support_ratio : float
        Mean vertical force / weight at the reference (untrimmed) kinematics at u0.
    u0 : float
    parameters : dict
        Every model parameter (SI) with sources.
    build_seconds : float
        Wall time of the build.
    """

    status: str
    reason: str
    A: np.ndarray
    B: np.ndarray
    eigenvalues: np.ndarray
    trim: TrimResult
    linearisation: Linearisation
    weight_support_ratio: float
    u0: float
    parameters: dict
    build_seconds: float


def build_qs_plant(
    model: QSModel | None = None, u0: float = 0.368, *, trim_mode: str = "full"
) -> QSPlantResult:
    """Trim at ``u0`` (:func:`trim`, ``trim_mode``) and linearise: the counterpart of Eq 26.

    Parameters
    ----------
    model : QSModel, optional
        The quasi-steady model; default :class:`QSModel` (*D. hydei*).
    u0 : float
        Trim forward speed, m/s (default 0.368).
    trim_mode : {"full", "forces"}
        "full": trim X, Z and M with Phi, beta, phi_off; "forces": trim X and Z with Phi and
        beta, phi_off held at the measured value (see :func:`trim`).

    Returns
    -------
    QSPlantResult
        ``A`` (4, 4) and ``B`` (4, 3) in Eq 26's states, inputs, units and signs, their
        eigenvalues (1/s), the trim and linearisation details, the untrimmed weight support
        ratio at ``u0``, every parameter with its source, and ``status`` "failed" (with the
        matrices still computed about the unconverged point) when the trim fails.

    Raises
    ------
    ValueError
        Invalid ``u0`` or ``trim_mode``.
    """
    t0 = time.perf_counter()
    model = model or QSModel()
    ratio = weight_support_ratio(model, u0)
    tr = trim(model, u0, mode=trim_mode)
    lin = linearise(model, u0, tr.params)
    params = model.parameters()
    params["u0"] = float(u0)
    params["trim"] = {
        "status": tr.status,
        "mode": trim_mode,
        "Phi_deg": float(np.rad2deg(tr.params.Phi)),
        "beta_deg": float(np.rad2deg(tr.params.beta)),
        "beta_convention": "relative to the body axis, positive nose-up (oidviz.kinematics)",
        "phi_off_deg": float(np.rad2deg(tr.params.phi_off)),
        "solved": list(tr.solved),
        "held": list(tr.held),
        "residual": tr.residual.tolist(),
    }
    params["linearisation"] = {
        "method": "central differences",
        "base_steps": lin.base_steps.tolist(),
        "step_factors": lin.steps.tolist(),
        "max_rel_change": lin.max_rel_change,
    }
    return QSPlantResult(
        status=tr.status, reason=tr.reason, A=lin.A, B=lin.B,
        eigenvalues=np.linalg.eigvals(lin.A), trim=tr, linearisation=lin,
        weight_support_ratio=ratio, u0=float(u0), parameters=params,
        build_seconds=time.perf_counter() - t0,
    )  # fmt: skip
