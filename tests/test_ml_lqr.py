"""Structured OID (oidviz.ml_lqr): LQR gradient, sampled model, likelihood, estimator."""

import numpy as np
import pytest

from oidviz.control import lqr
from oidviz.ml_lqr import (
    N_WEIGHTS,
    NZ,
    Measurements,
    StructuredModel,
    fit_ml_lqr,
    loglik_batch,
    lqr_gain_gradient,
    weights_from_theta,
)
from oidviz.ml_lqr.fit import _Objective, _scoring
from oidviz.ml_lqr.model import _stationary_cov, _van_loan
from oidviz.plants import drosophila_hydei
from oidviz.synth.dhydei import Q_TRUE, R_TRUE

PLANT = drosophila_hydei()


def true_theta() -> np.ndarray:
    # Σ log R = 0 fixes the scale: divide both weights by the geometric mean of diag R.
    c = np.log(np.diag(R_TRUE)).mean()
    return np.concatenate([np.log(np.diag(Q_TRUE)) - c, (np.log(np.diag(R_TRUE)) - c)[:2]])


def test_weights_round_trip_and_scale():
    Q, R = weights_from_theta(true_theta())
    s = np.diag(R_TRUE)[0] / R[0, 0]
    np.testing.assert_allclose(Q * s, Q_TRUE, rtol=1e-12)
    np.testing.assert_allclose(R * s, R_TRUE, rtol=1e-12)
    assert np.prod(np.diag(R)) == pytest.approx(1.0)


def test_gain_gradient_matches_finite_differences():
    # Kleinman's Lyapunov form of dK/dθ against central differences of the Riccati solution.
    th = true_theta()
    K, dK = lqr_gain_gradient(PLANT.A, PLANT.B, th)
    np.testing.assert_allclose(K, lqr(PLANT.A, PLANT.B, *weights_from_theta(th))[0])
    h = 1e-6
    for i in range(N_WEIGHTS):
        e = np.zeros(N_WEIGHTS)
        e[i] = h
        Kp = lqr(PLANT.A, PLANT.B, *weights_from_theta(th + e))[0]
        Km = lqr(PLANT.A, PLANT.B, *weights_from_theta(th - e))[0]
        fd = (Kp - Km) / (2 * h)
        np.testing.assert_allclose(dK[i], fd, rtol=1e-5, atol=1e-7 * np.abs(K).max())


def test_modal_sampling_equals_van_loan():
    # The modal (eigen) form of the sampled model against Van Loan's block exponential
    # and a Lyapunov solve of the stationary covariance: same F, Qd, P0 to rounding.
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    sd = np.array([0.015] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.01] * 3)
    F, Qd, P0, _ = model.basis(K)
    Ac = model.continuous(K)
    ch = np.concatenate([sd[:6], [sd[6], sd[6], sd[7]]])
    G = model._G * ch
    W = G @ G.T
    F2, Q2 = _van_loan(Ac, W, model.dt)
    st = model._stat
    P2 = np.zeros((NZ, NZ))
    P2[np.ix_(st, st)] = _stationary_cov(Ac[np.ix_(st, st)], W[np.ix_(st, st)])
    np.testing.assert_allclose(F, F2, atol=1e-12 * np.abs(F2).max())
    np.testing.assert_allclose(np.tensordot(ch**2, Qd, axes=1), Q2, atol=1e-10 * np.abs(Q2).max())
    np.testing.assert_allclose(np.tensordot(ch**2, P0, axes=1), P2, atol=1e-10 * np.abs(P2).max())


def simulate_model(K, sd, n, dt, seed):
    """Exact samples of the estimator's own sampled model (its measurement equation)."""
    model = StructuredModel(PLANT.A, PLANT.B, dt)
    F, Qd, H, Rm, P0 = model.discrete(K, sd)
    rng = np.random.default_rng(seed)

    def draw(C):
        w, V = np.linalg.eigh(C)
        return V @ (np.sqrt(np.maximum(w, 0)) * rng.standard_normal(w.size))

    z = draw(P0)
    y = np.empty((n, 6))
    for k in range(n):
        y[k] = H @ z + draw(Rm)
        z = F @ z + draw(Qd)
    return Measurements(t=np.arange(n) * dt, y=y, dt=dt)


