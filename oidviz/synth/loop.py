"""The ground-truth controller and the closed loop shared by every synthetic trial.

``K_true = lqr(A, B, Q_TRUE, R_TRUE)`` on the Eq 26 plant (Faruque et al. 2018) and the exact
ZOH simulation of ``x' = A_cl x + G u`` that :mod:`oidviz.synth.dhydei` drives with motor
noise, gusts and set-point moves. The loop is built once per process by :func:`true_loop`
(cached); its per-frame-rate discretisations are cached on the object under a lock.
"""

from __future__ import annotations

import functools
import threading
from typing import TYPE_CHECKING

import numpy as np
from scipy import signal

from oidviz.control import closed_loop, discretize, lqr
from oidviz.plants import drosophila_hydei

if TYPE_CHECKING:
    from oidviz.plants import LinearPlant

__all__ = ["Q_TRUE", "R_TRUE", "SynthError", "true_controller", "TrueLoop", "true_loop"]

Q_TRUE = np.diag([1.8e4, 3.0e4, 0.13, 1.35])
R_TRUE = np.diag([26.0, 257.0, 269.0])


class SynthError(RuntimeError):
    """The generator could not build a trial meeting its design (should not happen)."""


def true_controller(plant: LinearPlant | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K_true, Q_TRUE, R_TRUE)`` for the Eq 26 plant (or ``plant``), by :func:`lqr`.

    Parameters
    ----------
    plant : LinearPlant, optional
        Continuous-time plant with 4 states ``[u, w, q, theta]`` and 3 inputs
        ``[Phi, beta_c, phi_off]`` (Eq 26 order and SI units); default
        :func:`oidviz.plants.drosophila_hydei` (Faruque et al. 2018, Eq 26).

    Returns
    -------
    K_true : ndarray, shape (3, 4)
        The LQR gain of ``u = -K x`` (rad per state unit).
    Q : ndarray, shape (4, 4)
        A copy of :data:`Q_TRUE`, the state weight.
    R : ndarray, shape (3, 3)
        A copy of :data:`R_TRUE`, the input weight.
    """
    plant = drosophila_hydei() if plant is None else plant
    K, _ = lqr(plant.A, plant.B, Q_TRUE, R_TRUE)
    return K, Q_TRUE.copy(), R_TRUE.copy()


class TrueLoop:
    """Closed-loop matrices shared by all trials (build one with :func:`true_loop`)."""

    def __init__(self):
        plant = drosophila_hydei()
        self.plant = plant
        self.K, self.Q, self.R = true_controller(plant)
        self.A_cl = closed_loop(plant.A, plant.B, self.K)
        self.B = plant.B
        self.B_in = np.hstack([plant.B, np.eye(4)[:, :3]])
        self._disc: dict[float, tuple] = {}
        self._lock = threading.Lock()

    def _modal(self, dt: float) -> tuple:
        """Eigen-decomposition of the loop discretised at ``dt`` and its input matrices."""
        with self._lock:
            if dt not in self._disc:
                Phi, Gam_in = discretize(self.A_cl, self.B_in, dt)
                _, Gam_ref = discretize(self.A_cl, self.B @ self.K, dt)
                lam, V = np.linalg.eig(Phi)
                if np.linalg.cond(V) > 1e8:  # pragma: no cover - the loop has distinct poles
                    raise SynthError("closed-loop transition matrix is nearly defective")
                self._disc[dt] = (lam, V, np.linalg.inv(V), {"in": Gam_in, "ref": Gam_ref})
            return self._disc[dt]

    def sim(self, which: str, dt: float, u: np.ndarray) -> np.ndarray:
        """Exact ZOH simulation from x0 = 0 of ``x' = A_cl x + G u`` (G = B_in or B K_true).

        Same maths as :func:`oidviz.control.simulate` (modal form of the discretised loop),
        with the matrix exponential and eigen-decomposition computed once per frame rate.

        Parameters
        ----------
        which : {"in", "ref"}
            ``"in"``: ``G = B_in = [B, I[:, :3]]``, ``u`` holds the 3 motor-noise inputs
            ``[Phi, beta_c, phi_off]`` (rad) then 3 disturbance accelerations added to
            ``du/dt, dw/dt, dq/dt`` (m/s², m/s², rad/s²). ``"ref"``: ``G = B K_true``,
            ``u`` holds reference states ``[u, w, q, theta]`` the loop tracks
            (``u_c = -K (x - x_ref)``), state units.
        dt : float
            Sample interval, s (one frame, ``1 / frame_rate``); the discretisation is cached
            per distinct ``dt``.
        u : ndarray, shape (n, 6) for "in" or (n, 4) for "ref"
            Input samples, held constant over each interval (zero-order hold); the last row
            is not used.

        Returns
        -------
        ndarray, shape (n, 4)
            States ``[u, w, q, theta]`` (m/s, m/s, rad/s, rad) at the sample times, starting
            from ``x[0] = 0``.
        """
        lam, V, Vinv, gams = self._modal(dt)
        wz = u[:-1] @ (Vinv @ gams[which]).T
        z = np.zeros((u.shape[0], lam.size), dtype=complex)
        for i, li in enumerate(lam):
            z[1:, i] = signal.lfilter([1.0], [1.0, -li], wz[:, i])
        return (z @ V.T).real


@functools.cache
def true_loop() -> TrueLoop:
    """The :class:`TrueLoop` of the Eq 26 plant, built on first use and shared thereafter."""
    return TrueLoop()
