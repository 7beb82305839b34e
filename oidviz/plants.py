"""Open-loop plant models: the first stage of optimal identification (paper Sect 3.1, 4.1.1, 5.1).

A :class:`LinearPlant` is the open-loop model ``x' = A x + B u`` with named,
unit-carrying states and inputs and a record of where the numbers came from.
Built-ins reproduce the paper's printed models:

* :func:`microquad` -- Eq 13, states [u, q, theta], input delta_lon;
* :func:`microquad_position` -- Eq 14, the same augmented with position x and its
  integral x_i, states [x_i, x, u, q, theta];
* :func:`drosophila_hydei` -- Eq 26, states [u, w, q, theta], inputs [Phi, beta_c, phi_off].

User plants are read from and written to JSON or TOML (:func:`load_plant`,
:func:`save_plant`).
"""

from __future__ import annotations

import json
import math
import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from oidviz.atomic import atomic_write_text
from oidviz.conventions import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS

__all__ = [
    "EQ27_A_CL",
    "EQ29_K",
    "LinearPlant",
    "PlantFileError",
    "microquad",
    "microquad_position",
    "drosophila_hydei",
    "load_plant",
    "save_plant",
    "builtin_plant",
    "BUILTIN_PLANTS",
]

G = 9.81  # m/s^2, as printed in Eq 13/14/26


#: Bytes of a plant file (a plant of a few states is about 1 kB of JSON).
MAX_PLANT_BYTES = 1 << 20


class PlantFileError(ValueError):
    """A plant file could not be read: the message names the file and the field."""