def test_exact_noise_free_closed_loop_is_maximised_at_true_weights():
    # Gust-driven closed loop, no motor noise and no tracking error (SDs at the estimator's
    # lower bounds, 1e-5 rad): the inputs are −K_true x to 1e-5 rad. The likelihood's
    # maximum must then sit at Q_TRUE, R_TRUE: one Fisher-scoring (Newton) step from the
    # truth moves K by < 2e-3 and each weight by < 15 % (measured: 9.4e-4 and 12.7 %, the
    # largest on Q_θ, the weight K depends on least; the
    # issue's 1e-4 is not reached: the remaining step is the sampling error of the 1e-5
    # noise floors, and smaller floors make the information too ill-conditioned). The
    # step lands on the maximum itself: scoring the weights to convergence from the truth
    # gives 12.2 % on Q_θ and moves every other log-weight by < 0.003. A wrong
    # sign, frame or measurement equation moves it far (30 % off in K: below).
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([1e-5] * 3 + [0.25, 1.9, 800.0] + [1e-7, 1e-5] + [1e-5] * 3)  # floors
    meas = simulate_model(K, sd, 150, 1 / 190, seed=1)
    th = np.concatenate([true_theta(), np.log(sd)])
    obj = _Objective(StructuredModel(PLANT.A, PLANT.B, 1 / 190), [meas])
    weights = np.arange(th.size) < N_WEIGHTS
    _, g, info = obj.score(th, weights)
    step = -np.linalg.solve(info, g)
    K_new = lqr(PLANT.A, PLANT.B, *weights_from_theta(th[:N_WEIGHTS] + step))[0]
    print("max |Newton step| (log-weights)", np.max(np.abs(step)),
          "relative K change", np.linalg.norm(K_new - K) / np.linalg.norm(K))  # fmt: skip
    assert np.max(np.abs(step)) < 0.15  # each weight within 15 % of the truth
    assert np.linalg.norm(K_new - K) / np.linalg.norm(K) < 2e-3
    # the gradient is exact enough that one step reaches the maximum of the weights
    th_max = _scoring(obj, th, th - 5.0, th + 5.0, 50, tol=1e-4, free=weights)[0]
    np.testing.assert_allclose(step, (th_max - th)[:N_WEIGHTS], atol=0.02)
    # and a 30 % wrong gain is far less likely on the same data
    model = obj.model
    ll = loglik_batch([model.discrete(K, sd), model.discrete(1.3 * K, sd)], meas)
    assert ll[0] - ll[1] > 1e3


def test_likelihood_prefers_truth_and_batch_is_consistent():
    # The restricted log-likelihood of data from the model is higher at the true gain than
    # at a gain 30 % off, and a batch evaluates each model as if alone.
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    meas = simulate_model(K, sd, 120, 1 / 190, seed=2)
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    m_true, m_off = model.discrete(K, sd), model.discrete(1.3 * K, sd)
    both = loglik_batch([m_true, m_off], meas)
    assert both[0] > both[1]
    assert both[1] == pytest.approx(loglik_batch([m_off], meas)[0], rel=1e-12)


def test_noise_channels_combined_in_modal_coordinates_equal_one_by_one():
    # StructuredModel.sampled (channels summed before leaving modal coordinates) against
    # combine(basis) (each channel transformed alone): the same model, hence the same
    # likelihood, to rounding (the likelihood does not depend on the state coordinates, so
    # the balancing scales may differ by rounding too).
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    one = model.combine(model.basis(K), sd)
    both = model.sampled(K, sd)
    for a, b in zip(one, both, strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * np.abs(a).max())
    meas = simulate_model(K, sd, 80, 1 / 190, seed=5)
    ll = loglik_batch([one, both], meas)
    assert abs(ll[1] - ll[0]) < 1e-8 * abs(ll[0])


