"""Render -> track trials (oidviz.synth.tracked): the tracked poses come from the video."""

from __future__ import annotations

import numpy as np
import pytest

from oidviz.synth import SynthConfig, generate_dataset
from oidviz.synth.tracked import render_track_trial, window_frames

CFG = SynthConfig(straight_fraction=1.0, straight_wingbeats=(57, 70))


@pytest.fixture(scope="module")
def trial():
    return generate_dataset(1, 3, CFG)[0]


def test_window_is_the_straight_segment_with_its_margin(trial):
    t0, t1 = trial.ground_truth.straight_segments[0]
    a, b = window_frames(trial, "straight", margin_s=0.01)
    t = trial.t
    # analytic: the first frame at or after t0 - 10 ms, one past the last at or before t1 + 10 ms
    assert a == max(0, int(np.searchsorted(t, t0 - 0.01)))
    assert t[b - 1] <= t1 + 0.01 < (t[b] if b < len(t) else np.inf)
    assert window_frames(trial, "all") == (0, trial.n_frames)
    assert window_frames(trial, (5, 9)) == (5, 9)
    for bad, match in (("middle", "window"), ((9, 5), "window"), ((0, 10**9), "window")):
        with pytest.raises(ValueError, match=match):
            window_frames(trial, bad)
    with pytest.raises(ValueError, match="margin_s"):
        window_frames(trial, "straight", margin_s=-1.0)


@pytest.mark.slow
def test_tracked_trial_carries_the_truth_and_the_trackers_errors(trial):
    a = window_frames(trial, "straight")[0] + 100
    res = render_track_trial(trial, window=(a, a + 6), size=768)
    tr, gt = res.trial, res.trial.ground_truth
    assert res.frames == (a, a + 6) and tr.n_frames == 6 and res.recording is None
    # round trip: the truth is the generated trial's, frame for frame
    np.testing.assert_array_equal(gt.x_true, trial.ground_truth.x_true[a : a + 6])
    np.testing.assert_array_equal(gt.series["true_position"], _true_position(trial)[a : a + 6])
    np.testing.assert_array_equal(tr.t, trial.t[a : a + 6])
    assert "render -> track" in tr.provenance["tracking_model"]
    assert "recording" not in tr.provenance  # the temporary folder is gone
    # the tracked poses are measurements, not the truth, and not far from it: within the
    # RMS position error Fontaine et al. 2009 report for their tracker (4.4 % of 3.14 mm)
    assert tr.valid.all()
    err = np.linalg.norm(tr.position - gt.series["true_position"], axis=1)
    assert 0 < np.sqrt(np.mean(err**2)) < 0.044 * 3.14e-3
    assert res.errors["position_mm"]["rms"] == pytest.approx(np.sqrt(np.mean(err**2)) * 1e3)


def _true_position(trial):
    from oidviz.video.render import true_poses

    return true_poses(trial)[0].position


def test_generate_video_tracking_refuses_shards(tmp_path, capsys):
    from oidviz.cli import main

    code = main(["generate", "--trials", "2", "--seed", "0", "--out", str(tmp_path / "d.h5"),
                 "--tracking", "video", "--shards", "2"])  # fmt: skip
    assert code == 2 and not (tmp_path / "d.h5").exists()
    assert "--tracking video" in capsys.readouterr().err
