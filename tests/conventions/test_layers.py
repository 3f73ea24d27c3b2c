"""The package's layers, declared once: every import inside ``stewart/`` goes strictly down them.

Read from the source (``ast``), top-level and function-local imports alike, so an import hidden in a
function to dodge a circle is caught as the circle it hides. A function-local import of a package
module is allowed only for the modules that pull in a heavy optional dependency (:data:`HEAVY`,
each with its reason); everything else is imported at the top, where a reader sees it.
"""
import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "stewart"
ENGINE = PACKAGE / "_engine"

#: Bottom to top. A module may import only from layers below its own.
LAYERS = [
    {"progress"},
    {"_validate", "paths", "records", "docfill"},
    # the engine, one unit here (its files' own layers: ENGINE_LAYERS); its generator writes into paths.CACHE
    {"parameters", "_engine", "sweep"},
    {"symbolic", "kinematics"},
    {"model", "disturbances", "observers"},
    {"control", "metrics", "runner"},
    {"settings"},
    {"simulation"},
    {"ensemble", "physics"},
    {"studies", "falsify", "errata", "comparison"},
    {"ladder"},
    {"plotting"},
    {"knobs"},
    {"explorer"},
    # the reproduction tooling, one unit (results, executions, pipeline, report, lab): the science never imports it
    {"reproduction"},
]
#: The engine's files, bottom to top: a file imports only from the layers below its own (``__init__``
#: is the kernels' namespace, every file from sources to loop, which the weaver reads as one).
ENGINE_LAYERS = [
    {"sources"},
    {"elementary"},
    {"layout"},
    {"equations"},
    {"signals"},
    {"plants"},
    {"phases"},
    {"loop"},
    {"__init__"},
    {"high_gain"},  # an added observer's kernels: woven into the loops by the weaver, never imported below it
    {"weave"},
    {"specialize"},
    {"fuse"},
    {"generate"},
]
#: Package modules that may be imported inside a function, and why.
HEAVY = {
    "symbolic": "SymPy (about a second to import): only the derived model and the nonlinear plant need it",
    "plotting": "Matplotlib: only a figure needs it, and importing it must not happen in headless batch code",
}


def _layer(name: str, layers=LAYERS) -> int:
    for i, layer in enumerate(layers):
        if name in layer:
            return i
    raise KeyError(name)


