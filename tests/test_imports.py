"""Every oidviz module imports on its own, first, in a fresh process.

A circular import shows only when a process happens to import the modules of the cycle in
one order: a Dask worker that unpickles a task imports whatever that task needs first, and
died on one (``oidviz.kinematics`` importing the smoother, which imports
``oidviz.noise_model``, which imports ``oidviz.kinematics``), leaving its client waiting.
Here one child process imports each module with every ``oidviz`` module dropped from
``sys.modules`` before it (third-party packages stay loaded, so the loop is quick).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_LOOP = r"""
import importlib, sys, traceback
failed = []
for name in sys.argv[1:]:
    for key in [k for k in sys.modules if k == "oidviz" or k.startswith("oidviz.")]:
        del sys.modules[key]
    try:
        importlib.import_module(name)
    except Exception:
        failed.append(name + ": " + traceback.format_exc().strip().splitlines()[-1])
print(len(sys.argv) - 1)
print("\n".join(failed))
"""


def _modules() -> list[str]:
    names = []
    for path in sorted((ROOT / "oidviz").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_every_module_imports_first():
    names = _modules()
    assert len(names) > 100 and "oidviz.kinematics.smoother" in names
    out = subprocess.run(
        [sys.executable, "-c", _LOOP, *names], cwd=ROOT, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    count, *failed = out.stdout.strip().split("\n")
    assert int(count) == len(names)
    failed = [f for f in failed if f]
    assert failed == [], failed
