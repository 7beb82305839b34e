"""The top-level API: ``import oidviz as oid`` gives the stages, the cases and the result types."""

import importlib
import subprocess
import sys

import numpy as np
import pytest

import oidviz as oid

STAGES = (
    "microquad_position",
    "drosophila_hydei",
    "LinearPlant",
    "lqr",
    "identify",
    "extract_gain",
    "inverse_lqr",
    "optimal_identification",
    "run_microquad",
    "prepare_trial",
    "analyze",
    "analyze_trial",
)
RESULTS = (
    "IdentificationResult",
    "ValidationResult",
    "GainResult",
    "InverseLQRResult",
    "OIDResult",
    "MicroquadCase",
    "TrialResult",
    "TrialSummary",
)


def test_public_names_exist_and_are_their_stage_modules_objects():
    assert set(oid.__all__) - {"__version__"} == set(oid._EXPORTS)
    for name in STAGES + RESULTS:
        assert name in oid.__all__, name
        obj = getattr(oid, name)
        assert obj is getattr(importlib.import_module(oid._EXPORTS[name]), name), name
    assert callable(oid.identify)  # the function, although a module has the same name
    assert isinstance(oid.InverseLQRResult, type)
    with pytest.raises(AttributeError, match="no_such_name"):
        oid.no_such_name  # noqa: B018


def test_star_import_matches_all():
    ns: dict = {}
    exec("from oidviz import *", ns)
    assert set(oid.__all__) <= set(ns)


@pytest.mark.slow  # a fresh interpreter importing every stage: 2-5 s
def test_numerical_core_imports_no_ui_library():
    # In a fresh interpreter: other tests in this process import the app.
    code = (
        "import sys, oidviz as oid\n"
        "ui = ('viser', 'rerun', 'cv2')\n"
        "assert not [m for m in sys.modules if m.startswith(ui)]\n"
        "import oidviz.pipeline\n"  # loads the oidviz.identify module first
        "assert callable(oid.identify)\n"
        "for name in oid.__all__: getattr(oid, name)\n"
        "print([m for m in sys.modules if m.startswith(ui)])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "case",
    [
        "microquad_eq19",  # Faruque et al. 2018 Eq 14 plant, Eq 19 weights
        "two_inputs",  # analytic: a stable 3-state, 2-input plant with diagonal weights
    ],
)
def test_lqr_inverse_lqr_round_trip_through_top_level_api(case):
    if case == "microquad_eq19":
        plant = oid.microquad_position()
        A, B = plant.A, plant.B
        Q, R = np.diag([10.0, 10.0, 5.0, 1.0, 1.0]), np.array([[20.0]])
    else:
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -3.0]])
        B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        Q, R = np.diag([4.0, 1.0, 2.0]), np.diag([1.0, 3.0])
    K, _ = oid.lqr(A, B, Q, R)
    res = oid.inverse_lqr(A, B, K)
    assert isinstance(res, oid.InverseLQRResult)
    assert res.status == "optimal", res.reason
    # The inverse returns weights normalised to tr R̂ = p (the gain is scale invariant).
    p = B.shape[1]
    assert np.trace(res.R) == pytest.approx(p, rel=1e-9)
    K_hat, _ = oid.lqr(A, B, res.Q, res.R)
    np.testing.assert_allclose(K_hat, K, rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.K_opt, K, rtol=0, atol=1e-6)
    # Diagonal design weights are the maximally-diagonal answer (Eq 12): Q/R up to that scale.
    s = np.trace(R) / p
    np.testing.assert_allclose(res.Q, Q / s, atol=1e-4 * np.abs(Q / s).max())
    np.testing.assert_allclose(res.R, R / s, atol=1e-4)
