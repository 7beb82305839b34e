"""LQR synthesis, closed-loop simulation and reference signals (paper Sect 4.1, Eq 15–21).

Continuous-time LQR: minimise ``J = ∫ xᵀ Q x + uᵀ R u dt`` subject to ``x' = A x + B u``;
the optimal law is ``u = -K x`` with ``K = R⁻¹ Bᵀ P`` and ``P`` the stabilising solution of
the algebraic Riccati equation ``AᵀP + PA − PBR⁻¹BᵀP + Q = 0``.

Simulation is exact for a zero-order-hold (piecewise-constant) input: the state is
propagated with the matrix exponential of the augmented system, as MATLAB's ``lsim``
does for a sampled input.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg as sla
from scipy import signal

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "LQRError",
    "check_matrix",
    "check_system",
    "lqr",
    "is_stabilizable",
    "is_hurwitz",
    "check_symmetric_psd",
    "closed_loop",
    "position_tracking_E",
    "discretize",
    "Simulation",
    "simulate",
    "simulate_closed_loop",
    "square_wave_reference",
    "noisy_chirp_reference",
    "time_vector",
    "DEFAULT_RATE_HZ",
]

DEFAULT_RATE_HZ = 100.0  # Sect 4.1.1: Vicon data at 100 Hz


class LQRError(ValueError):
    """The LQR problem is ill-posed; the message names the failing condition."""


def check_matrix(name: str, M: ArrayLike, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``M`` as a finite 2-D float array (1-D and scalars promoted to one row).

    Parameters
    ----------
    name : str
        Name of the argument, used in the error message (e.g. ``"Q"``).
    M : array_like
        The matrix; a scalar becomes shape (1, 1) and a 1-D array of length k one row
        (1, k).
    shape : tuple of int, optional
        Required shape ``(rows, cols)`` after promotion; any 2-D shape when None.

    Returns
    -------
    ndarray, shape (rows, cols)
        ``M`` as a float array.

    Raises
    ------
    ValueError
        Naming ``name``, for a wrong shape or NaN/Inf entries.
    """
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if M.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D matrix, got shape {M.shape}")
    if shape is not None and M.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name}: contains NaN or Inf")
    return M


