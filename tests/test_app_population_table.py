"""Fig 15 from a results table (``oidviz analyze/sweep --out``): one view per settings point,
the rows' own relative weights, the trials without weights listed."""

import copy
import json

import numpy as np
import pytest

pytest.importorskip("rerun")

from oidviz.app import compute  # noqa: E402
from oidviz.batch.table import write_rows  # noqa: E402
from oidviz.cli import main  # noqa: E402
from oidviz.io import default_dataset_path  # noqa: E402


@pytest.fixture(scope="module")
def table_rows(tmp_path_factory):
    """The shipped dataset's real rows (direct route), as a second settings point too."""
    out = tmp_path_factory.mktemp("pop") / "rows.json"
    code = main(
        ["analyze", str(default_dataset_path()), "--route", "direct", "--no-noise-budget",
         "--out", str(out), "--quiet"]
    )  # fmt: skip
    assert code == 0
    return json.loads(out.read_text())


def test_each_settings_point_is_one_fig15_with_the_rows_weights(table_rows, tmp_path):
    rows = copy.deepcopy(table_rows)
    other = copy.deepcopy(table_rows)
    for r in other:  # a sweep's second point: another pitch tolerance, its own hash
        r["settings"]["criteria"]["pitch_tol"] = 0.2
        r["settings_hash"] = "f" * 64
    q = np.array([0.1, 0.2, 0.3, 0.4])
    rr = np.array([0.5, 0.25, 0.25])
    for k, r in enumerate(other[:2]):  # two trials with weights and intervals
        r.update(u0=0.3 + 0.1 * k, Q_rel=list(q), R_rel=list(rr))
        r.update(Q_rel_lo=list(0.5 * q), Q_rel_hi=list(2 * q), R_rel_lo=list(rr), R_rel_hi=list(rr))
    path = tmp_path / "sweep.json"
    write_rows(path, rows + other)
    points = compute.population_from_table(path)
    assert [p["hash"] for p in points] == [rows[0]["settings_hash"], "f" * 64]
    first, second = points
    # the label names what differs between the points, and the count with weights
    assert (
        "pitch_tol 11.46°:" in second["label"] and "2 of 12 trials with weights" in second["label"]
    )
    assert first["rows"] == [] and len(first["without"]) == 12  # direct route: no weights
    assert [r["trial_id"] for r in second["rows"]] == [r["trial_id"] for r in other[:2]]
    assert [r["u0"] for r in second["rows"]] == [0.3, 0.4]  # m/s, as the table holds it
    np.testing.assert_array_equal(second["rows"][1]["Q"], q)
    np.testing.assert_array_equal(second["rows"][0]["ci"]["Q_rel_hi"], 2 * q)
    assert {why for _, why in second["without"]} <= {"no_segment", "infeasible"}


def test_a_file_that_is_not_a_table_is_refused_naming_it(tmp_path):
    bad = tmp_path / "notes.json"
    bad.write_text('{"hello": 1}')
    with pytest.raises(ValueError, match="notes.json: not an oidviz batch table"):
        compute.population_from_table(bad)
    empty = tmp_path / "empty.json"
    empty.write_text("[]")
    with pytest.raises(ValueError, match="no rows"):
        compute.population_from_table(empty)
