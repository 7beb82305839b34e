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
