"""The command line refuses a failed request with exit code 2 and one line that names the
option, in the units the user typed (no analysis runs)."""

import pytest

from oidviz.cli import main
from oidviz.io import default_dataset_path


@pytest.mark.parametrize(
    "args, message",
    [
        (["--plant", "missing.json"], "--plant: missing.json: cannot read"),
        (
            ["--pitch-tol-deg", "-5"],
            "--pitch-tol-deg: expected a positive number (degrees), got -5",
        ),
        (["--speed-tol", "0"], "--speed-tol: expected a positive number (a fraction"),
        (
            ["--yaw-rate-max-deg-s", "nan"],
            "--yaw-rate-max-deg-s: expected a positive number (deg/s)",
        ),
        (["--min-wingbeats", "-1"], "--min-wingbeats: expected a positive number (wingbeats)"),
        (["--trials", "nomatch*"], "--trials: ['nomatch*'] match no trial id"),
        (["--hierarchical"], "--hierarchical: needs --pool"),
    ],
)
def test_analyze_refuses_a_failed_request(args, message, capsys):
    code = main(["analyze", str(default_dataset_path()), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("oidviz analyze: error: ") and message in err[0]


def test_a_plant_file_that_is_not_a_plant_is_refused(tmp_path, capsys):
    bad = tmp_path / "plant.json"
    bad.write_text('{"B": [[1.0]]}')
    assert main(["analyze", str(default_dataset_path()), "--plant", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "--plant:" in err and "'A'" in err


def test_a_trial_that_cannot_be_read_is_a_status_not_a_traceback(tmp_path, capsys):
    # the text report (no --out) of a trial whose file declares more rows than its frames;
    # the batch path turns the reader's refusal into an error row, and the report says so
    import shutil

    import h5py

    ds = tmp_path / "d.h5"
    shutil.copy(default_dataset_path(), ds)
    with h5py.File(ds, "r+") as f:
        g = f["trials/dhydei-s2018-003"]
        del g["t"]
        g.create_dataset("t", shape=(400_000_000,), dtype="f8", chunks=(1024,))
    code = main(["analyze", str(ds), "--route", "direct", "--trials", "dhydei-s2018-003"])
    out = capsys.readouterr()
    assert code != 0
    assert "Traceback" not in out.err and "TypeError" not in out.err + out.out
    assert "dhydei-s2018-003: error" in out.out
    assert "declares 400000000 rows" in out.out + out.err


def test_microquad_noise_beyond_the_states_is_refused(capsys):
    assert main(["microquad", "--noise", "1e6"]) == 2
    err = capsys.readouterr().err
    assert "noise: at most 1" in err and "got 1e+06" in err


def test_a_path_that_is_a_device_is_named_as_such(tmp_path, capsys):
    link = tmp_path / "zero.h5"
    link.symlink_to("/dev/zero")
    assert main(["analyze", str(link)]) == 2
    assert "not a regular file or directory" in capsys.readouterr().err


def test_a_size_just_over_a_limit_does_not_read_as_equal():
    from oidviz.io.limits import _mib

    assert _mib(2**27) == "128 MiB"
    assert _mib(2**27 + 1) == "128.0 MiB (134217729 bytes)"
    assert _mib(1000) == "1000 bytes"
