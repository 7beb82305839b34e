"""Tests of the mask-runs helper (oidviz.series.mask_runs)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from oidviz.series import mask_runs
from oidviz.trials import nan_runs


@given(st.lists(st.booleans(), max_size=200))
def test_runs_reconstruct_the_mask_exactly(bits):
    mask = np.array(bits, dtype=bool)
    starts, stops = mask_runs(mask)
    rebuilt = np.zeros(mask.size, dtype=bool)
    for a, b in zip(starts, stops, strict=True):
        rebuilt[a:b] = True
    np.testing.assert_array_equal(rebuilt, mask)
    # maximal, ordered, non-empty runs: each starts after a False (or at 0) and stops at a False
    # (or at the end), so no two runs touch
    assert np.all(stops > starts)
    assert np.all(starts[1:] > stops[:-1])
    for a, b in zip(starts, stops, strict=True):
        assert a == 0 or not mask[a - 1]
        assert b == mask.size or not mask[b]
    assert nan_runs(mask) == list(zip(starts.tolist(), stops.tolist(), strict=True))


def test_known_runs_and_edges():
    starts, stops = mask_runs([1, 1, 0, 0, 1, 0, 1, 1])
    assert starts.tolist() == [0, 4, 6] and stops.tolist() == [2, 5, 8]
    for empty in ([], [False, False]):
        starts, stops = mask_runs(empty)
        assert starts.size == 0 and stops.size == 0
    starts, stops = mask_runs(np.ones(5, bool))
    assert starts.tolist() == [0] and stops.tolist() == [5]


def test_rejects_non_1d_mask():
    with pytest.raises(ValueError, match="mask"):
        mask_runs(np.ones((2, 3), bool))
