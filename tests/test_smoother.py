"""The model-based body-state smoother (:mod:`oidviz.kinematics.smoother`).

Sources of the expectations: data generated from the smoother's own model (the Eq 26 plant
of Faruque et al. 2018, :func:`oidviz.plants.drosophila_hydei`, with inputs held over each
sample interval, constant trims, no disturbance) are fitted exactly when the assumed noise
is negligible; the Rauch–Tung–Striebel (1965) smoother's covariance never exceeds the
Kalman (1960) filter's, ``P_s = P_f + J (P_s⁺ − P_p⁺) Jᵀ`` with ``P_s⁺ ≤ P_p⁺``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from oidviz.kinematics.smoother import smooth_body_states
from oidviz.plants import drosophila_hydei

FS = 7500.0
F_WB = 187.5  # 40 frames per wingbeat exactly
U0, W0, TH0 = 0.35, 0.01, 0.8  # trims: m/s, m/s (down), rad
TINY = dict(position_sd=1e-9, pitch_sd=1e-9, process_noise=[1e-6, 1e-6, 1e-3, 1e-9],
            tracking_scale=1.0)  # fmt: skip


def _model_trial(n_wb=40, seed=0, pos_noise=0.0, pitch_noise=0.0):
    """Poses and inputs generated from the smoother's model (exact ZOH at the frame rate)."""
    P = drosophila_hydei()
    rng = np.random.default_rng(seed)
    dec = 40
    n = n_wb * dec + 1
    # inputs: held over each wingbeat, a smooth random sequence of ~1° plus a trim offset
    k = np.arange(n_wb + 1)
    u_wb = np.column_stack([np.sin(0.7 * k + a) for a in rng.uniform(0, 6, 3)])
    u_wb = 0.02 * u_wb + rng.normal(0, 0.005, (n_wb + 1, 3)) + [0.01, -0.02, 0.005]
    u = np.repeat(u_wb, dec, axis=0)[:n]
    M = np.zeros((7, 7))
    M[:4, :4], M[:4, 4:] = P.A, P.B
    E = expm(M / FS)
    Phi, Gam = E[:4, :4], E[:4, 4:]
    x = np.zeros((n, 4))
    # steady trim of the mean input: the model's constant forcing absorbs it (d = −B ū)
    for f in range(n - 1):
        x[f + 1] = Phi @ x[f] + Gam @ (u[f] - u_wb.mean(0))
    x_abs = x + [U0, W0, 0.0, TH0]
    vel = np.column_stack([x_abs[:, 0], np.zeros(n), -x_abs[:, 1]])
    pos = np.zeros((n, 3))
    pos[1:] = np.cumsum(0.5 * (vel[1:] + vel[:-1]) / FS, axis=0)  # trapezoid of the ZOH sim
    # exact integral of u over each frame would need the state between frames; the
    # trapezoid error of s is < 1e-12 m here (|u̇| ~ 1e-2 m/s² over 133 µs)
    pos += rng.normal(0, pos_noise, pos.shape) if pos_noise else 0.0
    pitch = x_abs[:, 3] + (rng.normal(0, pitch_noise, n) if pitch_noise else 0.0)
    q = Rotation.from_euler("ZYX", np.column_stack([np.zeros(n), -pitch, np.zeros(n)]))
    return dict(
        fs=FS, position=pos, q_body=q.as_quat(scalar_first=True), valid=np.ones(n, bool),
        velocity=np.column_stack([np.full(n, U0), np.zeros(n), np.zeros(n)]), inputs=u,
        f_wingbeat=F_WB, A=P.A, B=P.B, i0=0, i1=n,
    ), x_abs  # fmt: skip


