"""No function of the package over 100 lines, docstrings excluded (issue 16: the loop reads as the equations)."""
import ast
from pathlib import Path

import stewart

LIMIT = 100


def _lengths():
    package = Path(stewart.__file__).parent
    for f in sorted(package.rglob("*.py")):  # the engine's folder too
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = n.body
                doc = isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str)
                start = body[1].lineno if doc and len(body) > 1 else body[0].lineno
                yield f"{f.relative_to(package)}:{n.lineno} {n.name}", n.end_lineno - start + 1


def test_no_function_is_longer_than_the_limit():
    long = {name: n for name, n in _lengths() if n > LIMIT}
    assert not long, f"functions over {LIMIT} lines (docstrings excluded): {long}"


def test_the_count_sees_the_closed_loop():
    # the measure itself: the step loop is counted, and counted without its docstring
    found = dict(_lengths())
    key = next(k for k in found if k.endswith(" closed_loop"))
    assert 30 < found[key] <= LIMIT
