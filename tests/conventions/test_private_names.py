"""No module of the package reaches into another module's private names (its own `_x` only).

The package's private *modules* (`_validate` and the engine, the folder `_engine/`) are shared internals and may be
imported; what they hold is public to the package. The engine's files are one unit and share their names among themselves.
"""
import ast
from pathlib import Path

import stewart

PACKAGE = Path(stewart.__file__).parent
SHARED_PRIVATE_MODULES = {"_validate", "_engine"}  # the engine: private to users, shared inside


def _violations(path):
    tree = ast.parse(path.read_text())
    modules = {}  # local name -> module of ours
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("stewart")):
            for a in node.names:
                if a.name.startswith("_") and a.name not in SHARED_PRIVATE_MODULES:
                    out.append(f"{path.name}:{node.lineno} imports {a.name} from {node.module or '.'}")
                if node.module in (None, "stewart"):
                    modules[a.asname or a.name] = a.name
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
                and node.attr.startswith("_") and not node.attr.startswith("__")
                and modules[node.value.id] not in SHARED_PRIVATE_MODULES):
            out.append(f"{path.name}:{node.lineno} uses {node.value.id}.{node.attr}")
    return out


def test_no_module_uses_another_modules_private_names():
    found = [v for f in sorted(PACKAGE.glob("*.py")) for v in _violations(f)]
    assert not found, "\n".join(found)


def test_the_check_sees_a_violation(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from .model import _subs\nfrom . import simulation\nsimulation._sample(1)\n")
    assert len(_violations(f)) == 2
