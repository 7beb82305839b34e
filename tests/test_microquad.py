"""The micro-quadrotor case end to end (Faruque et al. 2018 Sect 5.1.1–5.4.1).

All identification uses the sampled states and the reference alone (never the
simulator's exact derivatives).
"""

import json

import numpy as np
import pytest

from oidviz.cli import main
from oidviz.microquad import run_microquad


@pytest.mark.slow
def test_noise_free_recovers_design():
    case = run_microquad(noise=0.0)
    d = case.to_dict()
    assert d["inverse_status"] == "optimal"
    assert d["K_max_deviation_pct"] < 0.05
    assert d["QR_mean_error_pct"] < 0.1
    assert d["Q_hat_max_offdiag_ratio"] < 1e-3
    assert min(d["validation_fit_pct"]) > 99.9


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_one_percent_noise_per_seed(seed):
    # 1% RMS white noise on every state (σ = 1% of each state's std), default method.
    d = run_microquad(noise=0.01, seed=seed).to_dict()
    assert d["inverse_status"] == "optimal"
    assert d["K_max_deviation_pct"] < 1.0
    assert d["QR_mean_error_pct"] < 5.0


def test_equation_error_is_biased_under_noise():
    # Errors in variables: equation error alone is far off with 1% measurement noise
    # (regressors measured with noise bias least squares; K̂ errors of 70-140% measured here).
    d = run_microquad(noise=0.01, seed=0, method="equation_error").to_dict()
    assert d["K_max_deviation_pct"] > 20


@pytest.mark.slow
def test_cli_json_has_required_keys(capsys):
    assert main(["microquad", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for key in (
        "K_true",
        "K_hat",
        "K_deviation_pct",
        "QR_design",
        "QR_hat",
        "QR_error_pct",
        "QR_mean_error_pct",
        "inverse_status",
        "validation_fit_pct",
    ):
        assert key in d
    assert len(d["K_hat"]) == 5 and len(d["QR_hat"]) == 5
    np.testing.assert_allclose(d["QR_design"], [0.5, 0.5, 0.25, 0.05, 0.05])


@pytest.mark.slow
def test_cli_text_and_bad_argument(capsys):
    assert main(["microquad"]) == 0
    out = capsys.readouterr().out
    assert "Q̂/R̂ paper Eq 30" in out and "inverse LQR: optimal" in out
    assert main(["microquad", "--noise", "-0.1"]) == 2
    assert "noise" in capsys.readouterr().err


@pytest.mark.slow
def test_ml_lqr_noise_free_returns_the_design_weights():
    # Structured OID on the micro-quadrotor (output error over the LQR family): with exact
    # data the residual is zero at the design weights, so the estimate is Eq 19's
    # diag(Q)/R = [0.5, 0.5, 0.25, 0.05, 0.05] to 1e-4 relative, with a tight interval.
    from oidviz.control import position_tracking_E
    from oidviz.ml_lqr.output_error import fit_lqr_output_error
    from oidviz.plants import microquad_position

    case = run_microquad(noise=0.0)
    plant = microquad_position()
    # a shorter experiment (the first 15 s: three steps) keeps the test fast
    m = case.t < 15.0
    ml = fit_lqr_output_error(
        plant.A, plant.B, position_tracking_E(5), case.t[m], case.x_meas[m], case.r[m]
    )
    assert ml.status == "ok", ml.reason
    np.testing.assert_allclose(ml.QR_rel, case.QR_design, rtol=1e-4)
    np.testing.assert_allclose(ml.K, case.K_true, rtol=1e-4)
    assert np.all(ml.QR_lo <= ml.QR_rel) and np.all(ml.QR_rel <= ml.QR_hi)
    assert min(ml.fit_pct) > 99.99


def test_ml_lqr_bad_input_is_named():
    from oidviz.control import position_tracking_E
    from oidviz.ml_lqr.output_error import fit_lqr_output_error
    from oidviz.plants import microquad_position

    plant = microquad_position()
    t = np.arange(100) * 0.01
    with pytest.raises(ValueError, match="x: expected shape"):
        fit_lqr_output_error(plant.A, plant.B, position_tracking_E(5), t, np.ones((100, 4)), t)
    x = np.ones((100, 5))
    with pytest.raises(ValueError, match="constant"):
        fit_lqr_output_error(plant.A, plant.B, position_tracking_E(5), t, x, t)


@pytest.mark.slow
def test_ml_lqr_one_percent_noise_within_paper_error():
    # 1 % noise, seed 1: the direct estimate's mean Q̂/R̂ error is below the paper's 2.1 %
    # (Sect 5.4.1) and its 90 % intervals contain the design weights.
    case = run_microquad(noise=0.01, seed=1, ml_lqr=True)
    d = case.to_dict()["ml_lqr"]
    assert d["status"] == "ok" and d["QR_mean_error_pct"] < 2.1
    assert np.all(np.array(d["QR_lo"]) <= case.QR_design)
    assert np.all(case.QR_design <= np.array(d["QR_hi"]))
