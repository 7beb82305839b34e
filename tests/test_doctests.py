"""Run the Examples sections of the package's docstrings (numpydoc, doctest format).

Every module under ``oidviz/`` whose source holds a ``>>>`` prompt is collected, so a new
Examples section is tested without editing this file. The same examples run under
``python -m pytest --doctest-modules oidviz``; no option flags, as there.
"""

import doctest
import importlib
from pathlib import Path

import pytest

import oidviz

ROOT = Path(oidviz.__file__).resolve().parent


def _modules_with_examples() -> list[str]:
    names = []
    for path in sorted(ROOT.rglob("*.py")):
        if ">>>" not in path.read_text(encoding="utf-8"):
            continue
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


MODULES = _modules_with_examples()


def test_central_stages_have_examples():
    for name in ("oidviz", "oidviz.control", "oidviz.identify", "oidviz.extract", "oidviz.inverse"):
        assert name in MODULES, name


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)  # sys.modules[name]: for oidviz.identify, the module
    result = doctest.testmod(module, verbose=False, report=True)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"
