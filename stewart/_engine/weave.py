"""Weaving and inlining: the added observers' phases woven into closed_loop, every phase substituted.

``closed_loop`` marks where added observers take part (``added_observers("<phase>")``); here each
marker becomes, for each observer of :data:`stewart._engine.layout.ADDED_OBSERVERS`, its phase under
its switch, and each phase called as a statement becomes its body, hygienically (its locals
renamed apart, a captured name refused). Whatever cannot be proved equivalent is refused by name
(:class:`SpecializationRefused`).
"""
from __future__ import annotations

import ast
import builtins
import copy
import functools
import hashlib
import importlib
import importlib.util
import inspect
import textwrap
from pathlib import Path

import numba

from .. import _engine as kernels
from .sources import source_of
from .layout import ADDED_OBSERVERS, OBSERVERS, STATE_ROWS
from .loop import closed_loop

__all__ = ["ARGS", "SWITCHES", "SpecializationRefused"]


class SpecializationRefused(ValueError):
    """``closed_loop`` is written in a way the specializer cannot prove it rewrites faithfully.

    The message names the rule and what broke it. Nothing is generated: a run that needs the
    one-lane loop fails with this error, never with other numbers; ``STEWART_SPECIALIZE=0`` runs
    the generic loop instead.

    Parameters
    ----------
    rule : str
        The rule broken (kept as ``.rule``).
    detail : str
        Where and how.
    """

    def __init__(self, rule: str, detail: str):
        super().__init__(f"specialize refuses closed_loop ({rule}): {detail}")
        self.rule = rule

#: Arguments of the generated function: :func:`~stewart._engine.loop.closed_loop`'s, without ``lanes``.
ARGS = ("V", "k_start", "k_stop", "cfg", "maps", "wind", "noise", "rec", "met", "status", "wk", "pdata")


@functools.lru_cache(maxsize=1)
def _loop_tree():
    return ast.parse(textwrap.dedent(source_of(closed_loop))).body[0]


#: The closed loop's run-time switches that a one-lane loop may have fixed (see :func:`one_lane_source`):
#: the scheme, each added observer's (:data:`stewart._engine.ADDED_OBSERVERS`), the outputs and the inputs.
SWITCHES = ("implicit", *(a.switch for a in ADDED_OBSERVERS.values()), "recording", "tracking", "all_metrics",
            "window_metrics",
            "sampled_wind", "sampled_noise", "uniform")


#: Inline functions of the engine the rewrite has its own rule for (the triplets of apply_maps).
_OWN_RULES = ("apply_maps",)


def _phase(name):
    """The function of the engine named ``name`` if it is a phase the rewrite may inline, else None.

    A phase is an njit function of the engine compiled ``inline="always"``: Numba substitutes its
    body into the generic loop, and the one-lane loop substitutes the same body here, so both run
    the same operations.
    """
    f = _woven_phases().get(name, (None, getattr(kernels, name, None)))[1]
    if not isinstance(f, numba.core.registry.CPUDispatcher) or f.targetoptions.get("inline") != "always":
        return None
    return f


@functools.lru_cache(maxsize=None)
def _phase_tree(name):
    if name in _woven_phases():
        module, f = _woven_phases()[name]
        text = source_of(f) if module is kernels else _observer_source(module, f)
        return ast.parse(textwrap.dedent(text)).body[0]
    return ast.parse(textwrap.dedent(source_of(getattr(kernels, name)))).body[0]


# --- the added observers, woven into the loop ----------------------------------------------------------
#: Phases of the engine that every added observer runs with its own rows (its kernels module may
#: define its own of the same name instead).
_SHARED_PHASES = ("record_estimates", "track_observer", "share_known_terms")
#: Phases each added observer's kernels module must define: its steps.
_OWN_PHASES = ("observe_explicit", "observe_implicit")
#: Parameters of a woven phase that are the observer's own (bound to ``<kind>_<parameter>``), beside
#: its fields of LoopConfig: its first rows of xhat, z and F_j, its index o and its records.
_OWN_PARAMS = ("xrow", "zrow", "frow", "o", "rxa", "rza")


