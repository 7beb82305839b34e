"""A trial too short for a wingbeat frequency (a few tracked frames) is refused with a reason."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from oidviz.app import compute
from oidviz.io import default_dataset_path
from oidviz.video.render import slice_trial


def test_settings_for_a_trial_without_wingbeat_frequency_say_why():
    store = compute.TrialStore(default_dataset_path())
    data = store.get(store.ids[0])
    base = compute.gui_default_settings(data)
    short = SimpleNamespace(trial=slice_trial(data.trial, 0, 40), f_wingbeat=float("nan"))
    with pytest.raises(ValueError, match=r"no wingbeat frequency could be estimated from its 40 "
                       r"frames \(5\.2 ms; a wingbeat is ~5 ms\)"):  # fmt: skip
        compute.make_settings(
            base,
            short,
            pitch_tol_deg=12.0,
            speed_tol_frac=0.1,
            yaw_rate_max_deg_s=650.0,
            min_wingbeats=3.0,
            crop=None,
            filter_kind="matched",
            filter_periods=1.0,
            cutoff_hz=0.0,
            order=4,
            plant="eq26",
            objective="max_diagonal",
        )