def test_filter_variances_are_the_lyapunov_solutions():
    # The closed-form unit-noise variances of the motor and gust filters against a
    # Lyapunov solve of their state covariance (analytic vs numeric).
    import math

    from scipy.linalg import solve_continuous_lyapunov

    from oidviz.ml_lqr import NoiseShape
    from oidviz.ml_lqr.model import _filter_blocks

    for shape in (NoiseShape(), NoiseShape(motor_lowpass_hz=31, motor_highpass_hz=19,
                                           gust_lowpass_hz=1.5)):  # fmt: skip
        Fm, gm, cm, var_m, Fg, gg, var_g = _filter_blocks(shape)
        Pm = solve_continuous_lyapunov(Fm, -np.outer(gm, gm))
        Pg = solve_continuous_lyapunov(Fg, -np.outer(gg, gg))
        assert var_m == pytest.approx(cm @ Pm @ cm, rel=1e-12)
        assert var_g == pytest.approx(Pg[0, 0], rel=1e-12)
        assert math.isfinite(var_m) and var_m > 0


def test_segments_in_one_pass_equal_one_at_a_time():
    # loglik_segments against loglik_batch per segment: segments of different lengths, one
    # with missing samples; one model list for all (the shared covariance recursion) and
    # one list per segment (one batch), with and without the innovations.
    from oidviz.ml_lqr.likelihood import loglik_segments

    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    segs = [simulate_model(K, sd, n, 1 / 190, seed=10 + n) for n in (40, 55, 31, 48)]
    y = segs[3].y.copy()
    y[[5, 6, 30], :] = np.nan
    segs[3] = Measurements(t=segs[3].t, y=y, dt=segs[3].dt)
    mods = [model.discrete(s * K, sd) for s in (1.0, 1.2, 0.8)]
    own = [mods[j % 3 :] + mods[: j % 3] for j in range(len(segs))]
    for models in (mods, own):
        lists = models if isinstance(models[0], list) else [models] * len(segs)
        ref = [loglik_batch(m, x, innovations=True) for m, x in zip(lists, segs, strict=True)]
        got = loglik_segments(models, segs, innovations=True)
        plain = loglik_segments(models, segs)
        for r, g, v in zip(ref, got, plain, strict=True):
            np.testing.assert_allclose(g[0], r[0], rtol=1e-12)
            np.testing.assert_allclose(v, r[0], rtol=1e-12)
            for a, b in zip(g[1:], r[1:], strict=True):
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * np.abs(b).max())


def test_filter_equals_the_dense_restricted_gaussian_likelihood():
    # The Kalman filter's prediction-error decomposition against the restricted likelihood
    # written out over the stacked samples (analytic: y ~ N(D β, Σ), β profiled out,
    # −½[log|Σ| + log|DᵀΣ⁻¹D| + yᵀ(Σ⁻¹ − Σ⁻¹D(DᵀΣ⁻¹D)⁻¹DᵀΣ⁻¹)y + (m − r) log 2π]), with
    # two missing samples dropped from the stack.
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    meas = simulate_model(K, sd, 24, 1 / 190, seed=7)
    y = meas.y.copy()
    y[[4, 11], :] = np.nan
    meas = Measurements(t=meas.t, y=y, dt=meas.dt)
    F, Qd, H, Rm, P0 = mod = model.discrete(1.1 * K, sd)
    M, p = y.shape
    Pk = [P0]
    for _ in range(M - 1):
        Pk.append(F @ Pk[-1] @ F.T + Qd)
    Sig = np.zeros((M * p, M * p))
    for j in range(M):
        Fj = np.eye(NZ)
        for k in range(j, M):
            C = H @ Fj @ Pk[j] @ H.T + (Rm if k == j else 0.0)
            Sig[k * p : (k + 1) * p, j * p : (j + 1) * p] = C
            Sig[j * p : (j + 1) * p, k * p : (k + 1) * p] = C.T
            Fj = F @ Fj
    keep = np.repeat(np.all(np.isfinite(y), axis=1), p)
    Sig = Sig[np.ix_(keep, keep)]
    yv = y.reshape(-1)[keep]
    D = meas.regressors.reshape(M * p, -1)[keep]
    Si = np.linalg.inv(Sig)
    A_ = D.T @ Si @ D
    quad = yv @ Si @ yv - (D.T @ Si @ yv) @ np.linalg.solve(A_, D.T @ Si @ yv)
    ll = -0.5 * (np.linalg.slogdet(Sig)[1] + np.linalg.slogdet(A_)[1] + quad
                 + (yv.size - D.shape[1]) * np.log(2 * np.pi))  # fmt: skip
    assert loglik_batch([mod], meas)[0] == pytest.approx(ll, abs=1e-9 * abs(ll))


