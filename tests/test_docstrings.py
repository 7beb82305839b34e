"""Every public function documents itself: numpydoc sections and complete type hints.

"Public" is what any module lists in ``__all__`` (a package re-exporting a name counts
for the module that defines it), or, in a module without ``__all__``, every function and
class it defines whose name has no leading underscore: the functions, and the methods the
classes define (not inherited, not underscored, not properties). For each one
numpydoc's own validator (``numpydoc.validate``) must not report a missing
docstring (GL08), an undocumented or unknown parameter (PR01, PR02), or a missing
Returns/Yields section (RT01, YD01); and every parameter and the return value
carry a type annotation.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil

import pytest

numpydoc_validate = pytest.importorskip("numpydoc.validate")

import oidviz  # noqa: E402

#: numpydoc validation codes a public function must not raise.
REQUIRED = {"GL08", "PR01", "PR02", "RT01", "YD01"}


def _modules() -> list[str]:
    names = ["oidviz"]
    names += [m.name for m in pkgutil.walk_packages(oidviz.__path__, "oidviz.")]
    return sorted(n for n in names if not n.rsplit(".", 1)[-1].startswith("_"))


@functools.cache
def _exported() -> dict[str, list[tuple[str, object]]]:
    """Every function and class listed in any module's ``__all__``, by defining module."""
    by_module: dict[str, dict[str, object]] = {}
    for module_name in _modules():
        module = importlib.import_module(module_name)
        names = getattr(module, "__all__", None)
        if names is None:  # no __all__: every name without a leading underscore is public
            names = [n for n in vars(module) if not n.startswith("_")]
        for name in names:
            obj = getattr(module, name, None)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__.startswith(
                "oidviz"
            ):
                by_module.setdefault(obj.__module__, {})[obj.__qualname__] = obj
    return {m: sorted(objs.items()) for m, objs in by_module.items()}


def _public_functions(module_name: str) -> list[tuple[str, object]]:
    found = []
    for _, obj in _exported().get(module_name, []):
        if inspect.isfunction(obj):
            found.append((f"{module_name}.{obj.__qualname__}", obj))
            continue
        for attr, value in vars(obj).items():
            if attr.startswith("_"):
                continue
            if isinstance(value, (staticmethod, classmethod)):
                value = value.__func__
            if inspect.isfunction(value) and value.__qualname__.startswith(obj.__qualname__):
                found.append((f"{module_name}.{value.__qualname__}", value))
    return found


def _hint_problems(func) -> list[str]:
    sig = inspect.signature(func)
    problems = [
        f"parameter {p.name!r} has no type hint"
        for p in sig.parameters.values()
        if p.name not in ("self", "cls") and p.annotation is inspect.Parameter.empty
    ]
    if sig.return_annotation is inspect.Signature.empty:
        problems.append("no return type hint")
    return problems


@pytest.mark.parametrize("module_name", _modules())
def test_public_functions_have_numpydoc_sections_and_type_hints(module_name):
    problems = []
    for qualname, func in _public_functions(module_name):
        report = numpydoc_validate.validate(qualname)
        problems += [
            f"{qualname}: {code} {msg}" for code, msg in report["errors"] if code in REQUIRED
        ]
        problems += [f"{qualname}: {p}" for p in _hint_problems(func)]
    assert not problems, "\n".join(problems)


def test_the_check_finds_an_undocumented_function():
    """The check fails on a function without sections or hints (it can fail)."""

    def undocumented(x, y=1):
        return x + y

    errors = {code for code, _ in numpydoc_validate.validate(f"{__name__}._EXAMPLE")["errors"]}
    assert {"PR01", "RT01"} <= errors
    assert _hint_problems(undocumented) == [
        "parameter 'x' has no type hint",
        "parameter 'y' has no type hint",
        "no return type hint",
    ]


def _EXAMPLE(x, y=1):  # noqa: N802 - looked up by name in the test above
    """Add two numbers."""
    return x + y