def check_system(A: ArrayLike, B: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Validate a state-space pair: A square (n, n), B (n, p); a 1-D B is one column.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix of ``x' = A x + B u``.
    B : array_like, shape (n, p) or (n,)
        Input matrix; a 1-D array of length n is taken as a single input column.

    Returns
    -------
    A : ndarray, shape (n, n)
        The state matrix as a finite float array.
    B : ndarray, shape (n, p)
        The input matrix as a finite float array.

    Raises
    ------
    ValueError
        ``A`` not square, ``B`` with a row count other than n, or NaN/Inf entries.
    """
    A = check_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: must be square, got shape {A.shape}")
    B = check_matrix("B", np.reshape(B, (n, -1)) if np.ndim(B) == 1 else B)
    if B.shape[0] != n:
        raise ValueError(f"B: expected {n} rows, got shape {B.shape}")
    return A, B


def is_hurwitz(A: np.ndarray, margin: float = 0.0) -> bool:
    """True when every eigenvalue of ``A`` has real part < ``-margin``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Continuous-time state matrix (e.g. a closed loop ``A − BK``).
    margin : float
        Required stability margin, 1/s: the eigenvalues must lie left of ``-margin``;
        0 tests plain asymptotic stability.

    Returns
    -------
    bool
        True when ``A`` is Hurwitz with the margin.
    """
    return bool(np.all(np.linalg.eigvals(A).real < -margin))


def uncontrollable_unstable_modes(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues λ of ``A`` with Re λ ≥ 0 that fail the PBH rank test ``rank[A − λI, B] = n``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        State matrix.
    B : ndarray, shape (n, m)
        Input matrix.
    tol : float
        Smallest singular value of ``[A − λI, B]``, relative to the largest of ‖A‖₂, ‖B‖₂
        and 1, below which the rank counts as deficient.

    Returns
    -------
    list of complex
        The unstable or marginal modes no input reaches (empty: the pair is stabilisable;
        Hautus 1969).
    """
    n = A.shape[0]
    bad = []
    scale = max(np.linalg.norm(A, 2), np.linalg.norm(B, 2), 1.0)
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-12 * scale:
            continue
        M = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= tol * scale:
            bad.append(complex(lam))
    return bad


def is_stabilizable(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> bool:
    """PBH test: every eigenvalue with non-negative real part is controllable.

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Continuous-time state matrix.
    B : ndarray, shape (n, p)
        Input matrix.
    tol : float
        Relative tolerance on the smallest singular value of ``[A − λI, B]``, scaled by
        ``max(‖A‖₂, ‖B‖₂, 1)``; below it the mode λ counts as uncontrollable.

    Returns
    -------
    bool
        True when (A, B) is stabilisable (Hautus 1969 rank test on the modes with
        Re λ ≥ 0).
    """
    return not uncontrollable_unstable_modes(np.asarray(A, float), np.asarray(B, float), tol)


def check_symmetric_psd(name: str, M: np.ndarray, strict: bool, rtol: float = 1e-9) -> np.ndarray:
    """Return the symmetric part of ``M`` after checking symmetry and (semi)definiteness.

    Parameters
    ----------
    name : str
        Name of the matrix in the error message (``"Q"``, ``"R"``).
    M : ndarray, shape (k, k)
        The weight matrix to check.
    strict : bool
        True to require positive definiteness (an input weight R ≻ 0), False for
        semidefiniteness (a state weight Q ⪰ 0).
    rtol : float
        Relative eigenvalue tolerance: the smallest eigenvalue of the symmetric part must
        exceed ``rtol`` times the largest (strict) or be above ``-rtol`` times the largest
        magnitude (semidefinite).

    Returns
    -------
    ndarray, shape (k, k)
        ``(M + Mᵀ) / 2``.

    Raises
    ------
    LQRError
        When ``M`` is not symmetric, not ⪰ 0 (``strict=False``) or not ≻ 0 (``strict=True``).
    """
    scale = max(np.abs(M).max(), 1e-300)
    if np.abs(M - M.T).max() > 1e-8 * scale:
        raise LQRError(
            f"{name}: must be symmetric (max |{name} − {name}ᵀ| = {np.abs(M - M.T).max():.3g})"
        )
    Ms = 0.5 * (M + M.T)
    w = np.linalg.eigvalsh(Ms)
    if strict and w.min() <= rtol * max(w.max(), 0.0):
        raise LQRError(f"{name}: must be positive definite (smallest eigenvalue {w.min():.3g})")
    if not strict and w.min() < -rtol * max(abs(w).max(), 1e-300):
        raise LQRError(f"{name}: must be positive semidefinite (smallest eigenvalue {w.min():.3g})")
    return Ms


def lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time linear-quadratic regulator.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Open-loop state matrix.
    B : array_like, shape (n, p)
        Input matrix (a 1-D array is one input column).
    Q : array_like, shape (n, n)
        State weight, symmetric ⪰ 0.
    R : array_like, shape (p, p) or scalar
        Input weight, symmetric ≻ 0.

    Returns
    -------
    K : ndarray, shape (p, n)
        Optimal gain, ``u = -K x``.
    P : ndarray, shape (n, n)
        Stabilising solution of the algebraic Riccati equation.

    Raises
    ------
    LQRError
        (A, B) not stabilisable, Q not ⪰ 0, R not ≻ 0, or no stabilising Riccati
        solution (e.g. (A, Q^½) has an unobservable mode on the imaginary axis).
    ValueError
        Wrong shapes or non-finite entries.

    References
    ----------
    Faruque et al. 2018, Sect 3.5 (LQR control problem); Eq 19–20.

    Examples
    --------
    The micro-quadrotor's position-tracking design: the Eq 14 plant with the Eq 19 weights.

    >>> import numpy as np
    >>> import oidviz as oid
    >>> plant = oid.microquad_position()
    >>> K, P = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> K.round(4).tolist()  # Eq 20 prints -0.6250, 1.7632 last (rounded plant coefficients)
    [[-0.7071, -1.4537, -0.626, 0.1853, 1.7671]]
    >>> bool(np.all(np.linalg.eigvals(oid.closed_loop(plant.A, plant.B, K)).real < 0))
    True
    """
    A, B = check_system(A, B)
    n, p = B.shape
    Q = check_matrix("Q", Q, (n, n))
    R = check_matrix("R", R, (p, p))
    Q = check_symmetric_psd("Q", Q, strict=False)
    R = check_symmetric_psd("R", R, strict=True)
    bad = uncontrollable_unstable_modes(A, B)
    if bad:
        raise LQRError(f"(A, B): not stabilisable; uncontrollable mode(s) with Re ≥ 0 at {bad}")
    try:
        P = sla.solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise LQRError(
            f"Riccati equation has no stabilising solution ({exc}); "
            "check that (A, Q^1/2) has no unobservable mode on the imaginary axis"
        ) from None
    K = np.linalg.solve(R, B.T @ P)
    if not is_hurwitz(A - B @ K):
        raise LQRError(
            "Riccati solution does not stabilise A − BK; (A, Q^1/2) is probably not detectable"
        )
    return K, 0.5 * (P + P.T)


def closed_loop(A: ArrayLike, B: ArrayLike, K: ArrayLike) -> np.ndarray:
    """``A_cl = A − B K`` (Faruque et al. 2018 Eq 4).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Open-loop state matrix.
    B : array_like, shape (n, p)
        Input matrix.
    K : array_like, shape (p, n)
        Feedback gain of ``u = -K x``.

    Returns
    -------
    ndarray, shape (n, n)
        The closed-loop state matrix.
    """
    return np.asarray(A, float) - np.asarray(B, float) @ np.asarray(K, float)


def position_tracking_E(n: int = 5) -> np.ndarray:
    """Reference input matrix of Eq 16, ``E = [−1, 0, …, 0]ᵀ``: x_i integrates x − r.

    Parameters
    ----------
    n : int
        Number of states of the loop; the first state is the position-error integral
        x_i (5 for the micro-quadrotor, Eq 14).

    Returns
    -------
    ndarray, shape (n, 1)
        ``E`` with −1 in the first row and zeros elsewhere.
    """
    E = np.zeros((n, 1))
    E[0, 0] = -1.0
    return E


def time_vector(duration: float, rate_hz: float = DEFAULT_RATE_HZ) -> np.ndarray:
    """Uniform sample times ``0, 1/rate, …`` covering ``duration`` seconds (inclusive).

    Parameters
    ----------
    duration : float
        Length of the record, s; positive and finite.
    rate_hz : float
        Sample rate, Hz; positive and finite (default 100 Hz, the Vicon rate of
        Sect 4.1.1).

    Returns
    -------
    ndarray, shape (round(duration * rate_hz) + 1,)
        Times from 0 to ``duration``, s.

    Raises
    ------
    ValueError
        ``duration`` or ``rate_hz`` not positive and finite.
    """
    if not (duration > 0 and np.isfinite(duration)):
        raise ValueError(f"duration: must be positive and finite, got {duration}")
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ValueError(f"rate_hz: must be positive and finite, got {rate_hz}")
    n = int(round(duration * rate_hz)) + 1
    return np.arange(n) / rate_hz


def discretize(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: ``Φ = e^{A dt}``, ``Γ = ∫₀^dt e^{As} ds B``.

    Both come from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]] dt``
    (Van Loan 1978).

    Parameters
    ----------
    A : ndarray, shape (n, n)
        Continuous-time state matrix.
    B : ndarray, shape (n, m)
        Continuous-time input matrix.
    dt : float
        Sample interval, s.

    Returns
    -------
    Phi : ndarray, shape (n, n)
        Discrete state-transition matrix.
    Gamma : ndarray, shape (n, m)
        Discrete input matrix for an input held over the interval.
    """
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    Md = sla.expm(M * dt)
    return Md[:n, :n], Md[:n, n:]


def _uniform_dt(t: np.ndarray) -> float:
    dt = np.diff(t)
    if dt.size == 0:
        raise ValueError("t: needs at least two samples")
    if np.any(dt <= 0):
        raise ValueError("t: must be strictly increasing")
    if np.ptp(dt) > 1e-6 * dt.mean():
        raise ValueError("t: must be uniformly sampled")
    return float(dt.mean())


def _dlsim_modal(Phi: np.ndarray, w: np.ndarray, x0: np.ndarray) -> np.ndarray | None:
    """x[k+1] = Φ x[k] + w[k] by modal decomposition and vectorised first-order filters.

    Returns None when Φ is too close to defective for the modal form to be accurate.
    """
    lam, V = np.linalg.eig(Phi)
    if np.linalg.cond(V) > 1e8:
        return None
    Vinv = np.linalg.inv(V)
    z0 = Vinv @ x0
    wz = w @ Vinv.T  # (N-1, n) modal forcing
    N = w.shape[0] + 1
    z = np.empty((N, len(lam)), dtype=complex)
    z[0] = z0
    for i, li in enumerate(lam):
        zi, _ = signal.lfilter([1.0], [1.0, -li], wz[:, i], zi=[li * z0[i]])
        z[1:, i] = zi
    x = (z @ V.T).real
    return x


@dataclass(frozen=True, kw_only=True)
class Simulation:
    """A simulated state trajectory (:func:`simulate`, :func:`simulate_closed_loop`).

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times, s.
    x : ndarray, shape (N, n)
        State at each sample time.
    """

    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)


def simulate(
    A: ArrayLike, B: ArrayLike, t: ArrayLike, u: ArrayLike, x0: ArrayLike | None = None
) -> Simulation:
    """Simulate ``x' = A x + B u`` at sample times ``t`` with ``u`` held between samples (ZOH).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Continuous-time state matrix.
    B : array_like, shape (n, m)
        Continuous-time input matrix.
    t : array_like, shape (N,)
        Uniform sample times, s.
    u : array_like, shape (N,) or (N, m)
        Input at each sample time.
    x0 : array_like, shape (n,), optional
        Initial state (zeros by default).

    Returns
    -------
    Simulation
        ``t`` (as given, float) and the states ``x``, shape (N, n).

    Examples
    --------
    >>> import numpy as np
    >>> from oidviz.control import simulate
    >>> t = np.arange(3) * 0.1
    >>> sim = simulate([[0.0]], [[1.0]], t, np.ones(3))
    >>> sim.x.ravel().round(12).tolist()
    [0.0, 0.1, 0.2]
    """
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    t = np.asarray(t, float)
    u = np.asarray(u, float)
    if u.ndim == 1:
        u = u[:, None]
    if u.shape != (t.size, B.shape[1]):
        raise ValueError(f"u: expected shape ({t.size}, {B.shape[1]}), got {u.shape}")
    n = A.shape[0]
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, float).reshape(n)
    dt = _uniform_dt(t)
    Phi, Gam = discretize(A, B, dt)
    w = u[:-1] @ Gam.T
    x = _dlsim_modal(Phi, w, x0)
    if x is None:
        x = np.empty((t.size, n))
        x[0] = x0
        for k in range(t.size - 1):
            x[k + 1] = Phi @ x[k] + w[k]
    return Simulation(t=t, x=x)


