"""Crafted viser messages against every widget of a real app, over its real websocket.

A browser can send any value for any widget: viser 1.1 only casts it to the type of the
widget's current value (``float("nan")``, ``str([1, 2])``, a 5-tuple for a 2-thumb slider…)
before it calls the app's callbacks. This test starts the app in-process on a copy of the
shipped dataset, connects as a client with viser's own wire format
(``GuiUpdateMessage(...).as_serializable_dict()`` packed with msgpack, the subprotocol
``viser-v<version>``), and sends every input widget of the three tabs a list of hostile values
(and every button clicks), then random ones (hypothesis). It asserts what issue-style
hardening needs: no callback raises (viser's thread-pool error hook is recorded), no analysis
job fails with anything but a message for the user, the server still answers a new client,
and a valid pick afterwards is analysed.

Profiles: the default run sends 24 hostile values to each widget and 60 random ones;
``OIDVIZ_FUZZ_EXAMPLES=1000`` (shared with ``tests/test_io_fuzz.py``) is the long profile.
"""

from __future__ import annotations

import os
import shutil
import threading
import time

import pytest

viser = pytest.importorskip("viser")
msgspec = pytest.importorskip("msgspec")
ws_client = pytest.importorskip("websockets.sync.client")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from .app_rrd import free_port  # noqa: E402

HOSTILE = [
    float("nan"), float("inf"), float("-inf"), 1e308, -1e308, -1, 0, 1e-300, 2**63 - 1,
    "", "abc", "\x00", "x" * 5000, "../../etc/passwd", "/dev/zero",
    True, False, None, [], [0.5], [0.1, 0.2, 0.3], [float("nan"), 1.0], ["a", "b"],
    {"a": 1},
]  # fmt: skip

wire_value = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats()
    | st.text(max_size=50),
    lambda inner: st.lists(inner, max_size=5),
    max_leaves=6,
)  # fmt: skip


def _update(uuid: str, value) -> bytes:
    from viser._messages import GuiUpdateMessage

    return msgspec.msgpack.encode(
        GuiUpdateMessage(uuid=uuid, updates={"value": value}).as_serializable_dict()
    )


def _inputs(ui) -> dict[str, object]:
    """Every widget of the tab that takes a value or a click, by attribute name."""
    out = {}
    for owner, prefix in ((ui, ""), (ui.microquad, "microquad."), (ui.population, "population.")):
        for name, h in vars(owner).items():
            handles = h if isinstance(h, list) else [h]
            for i, one in enumerate(handles):
                impl = getattr(one, "_impl", None)
                if impl is None or not (hasattr(impl, "value") or impl.is_button):
                    continue
                if type(one).__name__ in ("GuiMarkdownHandle", "GuiHtmlHandle"):
                    continue
                key = prefix + name + (f"[{i}]" if isinstance(h, list) else "")
                out[key] = one
    return out


class _Client:
    """A websocket client that speaks viser's protocol and drains what the server sends."""

    def __init__(self, port: int):
        self.ws = ws_client.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None, open_timeout=30,
        )  # fmt: skip
        self.received = 0
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()
        # viser counts a client as connected at its first camera message (as a browser sends)
        from viser._messages import ViewerCameraMessage

        cam = ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 1.0), fov=1.0, near=0.01,
            far=100.0, image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )  # fmt: skip
        self.send(msgspec.msgpack.encode(cam.as_serializable_dict()))

    def _drain(self):
        try:
            for _ in self.ws:
                self.received += 1
        except Exception:  # noqa: BLE001 - closed at the end of the test
            pass

    def send(self, data: bytes) -> None:
        self.ws.send(data)

    def close(self):
        self.ws.close()


