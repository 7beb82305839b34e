"""LQR synthesis, closed-loop simulation and reference signals (Eq 15–21)."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy import signal

from oidviz.control import (
    LQRError,
    Simulation,
    closed_loop,
    lqr,
    noisy_chirp_reference,
    position_tracking_E,
    simulate,
    simulate_closed_loop,
    square_wave_reference,
    time_vector,
)
from oidviz.plants import microquad_position

# Our own Riccati solve for Faruque et al. 2018 Eq 14 with the Eq 19 weights (the paper's
# Eq 20 prints −0.6250 and 1.7632 for the last two, from rounded plant coefficients).
K_EQ20_OURS = [-0.7071, -1.4537, -0.6260, 0.1853, 1.7671]


def test_lqr_reproduces_eq20():
    p = microquad_position()
    K, P = lqr(p.A, p.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    np.testing.assert_allclose(K[0], K_EQ20_OURS, atol=6e-5)
    # Riccati residual (analytic definition of the solution).
    res = p.A.T @ P + P @ p.A - P @ p.B @ p.B.T @ P / 20.0 + np.diag([10, 10, 5, 1, 1.0])
    assert np.abs(res).max() < 1e-8
    assert np.all(np.linalg.eigvals(closed_loop(p.A, p.B, K)).real < 0)


def test_closed_loop_matches_eq21():
    p = microquad_position()
    K, _ = lqr(p.A, p.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    A_cl = closed_loop(p.A, p.B, K)
    # Eq 21's q row, printed with the paper's K (ours differs in the 3rd digit).
    np.testing.assert_allclose(A_cl[3], [35.67, 73.33, 37.68, -18.95, -143.7], rtol=4e-3)


def test_lqr_errors_name_the_condition():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(LQRError, match="not stabilisable"):
        lqr(A, B, np.eye(2), 1.0)
    with pytest.raises(LQRError, match="Q: must be positive semidefinite"):
        lqr(-np.eye(2), np.eye(2), -np.eye(2), np.eye(2))
    with pytest.raises(LQRError, match="R: must be positive definite"):
        lqr(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))
    with pytest.raises(LQRError, match="Q: must be symmetric"):
        lqr(-np.eye(2), np.eye(2), [[1, 1], [0, 1]], np.eye(2))
    with pytest.raises(ValueError, match="B: expected"):
        lqr(np.eye(2), np.ones((3, 1)), np.eye(2), 1.0)
    with pytest.raises(ValueError, match="A: contains NaN"):
        lqr([[np.nan]], [[1.0]], [[1.0]], 1.0)


def test_simulate_matches_scipy_lsim_zoh():
    p = microquad_position()
    K, _ = lqr(p.A, p.B, np.eye(5), np.eye(1))
    t = time_vector(10.0, 100.0)
    r = square_wave_reference(t, step_s=2.0)
    x = simulate_closed_loop(p.A, p.B, K, t, r).x
    sys = signal.StateSpace(
        closed_loop(p.A, p.B, K), position_tracking_E(), np.eye(5), np.zeros((5, 1))
    )
    _, y, _ = signal.lsim(sys, r, t, interp=False)  # independent ZOH implementation
    np.testing.assert_allclose(x, y, atol=1e-10)


def test_simulate_free_response_is_matrix_exponential():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    t = np.linspace(0, 3, 301)
    x = simulate(A, np.zeros((2, 1)), t, np.zeros(t.size), x0=[1.0, 0.0]).x
    np.testing.assert_allclose(x[-1], sla.expm(3 * A) @ [1.0, 0.0], atol=1e-12)


def test_simulate_returns_a_frozen_simulation_with_its_times():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    t = np.linspace(0, 1, 11)
    sim = simulate(A, np.ones((2, 1)), t, np.ones(t.size))
    assert isinstance(sim, Simulation) and sim.x.shape == (11, 2)
    np.testing.assert_array_equal(sim.t, t)
    with pytest.raises(AttributeError):
        sim.x = sim.x  # frozen
    with pytest.raises(TypeError):
        Simulation(t, sim.x)  # keyword-only


def test_step_tracking_steady_state_is_reference():
    # Integral action (x_i integrates x − r, Eq 16–18): x → r for a constant r.
    p = microquad_position()
    K, _ = lqr(p.A, p.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    t = time_vector(60.0, 100.0)
    x = simulate_closed_loop(p.A, p.B, K, t, np.full(t.size, 0.3)).x
    assert x[-1, 1] == pytest.approx(0.3, abs=1e-6)


def test_references_and_rates():
    t = time_vector(40.0)
    assert t.size == 4001 and t[1] == pytest.approx(0.01)  # 100 Hz default (Sect 4.1.1)
    r = square_wave_reference(t)
    assert set(np.round(np.unique(r), 6)) <= {-0.5, -0.25, 0.0, 0.25, 0.5}
    c1 = noisy_chirp_reference(t, seed=1)
    c2 = noisy_chirp_reference(t, seed=1)
    np.testing.assert_array_equal(c1, c2)
    with pytest.raises(ValueError, match="rate_hz"):
        time_vector(1.0, 0.0)
    with pytest.raises(ValueError, match="u: expected shape"):
        simulate(np.eye(2), np.ones((2, 1)), t[:5], np.zeros((4, 1)))
