"""The one exception type for malformed input files."""

from __future__ import annotations

__all__ = ["DatasetError"]


class DatasetError(ValueError):
    """A dataset or import file is malformed or unreadable.

    The message always has the form ``"<file>: <field>: <what is wrong>"``, naming the file
    and the field (HDF5 path, CSV column, MATLAB variable, npz key) at fault. Every reader in
    :mod:`oidviz.io` raises this type and only this type for bad input; the original
    exception, if any, is chained as ``__cause__``.
    """

    def __init__(self, path, field: str, message: str):
        self.path = str(path)
        self.field = str(field)
        self.detail = str(message)
        super().__init__(f"{self.path}: {self.field}: {self.detail}")