@pytest.fixture(scope="module")
def app_client(tmp_path_factory):
    import viser._gui_api as gui_api

    from oidviz.app.server import App
    from oidviz.io import default_dataset_path

    tmp = tmp_path_factory.mktemp("fuzz")
    ds = tmp / "d.h5"
    shutil.copy(default_dataset_path(), ds)
    raised: list[BaseException] = []
    original_hook = gui_api.print_threadpool_errors

    def record(fut):
        if fut.exception() is not None:
            raised.append(fut.exception())
        original_hook(fut)

    gui_api.print_threadpool_errors = record
    app = App(ds, port=free_port(), rerun_grpc_port=free_port(), rerun_web_port=None,
              sessions_dir=tmp / "s")  # fmt: skip
    failures: list[str] = []
    on_error = app.worker._on_error

    def job_error(job, exc, tb):
        # a job may fail only with a message meant for the user: ValueError (incl.
        # LQRError, ProjectError) and OSError kinds are shown as such in the tab
        if not isinstance(exc, (ValueError, OSError)):
            failures.append(f"{type(exc).__name__}: {exc}\n{tb}")
        on_error(job, exc, tb)

    app.worker._on_error = job_error
    client = _Client(app.port)
    deadline = time.monotonic() + 60
    while not app.clients and time.monotonic() < deadline:
        time.sleep(0.1)
    assert app.clients, "the app never saw the websocket client"
    ui = next(iter(app.clients.values()))
    yield app, client, ui, raised, failures
    client.close()
    app.close()
    gui_api.print_threadpool_errors = original_hook


def _settle(app, seconds: float = 120.0) -> None:
    """Wait until the worker has nothing queued or running (bounded)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:  # twice: a tab's rest timer may queue a re-solve
        if app.worker.wait_idle(max(0.1, deadline - time.monotonic())):
            time.sleep(1.5)
            if app.worker.wait_idle(0.1):
                return


def test_every_widget_survives_hostile_values(app_client):
    app, client, ui, raised, failures = app_client
    widgets = _inputs(ui)
    # the widgets a user can change on each tab, so a missed one shows up here
    for must in ("gui_trial", "gui_crop", "gui_use_crop", "gui_filter", "gui_plant_path",
                 "gui_route", "gui_time", "gui_play", "gui_save", "gui_export",
                 "microquad.gui_noise", "microquad.gui_q[0]", "population.gui_path",
                 "population.gui_point", "population.gui_pool_noise"):  # fmt: skip
        assert must in widgets, sorted(widgets)
    sent = 0
    for h in widgets.values():
        values = [True] * 3 if h._impl.is_button else HOSTILE
        for v in values:
            client.send(_update(h._impl.uuid, v))
            sent += 1
    _settle(app)
    print(f"hostile values: {sent} messages to {len(widgets)} widgets")  # pytest -s shows it
    assert sent >= 15 * len(HOSTILE)
    assert raised == [], f"{len(raised)} callback(s) raised: {raised[:3]!r}"
    assert failures == [], failures[:2]
    # the server still serves: a new client gets its tabs, the old one is still connected
    other = _Client(app.port)
    deadline = time.monotonic() + 60
    while len(app.clients) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(app.clients) == 2
    other.close()


@settings(
    max_examples=int(os.environ.get("OIDVIZ_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
@given(data=st.data())
def test_random_wire_values(app_client, data):
    app, client, ui, raised, failures = app_client
    widgets = _inputs(ui)
    key = data.draw(st.sampled_from(sorted(widgets)))
    client.send(_update(widgets[key]._impl.uuid, data.draw(wire_value)))
    time.sleep(0.02)
    assert raised == [], f"{key}: {raised[-1]!r}"


def test_a_valid_pick_after_the_fuzz_is_analysed(app_client):
    # the fuzzed tab holds whatever was sent last (its fields show their errors); a fresh
    # tab of the same server picks a trial and gets its analysis
    app, client, ui, raised, failures = app_client
    _settle(app)
    before = set(app.clients)
    fresh = _Client(app.port)
    try:
        deadline = time.monotonic() + 60
        while not (set(app.clients) - before) and time.monotonic() < deadline:
            time.sleep(0.1)
        new = app.clients[next(iter(set(app.clients) - before))]
        label = next(lab for lab in new.gui_trial.options if "dhydei-s2018-003" in lab)
        fresh.send(_update(new.gui_trial._impl.uuid, label))
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            if new.result is not None and new.result.trial_id == "dhydei-s2018-003":
                break
            time.sleep(0.2)
        assert new.result is not None and new.result.trial_id == "dhydei-s2018-003"
    finally:
        fresh.close()
    assert raised == []
    assert failures == [], failures[:2]
