"""The 3D scene (oidviz.app.scene) against a recording stand-in for viser's scene API."""

from __future__ import annotations

import numpy as np
import pytest

from oidviz.app.compute import TrialStore
from oidviz.app.scene import HINGE_BL, FlyScene, _ry
from oidviz.io import default_dataset_path


class _Handle:
    def __init__(self, name, **kw):
        self.name, self.removed = name, False
        self.__dict__.update(kw)

    def remove(self):
        self.removed = True


class _FakeScene:
    """Records every node viser would create; handles keep the attributes set on them."""

    def __init__(self):
        self.nodes: dict[str, _Handle] = {}

    def _add(self, name, **kw):
        h = _Handle(name, **kw)
        self.nodes[name] = h
        return h

    def add_grid(self, name, **kw):
        return self._add(name, **kw)

    def add_frame(self, name, **kw):
        return self._add(name, wxyz=(1.0, 0.0, 0.0, 0.0), **kw)

    def add_box(self, name, **kw):
        return self._add(name, **kw)

    def add_line_segments(self, name, points, colors, **kw):
        return self._add(name, points=np.asarray(points), **kw)

    def add_icosphere(self, name, **kw):
        return self._add(name, **kw)


@pytest.fixture(scope="module")
def data():
    store = TrialStore(default_dataset_path())
    return store.get(store.ids[3])


def test_scene_follows_the_trial_quaternions_and_stroke_plane(data):
    fake = _FakeScene()
    sc = FlyScene(fake, data)
    beta = np.asarray(data.wings.beta_c)
    ok = np.flatnonzero(
        np.isfinite(beta)
        & np.all(np.isfinite(data.trial.q_left), axis=1)
        & np.all(np.isfinite(data.trial.q_body), axis=1)
    )
    k1, k2 = int(ok[len(ok) // 4]), int(ok[3 * len(ok) // 4])
    planes = []
    for k in (k1, k2):
        sc.draw_frame(k)
        # body and wing poses are the stored quaternions (scalar-first, as viser's wxyz)
        assert np.allclose(sc.body_frame.wxyz, data.trial.q_body[k])
        assert np.allclose(sc.wing_frames["left"].wxyz, data.trial.q_left[k])
        # the stroke plane is the moving fit at this frame
        assert np.allclose(sc.stroke_plane.wxyz, _ry(-beta[k]))
        planes.append(np.array(sc.stroke_plane.wxyz))
        # wing-tip paths over the wingbeats around k: points one wing length from the hinge
        tip = fake.nodes["/fly/tip_left"].points.reshape(-1, 3)
        r = np.linalg.norm(tip - sc.hinge["left"], axis=1)
        assert np.allclose(r, 2.99, rtol=1e-9)
    assert beta[k1] != beta[k2] and not np.allclose(planes[0], planes[1])
    assert HINGE_BL[2] > 0  # hinge above the centre of mass (z dorsal), as oidviz.aero
    sc.remove()
    assert all(h.removed for n, h in fake.nodes.items() if n.startswith("/fly"))


def test_scene_of_a_trial_too_short_for_a_wingbeat_frequency(data):
    """A trial of a few frames (e.g. a short tracked video) has no wingbeat frequency (NaN):
    the tip paths then span a quarter of the trial either side, and drawing works."""
    from types import SimpleNamespace

    short = SimpleNamespace(trial=data.trial, wings=data.wings, f_wingbeat=float("nan"))
    sc = FlyScene(_FakeScene(), short)
    assert sc.period == max(2, sc.n // 4)
    sc.draw_frame(sc.n // 2)
    assert set(sc.tip_lines) <= {"left", "right"}
