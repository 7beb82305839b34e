"""The structured closed-loop model: LQR in the log-weights and the augmented noise model.

References
----------
Kleinman D. L. (1968), "On an iterative technique for Riccati equation computations",
IEEE TAC 13:114 (the Lyapunov form of the Riccati derivative).
Van Loan C. F. (1978), "Computing integrals involving the matrix exponential", IEEE TAC 23.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike
from scipy import optimize

from oidviz.control import LQRError, lqr
from oidviz.inverse import _lqr_fast

#: Names of the noise parameters (log standard deviations), in parameter order.
NOISE_NAMES = (
    "motor_Phi",
    "motor_beta_c",
    "motor_phi_off",
    "gust_u",
    "gust_w",
    "gust_q",
    "track_pos",
    "track_theta",
    "input_Phi",
    "input_beta_c",
    "input_phi_off",
)
N_WEIGHTS = 6  # log Q (4) + log R (2 free; Σ log R = 0)
N_NOISE = len(NOISE_NAMES)

#: Spectral corners estimated with the noise levels (log Hz), in parameter order.
CORNER_NAMES = ("motor_lowpass_hz", "motor_highpass_hz", "gust_lowpass_hz")


@dataclass(frozen=True)
class NoiseShape:
    """Spectral shapes of the unmeasured excitations and of the tracking error.

    Attributes
    ----------
    motor_lowpass_hz, motor_highpass_hz : float
        Corners of the motor noise on each input (2nd-order Butterworth low-pass, then a
        1st-order high-pass): flies change their kinematics stroke by stroke, below half the
        wingbeat frequency.
    gust_lowpass_hz : float
        Corner of the 2nd-order Butterworth low-pass of the gust accelerations on u', w', q'.
    tau_track_s : float
        Correlation time of the body position and pitch tracking errors, s.
    white_floor : float
        White measurement noise on the pose channels, as a fraction of their correlated
        tracking-error SD (keeps the innovation covariance regular).
    """

    motor_lowpass_hz: float = 60.0
    motor_highpass_hz: float = 10.0
    gust_lowpass_hz: float = 5.0
    tau_track_s: float = 0.025
    white_floor: float = 0.05

    def __post_init__(self) -> None:
        for name in ("motor_lowpass_hz", "motor_highpass_hz", "gust_lowpass_hz", "tau_track_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
        if not (0 < self.white_floor < 1):
            raise ValueError(f"white_floor: must lie in (0, 1), got {self.white_floor!r}")


# -------------------------------------------------------------------------------------------
# LQR in the log-weights, with its exact gradient
# -------------------------------------------------------------------------------------------


def weights_from_theta(theta_w: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``(Q, R)`` from the six log-weights ``[log Q_11..Q_44, log R_11, log R_22]``.

    ``log R_33 = −log R_11 − log R_22`` fixes the scale (LQR gains are scale-free).

    Parameters
    ----------
    theta_w : array_like, shape (6,)
        Natural logs of the diagonal state weights (u, w, q, θ) and of the first two input
        weights (Φ, β_c).

    Returns
    -------
    Q : ndarray, shape (4, 4)
        Diagonal state weight.
    R : ndarray, shape (3, 3)
        Diagonal input weight with ``det R = 1``.
    """
    a = np.asarray(theta_w, float)
    if a.shape != (N_WEIGHTS,):
        raise ValueError(f"theta_w: expected 6 log-weights, got shape {a.shape}")
    b = np.array([a[4], a[5], -a[4] - a[5]])
    return np.diag(np.exp(a[:4])), np.diag(np.exp(b))


def _dR_basis() -> np.ndarray:
    # d log R / d theta_w[4:6]
    return np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])