@functools.lru_cache(maxsize=1)
def _observer_modules() -> dict:
    """The kernels module of each added observer (:data:`stewart._engine.ADDED_OBSERVERS`), by kind.

    With the sha256 of its file as this process imported it: the generated modules copy its
    phases' sources and are named by a hash of the file as it is on disk (see :func:`_observer_source`).
    """
    out = {}
    for kind, entry in ADDED_OBSERVERS.items():
        module = importlib.import_module(entry.kernels)
        out[kind] = (module, hashlib.sha256(Path(module.__file__).read_bytes()).hexdigest())
    return out


def _observer_source(module, fn) -> str:
    """The source of a phase of an added observer's kernels module, as this process compiled it."""
    sha = next(h for m, h in _observer_modules().values() if m is module)
    if hashlib.sha256(Path(module.__file__).read_bytes()).hexdigest() != sha:
        raise RuntimeError(f"{module.__file__} changed since this process imported it: its phases' sources cannot "
                           "be copied into a generated module; restart the Python process (in Lab: restart the kernel)")
    return inspect.getsource(fn.py_func)


@functools.lru_cache(maxsize=1)
def _woven_phases() -> dict:
    """Each added observer's phases by the names the woven loop calls them, ``<kind>_<phase>``: (module, function)."""
    out = {}
    for kind, (module, _) in _observer_modules().items():
        for phase in _OWN_PHASES:
            if _inline(getattr(module, phase, None)) is None:
                raise SpecializationRefused("added observer's phases",
                                            f"{module.__name__} (the kernels of the added observer {kind!r}) has no "
                                            f"{phase} phase (an njit(inline='always') function): every added observer "
                                            f"steps in both schemes, {_OWN_PHASES}")
        for phase in _OWN_PHASES + _SHARED_PHASES:
            own = _inline(getattr(module, phase, None))
            out[f"{kind}_{phase}"] = (module, own) if own is not None else (kernels, getattr(kernels, phase))
    return out


def _inline(f):
    """``f`` if it is an ``njit(inline="always")`` function, else None."""
    ok = isinstance(f, numba.core.registry.CPUDispatcher) and f.targetoptions.get("inline") == "always"
    return f if ok else None


def _own_values(kind) -> dict:
    """What the loop binds before its step loop for an added observer: its switch, fields, records, rows, index."""
    entry, rows = ADDED_OBSERVERS[kind], STATE_ROWS
    out = {entry.switch: f"cfg.{entry.switch}"}
    out |= {f"{kind}_{f}": f"cfg.{f}" for f in entry.fields}
    out |= {f"{kind}_rxa": f"rec.xhat_{kind}", f"{kind}_rza": f"rec.z_{kind}",
            f"{kind}_xrow": str(rows[f"xhat_{kind}"]), f"{kind}_zrow": str(rows[f"z_{kind}"]),
            f"{kind}_frow": str(rows[f"F_{kind}"]), f"{kind}_o": str(OBSERVERS.index(kind))}
    return out


