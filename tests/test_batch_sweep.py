"""`oidviz sweep`: a grid of analyze settings over datasets, one row per trial x point."""

import json
import math

import numpy as np
import pytest

from oidviz.batch.table import PartStore, read_rows
from oidviz.cli import main
from oidviz.io import save_dataset
from oidviz.summary import row_key
from oidviz.synth import SynthConfig, generate_trial

# Noise-free short trials with a straight segment; the direct route without bootstrap is
# well under a second per analysis.
CLEAN = SynthConfig(
    straight_fraction=1.0, tracking_noise_scale=0.0, dropout_rate_hz=0.0, n_frames=3000
)
DIRECT = ["--route", "direct", "--bootstrap", "0", "--quiet"]
TIMING_KEYS = {"timings", "time_prepare_s", "time_analyze_s"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "set.h5"
    save_dataset(path, [generate_trial(4, i, config=CLEAN, straight=True) for i in range(2)])
    return path


def _same_rows(a, b, tol=1e-9):
    """Rows equal up to timings (wall clock), floats to ``tol`` relative."""
    assert sorted(row_key(r) for r in a) == sorted(row_key(r) for r in b)
    by_key = {row_key(r): r for r in b}
    for x in a:
        y = by_key[row_key(x)]
        for k in x:
            if k in TIMING_KEYS:
                continue
            vx, vy = x[k], y[k]
            if isinstance(vx, (list, float)):
                np.testing.assert_allclose(
                    np.array(vx, dtype=float), np.array(vy, dtype=float), rtol=tol, atol=0,
                    err_msg=k,
                )  # fmt: skip
            else:
                assert vx == vy, k


@pytest.mark.slow  # 8 s on the shared 2 cores (8 analyses)
def test_sweep_rows_are_the_single_analyze_runs(tmp_path, dataset, capsys):
    """Each trial x point row equals `oidviz analyze` with that point's options (1e-9), the
    count is printed, and pandas groups the table by the settings columns."""
    import pandas as pd

    out = tmp_path / "sweep.parquet"
    grid = ["--grid", "pitch_tol_deg=8,12", "--grid", "filter=matched,none"]
    one_trial = ["--trials", "*-001"]
    assert main(["sweep", str(dataset), *DIRECT, *one_trial, *grid, "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "grid pitch_tol_deg (2) x filter (2) = 4 settings point(s); 1 trial(s) -> 4 run(s)" in (
        cap.err
    )
    assert "4 run(s) analysed in-process" in cap.out
    rows = read_rows(out)
    assert len(rows) == 4 and len({row_key(r) for r in rows}) == 4
    single = []
    for pitch in ("8", "12"):
        for filt in ("matched", "none"):
            one = tmp_path / f"one-{pitch}-{filt}.json"
            argv = ["analyze", str(dataset), *DIRECT, *one_trial, "--pitch-tol-deg", pitch,
                    "--filter", filt]  # fmt: skip
            assert main([*argv, "--out", str(one)]) == 0
            single += read_rows(one)
    _same_rows(rows, single)
    df = pd.read_parquet(out)
    df["pitch_tol_deg"] = np.degrees(df["settings.criteria.pitch_tol"]).round(9)
    counts = df.groupby(["pitch_tol_deg", "settings.filter_kind"]).size()
    assert counts.to_dict() == {(8.0, "matched"): 1, (8.0, "none"): 1,
                                (12.0, "matched"): 1, (12.0, "none"): 1}  # fmt: skip


def test_grid_file_and_resume(tmp_path, dataset, capsys):
    """A TOML grid file is the same grid as --grid; --resume with a larger grid computes only
    the new points' rows (no duplicates); a JSON grid file works too."""
    out = tmp_path / "s.json"
    toml = tmp_path / "g.toml"
    toml.write_text('[grid]\npitch_tol_deg = [8, 12]\nobjective = "max_diagonal"\n')
    assert main(["sweep", str(dataset), *DIRECT, "--grid-file", str(toml), "--out",
                 str(out)]) == 0  # fmt: skip
    first = read_rows(out)
    assert len(first) == 4
    ref = tmp_path / "ref.json"
    grid = ["--grid", "pitch_tol_deg=8,12", "--grid", "objective=max_diagonal"]
    assert main(["sweep", str(dataset), *DIRECT, *grid, "--out", str(ref)]) == 0
    _same_rows(first, read_rows(ref))
    capsys.readouterr()
    js = tmp_path / "g.json"
    js.write_text(json.dumps({"pitch_tol_deg": [8, 12, 16]}))
    assert main(["sweep", str(dataset), *DIRECT, "--grid-file", str(js), "--out", str(out),
                 "--resume"]) == 0  # fmt: skip
    cap = capsys.readouterr()
    assert "6 run(s), 2 to compute, 4 already in the output" in cap.err
    assert "2 run(s) analysed" in cap.out
    rows = read_rows(out)
    assert len(rows) == len({row_key(r) for r in rows}) == 6
    tols = sorted({round(math.degrees(r["settings"]["criteria"]["pitch_tol"]), 9) for r in rows})
    assert tols == [8, 12, 16]
    _same_rows([r for r in rows if row_key(r) in {row_key(x) for x in first}], first, tol=0)


@pytest.mark.parametrize(
    ("grid", "msg"),
    [
        (["--grid", "pitch_tol_deg=12,-8"],
         "--grid pitch_tol_deg=12,-8: axis pitch_tol_deg: invalid value '-8': expected a "
         "number > 0 deg"),
        (["--grid", "speed_tol=0"], "axis speed_tol: invalid value '0': expected a number > 0"),
        (["--grid", "pitch=8"], "--grid pitch=8: unknown axis 'pitch' (axes: pitch_tol_deg,"),
        (["--grid", "filter=butter,none"],
         "axis filter: invalid value 'butter': expected one of matched, butterworth, none"),
        (["--grid", "route=direct", "--grid", "route=ml_lqr"], "axis route given twice"),
        (["--grid", "yaw_rate_max_deg_s"], "--grid yaw_rate_max_deg_s: expected AXIS=V1,V2"),
        (["--grid", "min_wingbeats=20,"], "axis min_wingbeats: empty value"),
        (["--grid", "bootstrap=2.5"], "axis bootstrap: invalid value '2.5': expected a non-neg"),
        (["--grid", "plant=missing.toml"], "axis plant: invalid value 'missing.toml'"),
        (["--grid", "cutoff_hz=nan"], "axis cutoff_hz: invalid value 'nan': expected a finite"),
        ([], "--grid/--grid-file: give at least one axis"),
        (["--grid-file", "FILE"], "axis min_wingbeats: invalid value -1: expected a number >= 0"),
    ],
)  # fmt: skip
def test_bad_grid_is_one_line_exit_2_and_keeps_the_work(tmp_path, dataset, capsys, grid, msg):
    """Refused before anything runs: the output and an interrupted run's parts stay."""
    gfile = tmp_path / "g.toml"
    gfile.write_text("min_wingbeats = [20, -1]\n")
    grid = [str(gfile) if g == "FILE" else g for g in grid]
    out = tmp_path / "kept.json"
    out.write_text("[]\n")
    parts = PartStore(out)
    parts.add([{"trial_id": "x"}])
    parts.flush()
    assert main(["sweep", str(dataset), *DIRECT, *grid, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("oidviz sweep: error: ") and msg in err, err
    assert out.read_text() == "[]\n" and len(parts.part_files()) == 1
