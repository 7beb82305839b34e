"""Trial storage and importers.

* :mod:`oidviz.io.hdf5` -- the dataset store (one HDF5 file per dataset, schema in
  ``datasets/README.md``): :func:`save_dataset`, :func:`load_dataset`, :func:`load_trial`,
  :func:`list_trials`, :func:`read_summary`, :class:`DatasetFile`.
* :func:`import_csv` / :func:`export_csv` -- one trial as CSV (documented columns).
* :func:`import_mat` -- the Dickinson-lab MATLAB layout (``SOLN`` 15 × N, scalar-last).
* :func:`import_fontaine_npz` -- the shared Fontaine et al. 2009 tracker sequences.

Every malformed-input error is a :class:`DatasetError` (a ``ValueError``) whose message names
the file and the field.
"""

from __future__ import annotations

import os
from pathlib import Path

from oidviz.io.csvfile import CSV_COLUMNS, export_csv, import_csv
from oidviz.io.errors import DatasetError
from oidviz.io.fontaine import import_fontaine_npz
from oidviz.io.hdf5 import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    DatasetFile,
    list_trials,
    load_dataset,
    load_trial,
    read_header,
    read_summary,
    save_dataset,
)
from oidviz.io.matlab import import_mat

__all__ = [
    "DatasetError",
    "DatasetFile",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "CSV_COLUMNS",
    "default_dataset_path",
    "DEFAULT_DATASET_NAME",
    "save_dataset",
    "load_dataset",
    "load_trial",
    "list_trials",
    "read_summary",
    "read_header",
    "import_csv",
    "export_csv",
    "import_mat",
    "import_fontaine_npz",
]

DEFAULT_DATASET_NAME = "dhydei-synthetic.h5"


def default_dataset_path() -> Path:
    """The dataset opened when none is named.

    ``$OIDVIZ_DATASET`` if set, else ``<repo>/datasets/dhydei-synthetic.h5`` (the shipped
    12-trial synthetic set; see ``datasets/README.md``). The path is returned even if the
    file is missing, so callers can say where they looked.

    Returns
    -------
    Path
        The dataset file's path (not checked for existence).
    """
    env = os.environ.get("OIDVIZ_DATASET")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "datasets" / DEFAULT_DATASET_NAME
