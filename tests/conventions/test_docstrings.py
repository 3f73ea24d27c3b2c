"""Every parameter of every public function is documented (after python-control's docstrings_test.py).

For each module of the package, every name in ``__all__`` that is a function (a Numba kernel's
Python function included) must describe each of its parameters under a numpydoc ``Parameters``
heading, and every public class each of its constructor parameters or fields under ``Parameters``
or ``Attributes``. The docstring's examples run as doctests in ``make test``.
"""
import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import stewart
import stewart.reproduction

#: The package's modules, and those of the reproduction tooling's folder (whose __init__ exports nothing).
MODULES = sorted([m.name for m in pkgutil.iter_modules(stewart.__path__)]
                 + [f"reproduction.{m.name}" for m in pkgutil.iter_modules(stewart.reproduction.__path__)
                    if m.name != "pipeline"])


def _documented(doc: str, sections=("Parameters",)) -> set:
    """Names described in the given numpydoc sections: lines ``name : type`` or ``a, b : type``."""
    names = set()
    lines = (doc or "").splitlines()
    for i, line in enumerate(lines):
        if line.strip() in sections and i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}:
            base = len(line) - len(line.lstrip())
            for item in lines[i + 2:]:
                if not item.strip():
                    continue
                indent = len(item) - len(item.lstrip())
                if indent < base or (indent == base and set(item.strip()) == {"-"}):
                    break
                if indent == base:
                    if re.match(r"^[A-Z][a-z]+$", item.strip()):  # the next section's heading
                        break
                    head = item.split(" : ")[0] if " : " in item else item
                    names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def _public(module):
    mod = importlib.import_module(f"stewart.{module}")
    for name in getattr(mod, "__all__", []):
        obj = getattr(mod, name)
        func = getattr(obj, "py_func", obj)  # a Numba dispatcher: its Python function
        if inspect.isfunction(func) or inspect.isclass(obj):
            yield name, obj, func


CASES = [(m, n) for m in MODULES for n, _, _ in _public(m)]


def _params(obj, func):
    if inspect.isclass(obj):
        if dataclasses.is_dataclass(obj):
            return [f.name for f in dataclasses.fields(obj)]
        if hasattr(obj, "_fields"):  # a NamedTuple: its fields are documented by their comments
            return []
        func = obj.__init__
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


@pytest.mark.parametrize("module, name", CASES, ids=[f"{m}.{n}" for m, n in CASES])
def test_every_parameter_is_documented(module, name):
    mod = importlib.import_module(f"stewart.{module}")
    obj = getattr(mod, name)
    func = getattr(obj, "py_func", obj)
    params = _params(obj, func)
    if not params:
        return
    doc = inspect.getdoc(obj) if inspect.isclass(obj) else inspect.getdoc(func)
    assert doc, f"stewart.{module}.{name} has no docstring"
    documented = _documented(doc, ("Parameters", "Attributes") if inspect.isclass(obj) else ("Parameters",))
    missing = [p for p in params if p not in documented]
    assert not missing, f"stewart.{module}.{name}: parameters {missing} are not documented under Parameters"


def test_the_checker_sees_a_missing_parameter():
    def f(a, b):
        """Do.

        Parameters
        ----------
        a : int
            The a.
        """

    assert _documented(inspect.getdoc(f)) == {"a"}