def _as_matrix(name: str, value: Any, shape: tuple[int | None, int | None]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        # the message names the field, never the entries (a file's content is not echoed)
        raise ValueError(
            f"{name}: cannot be read as a numeric matrix ({type(exc).__name__}: "
            "entries must be numbers in equal-length rows)"
        ) from None
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D matrix, got an array of shape {arr.shape}")
    for axis, want in enumerate(shape):
        if want is not None and arr.shape[axis] != want:
            raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or Inf")
    arr.setflags(write=False)
    return arr


def _names(name: str, value: Any, n: int, default_prefix: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{default_prefix}{i}" for i in range(n))
    names = tuple(str(v) for v in value)
    if len(names) != n:
        raise ValueError(f"{name}: expected {n} entries, got {len(names)}")
    return names


@dataclass(frozen=True)
class LinearPlant:
    """Open-loop linear time-invariant model ``x' = A x + B u``.

    Attributes
    ----------
    A : ndarray, shape (n, n)
        State matrix, SI units (1/s for rates).
    B : ndarray, shape (n, p)
        Input matrix.
    state_names, input_names : tuple of str
        One name per state (length n) and per input (length p).
    state_units, input_units : tuple of str
        Units of each state and input (SI: m, m/s, rad, rad/s).
    description : str
        One line saying what the model is.
    source : dict
        Provenance: where the numbers came from (paper equation, file, parameters).
    """

    A: np.ndarray
    B: np.ndarray
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    state_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    description: str = ""
    source: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        A = _as_matrix("A", self.A, (None, None))
        if A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise ValueError(f"A: must be square and non-empty, got shape {A.shape}")
        n = A.shape[0]
        B = _as_matrix("B", self.B, (n, None))
        if B.shape[1] == 0:
            raise ValueError("B: must have at least one input column")
        p = B.shape[1]
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(
            self, "state_names", _names("state_names", self.state_names or None, n, "x")
        )
        object.__setattr__(
            self, "input_names", _names("input_names", self.input_names or None, p, "u")
        )
        units_s = self.state_units or ("",) * n
        units_u = self.input_units or ("",) * p
        object.__setattr__(self, "state_units", _names("state_units", units_s, n, ""))
        object.__setattr__(self, "input_units", _names("input_units", units_u, p, ""))
        if not isinstance(self.source, dict):
            raise ValueError("source: must be a dict describing provenance")
        object.__setattr__(self, "description", str(self.description))

    @property
    def n(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def p(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]

    def eigenvalues(self) -> np.ndarray:
        """Open-loop eigenvalues of ``A`` (complex, shape (n,)).

        Returns
        -------
        ndarray of complex, shape (n,)
            Eigenvalues of the state matrix, 1/s, in LAPACK's order (not sorted).
        """
        return np.linalg.eigvals(self.A)

    def to_dict(self) -> dict:
        """Plain-Python form for JSON/TOML (the file format of :func:`save_plant`).

        Returns
        -------
        dict
            ``description``, ``state_names``, ``state_units``, ``input_names``,
            ``input_units`` (lists of str), ``A`` (n × n) and ``B`` (n × p) as nested
            lists of float, and ``source`` with arrays made lists and non-finite floats
            made strings.
        """
        return {
            "description": self.description,
            "state_names": list(self.state_names),
            "state_units": list(self.state_units),
            "input_names": list(self.input_names),
            "input_units": list(self.input_units),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "source": _jsonable(self.source),
        }

    @classmethod
    def from_dict(cls, data: dict, *, origin: str = "<dict>") -> LinearPlant:
        """Build a plant from the mapping written by :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            The mapping: ``A`` and ``B`` required, ``description``, ``state_names``,
            ``state_units``, ``input_names``, ``input_units`` and ``source`` optional;
            any other key is an error.
        origin : str
            Where the mapping came from (a file path), named in error messages.

        Returns
        -------
        LinearPlant
            The validated plant.

        Raises
        ------
        PlantFileError
            When a required key is missing or a field is malformed; the message
            names ``origin`` and the field.
        """
        if not isinstance(data, dict):
            raise PlantFileError(f"{origin}: expected a table/object at the top level")
        for key in ("A", "B"):
            if key not in data:
                raise PlantFileError(f"{origin}: missing required field '{key}'")
        known = {
            "A",
            "B",
            "description",
            "state_names",
            "state_units",
            "input_names",
            "input_units",
            "source",
        }
        extra = sorted(set(data) - known)
        if extra:
            raise PlantFileError(f"{origin}: unknown field(s) {extra}; allowed: {sorted(known)}")
        try:
            return cls(
                A=data["A"],
                B=data["B"],
                state_names=tuple(data.get("state_names", ())),
                input_names=tuple(data.get("input_names", ())),
                state_units=tuple(data.get("state_units", ())),
                input_units=tuple(data.get("input_units", ())),
                description=data.get("description", ""),
                source=dict(data.get("source", {})),
            )
        except (ValueError, TypeError) as exc:
            raise PlantFileError(f"{origin}: {exc}") from None


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def microquad() -> LinearPlant:
    """Micro-quadrotor longitudinal hover dynamics, paper Eq 13.

    Returns
    -------
    LinearPlant
        States [u, q, θ] (m/s, rad/s, rad), one dimensionless longitudinal command
        input ``delta_lon``; ``A`` (3, 3), ``B`` (3, 1).

    References
    ----------
    Faruque et al. 2018, Eq 13 (identified from Vicon data at 100 Hz).
    """
    return LinearPlant(
        A=[[-1.35, 0.61, -G], [6.16, -9.61, -54.78], [0.0, 1.0, 0.0]],
        B=[[0.0], [50.44], [0.0]],
        state_names=("u", "q", "theta"),
        state_units=("m/s", "rad/s", "rad"),
        input_names=("delta_lon",),
        input_units=("1",),
        description="micro-quadrotor longitudinal hover dynamics",
        source={"reference": "Faruque et al. 2018, Eq 13"},
    )


def microquad_position() -> LinearPlant:
    """Micro-quadrotor augmented with position and its integral, paper Eq 14.

    States [x_i, x, u, q, theta]; x_i is the integral of the position error (Eq 18).

    Returns
    -------
    LinearPlant
        ``A`` (5, 5) with the Eq 13 dynamics in the lower-right block and the kinematic
        rows x_i' = x, x' = u; ``B`` (5, 1); units (m s, m, m/s, rad/s, rad).
    """
    base = microquad()
    A = np.zeros((5, 5))
    A[0, 1] = 1.0
    A[1, 2] = 1.0
    A[2:, 2:] = base.A
    B = np.zeros((5, 1))
    B[2:] = base.B
    return LinearPlant(
        A=A,
        B=B,
        state_names=("x_i", "x", "u", "q", "theta"),
        state_units=("m s", "m", "m/s", "rad/s", "rad"),
        input_names=("delta_lon",),
        input_units=("1",),
        description="micro-quadrotor with position-tracking augmentation",
        source={"reference": "Faruque et al. 2018, Eq 14"},
    )


def drosophila_hydei() -> LinearPlant:
    """*Drosophila hydei* longitudinal open-loop model, paper Eq 26.

    Quasi-steady, stroke-averaged, linearised about forward flight; states
    [u, w, q, theta] (m/s, m/s, rad/s, rad), inputs [Phi, beta_c, phi_off] (rad).

    Returns
    -------
    LinearPlant
        ``A`` (4, 4) and ``B`` (4, 3) as printed in Eq 26, with g = 9.81 m/s².
    """
    return LinearPlant(
        A=[
            [-4.017, -0.0212, 0.002, -G],
            [0.1188, -4.14, 0.0227, 0.0],
            [6281.0, 7161.0, -29.8, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ],
        B=[
            [0.3555, 10.01, 0.3766],
            [-16.83, -0.0855, -0.0138],
            [31066.0, -14399.0, 59088.0],
            [0.0, 0.0, 0.0],
        ],
        state_names=STATE_NAMES,
        state_units=STATE_UNITS,
        input_names=INPUT_NAMES,
        input_units=INPUT_UNITS,
        description="Drosophila hydei longitudinal forward-flight model (quasi-steady)",
        source={"reference": "Faruque et al. 2018, Eq 26"},
    )


#: Paper Eq 27: the identified *D. hydei* closed loop ``A_cl`` at u0 = 368.4 mm/s (as printed).
EQ27_A_CL = np.array(
    [
        [-511.4, 174.7, 0.0, -9.806],
        [1795.0, -697.7, 368.4, 0.0],
        [1.542, 0.6319, -37.9, 0.0],
        [0.0, 0.0, 1.0, 0.0],
    ]
)
EQ27_A_CL.flags.writeable = False

#: Paper Eq 29: the *D. hydei* feedback gain K̂ as printed (4 significant digits).
EQ29_K = np.array(
    [
        [106.5, -41.15, 21.91, 1.831e-6],
        [48.57, -16.67, -0.3413, -0.0003465],
        [-44.06, 17.7, -11.6, -8.536e-5],
    ]
)
EQ29_K.flags.writeable = False


BUILTIN_PLANTS = {
    "microquad": microquad,
    "microquad_position": microquad_position,
    "drosophila_hydei": drosophila_hydei,
}


def builtin_plant(name: str) -> LinearPlant:
    """Return a built-in plant by name (see ``BUILTIN_PLANTS``).

    Parameters
    ----------
    name : {"microquad", "microquad_position", "drosophila_hydei"}
        The plant: Eq 13, Eq 14 or Eq 26 of Faruque et al. 2018.

    Returns
    -------
    LinearPlant
        A fresh copy of the model.

    Raises
    ------
    ValueError
        Unknown ``name``; the message lists the choices.
    """
    try:
        return BUILTIN_PLANTS[name]()
    except KeyError:
        raise ValueError(
            f"plant: unknown built-in '{name}'; choose one of {sorted(BUILTIN_PLANTS)}"
        ) from None


def load_plant(path: str | os.PathLike) -> LinearPlant:
    """Read a user plant from a ``.json`` or ``.toml`` file (format of :meth:`LinearPlant.to_dict`).

    Parameters
    ----------
    path : str or os.PathLike
        The plant file; the extension (``.json`` or ``.toml``, any case) selects the
        parser, and the file must be a regular file of at most ``MAX_PLANT_BYTES``.

    Returns
    -------
    LinearPlant
        The plant, with ``source["file"]`` set to ``path`` unless the file names one.

    Raises
    ------
    PlantFileError
        File missing, unparsable, of unknown extension, or with a malformed field.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".toml"):
        raise PlantFileError(f"{path}: unknown plant file type '{suffix}' (use .json or .toml)")
    try:
        st = path.stat()
        if not stat.S_ISREG(st.st_mode):
            raise PlantFileError(f"{path}: not a regular file")
        if st.st_size > MAX_PLANT_BYTES:
            raise PlantFileError(
                f"{path}: {st.st_size} bytes exceeds the plant-file limit of {MAX_PLANT_BYTES}"
            )
        with open(path, "rb") as f:
            raw = f.read(MAX_PLANT_BYTES + 1)  # the file may have grown since stat
        if len(raw) > MAX_PLANT_BYTES:
            raise PlantFileError(f"{path}: exceeds the limit of {MAX_PLANT_BYTES} bytes")
    except OSError as exc:
        raise PlantFileError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        data = json.loads(raw) if suffix == ".json" else tomllib.loads(raw.decode("utf-8"))
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PlantFileError(f"{path}: not valid {suffix[1:].upper()} ({exc})") from None
    plant = LinearPlant.from_dict(data, origin=str(path))
    src = dict(plant.source)
    src.setdefault("file", str(path))
    return LinearPlant(**{**plant.__dict__, "source": src})


def save_plant(plant: LinearPlant, path: str | os.PathLike) -> Path:
    """Write ``plant`` to ``path`` (.json or .toml) atomically (temporary file + rename).

    Parameters
    ----------
    plant : LinearPlant
        The model to write, in the form of :meth:`LinearPlant.to_dict`.
    path : str or os.PathLike
        Destination; its extension (``.json`` or ``.toml``) selects the format.

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path`.

    Raises
    ------
    PlantFileError
        Unknown extension.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    data = plant.to_dict()
    if suffix == ".json":
        text = json.dumps(data, indent=2)
    elif suffix == ".toml":
        import tomli_w

        text = tomli_w.dumps(data)
    else:
        raise PlantFileError(f"{path}: unknown plant file type '{suffix}' (use .json or .toml)")
    atomic_write_text(path, text)
    return path


def from_quasi_steady(u0: float = 0.368, **kwargs: Any) -> LinearPlant:
    """Open-loop *D. hydei*-type model from the quasi-steady wing model (Sect 5.1.2, Eq 23-26).

    Trims level flight at ``u0`` and linearises the stroke-averaged blade-element model
    (:func:`oidviz.aero.build_qs_plant`); the counterpart of :func:`drosophila_hydei` (Eq 26)
    with the same states, inputs and units. ``beta_c`` is in Eq 26's sense (positive tilts the
    stroke plane forward).

    Parameters
    ----------
    u0 : float
        Forward speed, m/s (default 0.368, the trial of Fig 13).
    **kwargs : Any
        ``trim_mode`` ("full" or "forces", see :func:`oidviz.aero.trim`); any other keyword is
        a field of :class:`oidviz.aero.QSModel` (e.g. ``rotational=True``, ``n_phases=400``,
        ``morphology=Morphology(mass=2.3e-6)``).

    Returns
    -------
    LinearPlant
        ``source`` records every model parameter, the trim, the step study and the weight
        support ratio.

    Raises
    ------
    ValueError
        Unknown keyword, invalid parameter, or a trim that failed (the message says why).
    """
    from oidviz import aero  # lazy: keep plants importable without the aero stack

    trim_mode = kwargs.pop("trim_mode", "full")
    known = set(aero.QSModel.__dataclass_fields__)
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise ValueError(
            f"from_quasi_steady: unknown parameter(s) {unknown}; allowed: "
            f"trim_mode, {sorted(known)}"
        )
    model = aero.QSModel(**kwargs)
    res = aero.build_qs_plant(model, u0, trim_mode=trim_mode)
    if res.status != "ok":
        raise ValueError(f"from_quasi_steady: {res.reason}")
    source = {
        "reference": "quasi-steady blade-element model, Faruque et al. 2018 Sect 5.1.2, "
        "Eq 23-25; coefficients Dickinson, Lehmann & Sane 1999",
        "module": "oidviz.aero",
        "weight_support_ratio": res.weight_support_ratio,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in res.eigenvalues],
        **res.parameters,
    }
    return LinearPlant(
        A=res.A,
        B=res.B,
        state_names=STATE_NAMES,
        state_units=STATE_UNITS,
        input_names=INPUT_NAMES,
        input_units=INPUT_UNITS,
        description=f"quasi-steady longitudinal forward-flight model at u0 = {float(u0)} m/s",
        source=source,
    )
