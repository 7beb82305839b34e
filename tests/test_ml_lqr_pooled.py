"""Pooled ML-LQR with per-segment noise levels, and the hierarchical (empirical Bayes) mode.

Data are exact samples of the estimator's own sampled model (``simulate_model``), so the
truth is known: K of Q_TRUE, R_TRUE and each segment's noise levels.
"""

import numpy as np
import pytest

from oidviz.control import lqr
from oidviz.ml_lqr import MLLQRResult, StructuredModel, fit_ml_lqr
from oidviz.ml_lqr.fit import _inverse_information, _Objective
from oidviz.ml_lqr.pooled import (
    _shared_covariance,
    fit_pooled,
    population_spread,
    shrink_to_population,
)
from tests.test_ml_lqr import PLANT, Q_TRUE, R_TRUE, simulate_model, true_theta

K_TRUE = lqr(PLANT.A, PLANT.B, Q_TRUE, R_TRUE)[0]
BASE_SD = np.array([0.012] * 3 + [0.25, 1.9, 800.0] + [8e-5, 0.055] + [0.005] * 3)
DT = 1 / 190


def _segments(factors, n=70, seed=10):
    """One segment per tracking-noise factor (position and pitch SDs × factor)."""
    segs, sds = [], []
    for j, f in enumerate(factors):
        sd = BASE_SD.copy()
        sd[6:8] *= f
        sds.append(sd)
        segs.append(simulate_model(K_TRUE, sd, n, DT, seed=seed + j))
    return segs, sds


def _k_error(res: MLLQRResult) -> float:
    return float(np.linalg.norm(res.K - K_TRUE) / np.linalg.norm(K_TRUE))


def test_schur_covariance_is_the_joint_inverse_information():
    # Segments are independent given the parameters, so the joint information over
    # (shared, noise_1, noise_2) is block-arrow; eliminating the noise blocks (Schur
    # complement) must equal inverting the whole matrix (block-inverse identity).
    segs, _ = _segments((1.0, 2.0), n=40)
    model = StructuredModel(PLANT.A, PLANT.B, DT)
    th = np.concatenate([true_theta(), np.log(BASE_SD)])
    singles = [_Objective(model, [m]) for m in segs]
    noise = [np.log(BASE_SD), np.log(BASE_SD) + 0.3]
    infos = [o.score(np.concatenate([th[:6], n]))[2] for o, n in zip(singles, noise, strict=True)]
    sh, nz = np.arange(6), np.arange(6, 17)
    full = np.zeros((6 + 22, 6 + 22))
    for j, info in enumerate(infos):
        blk = 6 + 11 * j + np.arange(11)
        full[np.ix_(sh, sh)] += info[np.ix_(sh, sh)]
        full[np.ix_(sh, blk)] = info[np.ix_(sh, nz)]
        full[np.ix_(blk, sh)] = info[np.ix_(nz, sh)]
        full[np.ix_(blk, blk)] = info[np.ix_(nz, nz)]
    want = _inverse_information(full)[:6, :6]
    got = _shared_covariance(singles, th, noise, prior=None)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-10 * np.abs(want).max())


@pytest.mark.slow
def test_pooled_fit_gives_each_segment_its_own_noise_level():
    # Tracking noise ×0.3, ×1 and ×3 in three segments of one controller: each segment's
    # fitted position-tracking SD lies within a factor 1.5 of its own truth (a shared fit
    # has one level for all), and the shared K is as good as the shared-noise pool's.
    segs, sds = _segments((0.3, 1.0, 3.0))
    warm = np.concatenate([true_theta(), np.log(BASE_SD)])
    pooled = fit_pooled(PLANT.A, PLANT.B, segs, warm=warm)
    assert pooled.status in ("ok", "flagged") and pooled.K is not None
    got = np.array([d["track_pos"] for d in pooled.segment_noise_sd])
    want = np.array([sd[6] for sd in sds])
    print("track_pos fitted", got, "true", want, "K error", _k_error(pooled))
    assert np.all(np.abs(np.log(got / want)) < np.log(1.5))
    shared = fit_ml_lqr(PLANT.A, PLANT.B, segs, warm=warm, fit_spectrum=False)
    assert _k_error(pooled) <= _k_error(shared) + 0.02
    assert pooled.intervals["level"] == 0.90
    assert "Schur" in pooled.intervals["method"]
    assert pooled.to_dict()["segment_noise_sd"] == pooled.segment_noise_sd


def test_population_spread_is_the_moment_estimate():
    pop = np.zeros(6)
    cov = np.diag([0.01] * 6 + [1.0] * 11)
    flies = [
        MLLQRResult(status="ok", reason="", theta=np.r_[np.full(6, d), np.zeros(11)], theta_cov=cov)
        for d in (0.5, -0.5, 0.3)
    ]
    want = np.sqrt(np.mean([0.25, 0.25, 0.09]) - 0.01)
    assert population_spread(pop, flies) == pytest.approx(want, rel=1e-12)
    # estimates closer to the population than their own SDs: τ at its floor
    close = [MLLQRResult(status="ok", reason="", theta=np.zeros(17), theta_cov=cov)]
    assert population_spread(pop, close, floor=0.05) == 0.05
    assert np.isnan(population_spread(pop, [MLLQRResult(status="failed", reason="")]))


@pytest.mark.slow
def test_shrinkage_brings_poorly_determined_flies_toward_the_truth():
    # One controller, three flies with different tracking noise: the individual fits of
    # the noisy flies are far off (Cramér–Rao SD up to ~1); shrunk toward the pooled fit
    # with the moment-estimated spread, the mean K error falls.
    segs, _ = _segments((0.3, 1.0, 3.0))
    warm = np.concatenate([true_theta(), np.log(BASE_SD)])
    pooled = fit_pooled(PLANT.A, PLANT.B, segs, warm=warm)
    ind = [fit_ml_lqr(PLANT.A, PLANT.B, m, warm=warm, fit_spectrum=False) for m in segs]
    shrunk, tau = shrink_to_population(PLANT.A, PLANT.B, segs, pooled, ind)
    e_ind = np.mean([_k_error(r) for r in ind])
    e_shr = np.mean([_k_error(r) for r in shrunk])
    print("tau", tau, "mean K error individual", e_ind, "shrunk", e_shr)
    assert tau == pytest.approx(population_spread(pooled.theta, ind))
    assert e_shr < e_ind
    with pytest.raises(ValueError, match="individual"):
        shrink_to_population(PLANT.A, PLANT.B, segs, pooled, ind[:2])


def test_pooled_fit_refuses_bad_input():
    segs, _ = _segments((1.0,), n=30)
    with pytest.raises(ValueError, match="warm"):
        fit_pooled(PLANT.A, PLANT.B, segs, warm=np.zeros(5))
    with pytest.raises(ValueError, match="meas_list"):
        fit_pooled(PLANT.A, PLANT.B, [], warm=np.zeros(17))