def _weave(fn, overrides=None) -> None:
    """Replace, in place, each ``added_observers("<phase>")`` of the loop by the added observers' part there.

    For each observer of :data:`stewart._engine.ADDED_OBSERVERS`, in order: "unpack" binds its own
    values (:func:`_own_values`) before the step loop; "check_divergence" repeats the statement
    before it (the pass over the paper's estimates, ``for i in range(ROW_X, ...)``) over its rows
    xhat; any other phase becomes ``if <switch>: <kind>_<phase>(...)``, the phase's parameters bound
    by name (its own, :data:`_OWN_PARAMS` and its fields, to ``<kind>_<name>``; the others to the
    loop's names of the same name). Refused, by name: a marker of another form or phase, a woven name
    the loop already uses, a parameter the loop has no name for, a divergence pass of another form.
    ``overrides``: other sources of phases by name, as for :func:`_inline_phases` (the tests').
    """
    overrides = overrides or {}
    loop_names = {a.arg for a in fn.args.args} | {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)}
    kinds = list(ADDED_OBSERVERS)
    own = {k: _own_values(k) for k in kinds}
    woven = set(_woven_phases()) | {n for values in own.values() for n in values}
    clash = sorted((woven - {ADDED_OBSERVERS[k].switch for k in kinds}) & loop_names)
    if clash:
        raise SpecializationRefused("woven name taken", f"closed_loop already uses {clash}, which the added observers' "
                                    "woven code binds")
    phases = set(_OWN_PHASES + _SHARED_PHASES)

    def marker(st):
        call = st.value if isinstance(st, ast.Expr) and isinstance(st.value, ast.Call) else None
        if call is None or not isinstance(call.func, ast.Name) or call.func.id != "added_observers":
            return None
        if len(call.args) != 1 or call.keywords or not isinstance(call.args[0], ast.Constant) \
                or call.args[0].value not in phases | {"unpack", "check_divergence"}:
            raise SpecializationRefused("added_observers marker", f"line {call.lineno}: {ast.unparse(call)}: the "
                                        f"marker takes one literal among {sorted(phases | {'unpack', 'check_divergence'})}")
        return call.args[0].value

    def part(phase, before, lineno):
        if phase == "unpack":
            return [ast.parse(f"{name} = {value}").body[0] for k in kinds for name, value in own[k].items()]
        out = []
        for k in kinds:
            switch = ADDED_OBSERVERS[k].switch
            if phase == "check_divergence":
                if not (isinstance(before, ast.For) and isinstance(before.iter, ast.Call)
                        and ast.unparse(before.iter).startswith("range(ROW_X, ")):
                    raise SpecializationRefused("divergence pass", f"line {lineno}: the marker 'check_divergence' must "
                                                "follow the pass `for i in range(ROW_X, ...)` it repeats")
                body = copy.deepcopy(before)
                body.iter = ast.parse(f"range({k}_xrow, {k}_xrow + NX)").body[0].value
            else:
                alias = f"{k}_{phase}"
                tree = (ast.parse(textwrap.dedent(overrides[alias])).body[0] if alias in overrides
                        else _phase_tree(alias))
                params = [a.arg for a in tree.args.args]
                mine = set(_OWN_PARAMS) | set(ADDED_OBSERVERS[k].fields)
                unknown = sorted(p for p in params if p not in mine and p not in loop_names)
                if unknown:
                    raise SpecializationRefused("woven parameter unknown", f"{k}_{phase} takes {unknown}, which is "
                                                "neither the observer's own nor a name of closed_loop")
                args = ", ".join(f"{k}_{p}" if p in mine else p for p in params)
                body = ast.parse(f"{k}_{phase}({args})").body[0]
            out.append(ast.If(test=ast.Name(switch, ast.Load()), body=[body], orelse=[]))
        return out

    def woven(st, done):
        phase = marker(st)
        return None if phase is None else part(phase, done[-1] if done else None, st.lineno)

    fn.body = _replace_statements(fn.body, woven)
    ast.fix_missing_locations(fn)


def _replace_statements(stmts, replace) -> list:
    """``stmts`` with each statement for which ``replace(statement, done)`` gives a list replaced by that list.

    Nested blocks (of if, for, while, with) are visited too, function definitions not; ``done`` is
    what the statement's block holds before it, replacements included.
    """
    out = []
    for st in stmts:
        new = replace(st, out)
        if new is not None:
            out.extend(new)
            continue
        for field in ("body", "orelse"):
            if isinstance(getattr(st, field, None), list) and not isinstance(st, ast.FunctionDef):
                setattr(st, field, _replace_statements(getattr(st, field), replace))
        out.append(st)
    return out


