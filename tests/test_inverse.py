"""Inverse LQR (Eq 9–12; Priess et al. 2015)."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from oidviz.control import LQRError, lqr
from oidviz.extract import extract_gain
from oidviz.inverse import inverse_lqr, necessary_conditions
from oidviz.plants import drosophila_hydei, microquad_position

# Eq 27: identified D. hydei closed loop at u0 = 368.4 mm/s.
A_CL_EQ27 = np.array(
    [
        [-511.4, 174.7, 0.0, -9.806],
        [1795.0, -697.7, 368.4, 0.0],
        [1.542, 0.6319, -37.9, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ]
)
# Eq 29 as printed (4 significant digits).
K_EQ29 = np.array(
    [
        [106.5, -41.15, 21.91, 1.831e-6],
        [48.57, -16.67, -0.3413, -0.0003465],
        [-44.06, 17.7, -11.6, -8.536e-5],
    ]
)


def test_microquad_exact_gain_recovers_design_ratio():
    # facts.md: max-diagonal inverse of the exact Eq 20 gain gives Q/R =
    # diag(0.5, 0.5, 0.25, 0.05, 0.05) (Eq 19 divided by R = 20).
    plant = microquad_position()
    K, _ = lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    res = inverse_lqr(plant.A, plant.B, K)
    assert res.status == "optimal", res.reason
    assert res.R[0, 0] == pytest.approx(1.0)
    np.testing.assert_allclose(np.diag(res.Q), [0.5, 0.5, 0.25, 0.05, 0.05], rtol=1e-4)
    off = res.Q - np.diag(np.diag(res.Q))
    assert np.abs(off).max() < 1e-6
    assert res.gain_error < 1e-6
    assert res.solver_stats["solver"].upper() == "CLARABEL"


def test_condition_objective_also_reproduces_gain():
    plant = microquad_position()
    K, _ = lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    res = inverse_lqr(plant.A, plant.B, K, objective="condition")
    assert res.status == "optimal", res.reason
    assert res.gain_error < 1e-5
    assert np.linalg.eigvalsh(res.Q).min() > 0  # condition objective keeps Q ⪰ I (scaled)


@st.composite
def lqr_problems(draw):
    n = draw(st.integers(1, 8))
    p = draw(st.integers(1, min(4, n)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, p))
    k = draw(st.integers(1, n))  # Q may be rank-deficient: Q = M Mᵀ with M n × k
    M = rng.standard_normal((n, k))
    Q = M @ M.T
    L = rng.standard_normal((p, p))
    R = L @ L.T + 0.1 * np.eye(p)
    return A, B, Q, R, (n, p, k, seed)


@settings(
    max_examples=int(os.environ.get("OIDVIZ_HYP_EXAMPLES", 60)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(lqr_problems())
def test_property_forward_inverse_forward(problem):
    # Property (STYLE.md): K = lqr(Q, R) → inverse_lqr → lqr(Q̂, R̂) reproduces K.
    A, B, Q, R, _ = problem  # last item (n, p, rank Q, seed) identifies a failing case
    try:
        K, _ = lqr(A, B, Q, R)
    except LQRError:
        assume(False)  # (A, Q^½) not detectable: no LQR gain to invert
    assume(np.linalg.norm(K) < 1e4)
    res = inverse_lqr(A, B, K)
    assert res.status == "optimal", res.reason
    K2, _ = lqr(A, B, res.Q, res.R)
    assert np.linalg.norm(K2 - K) / np.linalg.norm(K) < 1e-4
    assert np.linalg.eigvalsh(res.Q).min() > -1e-7 * np.abs(res.Q).max()
    assert np.linalg.eigvalsh(res.R).min() > 0
    assert np.trace(res.R) == pytest.approx(B.shape[1])


def test_insect_exact_khat_is_not_optimal_and_says_why():
    # facts.md: K̂ from Eq 26/27 has K̂B eigenvalues ≈ 744.8, 232 ± 1512j, so no
    # Q ⪰ 0, R ≻ 0 exists; the paper's Eq 31 weights are indefinite.
    plant = drosophila_hydei()
    K = extract_gain(plant.A, plant.B, A_CL_EQ27).K
    res = inverse_lqr(plant.A, plant.B, K)
    assert res.status != "optimal"
    assert "KB_real_nonnegative" in res.reason
    assert not res.conditions["KB_real_nonnegative"][0]
    assert res.conditions["closed_loop_hurwitz"][0]
    lam = np.linalg.eigvals(K @ plant.B)
    assert np.sort(np.abs(lam.imag))[-1] == pytest.approx(1512, rel=2e-3)
    assert res.status == "approximate"
    # The approximate inverse returns a genuine LQR gain of its weights and its distance.
    K_opt, _ = lqr(plant.A, plant.B, res.Q, res.R)
    np.testing.assert_allclose(K_opt, res.K_opt, rtol=1e-6, atol=1e-9)
    assert res.gain_error == pytest.approx(
        np.linalg.norm(res.K_opt - K) / np.linalg.norm(K), rel=1e-9
    )
    assert 0 < res.gain_error < 1.0


def test_rounded_eq29_is_caught_by_stability_check():
    # facts.md: A − B·K29 has an eigenvalue ≈ +0.066 (B entries ~3e4 amplify rounding).
    plant = drosophila_hydei()
    res = inverse_lqr(plant.A, plant.B, K_EQ29)
    assert res.status == "infeasible"
    assert "closed_loop_hurwitz" in res.reason
    worst = np.linalg.eigvals(plant.A - plant.B @ K_EQ29).real.max()
    assert worst == pytest.approx(0.066, abs=0.002)
    assert res.Q is None and np.isnan(res.gain_error)


def test_not_stabilisable_is_named():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not controllable
    res = inverse_lqr(A, B, np.array([[0.0, 1.0]]))
    assert res.status == "infeasible"
    assert "stabilisable" in res.reason


def test_necessary_conditions_hold_for_true_lqr_gain():
    plant = microquad_position()
    K, _ = lqr(plant.A, plant.B, np.eye(5), np.eye(1))
    cond = necessary_conditions(plant.A, plant.B, K)
    assert all(ok for ok, _ in cond.values())


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"A": np.ones((2, 3))}, "A"),
        ({"B": np.ones((3, 1))}, "B"),
        ({"K": np.ones((1, 3))}, "K"),
        ({"K": np.array([[np.nan, 0.0]])}, "K"),
        ({"A": np.array([[np.inf, 0], [0, 1.0]])}, "A"),
        ({"objective": "nope"}, "objective"),
    ],
)
def test_bad_input_names_argument(kwargs, word):
    args = {"A": -np.eye(2), "B": np.ones((2, 1)), "K": np.ones((1, 2))}
    args.update(kwargs)
    with pytest.raises(ValueError, match=word):
        inverse_lqr(**args)
