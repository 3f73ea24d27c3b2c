"""Every public object of the package passes numpydoc's own validator (``numpydoc.validate``).

Public: every name of a public module's ``__all__`` that the module defines itself (functions,
classes), and each class's own public methods and properties. numpydoc's checks run whole but for
those listed in :data:`SKIPPED`, each with its reason; none of them is about a missing or mistyped
parameter or return value.
"""
import importlib
import inspect

import pytest

numpydoc_validate = pytest.importorskip("numpydoc.validate")

import stewart  # noqa: E402

#: numpydoc checks this package does not follow, and why.
SKIPPED = {
    "GL01": "the summary starts on the line of the opening quotes (PEP 257's own layout)",
    "ES01": "a one-line summary is the whole story of many small functions; the long ones have theirs",
    "SA01": "cross-references are written into the text, where the reader needs them (:func:`...`)",
    "EX01": "examples are doctests where they teach something (make test runs them), not on every object",
    "SS05": "summaries say what a function gives, as a noun phrase ('The smallest failure radius ...'), "
            "the house style of a package whose functions are equations",
    "SS06": "a summary may take two lines where one would need abbreviations",
    "RT02": "a Returns entry may name its shape beside its type ('ndarray (N,)')",
    "PR06": "'bool', 'int', 'str' are written as numpydoc asks; its check also flags 'array_like (6,)'",
    "GL02": "closing quotes directly after a one-line docstring",
    "GL03": "a blank line inside a section to group entries",
}
#: Modules whose public objects are the user's (the private engine and the test-only helpers aside).
MODULES = ["parameters", "symbolic", "kinematics", "model", "disturbances", "observers", "control", "runner",
           "settings", "simulation", "ensemble", "physics", "metrics", "studies", "comparison", "falsify", "ladder",
           "sweep", "errata", "paths", "plotting", "progress", "records", "docfill", "knobs", "explorer", "_validate",
           "reproduction.results", "reproduction.executions", "reproduction.lab", "reproduction.pipeline",
           "reproduction.report"]


def _public():
    out = []
    for name in MODULES:
        mod = importlib.import_module(f"stewart.{name}")
        for attr in getattr(mod, "__all__", ()):
            obj = getattr(mod, attr)
            home = getattr(obj, "__module__", "")
            # a package (falsify/) defines its names in its files and gives them at its face
            own = home == mod.__name__ or (hasattr(mod, "__path__") and home.startswith(mod.__name__ + "."))
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or not own:
                continue  # a constant, or a name the module re-exports from another
            out.append(f"stewart.{name}.{attr}")
            if inspect.isclass(obj):
                for meth, member in vars(obj).items():
                    if meth.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
                        continue
                    out.append(f"stewart.{name}.{attr}.{meth}")
    return out


PUBLIC = _public()


def test_the_public_objects_are_many():
    assert len(PUBLIC) > 250 and "stewart.falsify.smallest_failure_radius" in PUBLIC


def _attributes(obj) -> set:
    """The names a class's docstring documents under Attributes (``a, b : float`` names both)."""
    from numpydoc.docscrape import ClassDoc

    return {n.strip() for entry in ClassDoc(obj)["Attributes"] for n in entry.name.split(",")}


def _resolve(name):
    mod, _, rest = name.partition(".")[2].partition(".")
    obj = importlib.import_module(f"stewart.{mod}")
    for part in rest.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("name", PUBLIC)
def test_numpydoc_validates_it(name):
    import dataclasses

    obj = _resolve(name)
    errors = []
    for code, msg in numpydoc_validate.validate(name)["errors"]:
        if code in SKIPPED:
            continue
        fields = (None if not inspect.isclass(obj) else {f.name for f in dataclasses.fields(obj) if f.init}
                  if dataclasses.is_dataclass(obj) else set(getattr(obj, "_fields", ())) or None)
        if code == "PR01" and fields is not None:
            # a dataclass's (a named tuple's) constructor takes its fields: documented once, under Attributes,
            # as they are read back
            missing = fields
            if missing <= _attributes(obj):
                continue
            msg += f" (and not under Attributes: {sorted(missing - _attributes(obj))})"
        errors.append(f"{code}: {msg}")
    assert not errors, f"{name}:\n  " + "\n  ".join(errors)
