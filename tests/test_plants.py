"""Open-loop plants (Eq 13, 14, 26) and plant files."""

import json

import numpy as np
import pytest

from oidviz.plants import (
    LinearPlant,
    PlantFileError,
    builtin_plant,
    drosophila_hydei,
    load_plant,
    microquad,
    microquad_position,
    save_plant,
)


def test_microquad_eq13_values():
    p = microquad()
    assert p.state_names == ("u", "q", "theta")
    # Eq 13 as printed.
    np.testing.assert_array_equal(p.A, [[-1.35, 0.61, -9.81], [6.16, -9.61, -54.78], [0, 1, 0]])
    np.testing.assert_array_equal(p.B, [[0], [50.44], [0]])


def test_microquad_position_eq14_embeds_eq13():
    p, base = microquad_position(), microquad()
    assert p.state_names == ("x_i", "x", "u", "q", "theta")
    np.testing.assert_array_equal(p.A[2:, 2:], base.A)
    assert p.A[0, 1] == 1 and p.A[1, 2] == 1  # x_i' = x, x' = u (Eq 14)
    np.testing.assert_array_equal(p.B[:, 0], [0, 0, 0, 50.44, 0])


def test_drosophila_eq26_values_and_eigenstructure():
    p = drosophila_hydei()
    assert p.input_names == ("Phi", "beta_c", "phi_off")
    assert p.A[2, 1] == 7161.0 and p.B[2, 2] == 59088.0  # Eq 26 as printed
    eig = np.linalg.eigvals(p.A)
    # Eq 26 is open-loop unstable (an unstable oscillatory pair).
    assert np.sum((eig.real > 0) & (np.abs(eig.imag) > 0)) == 2


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_plant_file_round_trip(tmp_path, suffix):
    p = drosophila_hydei()
    path = save_plant(p, tmp_path / f"plant{suffix}")
    q = load_plant(path)
    np.testing.assert_array_equal(q.A, p.A)
    np.testing.assert_array_equal(q.B, p.B)
    assert q.state_names == p.state_names and q.input_units == p.input_units
    assert q.source["reference"] == p.source["reference"]
    assert q.source["file"] == str(path)


def test_linear_plant_validation_names_field():
    with pytest.raises(ValueError, match="A: must be square"):
        LinearPlant(A=np.ones((2, 3)), B=np.ones((2, 1)))
    with pytest.raises(ValueError, match="B: expected shape"):
        LinearPlant(A=np.eye(2), B=np.ones((3, 1)))
    with pytest.raises(ValueError, match="A: contains NaN"):
        LinearPlant(A=[[np.nan, 0], [0, 1]], B=[[1], [0]])
    with pytest.raises(ValueError, match="state_names"):
        LinearPlant(A=np.eye(2), B=np.ones((2, 1)), state_names=("a",))
    with pytest.raises(ValueError, match="unknown built-in"):
        builtin_plant("nope")


def test_plant_file_errors_name_file_and_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"A": [[1, 0], [0, 1]]}))
    with pytest.raises(PlantFileError, match=r"bad\.json.*'B'"):
        load_plant(bad)
    bad.write_text(json.dumps({"A": [[1, 0], [0, 1]], "B": [[1], [0], [0]]}))
    with pytest.raises(PlantFileError, match=r"bad\.json: B"):
        load_plant(bad)
    bad.write_text("{not json")
    with pytest.raises(PlantFileError, match="not valid JSON"):
        load_plant(bad)
    extra = tmp_path / "x.toml"
    extra.write_text('A = [[1.0]]\nB = [[1.0]]\ncolour = "red"\n')
    with pytest.raises(PlantFileError, match="unknown field"):
        load_plant(extra)
    with pytest.raises(PlantFileError, match="unknown plant file type"):
        load_plant(tmp_path / "plant.yaml")
    with pytest.raises(PlantFileError, match="cannot read"):
        load_plant(tmp_path / "missing.json")
