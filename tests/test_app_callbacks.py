"""What the viser callbacks accept from a browser: crafted crop and upload messages.

Property tests (hypothesis): whatever a multi-slider message or an upload name holds, the
validators return a safe value or None (a reason is shown), never raise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("viser")

from oidviz.app.status import MAX_UPLOAD_NAME, clamp_crop, safe_upload_name  # noqa: E402

T = np.linspace(0.0, 2.0, 101)  # a trial's times, s

anything = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.tuples(inner, inner),
    max_leaves=8,
)


@settings(max_examples=150, deadline=None)
@given(value=anything)
def test_crop_message_is_clamped_or_refused(value):
    got = clamp_crop(value, T)
    if got is not None:
        lo, hi = got
        assert math.isfinite(lo) and math.isfinite(hi)
        assert T[0] <= lo < hi <= T[-1]


@pytest.mark.parametrize(
    "value, want",
    [
        ((0.5, 1.5), (0.5, 1.5)),
        ([1.5, 0.5], (0.5, 1.5)),  # reversed: ordered
        ((-3.0, 9.0), (0.0, 2.0)),  # out of range: clamped to the trial
        ((0.5,), None),  # 1 element (issue 12's probe)
        ((0.1, 0.5, 0.9), None),  # 3 elements
        ((float("nan"), 1.0), None),
        ((1.0, 1.0), None),  # empty
        ((5.0, 6.0), None),  # wholly outside: empty after clamping
        ("ab", None),
    ],
)
def test_crop_examples(value, want):
    assert clamp_crop(value, T) == want


@settings(max_examples=150, deadline=None)
@given(name=st.text(max_size=400))
def test_upload_name_safe_or_refused(name):
    got = safe_upload_name(name)
    if got is not None:
        assert "/" not in got and "\\" not in got and "\0" not in got
        assert got.isprintable() and len(got) <= MAX_UPLOAD_NAME
        assert got.lower().endswith((".json", ".toml")) and not got.startswith(".")


@pytest.mark.parametrize(
    "name, want",
    [
        ("plant.json", "plant.json"),
        ("../../etc/plant.toml", "plant.toml"),
        ("C:\\x\\p.json", "p.json"),
        ("a\0b.json", None),  # NUL (issue 12's probe)
        ("p" * 300 + ".json", None),  # 300 characters
        ("plant.txt", None),
        (".json", None),
        ("", None),
    ],
)
def test_upload_name_examples(name, want):
    assert safe_upload_name(name) == want


def test_plant_path_typed_in_the_page_is_confined(tmp_path):
    from types import SimpleNamespace

    from oidviz.app.server import App

    data = tmp_path / "data"
    sessions = tmp_path / "sessions"
    data.mkdir(), sessions.mkdir()
    (data / "p.json").write_text("{}")
    fake = SimpleNamespace(dataset=data / "d.h5", session=SimpleNamespace(sessions_dir=sessions))
    assert App.allowed_plant_path(fake, "p.json") == (data / "p.json").resolve()
    assert App.allowed_plant_path(fake, str(sessions / "uploads" / "u.toml")).parent.name == (
        "uploads"
    )
    for outside in ("/etc/passwd.json", "../secret.json", str(tmp_path / "x.toml")):
        with pytest.raises(ValueError, match="outside the folders"):
            App.allowed_plant_path(fake, outside)
    # a symlink inside the folder that points outside is resolved, then refused
    (data / "link.json").symlink_to(tmp_path / "x.toml")
    with pytest.raises(ValueError, match="outside the folders"):
        App.allowed_plant_path(fake, "link.json")


def test_plant_file_errors_do_not_echo_values(tmp_path):
    from oidviz.plants import PlantFileError, load_plant

    p = tmp_path / "p.json"
    p.write_text('{"A": [["s3cr3t-value-xyz"]], "B": [[1.0]]}')
    with pytest.raises((PlantFileError, ValueError)) as exc:
        load_plant(p)
    assert "s3cr3t" not in str(exc.value) and "A" in str(exc.value)


@pytest.mark.parametrize(
    "v, ok",
    [(0.1, True), (0, True), (0.5, True), (1e6, False), (-0.1, False), (float("nan"), False),
     ("0.1", False), (True, False), (None, False)],
)  # fmt: skip
def test_microquad_numbers_checked_on_the_server(v, ok):
    from oidviz.app.status import checked_number

    if ok:
        assert checked_number(v, "noise", 0.0, 0.5) == float(v)
    else:
        with pytest.raises(ValueError, match="noise"):
            checked_number(v, "noise", 0.0, 0.5)


def test_a_one_sided_bound_is_reported_not_a_type_error():
    # viser number fields may have no min or max (None): the message says so in words.
    from oidviz.app.status import checked_number

    with pytest.raises(ValueError, match=r"noise: -1 is outside \[0, inf\]"):
        checked_number(-1.0, "noise", 0.0, None)
    with pytest.raises(ValueError, match=r"gain: 9 is outside \[-inf, 2\]"):
        checked_number(9, "gain", None, 2.0)


def test_microquad_weights_without_a_stabilising_design_are_a_user_error():
    # Q = 0 leaves (A, Q^1/2) undetectable: the Riccati equation of Eq 16 has no stabilising
    # solution. The tab shows a ValueError that names the weights and what to change, not
    # the solver's LQRError (found by tests/test_app_messages_fuzz.py's random values).
    from oidviz.app.compute import run_microquad_case
    from oidviz.control import LQRError

    with pytest.raises(ValueError, match=r"Q = diag\(0, 0, 0, 0, 0\), R = 20.*positive") as e:
        run_microquad_case([0, 0, 0, 0, 0], 20.0, 0.0)
    assert not isinstance(e.value, LQRError)
