"""Every notebook's first code cell refuses a knob of the wrong type, naming it, before any work.

The cells are run in this process as papermill would run them: the parameters cell, the injected
values, then the first code cell after the parameters. A notebook added later is covered with no
edit here.
"""
import nbformat
import pytest

from stewart import paths

NOTEBOOKS = sorted(paths.NOTEBOOKS.glob("*.ipynb"))


def _cells(nb_path):
    cells = [c for c in nbformat.read(nb_path, as_version=4).cells if c.cell_type == "code"]
    i = next(k for k, c in enumerate(cells) if "parameters" in c.metadata.get("tags", []))
    return cells[i].source, cells[i + 1].source


def _annotation(parameters: str, name: str) -> str:
    """The annotation of knob ``name`` in a parameters cell (``name: type = value``), as written."""
    import ast
    for node in ast.parse(parameters).body:
        if isinstance(node, ast.AnnAssign) and node.target.id == name:
            return ast.literal_eval(node.annotation) if isinstance(node.annotation, ast.Constant) else ast.unparse(node.annotation)
    raise AssertionError(f"{name} has no annotation")


def _wrong(value, annotation: str = ""):
    """A value of another type than ``value``'s (an optional knob's: its annotation's), that no knob accepts."""
    if isinstance(value, bool):
        return "yes"
    if value is None and "str" in annotation:
        return 1.5
    if isinstance(value, (int, float)) or value is None:
        return "1"
    if isinstance(value, str):
        return 1.5
    if isinstance(value, list):
        return "1, 2"
    raise AssertionError(f"no wrong value for {value!r}")


CASES = [(nb, name) for nb in NOTEBOOKS for name in paths.notebook_defaults(nb.stem)]


@pytest.mark.parametrize("nb, name", CASES, ids=[f"{nb.stem}-{name}" for nb, name in CASES])
def test_a_wrong_type_is_a_type_error_naming_the_knob(nb, name, monkeypatch, tmp_path):
    monkeypatch.setenv("STEWART_STAGE_DIR", str(tmp_path))  # should the check fail open, nothing lands
    parameters, first = _cells(nb)
    scope = {}
    exec(parameters, scope)
    scope[name] = _wrong(scope[name], _annotation(parameters, name))
    with pytest.raises(TypeError, match=rf"\b{name}\b"):
        exec(first, scope)
