"""Feedback-gain extraction (Eq 4–8)."""

import numpy as np
import pytest

from oidviz.extract import extract_gain
from oidviz.plants import EQ27_A_CL as A_CL_EQ27
from oidviz.plants import EQ29_K as K_EQ29
from oidviz.plants import drosophila_hydei


def test_eq26_eq27_reproduce_eq29():
    plant = drosophila_hydei()
    g = extract_gain(plant.A, plant.B, A_CL_EQ27)
    # Eq 29 to 3 significant digits in the u, w, q columns; the θ column is ~1e-4 of
    # the row and is numerical noise in the paper too (its printed θ entries are ~1e-4..1e-6).
    np.testing.assert_allclose(g.K[:, :3], K_EQ29[:, :3], rtol=2e-3, atol=0)
    assert np.abs(g.K[:, 3]).max() < 1e-3
    assert g.closed_loop_stable
    assert g.residual < 1e-6  # Eq 8 residual ≈ 4e-8 (computed here from Eq 26/27)
    np.testing.assert_allclose(plant.A - plant.B @ g.K, A_CL_EQ27, atol=1e-6)


def test_reachable_closed_loop_has_zero_residual_and_exact_gain():
    rng = np.random.default_rng(3)
    A, B, K = rng.standard_normal((5, 5)), rng.standard_normal((5, 2)), rng.standard_normal((2, 5))
    g = extract_gain(A, B, A - B @ K)
    np.testing.assert_allclose(g.K, K, atol=1e-10)
    assert g.relative_residual < 1e-12 and g.rank_B == 2


def test_least_squares_property_eq8():
    # Eq 8: no other K has a smaller residual.
    rng = np.random.default_rng(4)
    A, B, A_cl = (
        rng.standard_normal((4, 4)),
        rng.standard_normal((4, 2)),
        rng.standard_normal((4, 4)),
    )
    g = extract_gain(A, B, A_cl)
    for _ in range(50):
        K = g.K + 0.1 * rng.standard_normal(g.K.shape)
        assert np.linalg.norm(B @ K - (A - A_cl)) >= g.residual


@pytest.mark.parametrize(
    "args, word",
    [
        ((np.eye(3), np.ones((2, 1)), np.eye(3)), "B"),
        ((np.eye(3), np.ones((3, 1)), np.eye(2)), "A_cl"),
        ((np.eye(3), np.ones((3, 1)), np.full((3, 3), np.nan)), "A_cl"),
        ((np.ones((3, 2)), np.ones((3, 1)), np.eye(3)), "A"),
    ],
)
def test_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        extract_gain(*args)
