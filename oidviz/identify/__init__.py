"""Closed-loop system identification (paper Sect 3.3, 5.2).

Fits ``x' = A_cl x + E r`` (or ``+ B_cl u``) to sampled states ``x`` and the loop's
input — the reference ``r`` of a tracking loop, or the measured inputs ``u`` — with a
:class:`Structure` saying which entries of ``[A_cl | E]`` are free and which are fixed.

Methods (recorded in the result's ``method`` and ``derivative`` fields):

``"equation_error"``
    Ordinary least squares of estimated state derivatives on the regressors, row by
    row over the free entries (SIDPAC ``lesq``). Derivatives by ``"central"``
    differences, ``"savgol"`` (Savitzky–Golay) or ``"exact"`` (the caller supplies
    ``xdot``). Unbiased only when the regressors are noise free: with measurement
    noise on ``x`` the estimate is biased towards zero (errors in variables).
``"discrete"``
    Least squares ``x[k+1] = Φ x[k] + Γ r[k]``, converted to continuous time with the
    matrix logarithm of ``[[Φ, Γ], [0, I]]``; exact for zero-order-hold data. The
    structure is imposed afterwards by setting the fixed entries (``structure_imposed =
    "projected"``).
``"output_error"`` (default)
    Simulate the structured model and fit its free parameters and each segment's
    initial state to the measured states by nonlinear least squares, starting from the
    equation-error estimate (SIDPAC ``oe``); the residual weights are re-estimated once
    (maximum likelihood for an unknown diagonal noise covariance).

Several segments may be stacked: derivatives and one-step pairs are formed within a
segment only, and output error simulates each segment from its own initial state, so
nothing is differenced across a join.

References
----------
Klein & Morelli 2006, *Aircraft System Identification* (SIDPAC), ch. 5 (equation error,
coloured-residual covariance correction) and ch. 6 (output error).
Faruque et al. 2018, Sect 3.3, 5.2.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from oidviz.control import simulate

if TYPE_CHECKING:
    from collections.abc import Sequence

    from numpy.typing import ArrayLike
from oidviz.identify.estimators import (  # the private helpers as before the split
    DERIVATIVES,
    METHODS,
    _check_segment,
    _chunks,
    _coloured_cov,  # noqa: F401 - imported from here by tests
    _derivative,  # noqa: F401
    _discrete,
    _equation_error,
    _output_error,
    _row_lstsq,  # noqa: F401
    _segments,
    _simulate_segments,  # noqa: F401 - imported from here by tests
)
from oidviz.identify.structures import Structure, eq3_structure, microquad_closed_loop_structure

__all__ = [
    "Structure",
    "IdentificationResult",
    "ValidationResult",
    "identify",
    "validate",
    "fit_percent",
    "microquad_closed_loop_structure",
    "eq3_structure",
    "METHODS",
    "DERIVATIVES",
]


@dataclass(frozen=True)
class IdentificationResult:
    """Identified closed-loop model ``x' = A_cl x + E r`` and how well it fits.

    Attributes
    ----------
    A_cl : ndarray, shape (n, n)
    E : ndarray, shape (n, m)
        Input matrix of the loop input (the reference ``r`` or the inputs ``u``).
    theta : ndarray, shape (n_free,)
        Free parameters, in ``param_names`` order.
    std_errors : ndarray, shape (n_free,)
        One-sigma standard errors (coloured-residual corrected for equation error).
    param_names : tuple of str
    r2 : ndarray, shape (n,)
        Coefficient of determination per state (of x' for equation error, of x for
        output error and of x[k+1] for the discrete fit).
    residual_rms : ndarray, shape (n,)
    method, derivative : str
        The method and the derivative estimate used (``derivative`` is ``"none"`` for
        methods that do not difference).
    structure : Structure
    structure_imposed : str
        ``"exact"`` (fit within the structure) or ``"projected"`` (discrete fit).
    n_samples, n_segments : int
    x0 : ndarray, shape (n_segments, n)
        Initial state of each segment (estimated by output error, measured otherwise).
    status : str
        ``"ok"`` or ``"failed"``; ``reason`` says why when not ok.
    details : dict
        Solver statistics (iterations, cost, equation-error start for output error).
    """

    A_cl: np.ndarray
    E: np.ndarray
    theta: np.ndarray
    std_errors: np.ndarray
    param_names: tuple[str, ...]
    r2: np.ndarray
    residual_rms: np.ndarray
    method: str
    derivative: str
    structure: Structure
    structure_imposed: str
    n_samples: int
    n_segments: int
    x0: np.ndarray
    status: str = "ok"
    reason: str = ""
    details: dict = field(default_factory=dict)

    def parameters(self) -> dict[str, tuple[float, float]]:
        """``{name: (value, standard error)}`` of the free parameters.

        Returns
        -------
        dict of str to (float, float)
            For each free parameter, in ``param_names`` order, its estimate and its
            one-sigma standard error, in the units of that entry of ``[A_cl | E]``
            (e.g. 1/s for a rate derivative such as ``M_q``).
        """
        return {
            k: (float(v), float(s))
            for k, v, s in zip(self.param_names, self.theta, self.std_errors, strict=True)
        }


@dataclass(frozen=True)
class ValidationResult:
    """Simulation of an identified model against measured states (Fig 12, 13).

    Attributes
    ----------
    fit_pct : ndarray, shape (n,)
        NRMSE fit per state, % (100 = perfect; MATLAB ``compare``).
    x_sim : ndarray, shape (N, n)
        Simulated states.
    """

    fit_pct: np.ndarray
    x_sim: np.ndarray


def identify(
    t: ArrayLike | Sequence[ArrayLike],
    x: ArrayLike | Sequence[ArrayLike],
    r: ArrayLike | Sequence[ArrayLike],
    structure: Structure | None = None,
    method: str = "output_error",
    derivative: str = "savgol",
    xdot: ArrayLike | Sequence[ArrayLike] | None = None,
    savgol_window: int | None = None,
    estimate_x0: bool = True,
    max_nfev: int = 200,
    chunk_samples: int | None = None,
) -> IdentificationResult:
    """Identify ``x' = A_cl x + E r`` from sampled data.

    Parameters
    ----------
    t : array_like, shape (N,), or list of such arrays (segments)
        Uniform sample times, s.
    x : array_like, shape (N, n), or list
        Measured states.
    r : array_like, shape (N,) or (N, m), or list
        Loop input (reference or measured inputs), held between samples.
    structure : Structure, optional
        Free and fixed entries of ``[A_cl | E]``; all free by default.
    method : {"output_error", "equation_error", "discrete"}
        Estimator (module docstring): simulated-state fit from the equation-error start,
        least squares on estimated derivatives, or one-step least squares converted with
        the matrix logarithm (exact for zero-order-hold data; structure imposed after).
    derivative : {"savgol", "central", "exact"}
        Derivative estimate for equation error (and for the output-error start).
    xdot : array_like, shape (N, n), or list of such arrays, optional
        Caller's state derivatives for ``derivative="exact"`` (one array per segment
        when ``t`` is a list).
    savgol_window : int, optional
        Savitzky–Golay window in samples (odd; default 7).
    estimate_x0 : bool
        Output error: estimate each segment's initial state (else use the measured one).
    max_nfev : int
        Output error: limit on residual evaluations per pass.
    chunk_samples : int, optional
        Output error: window length of the short-horizon first stage (default N/40,
        at least 20 samples).

    Returns
    -------
    IdentificationResult
        ``A_cl`` (n, n) and ``E`` (n, m), the free parameters with standard errors, the
        per-state R² and residual RMS, each segment's initial state, and ``status``
        (``"failed"`` with a ``reason`` when the output-error optimiser did not converge).

    Raises
    ------
    ValueError
        Wrong shapes, NaN/Inf, non-monotonic or non-uniform ``t``, fewer samples than
        parameters, rank-deficient regressors, or an unknown method; the message names
        the argument.

    References
    ----------
    Faruque et al. 2018, Sect 3.3, 5.2.1; Klein & Morelli 2006, ch. 5–6.

    Examples
    --------
    The micro-quadrotor loop (Eq 21) under the Eq 19 LQR gain, driven by the Fig 7 square
    wave at 100 Hz and sampled without noise: the discrete fit is exact for such
    zero-order-hold data.

    >>> import numpy as np
    >>> import oidviz as oid
    >>> plant = oid.microquad_position()
    >>> K, _ = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> t = oid.time_vector(40.0)
    >>> r = oid.square_wave_reference(t)
    >>> x = oid.simulate_closed_loop(plant.A, plant.B, K, t, r).x
    >>> res = oid.identify(
    ...     t, x, r, structure=oid.microquad_closed_loop_structure(), method="discrete"
    ... )
    >>> res.status, res.method
    ('ok', 'discrete')
    >>> A_cl = oid.closed_loop(plant.A, plant.B, K)
    >>> bool(np.allclose(res.A_cl, A_cl, atol=1e-8)), res.E.ravel().tolist()
    (True, [-1.0, 0.0, 0.0, 0.0, 0.0])
    >>> res.A_cl[3].round(2).tolist()  # the q row, where the feedback acts
    [35.67, 73.33, 37.74, -18.96, -143.91]

    (Eq 21 prints 35.67, 73.33, 37.68, −18.95, −143.7, from the rounded Eq 20 gain.)
    """
    if method not in METHODS:
        raise ValueError(f"method: unknown '{method}'; choose one of {METHODS}")
    if derivative not in DERIVATIVES:
        raise ValueError(f"derivative: unknown '{derivative}'; choose one of {DERIVATIVES}")
    segs = _segments(t, x, r)
    n, m = segs[0][1].shape[1], segs[0][2].shape[1]
    if structure is None:
        structure = Structure.full(n, m)
    if (structure.n, structure.m) != (n, m):
        raise ValueError(
            f"structure: built for n={structure.n}, m={structure.m} but the data "
            f"have n={n} states and m={m} inputs"
        )
    n_samples = sum(s[0].size for s in segs)
    x0_meas = np.array([xs[0] for _, xs, _ in segs])
    details: dict = {}
    status, reason = "ok", ""
    if method == "discrete":
        theta, std, r2, rms, _, logm_err = _discrete(segs, structure)
        deriv_used, imposed, x0 = "none", "projected", x0_meas
        details["logm_error_estimate"] = logm_err
    else:
        theta, std, r2, rms, _ = _equation_error(segs, structure, derivative, xdot, savgol_window)
        deriv_used, imposed, x0 = derivative, "exact", x0_meas
        if method == "output_error":
            details["equation_error_start"] = theta.copy()
            # Stage 1, short horizons: the equation-error start is biased and may be
            # unstable, and a long simulation of an unstable model overflows, leaving the
            # optimiser no gradient. Windows that restart from the measured state bound
            # the divergence (multiple shooting); stage 2 fits the full horizon from there.
            chunks = _chunks(segs, chunk_samples)
            if len(chunks) > len(segs):
                theta, *_rest, det1, _ = _output_error(
                    chunks, structure, theta, False, max_nfev, passes=1
                )
                details["short_horizon_stage"] = {"windows": len(chunks), "nfev": det1["nfev"]}
            theta, std, r2, rms, x0, det, ok = _output_error(
                segs, structure, theta, estimate_x0, max_nfev
            )
            details.update(det)
            if not ok:
                status = "failed"
                reason = f"output-error optimiser did not converge: {det['optimizer_message']}"
    M = structure.matrix(theta)
    return IdentificationResult(
        A_cl=M[:, :n],
        E=M[:, n:],
        theta=theta,
        std_errors=std,
        param_names=structure.param_names,
        r2=r2,
        residual_rms=rms,
        method=method,
        derivative=deriv_used,
        structure=structure,
        structure_imposed=imposed,
        n_samples=n_samples,
        n_segments=len(segs),
        x0=x0,
        status=status,
        reason=reason,
        details=details,
    )


def fit_percent(x: np.ndarray, x_sim: np.ndarray) -> np.ndarray:
    """NRMSE fit per column, %: ``100 (1 − ‖x − x̂‖ / ‖x − mean(x)‖)`` (MATLAB ``compare``).

    Parameters
    ----------
    x : ndarray, shape (N, n)
        Measured signals, one per column.
    x_sim : ndarray, shape (N, n)
        Simulated (or predicted) signals, same units as ``x``.

    Returns
    -------
    ndarray, shape (n,)
        Fit per column, %: 100 for a perfect match, 0 for no better than the mean,
        negative when worse; NaN for a constant column of ``x``.
    """
    x = np.asarray(x, float)
    x_sim = np.asarray(x_sim, float)
    den = np.linalg.norm(x - x.mean(0), axis=0)
    num = np.linalg.norm(x - x_sim, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, 100.0 * (1.0 - num / den), np.nan)


def validate(
    A_cl: ArrayLike,
    E: ArrayLike,
    t: ArrayLike,
    x: ArrayLike,
    r: ArrayLike,
    x0: ArrayLike | None = None,
) -> ValidationResult:
    """Simulate an identified model against measured states (paper Fig 12).

    Parameters
    ----------
    A_cl : array_like, shape (n, n)
        The identified closed-loop state matrix.
    E : array_like, shape (n, m)
        Input matrix of the identified closed-loop model ``x' = A_cl x + E r``.
    t : array_like, shape (N,)
        Uniform sample times, s.
    x : array_like, shape (N, n)
        Measured states, best from another experiment than the fit (Fig 12 uses a noisy
        chirp where the fit used a square wave).
    r : array_like, shape (N,) or (N, m)
        Loop input, held between samples.
    x0 : array_like, shape (n,), optional
        Initial state of the simulation; default the measured ``x[0]``.

    Returns
    -------
    ValidationResult
        NRMSE fit per state (:func:`fit_percent`) and the simulated states.

    Examples
    --------
    The exact micro-quadrotor loop (Eq 21) checked on the Fig 12 noisy chirp:

    >>> import numpy as np
    >>> import oidviz as oid
    >>> from oidviz.control import noisy_chirp_reference
    >>> plant = oid.microquad_position()
    >>> K, _ = oid.lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    >>> A_cl, E = oid.closed_loop(plant.A, plant.B, K), oid.position_tracking_E()
    >>> t = oid.time_vector(30.0)
    >>> r = noisy_chirp_reference(t, seed=1)
    >>> x = oid.simulate_closed_loop(plant.A, plant.B, K, t, r).x
    >>> oid.validate(A_cl, E, t, x, r).fit_pct.round(6).tolist()
    [100.0, 100.0, 100.0, 100.0, 100.0]
    """
    t, x, r = _check_segment(t, x, r, None)
    x0 = x[0] if x0 is None else np.asarray(x0, float)
    x_sim = simulate(A_cl, E, t, r, x0).x
    return ValidationResult(fit_pct=fit_percent(x, x_sim), x_sim=x_sim)