def lqr_gain_gradient(
    A: ArrayLike, B: ArrayLike, theta_w: ArrayLike
) -> tuple[np.ndarray, np.ndarray]:
    """LQR gain ``K(θ)`` and its exact derivatives with respect to the log-weights.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Open-loop state matrix (SI units, Eq 26 layout).
    B : array_like, shape (n, p)
        Input matrix.
    theta_w : array_like, shape (6,)
        Log-weights (:func:`weights_from_theta`); the plant must have n = 4, p = 3.

    Returns
    -------
    K : ndarray, shape (p, n)
        The LQR gain, ``u = −K x``.
    dK : ndarray, shape (6, p, n)
        ``∂K/∂θ_i``.

    Notes
    -----
    With ``P`` the stabilising Riccati solution and ``A_cl = A − BK``, differentiating
    ``AᵀP + PA − PBR⁻¹BᵀP + Q = 0`` gives the Lyapunov equation
    ``A_clᵀ dP + dP A_cl = −(dQ + Kᵀ dR K)`` and ``dK = R⁻¹(Bᵀ dP − dR K)``
    (Kleinman 1968, IEEE TAC 13:114). One Lyapunov solve per parameter, all from one Schur
    eigendecomposition of ``A_cl``.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    Q, R = weights_from_theta(theta_w)
    K = lqr_gain(A, B, Q, R)
    n, p = B.shape
    A_cl = A - B @ K
    q = np.diag(Q)
    r = np.diag(R)
    rhs = []
    for i in range(n):
        dQ = np.zeros((n, n))
        dQ[i, i] = q[i]
        rhs.append(dQ)
    dlogr = _dR_basis()
    dRs = []
    for k in range(2):
        dR = np.diag(r * dlogr[k])
        dRs.append(dR)
        rhs.append(K.T @ dR @ K)
    dK = np.empty((N_WEIGHTS, p, n))
    Rinv = 1.0 / r
    # All six Lyapunov equations in the eigenbasis of A_cl (stable, so λ_i + λ_j ≠ 0):
    # with A_cl = V Λ V⁻¹, A_clᵀ X + X A_cl = −C becomes X̃_ij (λ_i + λ_j) = −C̃_ij.
    lam, V = np.linalg.eig(A_cl)
    if np.linalg.cond(V) < 1e10:
        Vi = np.linalg.inv(V)
        den = lam[:, None] + lam[None, :]
        Cs = np.stack(rhs)
        X = -(V.T @ Cs @ V) / den
        dPs = np.real(Vi.T @ X @ Vi)
    else:  # pragma: no cover - defective closed loop
        dPs = np.stack([sla.solve_continuous_lyapunov(A_cl.T, -C) for C in rhs])
    for i in range(N_WEIGHTS):
        dP = 0.5 * (dPs[i] + dPs[i].T)
        dR = np.zeros((p, p)) if i < n else dRs[i - n]
        dK[i] = Rinv[:, None] * (B.T @ dP - dR @ K)
    return K, dK


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """LQR gain from the stable invariant subspace of the Hamiltonian (Laub 1979).

    An eigendecomposition instead of scipy's QZ-based Riccati solver: the same gain for
    these small systems at a fraction of the cost (the estimator solves thousands). Falls
    back to :func:`oidviz.control.lqr` (with its checks) when the subspace is ill-posed.

    Parameters
    ----------
    A, B : ndarray, shapes (n, n) and (n, p)
        Open-loop plant.
    Q, R : ndarray, shapes (n, n) and (p, p)
        State weight (Q ⪰ 0) and input weight (R ≻ 0).

    Returns
    -------
    ndarray, shape (p, n)
        The stabilising gain, ``u = −K x``.

    Raises
    ------
    oidviz.control.LQRError
        No stabilising solution (from the fallback's checks).
    """
    try:
        K = _lqr_fast(A, B, Q, R)
        if np.all(np.isfinite(K)) and np.all(np.linalg.eigvals(A - B @ K).real < 0):
            return K
    except np.linalg.LinAlgError:
        pass
    return lqr(A, B, Q, R)[0]


def lqr_gains_batch(A: ArrayLike, B: ArrayLike, thetas: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """LQR gains for many log-weight vectors at once (stable subspace of the Hamiltonian).

    One batched eigendecomposition of the ``2n × 2n`` Hamiltonians (Laub 1979) instead of a
    Riccati solve per vector; used to push samples of θ through ``K(θ)``.

    Parameters
    ----------
    A, B : array_like, shapes (4, 4) and (4, 3)
        Open-loop plant.
    thetas : array_like, shape (m, 6)
        Log-weights (:func:`weights_from_theta` layout), one row per gain.

    Returns
    -------
    K : ndarray, shape (m, 3, 4)
        Gains (NaN where no stabilising gain was found).
    ok : ndarray of bool, shape (m,)
        Rows with a finite, stabilising gain.
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    th = np.atleast_2d(np.asarray(thetas, float))
    n, p = B.shape
    m = th.shape[0]
    with np.errstate(over="ignore"):
        q = np.exp(th[:, :4])
        r = np.exp(np.column_stack([th[:, 4], th[:, 5], -th[:, 4] - th[:, 5]]))
    H = np.zeros((m, 2 * n, 2 * n))
    H[:, :n, :n] = A
    H[:, :n, n:] = -np.einsum("ij,mj,kj->mik", B, 1.0 / r, B)
    H[:, n:, :n][:, np.arange(n), np.arange(n)] = -q
    H[:, n:, n:] = -A.T
    finite = np.all(np.isfinite(H), axis=(1, 2))
    H[~finite] = np.diag(np.r_[-np.ones(n), np.ones(n)])  # placeholder, reported not ok
    w, V = np.linalg.eig(H)
    order = np.argsort(w.real, axis=1)[:, :n]
    stable_count = np.sum(w.real < 0, axis=1)
    U = np.take_along_axis(V, order[:, None, :], axis=2)  # (m, 2n, n)
    with np.errstate(all="ignore"):
        try:
            P = np.linalg.solve(np.swapaxes(U[:, :n], 1, 2), np.swapaxes(U[:, n:], 1, 2))
        except np.linalg.LinAlgError:
            P = np.stack([_solve_or_nan(U[i, :n], U[i, n:]) for i in range(m)])
        P = np.swapaxes(P, 1, 2).real
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
        K = (B.T @ P) / r[:, :, None]
        ok = finite & (stable_count == n) & np.all(np.isfinite(K), axis=(1, 2))
        eig_cl = np.linalg.eigvals(np.where(ok[:, None, None], A - B @ K, -np.eye(n)))
    ok &= np.all(eig_cl.real < 0, axis=1)
    K[~ok] = np.nan
    return K, ok


def _solve_or_nan(U1: np.ndarray, U2: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(U1.T, U2.T)
    except np.linalg.LinAlgError:
        return np.full((U1.shape[1], U1.shape[1]), np.nan)


def nearest_lqr_theta(
    A: ArrayLike, B: ArrayLike, K_target: ArrayLike, theta0: ArrayLike, max_nfev: int = 60
) -> np.ndarray:
    """Log-weights whose LQR gain is nearest ``K_target`` (column-balanced Frobenius norm).

    Gauss–Newton (trust region) with the exact Jacobian of :func:`lqr_gain_gradient`; a
    starting point for the likelihood, not an estimate.

    Parameters
    ----------
    A, B : array_like, shapes (4, 4) and (4, 3)
        Open-loop plant.
    K_target : array_like, shape (3, 4)
        The gain to approach, e.g. a direct regression's K̂ (need not be an LQR gain).
    theta0 : array_like, shape (6,)
        Starting log-weights; each may move at most 25 (natural-log units) from it.
    max_nfev : int
        Residual evaluations of the least-squares search.

    Returns
    -------
    ndarray, shape (6,)
        The log-weights found (:func:`weights_from_theta` layout).
    """
    K_target = np.asarray(K_target, float)
    col = np.linalg.norm(K_target, axis=0)
    col = np.where(col > 0, col, 1.0)

    last: list = [None, None]  # (θ, (K, dK) or None): the Jacobian is asked at the last θ

    def gain(th):
        if last[0] is None or not np.array_equal(last[0], th):
            try:
                out = lqr_gain_gradient(A, B, th)
            except (LQRError, np.linalg.LinAlgError, ValueError):
                out = None
            last[:] = [np.array(th, copy=True), out]
        return last[1]

    def res(th):
        g = gain(th)
        return np.full(K_target.size, 1e3) if g is None else ((g[0] - K_target) / col).ravel()

    def jac(th):
        g = gain(th)
        if g is None:
            return np.zeros((K_target.size, N_WEIGHTS))
        return (g[1] / col).reshape(N_WEIGHTS, -1).T

    th0 = np.asarray(theta0, float)
    sol = optimize.least_squares(
        res, th0, jac=jac, bounds=(th0 - 25, th0 + 25), max_nfev=max_nfev, method="trf"
    )
    return sol.x


# -------------------------------------------------------------------------------------------
# The augmented closed-loop model
# -------------------------------------------------------------------------------------------

# state layout of the augmented model
_X = slice(0, 4)
_MOTOR = slice(4, 13)  # per input: LP2 (a, a'), HP state c; output n = a − c
_GUST = slice(13, 19)  # per axis: LP2 (g, g')
_S, _H = 19, 20
_TRACK = slice(21, 24)  # e_s, e_h, e_theta
NZ = 24  # augmented state size


def _lp2(omega: float) -> np.ndarray:
    return np.array([[0.0, 1.0], [-(omega**2), -math.sqrt(2.0) * omega]])


def _filter_blocks(shape: NoiseShape):
    """Fixed (θ-independent) parts of the augmented model and the unit-RMS intensities.

    The stationary variances of the filter outputs under unit white noise are closed
    forms (``(1/2π) ∫ |G(iω)|² dω`` for a rational ``G``, as tabulated e.g. in Åström
    1970, "Introduction to Stochastic Control Theory", Academic Press): the 2nd-order
    Butterworth low-pass ``ω²/(s² + √2ωs + ω²)`` has ``ω/(2√2)``, and the motor noise
    ``n = a − c``, i.e. ``ω² s / ((s + ω_l)(s² + √2ωs + ω²))``, has ``ω⁴ / (2 (a₁a₂ − a₀))`` with
    ``s³ + a₂s² + a₁s + a₀`` its denominator.
    """
    wm = 2 * math.pi * shape.motor_lowpass_hz
    wl = 2 * math.pi * shape.motor_highpass_hz
    wg = 2 * math.pi * shape.gust_lowpass_hz
    # motor filter for one input: z = [a, a', c]; a'' = −ω²a − √2ωa' + ω²ξ; c' = ωl(a − c)
    Fm = np.zeros((3, 3))
    Fm[:2, :2] = _lp2(wm)
    Fm[2, 0], Fm[2, 2] = wl, -wl
    gm = np.array([0.0, wm**2, 0.0])
    cm = np.array([1.0, 0.0, -1.0])
    r2 = math.sqrt(2.0)
    a2, a1, a0 = r2 * wm + wl, wm**2 + r2 * wm * wl, wl * wm**2
    var_m = wm**4 / (2.0 * (a1 * a2 - a0))
    Fg = _lp2(wg)
    gg = np.array([0.0, wg**2])
    var_g = wg / (2.0 * r2)
    return Fm, gm, cm, var_m, Fg, gg, var_g


@dataclass(frozen=True)
class BalancedBasis:
    """The sampled model per unit noise channel in balanced coordinates
    (:meth:`StructuredModel.balanced`).

    Attributes
    ----------
    F : ndarray, shape (24, 24)
        State transition over one sample interval.
    Qd_i, P0_i : ndarray, shape (9, 24, 24)
        Process-noise and stationary initial covariances per unit channel variance.
    H : ndarray, shape (6, 24)
        Measurement matrix.
    """

    F: np.ndarray
    Qd_i: np.ndarray
    P0_i: np.ndarray
    H: np.ndarray


class StructuredModel:
    """The augmented closed loop for one plant and noise shape; builds discrete models.

    Parameters
    ----------
    A, B : array_like, shapes (4, 4), (4, 3)
        Open-loop plant (Eq 26 layout: states u, w, q, θ; inputs Φ, β_c, φ_off).
    dt : float
        Sample interval of the measurements, s.
    shape : NoiseShape
    """

    def __init__(self, A, B, dt: float, shape: NoiseShape | None = None):
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        if self.A.shape != (4, 4) or self.B.shape != (4, 3):
            raise ValueError(
                f"plant: expected A (4, 4) and B (4, 3), got {self.A.shape}, {self.B.shape}"
            )
        self.dt = float(dt)
        self.shape = shape or NoiseShape()
        Fm, gm, cm, var_m, Fg, gg, var_g = _filter_blocks(self.shape)
        Ac = np.zeros((NZ, NZ))
        G = np.zeros((NZ, 9))  # unit-variance channels: motor 3, gust 3, tracking 3
        Cn = np.zeros((3, NZ))  # motor noise outputs
        for j in range(3):
            sl = slice(4 + 3 * j, 7 + 3 * j)
            Ac[sl, sl] = Fm
            G[sl, j] = gm / math.sqrt(var_m)
            Cn[j, sl] = cm
        for i in range(3):
            sl = slice(13 + 2 * i, 15 + 2 * i)
            Ac[sl, sl] = Fg
            G[sl, 3 + i] = gg / math.sqrt(var_g)
            Ac[i, 13 + 2 * i] = 1.0  # gust acceleration on u', w', q'
        Ac[_S, 0] = 1.0  # s' = u
        Ac[_H, 1] = -1.0  # h' = −w (w positive down)
        tau = self.shape.tau_track_s
        for i in range(3):
            k = 21 + i
            Ac[k, k] = -1.0 / tau
            G[k, 6 + i] = math.sqrt(2.0 / tau)
        Ac[_X, _X] = self.A
        Ac[_X, _MOTOR] = self.B @ Cn[:, _MOTOR]
        self._Ac0 = Ac
        self._G = G
        self._Cn = Cn
        H0 = np.zeros((6, NZ))
        H0[0, _S], H0[0, 21] = 1.0, 1.0
        H0[1, _H], H0[1, 22] = 1.0, 1.0
        H0[2, 3], H0[2, 23] = 1.0, 1.0
        H0[3:, :] = Cn
        self._H0 = H0
        self._stat = np.array([i for i in range(NZ) if i not in (_S, _H)])

    def with_corners(self, corners_hz: ArrayLike) -> StructuredModel:
        """The same plant and sample interval with other spectral corners (cached).

        Parameters
        ----------
        corners_hz : array_like, shape (3,)
            Motor low-pass, motor high-pass and gust low-pass corners, Hz.

        Returns
        -------
        StructuredModel
            A sibling model (at most 65 are kept per model).
        """
        c = tuple(float(v) for v in corners_hz)
        cache = self.__dict__.setdefault("_siblings", {})
        if c not in cache:
            if len(cache) > 64:
                cache.clear()
            shape = replace(
                self.shape, motor_lowpass_hz=c[0], motor_highpass_hz=c[1], gust_lowpass_hz=c[2]
            )
            cache[c] = StructuredModel(self.A, self.B, self.dt, shape)
        return cache[c]

    @property
    def corners_hz(self) -> np.ndarray:
        sh = self.shape
        return np.array([sh.motor_lowpass_hz, sh.motor_highpass_hz, sh.gust_lowpass_hz])

    def continuous(self, K: np.ndarray) -> np.ndarray:
        """Continuous augmented dynamics for gain ``K``.

        Parameters
        ----------
        K : ndarray, shape (3, 4)
            Feedback gain, ``u = −K x + n``.

        Returns
        -------
        ndarray, shape (24, 24)
            The state matrix of body states, motor-noise and gust filters, arc length,
            height and tracking errors.
        """
        Ac = self._Ac0.copy()
        Ac[_X, _X] = self.A - self.B @ K
        return Ac

    def basis(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(F, Qd_i, P0_i, H)`` for gain ``K``: the sampled model per unit noise channel.

        ``Qd`` and the stationary initial covariance ``P0`` are linear in the nine channel
        variances (motor ×3, gust ×3, tracking s, h, θ), so they are returned per channel
        (shape (9, 24, 24)) and combined by :meth:`combine`. Computed from one eigen-
        decomposition of the continuous dynamics (the modal form of Van Loan's integral);
        Van Loan's block exponential when the eigenvectors are ill-conditioned.

        Parameters
        ----------
        K : ndarray, shape (3, 4)
            Feedback gain.

        Returns
        -------
        F : ndarray, shape (24, 24)
            State transition over one sample interval.
        Qd_i, P0_i : ndarray, shape (9, 24, 24)
            Process-noise covariance and stationary initial covariance per unit channel
            variance.
        H : ndarray, shape (6, 24)
            Measurement matrix (arc length, height, pitch, three inputs).
        """
        modal = self._modal(K)
        H = self._H0.copy()
        H[3:, _X] = -K
        if modal is not None:
            lam, V, Wm, gam, st, F = modal
            outer = Wm.T[:, :, None] * Wm.conj().T[:, None, :]  # (9, 24, 24)
            Qd = np.real(V @ (outer * gam) @ V.conj().T)
            P0 = np.real(V @ (outer * st) @ V.conj().T)
        else:  # pragma: no cover - repeated, coupled eigenvalues
            F, Qd, P0 = self._van_loan_basis(K)
        P0[:, [_S, _H], :] = 0.0
        P0[:, :, [_S, _H]] = 0.0
        Qd = 0.5 * (Qd + np.swapaxes(Qd, 1, 2))
        P0 = 0.5 * (P0 + np.swapaxes(P0, 1, 2))
        return F, Qd, P0, H

    def sampled(
        self, K: np.ndarray, noise_sd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`discrete` with the noise channels combined in modal coordinates.

        One transformation back from modal coordinates for ``Qd`` and one for ``P0``
        instead of one per channel (and the balancing needs only the diagonal of ``P0`` at
        the reference levels): for a model that is filtered at one set of noise levels.

        Parameters
        ----------
        K : ndarray, shape (3, 4)
            Feedback gain.
        noise_sd : ndarray, shape (11,)
            Noise SDs in :data:`NOISE_NAMES` order.

        Returns
        -------
        tuple of ndarray
            As :meth:`combine`.
        """
        modal = self._modal(K)
        if modal is None:  # pragma: no cover - repeated, coupled eigenvalues
            return self.discrete(K, noise_sd)
        lam, V, Wm, gam, st, F = modal
        ch = _channels(np.asarray(noise_sd, float)) ** 2
        ch_ref = _channels(_NOISE_REF) ** 2
        X = np.stack([((Wm * ch) @ Wm.conj().T) * gam, ((Wm * ch) @ Wm.conj().T) * st])
        Qd, P0 = np.real(V @ X @ V.conj().T)
        VX = V @ (((Wm * ch_ref) @ Wm.conj().T) * st)
        var = np.real(np.sum(VX * V.conj(), axis=1))
        P0[[_S, _H], :] = 0.0
        P0[:, [_S, _H]] = 0.0
        d = self._scales(var)
        H = self._H0.copy()
        H[3:, _X] = -K
        dd = np.outer(d, d)
        Qd = 0.5 * (Qd + Qd.T) / dd
        P0 = 0.5 * (P0 + P0.T) / dd
        return F * (d[None, :] / d[:, None]), Qd, H * d[None, :], self._Rm(noise_sd), P0

    def _modal(self, K: np.ndarray):
        """``(λ, V, V⁻¹G, Γ, Σ, F)``: the eigendecomposition of the continuous dynamics and
        the modal factors of Van Loan's integral (``Γ_ij = ∫₀^dt e^{(λ_i + λ̄_j)τ} dτ``) and
        of the stationary covariance (``Σ_ij = −1/(λ_i + λ̄_j)``, 0 for the integrators), or
        None when the eigenvectors are ill-conditioned."""
        Ac = self.continuous(K)
        lam, V = np.linalg.eig(Ac)
        try:
            Vi = np.linalg.inv(V)
            # 1-norm condition number from the inverse at hand (within a factor of 24 of
            # the 2-norm one, whose SVD costs as much as the eigendecomposition)
            cond = np.abs(V).sum(0).max() * np.abs(Vi).sum(0).max()
        except np.linalg.LinAlgError:  # pragma: no cover - defective dynamics
            cond = np.inf
        if not cond < 1e8:
            return None
        Wm = Vi @ self._G  # (24, 9) modal input directions
        ls = lam[:, None] + lam.conj()[None, :]
        dt = self.dt
        small = np.abs(ls * dt) < 1e-12
        gam = np.where(small, dt, np.expm1(ls * dt) / np.where(small, 1.0, ls))
        integ = np.abs(lam) < 1e-9  # the s, h integrator modes
        pair_int = integ[:, None] | integ[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            st = np.where(pair_int, 0.0, -1.0 / np.where(pair_int, 1.0, ls))
        F = np.real((V * np.exp(lam * dt)) @ Vi)
        return lam, V, Wm, gam, st, F

    def _van_loan_basis(self, K: np.ndarray):  # pragma: no cover - coupled eigenvalues
        Ac = self.continuous(K)
        G = self._G
        Qd, P0 = [], []
        st = self._stat
        for i in range(G.shape[1]):
            W = np.outer(G[:, i], G[:, i])
            F, q = _van_loan(Ac, W, self.dt)
            Qd.append(q)
            p0 = np.zeros((NZ, NZ))
            p0[np.ix_(st, st)] = _stationary_cov(Ac[np.ix_(st, st)], W[np.ix_(st, st)])
            P0.append(p0)
        return F, np.stack(Qd), np.stack(P0)

    def combine(
        self, basis: tuple, noise_sd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(F, Qd, H, Rm, P0)`` from :meth:`basis` and the 11 noise SDs.

        Parameters
        ----------
        basis : tuple
            ``(F, Qd_i, P0_i, H)`` of :meth:`basis`, or its :meth:`balanced` form (faster
            when one basis is combined with several noise levels).
        noise_sd : ndarray, shape (11,)
            Noise SDs in :data:`NOISE_NAMES` order (rad, m/s², rad/s², m).

        Returns
        -------
        tuple of ndarray
            Transition, process-noise covariance, measurement matrix, measurement-noise
            covariance and initial covariance, in balanced state coordinates (the
            likelihood does not depend on them).
        """
        if not isinstance(basis, BalancedBasis):
            basis = self.balanced(basis)
        ch = _channels(np.asarray(noise_sd, float)) ** 2
        Qd = np.tensordot(ch, basis.Qd_i, axes=1)
        P0 = np.tensordot(ch, basis.P0_i, axes=1)
        return basis.F, Qd, basis.H, self._Rm(noise_sd), P0

    def _Rm(self, noise_sd: np.ndarray) -> np.ndarray:
        sd = np.asarray(noise_sd, float)
        floor = self.shape.white_floor
        pose_white = np.array([floor * sd[6]] * 2 + [floor * sd[7]])
        return np.diag(np.concatenate([pose_white**2 + _POSE_WHITE_ABS**2, sd[8:11] ** 2]))

    def balanced(self, basis: tuple) -> BalancedBasis:
        """:meth:`basis` in balanced state coordinates, for :meth:`combine`.

        The states span ~15 decades (gust q'' vs metres), which ruins the covariance
        recursion in floating point; ``z = d ⊙ z̃`` with ``d`` the stationary SDs at
        reference noise levels (:data:`_NOISE_REF`) keeps it regular. ``d`` depends on
        ``K`` only, so it varies smoothly with θ, and the likelihood does not depend on the
        state coordinates.

        Parameters
        ----------
        basis : tuple
            ``(F, Qd_i, P0_i, H)`` of :meth:`basis`.

        Returns
        -------
        BalancedBasis
        """
        F, Qd_i, P0_i, H = basis
        d = self._balance(P0_i)
        dd = np.outer(d, d)
        return BalancedBasis(F * (d[None, :] / d[:, None]), Qd_i / dd, P0_i / dd, H * d[None, :])

    def _balance(self, P0_i: np.ndarray) -> np.ndarray:
        ch = _channels(_NOISE_REF) ** 2
        return self._scales(np.diag(np.tensordot(ch, P0_i, axes=1)))

    @staticmethod
    def _scales(var: np.ndarray) -> np.ndarray:
        """Balancing scales from the stationary variances at the reference noise levels."""
        d = np.sqrt(np.maximum(var, 0.0))
        d[[_S, _H]] = 10.0 * _NOISE_REF[6]
        return np.where(d > 1e-300, d, 1.0)

    def discrete(
        self, K: np.ndarray, noise_sd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(F, Qd, H, Rm, P0)`` of the sampled model for gain ``K`` and noise SDs.

        Parameters
        ----------
        K : ndarray, shape (3, 4)
            Feedback gain.
        noise_sd : ndarray, shape (11,)
            Noise SDs in :data:`NOISE_NAMES` order.

        Returns
        -------
        tuple of ndarray
            As :meth:`combine`.
        """
        return self.combine(self.basis(K), noise_sd)


#: Reference noise SDs (typical magnitudes, :data:`NOISE_NAMES` order) for balancing only.
_NOISE_REF = np.array([1e-2] * 3 + [0.2, 1.5, 1e3] + [1e-4, 0.05] + [1e-2] * 3)


def _channels(sd: np.ndarray) -> np.ndarray:
    """The nine unit-channel SDs (motor 3, gust 3, tracking s, h, θ) from the 11 noise SDs."""
    return np.concatenate([sd[0:3], sd[3:6], [sd[6], sd[6], sd[7]]])


#: Absolute white-noise floor on the pose channels (m, m, rad): the tracker's resolution.
_POSE_WHITE_ABS = np.array([1e-6, 1e-6, 1e-4])


def _van_loan(Ac: np.ndarray, W: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``F = e^{A dt}`` and ``Qd = ∫₀^dt e^{Aτ} W e^{Aᵀτ} dτ`` (Van Loan 1978)."""
    n = Ac.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -Ac
    M[:n, n:] = W
    M[n:, n:] = Ac.T
    E = sla.expm(M * dt)
    F = E[n:, n:].T
    Qd = F @ E[:n, n:]
    return F, 0.5 * (Qd + Qd.T)


def _stationary_cov(Ac: np.ndarray, W: np.ndarray) -> np.ndarray:
    P = sla.solve_continuous_lyapunov(Ac, -W)
    return 0.5 * (P + P.T)
