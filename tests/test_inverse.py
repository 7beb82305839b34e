"""Inverse LQR (Eq 9–12; Priess et al. 2015)."""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from oidviz.control import LQRError, lqr
from oidviz.extract import extract_gain
from oidviz.inverse import inverse_lqr, necessary_conditions
from oidviz.plants import EQ27_A_CL, EQ29_K, drosophila_hydei, microquad_position

# The paper's Eq 27 closed loop and Eq 29 gain, as printed (oidviz.plants).
A_CL_EQ27, K_EQ29 = EQ27_A_CL, EQ29_K


def test_microquad_exact_gain_recovers_design_ratio():
    # Analytic: Faruque et al. 2018 Eq 19 divided by R = 20 is Q/R =
    # diag(0.5, 0.5, 0.25, 0.05, 0.05); the max-diagonal inverse (Eq 12) of the exact
    # Eq 20 gain recovers it (round trip).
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


def lqr_problem(n, p, k, seed):
    """Random plant (n states, p inputs) and weights: Q = M Mᵀ of rank ≤ k, R ≻ 0."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, p))
    M = rng.standard_normal((n, k))
    Q = M @ M.T
    L = rng.standard_normal((p, p))
    R = L @ L.T + 0.1 * np.eye(p)
    return A, B, Q, R, (n, p, k, seed)


@st.composite
def lqr_problems(draw):
    n = draw(st.integers(1, 8))
    p = draw(st.integers(1, min(4, n)))
    seed = draw(st.integers(0, 2**32 - 1))
    k = draw(st.integers(1, n))  # Q may be rank-deficient: Q = M Mᵀ with M n × k
    return lqr_problem(n, p, k, seed)


@pytest.mark.slow
@settings(
    max_examples=int(os.environ.get("OIDVIZ_HYP_EXAMPLES", 60)),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(lqr_problems())
@example(lqr_problem(8, 1, 1, 3))  # cond(P) = 4.1e9: the solver gives up (below)
@example(lqr_problem(8, 1, 1, 1408))  # cond(P) = 3.6e13: optimal, K error 1.09e-4
def test_property_forward_inverse_forward(problem):
    # Property (STYLE.md): K = lqr(Q, R) → inverse_lqr → lqr(Q̂, R̂) reproduces K.
    A, B, Q, R, _ = problem  # last item (n, p, rank Q, seed) identifies a failing case
    try:
        K, P = lqr(A, B, Q, R)
    except LQRError:
        assume(False)  # (A, Q^½) not detectable: no LQR gain to invert
    assume(np.linalg.norm(K) < 1e4)
    res = inverse_lqr(A, B, K)
    cond_P = np.linalg.cond(P)
    # The exact SDP finds weights for every LQR gain whose Riccati solution is not near
    # singular. Beyond that Clarabel can give up (found: n = 8, p = 1, rank Q = 1, seed 3:
    # cond(P) = 4.1e9, ‖K‖ = 6903, "infeasible_inaccurate"); the inverse must then say so
    # and fall back to the approximate inverse, whose gain error it reports truthfully.
    if cond_P < 1e9:
        assert res.status == "optimal", res.reason
    else:
        assert res.status in ("optimal", "approximate"), res.reason
        if res.status == "approximate":
            assert "infeasible" in res.reason or "inaccurate" in res.reason, res.reason
    K2, _ = lqr(A, B, res.Q, res.R)
    err = np.linalg.norm(K2 - K) / np.linalg.norm(K)
    # The reported gain error is the reproduction error, whatever the conditioning ...
    assert res.gain_error == pytest.approx(err, rel=1e-6, abs=1e-12)
    # ... and it is small unless the Riccati solution is near singular: the SDP is solved to
    # Clarabel's tolerances (~1e-8), and the K error grows with cond(P) (found: n = 8, p = 1,
    # rank Q = 1, seed 1408: cond(P) = 3.6e13, error 1.09e-4).
    if res.status == "optimal" and cond_P < 1e10:
        assert err < 1e-4, (err, cond_P)
    assert np.linalg.eigvalsh(res.Q).min() > -1e-7 * np.abs(res.Q).max()
    assert np.linalg.eigvalsh(res.R).min() > 0
    assert np.trace(res.R) == pytest.approx(B.shape[1])


@pytest.mark.slow
def test_insect_exact_khat_is_not_optimal_and_says_why():
    # Faruque et al. 2018 Eq 7 on Eq 26/27: K̂B has eigenvalues ≈ 744.8, 232 ± 1512j, but
    # any LQR gain K = R⁻¹BᵀP has KB = R⁻¹(BᵀPB) with real non-negative eigenvalues, so no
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
    # Faruque et al. 2018 Eq 29 is printed to 4 significant digits; with the Eq 26 plant,
    # A − B·K29 has an eigenvalue ≈ +0.066 (B entries ~3e4 amplify the rounding).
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


# --- Warm start of the approximate inverse (the app's crop drag) -----------------------------


@pytest.fixture(scope="module")
def eq27_cold():
    """Eq 26 plant, K̂ from Eq 27 by Eq 7 (the approximate case above) and its cold solve."""
    plant = drosophila_hydei()
    K = extract_gain(plant.A, plant.B, A_CL_EQ27).K
    return plant, K, inverse_lqr(plant.A, plant.B, K)


@pytest.fixture(scope="module")
def eq27_nearby(eq27_cold):
    """The next crop of a drag, in effect: Eq 27's A_cl with every entry perturbed by 1%
    (seed 0), then Eq 7 -- a K̂ 0.5% away -- and its cold solve."""
    plant, K, _ = eq27_cold
    rng = np.random.default_rng(0)
    K1 = extract_gain(plant.A, plant.B, A_CL_EQ27 * (1 + 0.01 * rng.standard_normal((4, 4)))).K
    assert 0 < np.linalg.norm(K1 - K) / np.linalg.norm(K) < 0.01
    cold1 = inverse_lqr(plant.A, plant.B, K1)
    assert cold1.status == "approximate", cold1.reason  # still stable, still no exact weights
    return K1, cold1


def _scaled_dist(plant, K_a, K_b, K_norm):
    """‖K_a − K_b‖/‖K_norm‖ in the balanced coordinates the refinement minimises."""
    from oidviz.inverse import _balance

    dx, du = _balance(plant.A, plant.B, np.zeros_like(K_a))
    s = dx[None, :] / du[:, None]
    return np.linalg.norm((K_a - K_b) * s) / np.linalg.norm(K_norm * s)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lqr_problems())
def test_property_refinement_riccati_matches_scipy(problem):
    # The refinement's Hamiltonian-eigenvector Riccati solve (rewritten for speed) gives the
    # gain of oidviz.control.lqr (scipy's solve_continuous_are) for every problem.
    from oidviz.inverse import _lqr_fast

    A, B, Q, R, _ = problem
    try:
        K, _ = lqr(A, B, Q, R)
    except LQRError:
        assume(False)
    assume(np.linalg.norm(K) < 1e4)
    try:
        K_fast = _lqr_fast(A, B, Q, R)
    except np.linalg.LinAlgError:
        assume(False)  # eigenvalues near the imaginary axis: the refinement treats as invalid
    assert np.linalg.norm(K_fast - K) <= 1e-7 * max(np.linalg.norm(K), 1.0)


def _reference_riccati_gain(A, B, Q, R):
    """The refinement's Riccati gain written the straightforward way: the Hamiltonian
    [[A, −BR⁻¹Bᵀ], [−Q, −Aᵀ]] built with np.block, P from its stable invariant subspace
    (P = U₂U₁⁻¹, symmetrised), K = R⁻¹BᵀP (eigenvector method: Potter 1966, SIAM J Appl
    Math 14:496)."""
    n = A.shape[0]
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    w, V = np.linalg.eig(H)
    stable = w.real < 0
    if stable.sum() != n:
        raise np.linalg.LinAlgError("Hamiltonian has eigenvalues on the imaginary axis")
    U = V[:, stable]
    P = np.linalg.solve(U[:n].T, U[n:].T).T.real
    return np.linalg.solve(R, B.T @ (0.5 * (P + P.T)))


def _reference_from_chol(v, n):
    """Q = LLᵀ from the row-major lower-triangle entries of L (np.tril_indices every call)."""
    L = np.zeros((n, n))
    L[np.tril_indices(n)] = v
    return L @ L.T


@pytest.mark.slow
def test_cold_approximate_unchanged_by_faster_residual(eq27_cold, monkeypatch):
    # The refinement's residual was rewritten for speed (Hamiltonian filled in place, cached
    # triangle indices). Property: the Levenberg–Marquardt iterates are deterministic, so a
    # residual that computes the same numbers gives the same answer — the cold solve with
    # the straightforward residual above must return the same weights, gain and start.
    # (Measured: identical to the last bit. scipy's QZ-based ARE solver is several times slower
    # and, on this stiff plant, steers LM to a different end point, so it is not the reference.)
    import oidviz.inverse.approximate as inv  # where the refinement looks them up

    plant, K, cold = eq27_cold
    calls = []

    def counted(fn):
        def wrapper(*args):
            calls.append(fn.__name__)
            return fn(*args)

        return wrapper

    monkeypatch.setattr(inv, "_lqr_fast", counted(_reference_riccati_gain))
    monkeypatch.setattr(inv, "_from_chol", counted(_reference_from_chol))
    ref = inverse_lqr(plant.A, plant.B, K)
    # the reference residual is the one that ran (a patch that misses proves nothing)
    assert {"_reference_riccati_gain", "_reference_from_chol"} <= set(calls)
    assert cold.status == ref.status == "approximate", cold.reason
    assert cold.solver_stats["refine_start"] == ref.solver_stats["refine_start"]
    assert cold.solver_stats["refine_nfev"] == ref.solver_stats["refine_nfev"]
    assert cold.solver_stats["refine_objective"] == pytest.approx(
        ref.solver_stats["refine_objective"], rel=1e-9
    )
    np.testing.assert_allclose(cold.Q, ref.Q, rtol=1e-9, atol=1e-12 * np.abs(ref.Q).max())
    np.testing.assert_allclose(cold.R, ref.R, rtol=1e-9, atol=1e-12 * np.abs(ref.R).max())
    np.testing.assert_allclose(cold.K_opt, ref.K_opt, rtol=1e-9, atol=1e-12 * np.abs(K).max())
    # Round trip of the answer itself: K_opt is the LQR gain of the returned weights (scipy's
    # ARE solve) and gain_error is its relative distance from K̂.
    K_opt, _ = lqr(plant.A, plant.B, cold.Q, cold.R)
    np.testing.assert_allclose(K_opt, cold.K_opt, rtol=1e-6, atol=1e-9 * np.abs(K).max())
    assert cold.gain_error == pytest.approx(
        np.linalg.norm(cold.K_opt - K) / np.linalg.norm(K), rel=1e-12
    )
    assert "warm_start" not in cold.solver_stats


def test_warm_start_same_gain_reproduces_cold(eq27_cold):
    # Warm start = the cold solution of the same K̂: the warm route is taken, skips the SDP,
    # and returns the cold gain within 1e-3 relative (measured 2e-5: a few more LM steps
    # from the cold end point), never a worse objective (LM only descends).
    plant, K, cold = eq27_cold
    warm = inverse_lqr(plant.A, plant.B, K, warm_start=(cold.Q, cold.R, K))
    ws = warm.solver_stats["warm_start"]
    assert warm.status == "approximate"
    assert ws["used"] and warm.solver_stats["refine_start"] == "warm start"
    assert ws["delta"] == 0.0 and ws["nfev"] <= 15
    assert warm.S is None and "cross_term" not in warm.solver_stats
    assert np.linalg.norm(warm.K_opt - cold.K_opt) <= 1e-3 * np.linalg.norm(cold.K_opt)
    assert warm.solver_stats["refine_objective"] <= cold.solver_stats["refine_objective"] + 1e-12
    # A genuine LQR gain of the returned weights, and its reported distance from K̂.
    K_opt, _ = lqr(plant.A, plant.B, warm.Q, warm.R)
    np.testing.assert_allclose(K_opt, warm.K_opt, rtol=1e-6, atol=1e-9)
    assert warm.gain_error == pytest.approx(
        np.linalg.norm(warm.K_opt - K) / np.linalg.norm(K), rel=1e-9
    )


def test_warm_start_nearby_gain_respects_its_bound(eq27_cold, eq27_nearby):
    # Next crop of a drag: warm start = the previous crop's solution and K̂. The recorded
    # δ and e_ref are recomputed independently here (triangle-inequality bound of
    # inverse_lqr), and the accepted result's objective is within warm_tol of the cold solve
    # of the new K̂. The bound's premise (the previous solve was the best for its K̂) cannot
    # be checked: on this plant neither solve converges in its budget (measured: warm
    # 0.0316, cold 0.0136 in the balanced relative residual, gains 0.437 vs 0.433 relative).
    plant, K, cold = eq27_cold
    K1, cold1 = eq27_nearby
    warm = inverse_lqr(plant.A, plant.B, K1, warm_start=(cold.Q, cold.R, K))
    ws = warm.solver_stats["warm_start"]
    assert ws["used"], ws["reason"]
    assert ws["delta"] == pytest.approx(_scaled_dist(plant, K1, K, K1), rel=1e-9)
    assert ws["delta"] > 0
    assert ws["objective_ref"] == pytest.approx(_scaled_dist(plant, cold.K_opt, K, K1), rel=1e-5)
    assert ws["bound"] == pytest.approx(ws["objective"] - ws["objective_ref"] + ws["delta"])
    assert ws["objective"] <= ws["objective_start"] + 1e-12  # LM only descends
    # Hence the bound never exceeds 2δ (the start is within δ of the previous end point):
    # it caps how far a warm result can drift per step, not its quality — the warm objective
    # here is ~2× the cold one (0.0316 vs 0.0136). That is why the app shows warm results as
    # provisional and re-solves cold when the crop rests (tests/test_app_worker.py).
    assert ws["bound"] <= 2 * ws["delta"] + 1e-12
    assert cold1.solver_stats["refine_objective"] < ws["objective"]
    K_opt, _ = lqr(plant.A, plant.B, warm.Q, warm.R)
    np.testing.assert_allclose(K_opt, warm.K_opt, rtol=1e-6, atol=1e-9)


def test_rejected_warm_start_falls_back_to_cold(eq27_cold, eq27_nearby):
    # With warm_tol = 0 the bound (0.0149 here, > 0 as asserted) fails: the full multi-start
    # runs and returns exactly the cold answer, with the rejection recorded.
    plant, K, cold = eq27_cold
    K1, cold1 = eq27_nearby
    res = inverse_lqr(plant.A, plant.B, K1, warm_start=(cold.Q, cold.R, K), warm_tol=0.0)
    ws = res.solver_stats["warm_start"]
    assert not ws["used"] and ws["reason"].startswith("rejected")
    assert ws["bound"] > 0
    assert res.solver_stats["refine_start"] == cold1.solver_stats["refine_start"]
    np.testing.assert_allclose(res.K_opt, cold1.K_opt, rtol=1e-9, atol=1e-12)
    assert res.gain_error == pytest.approx(cold1.gain_error, rel=1e-9)


def test_warm_start_ignored_when_exact_weights_exist():
    plant = microquad_position()
    K, _ = lqr(plant.A, plant.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    res = inverse_lqr(plant.A, plant.B, K, warm_start=(np.eye(5), np.eye(1), K))
    assert res.status == "optimal"
    assert res.solver_stats["warm_start"]["used"] is False
    assert "exact" in res.solver_stats["warm_start"]["reason"]


@pytest.mark.parametrize(
    "warm, word",
    [
        ((np.eye(2), np.eye(1)), "tuple"),  # K_ref missing
        ("not a tuple", "tuple"),
        ((np.eye(3), np.eye(1), np.ones((1, 2))), "shape"),
        ((np.eye(2), np.eye(2), np.ones((1, 2))), "shape"),
        ((np.eye(2), np.eye(1), np.ones((2, 1))), "shape"),
        ((np.eye(2), np.array([[np.nan]]), np.ones((1, 2))), "NaN"),
        ((np.array([[1.0, np.inf], [np.inf, 1]]), np.eye(1), np.ones((1, 2))), "NaN"),
        ((-np.eye(2), np.eye(1), np.ones((1, 2))), "semidefinite"),
        ((np.eye(2), np.zeros((1, 1)), np.ones((1, 2))), "positive definite"),
        ((np.array([[1.0, 0.5], [0.0, 1.0]]), np.eye(1), np.ones((1, 2))), "symmetric"),
        ((np.eye(2), np.eye(1), np.zeros((1, 2))), "zero"),
        ((np.eye(2), np.eye(1), [["a", "b"]]), "numeric"),
    ],
)
def test_bad_warm_start_raises_naming_it(warm, word):
    with pytest.raises(ValueError, match="warm_start") as exc:
        inverse_lqr(-np.eye(2), np.ones((2, 1)), np.ones((1, 2)), warm_start=warm)
    assert word in str(exc.value)


@pytest.mark.slow
def test_should_stop_abandons_the_approximate_inverse(eq27_cold):
    """``should_stop`` returning True ends the refinement with status "cancelled" and no
    weights, after the given number of residual evaluations; one that never says stop gives
    the same answer as without it."""
    plant, K, cold = eq27_cold
    calls = []

    def stop_after(n):
        def should_stop():
            calls.append(1)
            return len(calls) > n

        return should_stop

    res = inverse_lqr(plant.A, plant.B, K, should_stop=stop_after(5))
    assert res.status == "cancelled" and res.Q is None and res.K_opt is None
    assert "stopped" in res.reason and len(calls) == 6  # polled once per evaluation
    calls.clear()
    res = inverse_lqr(plant.A, plant.B, K, should_stop=lambda: False)
    np.testing.assert_array_equal(res.K_opt, cold.K_opt)
    # exact cases never reach the refinement, so a stop request does not matter there
    mq = microquad_position()
    Kq, _ = lqr(mq.A, mq.B, np.diag([10, 10, 5, 1, 1.0]), 20.0)
    assert inverse_lqr(mq.A, mq.B, Kq, should_stop=lambda: True).status == "optimal"


@pytest.mark.slow
def test_cold_solve_does_not_depend_on_earlier_solves():
    # An analysis must not depend on the crops visited before it. The built SDPs are cached
    # and re-solved with new parameters; with cvxpy's default warm start the Clarabel solver
    # built on the first solve was updated in place with the new data, and the approximate
    # weights of the same K̂ moved by up to 0.3 (of weights summing to 1) with the crop the
    # problem was first solved for.
    # tests/data/inverse_crop_sequence.npz: (A, B, K̂) of six successive crops of a
    # noise-free synthetic trial (``oidviz generate --trials 2 --seed 3`` without tracking
    # noise or dropouts, trial 2, crops as the app's browser test drags them).
    from pathlib import Path

    from oidviz.inverse import PROBLEMS

    seq = np.load(Path(__file__).parent / "data" / "inverse_crop_sequence.npz")
    A, B, K = seq["A"], seq["B"], seq["K"]
    PROBLEMS.clear()
    first = inverse_lqr(A[-1], B[-1], K[-1])
    assert first.status == "approximate", first.reason
    PROBLEMS.clear()
    for i in range(len(K)):
        last = inverse_lqr(A[i], B[i], K[i])
    np.testing.assert_allclose(last.Q, first.Q, rtol=1e-9, atol=1e-12 * np.abs(first.Q).max())
    np.testing.assert_allclose(last.R, first.R, rtol=1e-9, atol=1e-12 * np.abs(first.R).max())
