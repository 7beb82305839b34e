"""The micro-quadrotor case (paper Sect 4.1, 5.1.1–5.4.1): the answer is known, recover it.

Simulate the Eq 21 position-tracking loop under the LQR gain of the Eq 19 weights, add
measurement noise, run the OID chain on the sampled states and reference alone, and
compare K̂ and Q̂/R̂ with the design (and with the paper's printed figures).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oidviz.blas import single_threaded
from oidviz.control import (
    lqr,
    noisy_chirp_reference,
    position_tracking_E,
    simulate_closed_loop,
    square_wave_reference,
    time_vector,
)
from oidviz.identify import microquad_closed_loop_structure
from oidviz.ml_lqr.output_error import OutputErrorLQRResult, fit_lqr_output_error
from oidviz.pipeline import OIDResult, optimal_identification
from oidviz.plants import microquad_position

__all__ = ["MicroquadCase", "run_microquad", "PAPER", "Q_DESIGN", "R_DESIGN", "MAX_NOISE"]

Q_DESIGN = np.diag([10.0, 10.0, 5.0, 1.0, 1.0])  # Eq 19
R_DESIGN = np.array([[20.0]])  # Eq 19
#: largest measurement noise accepted, as a fraction of each state's SD
MAX_NOISE = 1.0

# Figures printed in the paper, for side-by-side comparison only (never used to compute).
PAPER = {
    "K_eq20": [-0.7071, -1.4536, -0.6250, 0.1853, 1.7632],
    "K_hat_eq28": [-0.7033, -1.446, -0.6208, 0.1831, 1.748],
    "K_deviation_pct_range": [0.54, 1.16],
    "QR_hat_eq30": [0.49, 0.49, 0.25, 0.049, 0.052],
    "QR_mean_error_pct": 2.1,
    "A_cl_q_row_identified": [35.48, 72.93, 37.47, -18.84, -142.98],
}


@dataclass(frozen=True)
class MicroquadCase:
    """Inputs, truth and OID result of one micro-quadrotor run.

    Attributes
    ----------
    K_true : ndarray, shape (1, 5)
        LQR gain of (Q_design, R_design) on Eq 14 (our Riccati solve).
    QR_design : ndarray, shape (5,)
        diag(Q)/R of Eq 19.
    result : OIDResult
    t, x_true, x_meas, r : ndarray
        Fit data (100 Hz by default).
    noise, seed : float, int
    """

    K_true: np.ndarray
    QR_design: np.ndarray
    result: OIDResult
    t: np.ndarray
    x_true: np.ndarray
    x_meas: np.ndarray
    r: np.ndarray
    noise: float
    seed: int
    ml: OutputErrorLQRResult | None = None

    @property
    def QR_error_pct_ml(self) -> np.ndarray | None:
        """Per-entry |Q̂/R̂ − Q/R| / (Q/R) of the ML-LQR estimate, % (None when not run)."""
        if self.ml is None or self.ml.QR_rel is None:
            return None
        return 100 * np.abs(self.ml.QR_rel - self.QR_design) / self.QR_design

    @property
    def K_deviation_pct(self) -> np.ndarray:
        """Per-entry |K̂ − K| / |K|, %."""
        return 100 * np.abs(self.result.K[0] - self.K_true[0]) / np.abs(self.K_true[0])

    @property
    def QR_hat(self) -> np.ndarray | None:
        """diag(Q̂)/R̂ (R̂ normalised to 1), or None when the inverse failed."""
        inv = self.result.inverse
        if inv.Q is None:
            return None
        return np.diag(inv.Q) / inv.R[0, 0]

    @property
    def QR_error_pct(self) -> np.ndarray | None:
        qr = self.QR_hat
        return None if qr is None else 100 * np.abs(qr - self.QR_design) / self.QR_design

    def to_dict(self) -> dict:
        """JSON-ready summary (the keys of ``oidviz microquad --json``).

        Returns
        -------
        dict
            Plain floats, lists and strings: the noise and seed, the identification
            method, ``K_true`` and ``K_hat`` (5 entries each) with their per-entry
            deviation, %, the identified ``A_cl_hat`` (5 × 5) and its parameters with
            standard errors, the design and recovered diag(Q)/R with the per-entry
            error, %, the inverse-LQR status and gain error, the validation fit per
            state, %, the ML-LQR estimate when run (else None) and the paper's printed
            values under ``"paper"``. Entries that do not exist (no weights when the
            inverse failed) are None.
        """
        res = self.result
        inv = res.inverse
        qr = self.QR_hat
        err = self.QR_error_pct
        offdiag = None
        if inv.Q is not None:
            off = inv.Q - np.diag(np.diag(inv.Q))
            offdiag = float(np.abs(off).max() / np.abs(np.diag(inv.Q)).max())
        return {
            "noise": self.noise,
            "seed": self.seed,
            "method": res.identification.method,
            "derivative": res.identification.derivative,
            "K_true": self.K_true[0].tolist(),
            "K_hat": res.K[0].tolist(),
            "K_deviation_pct": self.K_deviation_pct.tolist(),
            "K_max_deviation_pct": float(self.K_deviation_pct.max()),
            "A_cl_hat": res.identification.A_cl.tolist(),
            "parameters": {
                k: {"value": v, "std_error": s}
                for k, (v, s) in res.identification.parameters().items()
            },
            "gain_relative_residual": res.gain.relative_residual,
            "QR_design": self.QR_design.tolist(),
            "QR_hat": None if qr is None else qr.tolist(),
            "QR_error_pct": None if err is None else err.tolist(),
            "QR_mean_error_pct": None if err is None else float(err.mean()),
            "Q_hat_max_offdiag_ratio": offdiag,
            "inverse_status": inv.status,
            "inverse_reason": inv.reason,
            "inverse_gain_error": inv.gain_error,
            "validation_fit_pct": (
                None if res.validation is None else res.validation.fit_pct.tolist()
            ),
            "status": res.status,
            "reason": res.reason,
            "ml_lqr": None
            if self.ml is None
            else {
                **self.ml.to_dict(),
                "QR_error_pct": _list(self.QR_error_pct_ml),
                "QR_mean_error_pct": None
                if self.QR_error_pct_ml is None
                else float(self.QR_error_pct_ml.mean()),
            },
            "paper": PAPER,
        }


def _list(a):
    return None if a is None else np.asarray(a).tolist()


@single_threaded
def run_microquad(
    noise: float = 0.0,
    seed: int = 0,
    method: str = "output_error",
    derivative: str = "savgol",
    duration: float = 40.0,
    rate_hz: float = 100.0,
    Q: np.ndarray | None = None,
    R: np.ndarray | None = None,
    objective: str = "max_diagonal",
    ml_lqr: bool = False,
) -> MicroquadCase:
    """Simulate Eq 21 with the Fig 7 reference, add noise, and run OID.

    Parameters
    ----------
    noise : float
        Measurement noise σ as a fraction of each state's standard deviation
        (0.01 = 1% RMS), white Gaussian, independent per state.
    seed : int
        Seed of the noise (and of the validation chirp's noise).
    method, derivative : str
        Identification method (see :func:`oidviz.identify.identify`).
    duration, rate_hz : float
        Length of the fit experiment (s) and sample rate (Hz; Sect 4.1.1: 100 Hz).
    Q, R : array_like, optional
        Design weights (default Eq 19).
    objective : str
        Inverse-LQR objective.
    ml_lqr : bool
        Also estimate the weights directly over the LQR family
        (:func:`oidviz.ml_lqr.output_error.fit_lqr_output_error`), beside the OID chain.

    Returns
    -------
    MicroquadCase
        The true gain and design weights, the fit data (times, true and measured states,
        reference) and the :class:`~oidviz.pipeline.OIDResult` of the chain (validated
        on a separate noisy chirp, Fig 12), plus the ML-LQR result when requested.

    Raises
    ------
    ValueError
        ``noise`` negative, not finite, or above :data:`MAX_NOISE`.
    """
    if not (noise >= 0 and np.isfinite(noise)):
        raise ValueError(f"noise: must be a non-negative fraction, got {noise}")
    if noise > MAX_NOISE:
        raise ValueError(
            f"noise: at most {MAX_NOISE:g} (a noise SD equal to each state's SD: beyond it "
            f"the measured states are mostly noise), got {noise:g}"
        )
    plant = microquad_position()
    Q = Q_DESIGN if Q is None else np.asarray(Q, float)
    R = R_DESIGN if R is None else np.atleast_2d(np.asarray(R, float))
    K_true, _ = lqr(plant.A, plant.B, Q, R)
    rng = np.random.default_rng(seed)
    t = time_vector(duration, rate_hz)
    r = square_wave_reference(t)
    x_true = simulate_closed_loop(plant.A, plant.B, K_true, t, r).x
    x_meas = x_true + noise * x_true.std(0) * rng.standard_normal(x_true.shape)
    # Validation on a different input (Fig 12): a noisy chirp, measured with the same noise.
    tv = time_vector(min(duration, 30.0), rate_hz)
    rv = noisy_chirp_reference(tv, seed=seed + 1)
    xv_true = simulate_closed_loop(plant.A, plant.B, K_true, tv, rv).x
    xv = xv_true + noise * xv_true.std(0) * rng.standard_normal(xv_true.shape)
    result = optimal_identification(
        plant,
        t,
        x_meas,
        r,
        structure=microquad_closed_loop_structure(),
        method=method,
        derivative=derivative,
        objective=objective,
        validation_data=(tv, xv, rv),
    )
    ml = None
    if ml_lqr:
        ml = fit_lqr_output_error(plant.A, plant.B, position_tracking_E(plant.n), t, x_meas, r)
    return MicroquadCase(
        K_true, np.diag(Q) / R[0, 0], result, t, x_true, x_meas, r, float(noise), int(seed), ml
    )