def simulate_closed_loop(
    A: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    t: ArrayLike,
    r: ArrayLike,
    E: ArrayLike | None = None,
    x0: ArrayLike | None = None,
) -> Simulation:
    """Simulate the tracking loop ``x' = (A − BK) x + E r`` (Eq 15, 21).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Open-loop state matrix.
    B : array_like, shape (n, m)
        Input matrix.
    K : array_like, shape (m, n)
        Feedback gain, ``u = -K x``.
    t : array_like, shape (N,)
        Uniform sample times, s.
    r : array_like, shape (N,) or (N, k)
        Reference at each sample time, held between samples (ZOH).
    E : array_like, shape (n, k), optional
        Reference input matrix; the position-tracking matrix of Eq 16 by default.
    x0 : array_like, shape (n,), optional
        Initial state (zeros by default).

    Returns
    -------
    Simulation
        ``t`` and the states ``x``, shape (N, n).
    """
    A_cl = closed_loop(A, B, K)
    n = A_cl.shape[0]
    E = position_tracking_E(n) if E is None else np.asarray(E, float).reshape(n, -1)
    return simulate(A_cl, E, t, r, x0)


def square_wave_reference(
    t: np.ndarray,
    levels: tuple[float, ...] = (0.0, 1.0, 0.0, -1.0, 0.5, -0.5, 1.0, 0.0),
    step_s: float = 5.0,
    amplitude: float = 0.5,
) -> np.ndarray:
    """Multi-step square-wave position command, m (Fig 7).

    Holds ``amplitude * levels[i]`` for ``step_s`` seconds each, cycling through ``levels``.
    The default sequence over 40 s excites the loop with steps of several sizes and signs.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times, s (any spacing; the level changes at multiples of ``step_s``).
    levels : tuple of float
        Dimensionless step levels, scaled by ``amplitude`` and repeated cyclically.
    step_s : float
        Duration of each level, s.
    amplitude : float
        Scale of the levels, m.

    Returns
    -------
    ndarray, shape (N,)
        Position reference r at each sample time, m.
    """
    t = np.asarray(t, float)
    idx = np.floor(t / step_s).astype(int) % len(levels)
    return amplitude * np.asarray(levels, float)[idx]


def noisy_chirp_reference(
    t: np.ndarray,
    f0: float = 0.05,
    f1: float = 1.0,
    amplitude: float = 0.3,
    noise: float = 0.05,
    seed: int = 0,
) -> np.ndarray:
    """Linear chirp from ``f0`` to ``f1`` Hz plus white noise, m (validation input, Fig 12).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times, s; the sweep reaches ``f1`` at ``t[-1]``.
    f0 : float
        Start frequency of the sweep, Hz.
    f1 : float
        End frequency of the sweep, Hz.
    amplitude : float
        Chirp amplitude, m.
    noise : float
        Standard deviation of the added white Gaussian noise, as a fraction of
        ``amplitude``.
    seed : int
        Seed of the NumPy random generator, so the noise is reproducible.

    Returns
    -------
    ndarray, shape (N,)
        Position reference r at each sample time, m.
    """
    t = np.asarray(t, float)
    rng = np.random.default_rng(seed)
    chirp = amplitude * signal.chirp(t, f0=f0, t1=t[-1], f1=f1, method="linear")
    return chirp + noise * amplitude * rng.standard_normal(t.size)
