"""Generator hook of issue 5: bodies driven by the within-wingbeat quasi-steady loads."""

import numpy as np

from oidviz.filters import moving_average
from oidviz.synth import SynthConfig, generate_trial


def test_instroke_forces_put_the_wingbeat_into_pitch_rate():
    cfg = SynthConfig(instroke_forces=True, straight_fraction=1.0)
    tr = generate_trial(4, 0, cfg, straight=True)
    base = generate_trial(4, 0, SynthConfig(straight_fraction=1.0), straight=True)
    gt, gb = tr.ground_truth, base.ground_truth
    f_wb = gt.params["wingbeat_hz"]
    dq = gt.x_true[:, 2] - gb.x_true[:, 2]  # the superposed oscillation (same draws)
    # Its spectrum peaks at the wingbeat frequency (Fig 13's oscillation in q) ...
    f = np.fft.rfftfreq(dq.size, 1 / tr.frame_rate)
    P = np.abs(np.fft.rfft(dq - dq.mean()))
    assert abs(f[np.argmax(P)] / f_wb - 1) < 0.02
    assert np.sqrt(np.mean(dq**2)) > 0.5  # rad/s; measured ≈ 3–4 rad/s
    # ... and has (almost) no stroke-averaged part: the linear model keeps the mean loads.
    mean_part = moving_average(dq, tr.frame_rate, 1 / f_wb, edges="nan")
    ok = np.isfinite(mean_part)
    assert np.sqrt(np.mean(mean_part[ok] ** 2)) < 0.1 * np.sqrt(np.mean(dq**2))
    assert "instroke_forces" in gt.params["noise"]
    # Deterministic for a seed.
    again = generate_trial(4, 0, cfg, straight=True)
    np.testing.assert_array_equal(again.q_body, tr.q_body)
