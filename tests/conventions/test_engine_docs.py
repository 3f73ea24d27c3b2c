"""From an observer to its step equation, and from the equation to its erratum: every pointer resolves.

``stewart.observers`` names, for each observer, the engine function holding its step equation; that
function's docstring names the erratum it carries (quoted by its ``where``, as the errata tables list
it) or says it has none. Both ends are checked against the objects themselves, so a renamed function or
erratum breaks this test rather than a reader's trail.
"""
import importlib
import inspect
import re

import pytest

from stewart import errata, observers

REF = re.compile(r":func:`~?(stewart\._engine\.\w+)\.(\w+)`")


def _targets(doc: str):
    return [(m.group(1), m.group(2)) for m in REF.finditer(doc)]


def _where() -> set:
    model = errata.model_errata()
    obs = errata.observer_errata()
    return {e.where for e in model + obs}


STEP_FUNCTIONS = sorted(set(_targets(observers.__doc__) + _targets(observers.ExtendedHighGainObserver.__doc__)))


def test_each_observer_points_to_its_step_equations():
    names = {f for _, f in STEP_FUNCTIONS}
    assert {"super_twisting_step", "third_order_step", "high_gain_step"} <= names, names


@pytest.mark.parametrize("module,name", STEP_FUNCTIONS)
def test_each_step_equation_exists_and_names_its_erratum(module, name):
    fn = getattr(importlib.import_module(module), name)
    doc = inspect.getdoc(fn.py_func)
    notes = doc.split("Notes\n-----\n", 1)
    assert len(notes) == 2, f"{module}.{name} has no Notes naming its erratum"
    text = notes[1].split("\n\n", 1)[0]
    quoted = re.findall(r'"([^"]+)"', text)
    if not quoted:
        assert "No erratum" in text, f"{module}.{name}: its Notes name no erratum and do not say it has none"
    known = _where()
    for q in quoted:
        assert q in known or any(w.startswith(q.rstrip(". ")) for w in known), \
            f"{module}.{name} names the erratum {q!r}, which stewart.errata does not list"
