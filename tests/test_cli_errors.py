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
