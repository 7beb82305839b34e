"""The micro-quadrotor case end to end (issue 2 "Must show"; paper Sect 5.1.1–5.4.1).

All identification uses the sampled states and the reference alone (never the
simulator's exact derivatives).
"""

import json

import numpy as np
import pytest

from oidviz.cli import main
from oidviz.microquad import run_microquad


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
    # Errors in variables (facts.md): equation error alone is far off with 1% noise.
    d = run_microquad(noise=0.01, seed=0, method="equation_error").to_dict()
    assert d["K_max_deviation_pct"] > 20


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


def test_cli_text_and_bad_argument(capsys):
    assert main(["microquad"]) == 0
    out = capsys.readouterr().out
    assert "Q̂/R̂ paper Eq 30" in out and "inverse LQR: optimal" in out
    assert main(["microquad", "--noise", "-0.1"]) == 2
    assert "noise" in capsys.readouterr().err