def _imports(path: Path, inner: bool = False):
    """(target module, line, inside a function) for every import of a package module in ``path``.

    ``inner``: ``path`` is a file of the engine, whose ``from .x`` names an engine file (``from . import``
    of nothing else) and ``from ..x`` a package module; those imports are returned as ``("engine", file)``
    targets, but for ``from .. import _engine``, the engine's namespace (its ``__init__``).
    """
    out = []
    level = 2 if inner else 1

    def visit(node, local):
        for child in ast.iter_child_nodes(node):
            if _type_checking_only(child):
                continue  # names for annotations, never imported when the code runs
            if inner and isinstance(child, ast.ImportFrom) and child.level == 1:
                targets = [child.module.split(".")[0]] if child.module else [a.name for a in child.names]
                out.extend((("engine", t), child.lineno, local) for t in targets)
            elif inner and isinstance(child, ast.ImportFrom) and child.level == 2 and not child.module \
                    and [a.name for a in child.names] == ["_engine"]:
                out.append((("engine", "__init__"), child.lineno, local))
            elif isinstance(child, ast.ImportFrom) and (child.level == level or (child.module or "").startswith("stewart")):
                mod = (child.module or "").removeprefix("stewart").lstrip(".")
                targets = [mod.split(".")[0]] if mod else [a.name for a in child.names]
                out.extend((t, child.lineno, local) for t in targets)
            elif isinstance(child, ast.Import):
                out.extend((a.name.split(".")[1], child.lineno, local) for a in child.names
                           if a.name.startswith("stewart."))
            visit(child, local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
    visit(ast.parse(path.read_text()), False)
    return out


def _type_checking_only(node) -> bool:
    """Is ``node`` the block ``if TYPE_CHECKING:`` (typing's constant, False at run time)?"""
    return isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING" \
        and not node.orelse


MODULES = sorted([p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"]
                 + [p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()])
ENGINE_FILES = sorted(p.stem for p in ENGINE.glob("*.py"))


def _module_imports(module: str):
    """:func:`_imports` of a module, or of every file of a package folder (its imports of package modules)."""
    if (PACKAGE / module).is_dir():
        return [(t, line, local) for f in sorted((PACKAGE / module).glob("*.py"))
                for t, line, local in _imports(f, inner=True) if not isinstance(t, tuple)]
    return _imports(PACKAGE / f"{module}.py")


def test_every_module_has_a_layer_and_appears_once():
    declared = [m for layer in LAYERS for m in layer]
    assert len(declared) == len(set(declared))
    assert sorted(declared) == MODULES, "a module was added or removed: give it its layer here"


@pytest.mark.parametrize("module", MODULES)
def test_imports_go_strictly_down_the_layers(module):
    here = _layer(module)
    wrong = [f"line {line}: {module} (layer {here}) imports {target} (layer {_layer(target)})"
             for target, line, _ in _module_imports(module) if _layer(target) >= here]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("module", MODULES)
def test_function_local_imports_only_for_heavy_dependencies(module):
    wrong = [f"line {line}: {module} imports {target} inside a function; import it at the top "
             f"(only {sorted(HEAVY)} may wait: {HEAVY})"
             for target, line, local in _module_imports(module) if local and target not in HEAVY]
    assert not wrong, "\n".join(wrong)


def test_the_checker_sees_a_hidden_upward_import(tmp_path):
    # what the rule must catch: an upward import tucked into a function
    f = tmp_path / "model.py"
    f.write_text("def f():\n    from .studies import LABELS\n    return LABELS\n")
    assert _imports(f) == [("studies", 2, True)]
    assert _layer("studies") > _layer("model")


def test_every_engine_file_has_a_layer_and_none_is_over_600_lines():
    declared = [m for layer in ENGINE_LAYERS for m in layer]
    assert len(declared) == len(set(declared))
    assert sorted(declared) == ENGINE_FILES, "a file of the engine was added or removed: give it its layer here"
    long = {f.name: n for f in ENGINE.glob("*.py") if (n := f.read_text().count("\n")) > 600}
    assert not long, f"one file per concern, none over 600 lines: {long}"


@pytest.mark.parametrize("name", ENGINE_FILES)
def test_the_engine_files_import_strictly_down_their_layers(name):
    here = _layer(name, ENGINE_LAYERS)
    wrong = []
    for target, line, local in _imports(ENGINE / f"{name}.py", inner=True):
        if isinstance(target, tuple):
            if _layer(target[1], ENGINE_LAYERS) >= here:
                wrong.append(f"line {line}: {name} (layer {here}) imports {target[1]} (layer {_layer(target[1], ENGINE_LAYERS)})")
            elif local:
                wrong.append(f"line {line}: {name} imports {target[1]} inside a function")
        elif _layer(target) >= _layer("_engine"):
            wrong.append(f"line {line}: the engine's {name} imports {target}, a layer at or above the engine's own")
    assert not wrong, "\n".join(wrong)


def test_the_checker_reads_an_engine_file_s_levels(tmp_path):
    f = tmp_path / "phases.py"
    f.write_text("from .loop import closed_loop\nfrom .. import paths\nfrom .. import _engine as kernels\n")
    assert _imports(f, inner=True) == [(("engine", "loop"), 1, False), ("paths", 2, False), (("engine", "__init__"), 3, False)]
    assert _layer("loop", ENGINE_LAYERS) > _layer("phases", ENGINE_LAYERS)