def _inline_phases(fn, overrides=None, depth: int = 0, bound: set | None = None):
    """Substitute, in place, the body of every phase called as a statement (see :func:`_phase`).

    The call ``phase(a, b, ...)`` becomes the phase's body with each parameter renamed to the name
    passed for it and each of its own locals renamed ``_<phase>_<local>``: the same statements in the
    same order, so the same operations. Refused, by name, wherever the substitution is not exactly
    the call: an argument that is not a plain name (it would be evaluated at each use), a keyword
    or starred argument, defaults or a parameter count that differs, a phase that rebinds a
    parameter (the caller's variable would change), returns a value or returns early, breaks or
    continues out of its body, or defines, imports or declares names; and wherever it would not be
    hygienic ("name capture"): a module-level name the phase reads (a constant such as ``RESYNC``,
    an equation it calls) that the loop binds as a local, or a renamed local of the phase that the
    loop already uses. Substituted, the phase would read the loop's variable where Python reads the
    module's, and the generic and one-lane loops would both compute something else than the source says.

    ``bound``: the names the function the phases land in binds (its parameters and every name it
    assigns, the phases substituted so far included); ``fn``'s own at the top.
    """
    overrides = overrides or {}
    if depth > 8:
        raise SpecializationRefused("phase inlining", "phases nested more than 8 deep (a phase calling itself?)")
    bound = _bound_names(fn) if bound is None else bound

    def substituted(st, done):
        call = st.value if isinstance(st, ast.Expr) and isinstance(st.value, ast.Call) else None
        name = call.func.id if call is not None and isinstance(call.func, ast.Name) else None
        if name is not None and name not in _OWN_RULES and (name in overrides or _phase(name) is not None):
            return _substitute(name, call, overrides, depth, bound)
        return None

    fn.body = _replace_statements(fn.body, substituted)
    return fn


def _bound_names(fn) -> set:
    """The names ``fn`` binds: its parameters and every name it assigns (loop targets included)."""
    return {a.arg for a in fn.args.posonlyargs + fn.args.args} | {
        n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, (ast.Store, ast.Del))}


def _refuse_capture(name, where, free, renamed, bound) -> None:
    """A phase's module-level names, or its renamed locals, must not be names the loop binds."""
    captured = sorted((free - set(dir(builtins))) & bound)
    if captured:
        raise SpecializationRefused("name capture", f"{where}: phase {name} reads the module-level {captured}, which "
                                    "closed_loop binds as a local: substituted, the phase would read the loop's "
                                    "variable where Python reads the module's; rename the local")
    taken = sorted(set(renamed) & bound)
    if taken:
        raise SpecializationRefused("name capture", f"{where}: phase {name}'s locals renamed {taken} are names "
                                    "closed_loop already uses; rename them in the loop")