def test_fit_is_cancellable():
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    meas = simulate_model(K, sd, 60, 1 / 190, seed=3)
    res = fit_ml_lqr(
        PLANT.A, PLANT.B, meas, starts=[true_theta()], noise_start=np.log(sd),
        should_stop=lambda: True,
    )  # fmt: skip
    assert res.status == "cancelled" and res.K is None and "stopped" in res.reason


def test_bad_measurements_are_refused():
    with pytest.raises(ValueError, match="shape"):
        Measurements(t=np.arange(10.0), y=np.zeros((10, 5)), dt=0.01)
    with pytest.raises(ValueError, match="at least 8"):
        Measurements(t=np.arange(4.0), y=np.zeros((4, 6)), dt=0.01)


def test_batched_lqr_gains_equal_one_at_a_time():
    # Property over random log-weights (SD 3, i.e. weights over ~8 decades): the batched
    # Hamiltonian solve gives lqr_gain's K for every row.
    from oidviz.ml_lqr.model import lqr_gain, lqr_gains_batch

    th = np.random.default_rng(4).normal(0.0, 3.0, (200, N_WEIGHTS))
    K, ok = lqr_gains_batch(PLANT.A, PLANT.B, th)
    assert ok.all()
    for k, t in zip(K, th, strict=True):
        want = lqr_gain(PLANT.A, PLANT.B, *weights_from_theta(t))
        np.testing.assert_allclose(k, want, rtol=1e-6, atol=1e-9 * np.abs(want).max())


def test_sampled_intervals_collapse_contain_and_repeat():
    # The intervals push draws of θ ~ N(θ̂, cov) through K(θ): with a vanishing covariance
    # they collapse onto K̂ and θ̂'s relative weights; with a wide one they contain them;
    # the fixed seed makes them a function of (θ̂, cov).
    from oidviz.ml_lqr.fit import _uncertainty_from_cov

    th = np.concatenate([true_theta(), np.zeros(11)])
    model = StructuredModel(PLANT.A, PLANT.B, 1 / 190)
    K = lqr(PLANT.A, PLANT.B, *weights_from_theta(th[:N_WEIGHTS]))[0]
    q = np.diag(Q_TRUE) / np.diag(Q_TRUE).sum()
    _, _, _, tiny = _uncertainty_from_cov(1e-14 * np.eye(17), model, th, K)
    np.testing.assert_allclose(tiny["K_lo"], K, rtol=1e-5, atol=1e-6 * np.abs(K).max())
    np.testing.assert_allclose(tiny["K_hi"], K, rtol=1e-5, atol=1e-6 * np.abs(K).max())
    np.testing.assert_allclose(tiny["Q_rel_lo"], q, rtol=1e-5)
    _, K_sd, K_rel, wide = _uncertainty_from_cov(0.2 * np.eye(17), model, th, K)
    assert np.all(np.asarray(wide["K_lo"]) <= K) and np.all(K <= np.asarray(wide["K_hi"]))
    assert np.all(np.asarray(wide["Q_rel_lo"]) < q) and np.all(q < np.asarray(wide["Q_rel_hi"]))
    assert wide["level"] == 0.90 and K_rel > 0 and np.all(K_sd >= 0)
    assert _uncertainty_from_cov(0.2 * np.eye(17), model, th, K)[3] == wide