def test_noise_free_model_data_give_the_true_states():
    args, x_abs = _model_trial()
    sm = smooth_body_states(**args, **TINY)
    assert sm.frames_per_sample == 40
    scale = np.array([1e-3, 1e-3, 0.1, 1e-3])  # typical perturbation sizes here
    err = np.abs(sm.x_samples - x_abs[sm.frames]) / scale
    assert err.max() < 1e-3, err.max(axis=0)
    # every frame (the fixed-interval smoother between samples)
    err_f = np.abs(sm.x - x_abs[args["i0"] : args["i1"]]) / scale
    assert err_f.max() < 1e-3, err_f.max(axis=0)
    assert np.all(np.isfinite(sm.sd)) and np.all(sm.sd >= 0)


def test_smoother_sd_not_above_filter_sd():
    args, _ = _model_trial(seed=1, pos_noise=5e-5, pitch_noise=0.02)
    sm = smooth_body_states(**args, process_noise=[0.2, 1.5, 1000.0, 1e-3], tracking_scale=1.0)
    assert np.all(sm.sd_samples <= sm.sd_filter * (1 + 1e-9) + 1e-15)
    # strictly smaller before the end (the last sample: smoother = filter)
    assert np.all(sm.sd_samples[0] < 0.9 * sm.sd_filter[0])
    np.testing.assert_allclose(sm.sd_samples[-1], sm.sd_filter[-1], rtol=1e-6)


def test_nan_samples_are_bridged():
    args, x_abs = _model_trial(seed=2)
    valid = args["valid"].copy()
    valid[395:450] = False  # covers the samples at frames 400 and 440
    pos = args["position"].copy()
    pos[~valid] = np.nan
    qb = args["q_body"].copy()
    qb[~valid] = np.nan
    sm = smooth_body_states(**{**args, "valid": valid, "position": pos, "q_body": qb}, **TINY)
    assert np.all(np.isfinite(sm.x)) and np.all(np.isfinite(sm.sd))
    scale = np.array([1e-3, 1e-3, 0.1, 1e-3])
    err = np.abs(sm.x[395:450] - x_abs[395:450]) / scale
    assert err.max() < 1e-2, err.max(axis=0)
    # the gap shows in the posterior SD of q and θ (against the same data without it; the
    # SDs of u and w are at a numerical floor of ~1e-8 m/s with these noise levels)
    full = smooth_body_states(**args, **TINY)
    assert np.all(sm.sd_samples[10, 2:] > 1.2 * full.sd_samples[10, 2:])


def test_noise_fit_runs_and_reports_its_cost():
    args, x_abs = _model_trial(n_wb=20, seed=3, pos_noise=3e-5, pitch_noise=0.01)
    sm = smooth_body_states(**args)
    assert sm.n_likelihood_evals > 0 and np.isfinite(sm.log_likelihood)
    assert sm.process_noise.shape == (4,) and 0 < sm.tracking_noise["scale"] <= 10
    assert np.all(np.isfinite(sm.x))


@pytest.mark.parametrize(
    "change, name",
    [
        (dict(fs=-1.0), "fs"),
        (dict(f_wingbeat=0.0), "f_wingbeat"),
        (dict(position=np.zeros((801, 2))), "position"),
        (dict(q_body=np.zeros((3, 4))), "q_body"),
        (dict(valid=np.ones(4, bool)), "valid"),
        (dict(velocity=np.zeros((2, 2))), "velocity"),
        (dict(inputs=np.zeros((801, 2))), "inputs"),
        (dict(A=np.eye(3)), "A"),
        (dict(B=np.zeros((4, 4))), "B"),
        (dict(i0=500, i1=400), "i0, i1"),
        (dict(i0=0, i1=50), "i0, i1"),  # two samples
        (dict(samples_per_wingbeat=0), "samples_per_wingbeat"),
        (dict(pitch_sd=-1.0), "pitch_sd"),
        (dict(white_fraction=1.0), "white_fraction"),
        (dict(process_noise=[1.0, 2.0]), "process_noise"),
        (dict(tracking_scale=0.0), "tracking_scale"),
    ],
)
def test_bad_input_raises_value_error_naming_it(change, name):
    args, _ = _model_trial(n_wb=20)
    with pytest.raises(ValueError, match=f"^{name}"):
        smooth_body_states(**{**args, **change})
