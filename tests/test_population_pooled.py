"""The population stage's pooled controller: per-segment noise levels and the hierarchical
mode, on synthetic trials with one known controller (the truth only scores)."""

import numpy as np
import pytest

from oidviz.insect import AnalysisSettings, analyze, prepare_trial
from oidviz.population import pooled_estimate
from oidviz.synth import SynthConfig, generate_trial


@pytest.fixture(scope="module")
def pairs():
    cfg = SynthConfig(straight_fraction=1.0, tracking_noise_scale=0.5, straight_wingbeats=(57, 70))
    out = []
    for i in range(3):
        prep = prepare_trial(generate_trial(3, i, cfg, straight=True))
        out.append((prep, analyze(prep, AnalysisSettings(noise_budget=False))))
    return out


@pytest.mark.slow
def test_pooled_per_segment_noise_and_hierarchical_rows(pairs):
    pooled = pooled_estimate(pairs, noise="per_segment", hierarchical=True)
    assert pooled["status"] in ("ok", "flagged") and pooled["noise_mode"] == "per_segment"
    assert pooled["n_segments"] == 3 and len(pooled["segment_noise_sd"]) == 3
    assert set(pooled["segment_noise_sd"][0]) >= {"track_pos", "track_theta", "motor_Phi"}
    individual = [r.K_error for _, r in pairs]
    print("pooled K error", pooled["K_error"], "individual", individual)
    # one controller over 3× the data: better than the worst single segment
    assert pooled["K_error"] < max(individual)
    hier = pooled["hierarchical"]
    assert hier["status"] == "ok" and hier["tau"] > 0
    assert [t["trial_id"] for t in hier["trials"]] == [r.trial_id for _, r in pairs]
    for row in hier["trials"]:
        lo, hi = np.asarray(row["ci"]["Q_rel_lo"]), np.asarray(row["ci"]["Q_rel_hi"])
        assert np.all(lo <= np.asarray(row["Q_rel"])) and np.all(np.asarray(row["Q_rel"]) <= hi)
        assert np.isfinite(row["K_error"])
    shared = pooled_estimate(pairs, noise="shared")
    assert shared["noise_mode"] == "shared" and "segment_noise_sd" not in shared


def test_pooled_noise_mode_is_checked():
    with pytest.raises(ValueError, match="noise: expected one of"):
        pooled_estimate([], noise="per_fly")