def test_exact_noise_free_data_return_K_to_1e4_and_the_weights_K_depends_on():
    # Truly noise-free closed loop: gusts excite it, the motor noise and every measurement
    # error are exactly zero (the estimator still assumes its floor levels). The maximum
    # of the likelihood over the weights (Fisher scoring from the truth to a Newton
    # decrement of 1e-6) is then K to < 1e-4 (relative; measured 8.8e-5) and each
    # log-weight to < 1e-3 (measured ≤ 2.9e-4) — except log Q_θ, the one
    # direction K hardly depends on: |∂K/∂ log Q_θ| / ‖K‖ ≈ 2e-4 (smallest singular value of
    # dK/dθ), so a 1e-4 change of K is a ~0.1-0.5 change of log Q_θ and no data pin it to 1e-4.
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([1e-5] * 3 + [0.25, 1.9, 800.0] + [1e-7, 1e-5] + [1e-5] * 3)  # floors
    dt, n = 1 / 190, 150
    model = StructuredModel(PLANT.A, PLANT.B, dt)
    gusts_only = sd.copy()
    gusts_only[[0, 1, 2, 6, 7, 8, 9, 10]] = 0.0
    F, Qd, H, _, P0 = model.discrete(K, gusts_only)
    rng = np.random.default_rng(1)

    def draw(C):
        w, V = np.linalg.eigh(C)
        return V @ (np.sqrt(np.maximum(w, 0)) * rng.standard_normal(w.size))

    z, y = draw(P0), np.empty((n, 6))
    for k in range(n):
        y[k] = H @ z  # no measurement noise
        z = F @ z + draw(Qd)
    meas = Measurements(t=np.arange(n) * dt, y=y, dt=dt)
    th = np.concatenate([true_theta(), np.log(sd)])
    obj = _Objective(model, [meas])
    weights = np.arange(th.size) < N_WEIGHTS
    th_max = _scoring(obj, th, th - 5.0, th + 5.0, 50, tol=1e-6, free=weights)[0]
    step = (th_max - th)[:N_WEIGHTS]
    K_new = lqr(PLANT.A, PLANT.B, *weights_from_theta(th_max[:N_WEIGHTS]))[0]
    print("maximum − truth (log-weights)", step, "relative K change",
          np.linalg.norm(K_new - K) / np.linalg.norm(K))  # fmt: skip
    assert np.linalg.norm(K_new - K) / np.linalg.norm(K) < 1e-4
    assert np.all(np.abs(np.delete(step, 3)) < 1e-3)
    _, dK = lqr_gain_gradient(PLANT.A, PLANT.B, true_theta())
    sv = np.linalg.svd(dK.reshape(N_WEIGHTS, -1).T / np.linalg.norm(K), compute_uv=False)
    assert sv[-1] < 1e-3 < sv[-2]  # one weak direction only: log Q_θ


