"""Trial data model: validation on construction (oidviz.trials)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from oidviz.trials import QUAT_NORM_TOL, GroundTruth, Trial, TrialError, nan_runs


def _arrays(N=50, fs=1000.0, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.standard_normal((3, N, 4))
    q /= np.linalg.norm(q, axis=2, keepdims=True)
    return dict(
        t=np.arange(N) / fs,
        frame_rate=fs,
        position=rng.standard_normal((N, 3)) * 1e-3,
        q_body=q[0],
        q_left=q[1],
        q_right=q[2],
    )


def _truth(N, n=4, p=3):
    return GroundTruth(
        plant={"A": np.eye(n).tolist(), "B": np.ones((n, p)).tolist()},
        K_true=np.ones((p, n)),
        Q_true=np.eye(n),
        R_true=np.eye(p),
        x_true=np.zeros((N, n)),
        u_true=np.zeros((N, p)),
        straight_segments=[[0.0, 0.01]],
        u0=0.3,
        theta_ref=0.8,
        u_ref=np.zeros(p),
        series={"r": np.zeros(N)},
    )


def test_valid_trial_roundtrips_fields_and_freezes_arrays():
    a = _arrays()
    tr = Trial(**a, trial_id="ok-1", ground_truth=_truth(50))
    assert tr.n_frames == 50
    assert tr.duration == pytest.approx(49 / 1000.0)  # analytic: (N-1)/fs
    assert tr.valid.all() and tr.valid.dtype == bool
    with pytest.raises(ValueError):
        tr.t[0] = 5.0  # arrays are read-only
    assert tr.equals(Trial(**a, trial_id="ok-1", ground_truth=_truth(50)))


def test_uniform_motion_mean_speed():
    # analytic: straight line at 0.3 m/s -> mean speed 0.3
    a = _arrays(N=200, fs=7500.0)
    a["position"] = np.outer(a["t"], [0.3, 0.0, 0.0])
    assert Trial(**a).mean_speed() == pytest.approx(0.3, rel=1e-9)


def test_near_unit_quaternions_normalised_and_idempotent():
    a = _arrays()
    a["q_left"] = a["q_left"] * 1.01
    tr = Trial(**a)
    assert np.allclose(np.linalg.norm(tr.q_left, axis=1), 1.0, atol=1e-14)
    again = Trial(
        t=tr.t,
        frame_rate=tr.frame_rate,
        position=tr.position,
        q_body=tr.q_body,
        q_left=tr.q_left,
        q_right=tr.q_right,
    )
    assert np.array_equal(again.q_left, tr.q_left)  # bit-identical on re-validation


def test_nan_runs_become_invalid_frames():
    a = _arrays()
    a["position"][10:14] = np.nan
    a["q_right"][30, 2] = np.inf
    tr = Trial(**a)
    assert nan_runs(~tr.valid) == [(10, 14), (30, 31)]
    assert np.isnan(tr.q_body[30]).all()  # all pose arrays blanked on invalid frames


@pytest.mark.parametrize(
    "field, mutate, match",
    [
        ("t", lambda a: a.__setitem__("t", a["t"][:-1]), "position: has 50 rows"),
        ("t", lambda a: a["t"].__setitem__(5, a["t"][4]), "t: duplicate"),
        ("t", lambda a: a["t"].__setitem__(5, a["t"][3]), "t: timestamps must increase"),
        ("t", lambda a: a["t"].__setitem__(5, np.nan), "t: contains NaN"),
        ("frame_rate", lambda a: a.__setitem__("frame_rate", 500.0), "frame_rate: .* disagrees"),
        ("frame_rate", lambda a: a.__setitem__("frame_rate", -1.0), "frame_rate: must be positive"),
        (
            "position",
            lambda a: a.__setitem__("position", a["position"][:, :2]),
            "position: expected shape",
        ),
        (
            "q_body",
            lambda a: a["q_body"].__setitem__(3, [2.0, 0, 0, 0]),
            "q_body: quaternion at index 3",
        ),
        (
            "q_left",
            lambda a: a.__setitem__("q_left", a["q_left"].astype(str)),
            "q_left: expected a numeric",
        ),
        ("valid", lambda a: a.__setitem__("valid", np.full(50, 2)), "valid: expected booleans"),
        ("trial_id", lambda a: a.__setitem__("trial_id", "bad/id"), "trial_id:"),
    ],
)
def test_malformed_fields_named(field, mutate, match):
    a = _arrays()
    a.setdefault("trial_id", "x")
    mutate(a)
    with pytest.raises(TrialError, match=match):
        Trial(**a)


def test_ground_truth_shape_checked():
    a = _arrays()
    with pytest.raises(TrialError, match="ground_truth.x_true: has 49 rows"):
        Trial(**a, ground_truth=_truth(49))
    with pytest.raises(TrialError, match="ground_truth.K_true"):
        GroundTruth(**{**_truth(5).__dict__, "K_true": np.ones((4, 3))})


@settings(max_examples=60, deadline=None)
@given(
    N=st.integers(2, 40),
    scale=st.floats(0.0, 3.0),
    row=st.integers(0, 39),
)
def test_quaternion_norm_rule(N, scale, row):
    """Property: a row with | |q| - 1 | > QUAT_NORM_TOL raises naming the field; else normalised."""
    a = _arrays(N=N)
    row = row % N
    a["q_body"][row] *= scale
    err = abs(scale - 1.0)
    if err > QUAT_NORM_TOL:
        with pytest.raises(TrialError, match=f"q_body: quaternion at index {row}"):
            Trial(**a)
    else:
        tr = Trial(**a)
        assert np.allclose(np.linalg.norm(tr.q_body, axis=1), 1.0, atol=1e-12)