def _substitute(name, call, overrides, depth, bound):
    where = f"line {call.lineno}: {ast.unparse(call)}"
    tree = copy.deepcopy(ast.parse(textwrap.dedent(overrides[name])).body[0] if name in overrides else _phase_tree(name))
    a = tree.args
    params = [p.arg for p in a.posonlyargs + a.args]
    if a.vararg or a.kwarg or a.kwonlyargs or a.defaults or a.kw_defaults:
        raise SpecializationRefused("phase signature", f"{where}: phase {name} must take positional parameters only, "
                                    "without defaults")
    if call.keywords or any(isinstance(x, ast.Starred) for x in call.args) or len(call.args) != len(params):
        raise SpecializationRefused("phase call form", f"{where}: a phase is called with exactly its {len(params)} "
                                    "parameters, by position")
    if not all(isinstance(x, ast.Name) for x in call.args):
        raise SpecializationRefused("phase argument not a name",
                                    f"{where}: every argument of a phase must be a plain name (an expression would be "
                                    "evaluated at each use of its parameter): assign it to a local first")
    body = tree.body[1:] if (tree.body and isinstance(tree.body[0], ast.Expr) and isinstance(tree.body[0].value,
                                                                                             ast.Constant)) else tree.body
    for n in ast.walk(ast.Module(body=body, type_ignores=[])):
        if isinstance(n, (ast.Return, ast.Yield, ast.YieldFrom)):
            raise SpecializationRefused("phase returns", f"{where}: phase {name} returns (line {n.lineno} of its "
                                        "source); a phase changes its arrays and returns nothing")
        if isinstance(n, (ast.FunctionDef, ast.Lambda, ast.ClassDef, ast.Global, ast.Nonlocal, ast.Import,
                          ast.ImportFrom)):
            raise SpecializationRefused("phase defines names", f"{where}: phase {name} defines, imports or declares "
                                        f"names ({type(n).__name__})")
        if isinstance(n, ast.Name) and isinstance(n.ctx, (ast.Store, ast.Del)) and n.id in params:
            raise SpecializationRefused("phase rebinds a parameter",
                                        f"{where}: phase {name} assigns its parameter {n.id} (line {n.lineno} of its "
                                        "source), which inlined would assign the caller's variable")
    if _jumps_out(body):
        raise SpecializationRefused("phase breaks out", f"{where}: phase {name} breaks or continues outside a loop "
                                    "of its own")
    own = {n.id for n in ast.walk(ast.Module(body=body, type_ignores=[]))
           if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    free = {n.id for n in ast.walk(ast.Module(body=body, type_ignores=[])) if isinstance(n, ast.Name)} - own - set(params)
    _refuse_capture(name, where, free, [f"_{name}_{v}" for v in own], bound)
    renames = {p: x.id for p, x in zip(params, call.args)} | {v: f"_{name}_{v}" for v in own}

    class Rename(ast.NodeTransformer):
        def visit_Name(self, node):
            if node.id in renames:
                return ast.copy_location(ast.Name(renames[node.id], node.ctx), node)
            return node

    inlined = ast.Module(body=[Rename().visit(s) for s in body], type_ignores=[])
    holder = ast.parse("def _():\n    pass").body[0]
    holder.body = inlined.body
    return _inline_phases(holder, overrides, depth + 1, bound | {f"_{name}_{v}" for v in own}).body


def _refuse_layout(fn) -> None:
    """The conventions the rewrite rests on: a docstring first, one step loop ``for k in ...``."""
    first = fn.body[0] if fn.body else None
    if not (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str)):
        raise SpecializationRefused("docstring first", "closed_loop's first statement must be its docstring "
                                    f"(found {ast.unparse(first) if first is not None else 'nothing'!r}), which the rewrite drops")
    loops = [s for s in fn.body if isinstance(s, ast.For) and getattr(s.target, "id", "") == "k"]
    if len(loops) != 1:
        raise SpecializationRefused("one step loop over k", f"closed_loop must hold exactly one top-level `for k in ...` "
                                    f"(found {len(loops)}): the step loop is found by its variable k")


def _jumps_out(body) -> bool:
    """Does ``body`` break or continue the loop it is the body of (not an inner loop's)?"""
    todo = list(body)
    while todo:
        n = todo.pop()
        if isinstance(n, (ast.Break, ast.Continue)):
            return True
        if not isinstance(n, (ast.For, ast.While, ast.FunctionDef)):
            todo.extend(ast.iter_child_nodes(n))
    return False


def _expanded_loop(loop_source=None, phase_sources=None) -> ast.FunctionDef:
    """closed_loop's tree (or ``loop_source``'s), its layout checked and its phases substituted."""
    fn = copy.deepcopy(_loop_tree() if loop_source is None else ast.parse(textwrap.dedent(loop_source)).body[0])
    _refuse_layout(fn)
    _weave(fn, phase_sources)
    return _inline_phases(fn, phase_sources)


def _free_names(fn) -> set:
    """The names ``fn`` loads but never assigns, builtins, math and numba aside: what it imports from the engine."""
    stored = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    loaded = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    return loaded - stored - set(dir(builtins)) - {"math", "numba"}


def _imports(names) -> str:
    """The import lines of a generated module for ``names``: from the engine, the observers' modules, or an alias."""
    names = set(names)
    lines = [f"from stewart._engine import {', '.join(sorted(n for n in names if hasattr(kernels, n)))}"]
    rest = {n for n in names if not hasattr(kernels, n)}
    for module, _ in _observer_modules().values():
        mine = sorted(n for n in rest if n in getattr(module, "__all__", ()))
        if mine:
            lines.append(f"from {module.__name__} import {', '.join(mine)}")
            rest -= set(mine)
    for n in sorted(rest & set(_woven_phases())):
        module, f = _woven_phases()[n]
        lines.append(f"from {module.__name__} import {f.__name__} as {n}")
        rest.discard(n)
    if rest:
        raise SpecializationRefused("unknown name", f"the loop uses {sorted(rest)}, defined neither in the engine nor "
                                    "in an added observer's kernels module")
    return "\n".join(lines)