def test_endpoint_does_not_depend_on_rounding(monkeypatch):
    # The fit must end at the maximum, not wherever its path stalls: refitting a segment
    # whose measurements are perturbed at rounding level (relative 1e-10) gives the same
    # K̂ and log-likelihood. On the shipped trial dhydei-s2018-006 the estimator once moved
    # by 0.81 ‖K‖ and gained 4.6 log-likelihood units under this perturbation (scoring
    # steps stalled by rounding noise in the likelihood and by a trust region spent on an
    # unidentified noise level); measured now: ≤ 3.3e-5 and |Δ log L| < 1e-3.
    import oidviz.insect.ml_stage as ms
    from oidviz.insect import AnalysisSettings, analyze, prepare_trial
    from oidviz.io import default_dataset_path, load_trial

    fits = []

    def capture(A, B, meas, **kw):
        res = fit_ml_lqr(A, B, meas, **kw)
        fits.append((A, B, meas, kw, res))
        return res

    monkeypatch.setattr(ms, "fit_ml_lqr", capture)
    trial = load_trial(default_dataset_path(), "dhydei-s2018-006")
    analyze(prepare_trial(trial), AnalysisSettings(noise_budget=False))
    A, B, meas, kw, first = fits[-1]
    assert first.K is not None and kw.get("warm") is None
    rng = np.random.default_rng(0)
    y = meas.y * (1.0 + 1e-10 * rng.standard_normal(meas.y.shape))
    again = fit_ml_lqr(A, B, Measurements(t=meas.t, y=y, dt=meas.dt), **kw)
    assert np.linalg.norm(again.K - first.K) / np.linalg.norm(first.K) < 1e-3
    assert abs(again.loglik - first.loglik) < 0.05


def test_several_warm_starts_keep_the_better_end():
    # warm=[a, b]: both are refined and the fit keeps the end with the higher likelihood,
    # so it is never worse than refining from either alone (a pooled fit's use).
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
    meas = simulate_model(K, sd, 80, 1 / 190, seed=5)
    truth = np.concatenate([true_theta(), np.log(sd)])
    far = truth.copy()
    far[:N_WEIGHTS] += np.array([3.0, -3.0, 2.0, -2.0, 1.5, -1.5])
    kw = dict(fit_spectrum=False, uncertainty=False, prior_mean=true_theta())
    alone = [fit_ml_lqr(PLANT.A, PLANT.B, meas, warm=w, **kw) for w in (truth, far)]
    both = fit_ml_lqr(PLANT.A, PLANT.B, meas, warm=[far, truth], **kw)
    assert len(both.starts) == 2 and both.warm_started
    assert both.loglik >= max(r.loglik for r in alone) - 1e-6
    print("alone", [round(r.loglik, 3) for r in alone], "both", round(both.loglik, 3))
    best = max(alone, key=lambda r: r.loglik)
    np.testing.assert_allclose(both.K, best.K, rtol=1e-6, atol=1e-9)


def test_a_start_that_cannot_catch_up_is_abandoned():
    # The second start's refinement stops once, at the pace of its last three iterations,
    # it would need more than _CATCH_UP iterations to reach the first start's end; against
    # a rival it can reach it runs to the same end as without one.
    K = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
    sd = np.array([1e-3] * 3 + [0.25, 1.9, 800.0] + [1e-5, 1e-3] + [1e-3] * 3)
    meas = simulate_model(K, sd, 120, 1 / 190, seed=2)
    obj = _Objective(StructuredModel(PLANT.A, PLANT.B, 1 / 190), [meas])
    th0 = np.concatenate([true_theta() + np.array([2.0, -2.0, 1.5, -1.0, 1.0, -1.0]), np.log(sd)])
    lo, hi = th0 - 8.0, th0 + 8.0
    th, f, _, _, nit, msg = _scoring(obj, th0, lo, hi, 40, tol=0.05)
    assert msg == "converged" and nit > 3
    # a rival far ahead of where this start ends: abandoned after three steps
    th_a, f_a, _, _, nit_a, msg_a = _scoring(obj, th0, lo, hi, 40, tol=0.05, rival=f - 1e7)
    assert msg_a.startswith("abandoned") and nit_a == 3 and f_a > f
    # a rival this start beats: the same end
    th_b, f_b, _, _, nit_b, msg_b = _scoring(obj, th0, lo, hi, 40, tol=0.05, rival=f + 1.0)
    assert msg_b == "converged" and nit_b == nit
    np.testing.assert_allclose(th_b, th)
