"""The ensemble's loop for one map structure: every phase's pass over the lanes fused into a few.

The generic loop with :data:`~stewart._engine.layout.LANES` lanes makes about 140 passes over the
lanes per step: every phase, every channel of it and every triplet of
:class:`~stewart._engine.LinearMaps` is its own loop ``for l in range(lanes)``, and each pass loads
and stores its rows of ``V`` (the triplets through a scratch row, since their rows are known only
at run time). This module writes, from :func:`~stewart._engine.loop.closed_loop`'s own source, the
loop of a block of lanes for one map *structure*, as :mod:`~stewart._engine.specialize` does for one
lane:

* the phases substituted and the constant loops unrolled as for one lane, the integer constants
  literals, the run's switches decided in the source; the loops over the lanes are kept;
* each ``apply_maps`` call becomes one pass over the lanes per triplet, its rows literals (so the
  compiler sees that they differ, and needs no scratch row);
* consecutive passes over the lanes become one (:func:`fuse`), where that provably computes the
  same numbers: every array element a pass touches is its own lane's (index ``l`` plus a multiple
  of the lane count), an array read at any other index is written by none of them, a local is
  private to one lane's iteration (assigned before it is read, and not read after the passes) or
  an integer ``max`` reduction, and every function called is pure (:func:`_pure`);
* the state stays in ``V``: a call that takes it (the divergence bookkeeping) reads it current.

Two array names are taken to be two arrays (the ensemble allocates each of a block's arrays on its own);
the compiler does not assume it, and checks at run time before it vectorizes a pass that writes one and
reads another.

Within a lane the operations and their order are those of ``closed_loop``, so the result is the
generic loop's to the last bit (``tests/engine/test_fuse.py``). What breaks a rule is not fused, and
what the rewrite cannot handle at all it refuses by name
(:class:`~stewart._engine.weave.SpecializationRefused`).
"""
from __future__ import annotations

import ast
import builtins
import copy
import inspect
import textwrap

import numba

from .. import _engine as kernels
from .. import _validate as check
from .elementary import fma
from .layout import LANES, LinearMaps
from .specialize import _Specializer, _constant_locals
from .weave import ARGS, SWITCHES, _expanded_loop, _free_names, _imports, _observer_modules, _woven_phases

__all__ = ["fuse", "fuse_passes", "fused_lanes_source"]

#: Builtins and modules a fused pass may call: they read their arguments and write no memory.
_PURE_BUILTINS = {"abs", "max", "min", "float", "int"}
_PURE_MODULES = {"math", "numba"}


def _lane_range(it) -> bool:
    """Is ``it`` the expression ``range(lanes)``, a loop over the lanes?"""
    return (isinstance(it, ast.Call) and isinstance(it.func, ast.Name) and it.func.id == "range"
            and len(it.args) == 1 and isinstance(it.args[0], ast.Name) and it.args[0].id == "lanes")


class _LaneSpecializer(_Specializer):
    """The one-lane rewrite with the lane loops kept and V left in memory."""

    def __init__(self, structure, fixed, lanes):
        super().__init__(structure, fixed)
        self.lanes = lanes

    def visit_BoolOp(self, node):
        # ``False and x`` is False and ``True or x`` True without evaluating x: a decided switch's branch goes
        node = self._fold(node)
        if isinstance(node, ast.BoolOp) and isinstance(node.values[0], ast.Constant):
            first = node.values[0].value
            if (isinstance(node.op, ast.And) and first is False) or (isinstance(node.op, ast.Or) and first is True):
                return ast.copy_location(ast.Constant(first), node)
        return node

    def visit_Call(self, node):  # V stays in memory: a call may take it
        self.generic_visit(node)
        return node

    def visit_Subscript(self, node):
        self.generic_visit(node)
        return node

    def visit_For(self, node):
        if _lane_range(node.iter) and self.in_step_loop:
            node.iter = ast.Call(ast.Name("range", ast.Load()), [ast.Constant(self.lanes)], [])
            node.body = self.block(node.body)
            node.lane = True
            return node
        return super().visit_For(node)

    def _triplet(self, n, d, s, c, scaled):
        """Triplet n's pass: apply_maps' line for lane l, each row a literal."""
        term = f"val{n} * V[{s} + l], V[{c} + l]" if scaled else f"val{n}, V[{s} + l]"
        loop = ast.parse(f"for l in range({self.lanes}):\n    V[{d} + l] = fma({term}, V[{d} + l])").body[0]
        loop.lane = True
        return loop


# --- what a pass may call ----------------------------------------------------------------------------------
def _resolve(func):
    """The object a call's function names in the engine's namespace (or a builtin), else None."""
    if isinstance(func, ast.Name):
        if func.id in _PURE_BUILTINS:
            return getattr(builtins, func.id)
        if func.id in _woven_phases():
            return _woven_phases()[func.id][1]
        if hasattr(kernels, func.id):
            return getattr(kernels, func.id)
        # an added observer's equations, imported by the generated module from its kernels module
        return next((getattr(m, func.id) for m, _ in _observer_modules().values()
                     if func.id in getattr(m, "__all__", ())), None)
    if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id in _PURE_MODULES:
        return func
    return None


def _pure(f, seen=None) -> bool:
    """Does calling ``f`` write no memory? (builtins of :data:`_PURE_BUILTINS`, ``math.*``, ``numba.*``
    conversions, the engine's elementary intrinsics and its lowered ``fma``, and njit functions whose source
    subscripts nothing, touches no attribute but ``math.*``/``numba.*`` and calls only such functions.)"""
    seen = set() if seen is None else seen
    if isinstance(f, ast.Attribute) or f in (getattr(builtins, b) for b in _PURE_BUILTINS):
        return True
    if f is fma:  # lowered to llvm.fma where it is called: values in, a value out
        return True
    if isinstance(f, numba.core.extending._Intrinsic):
        return f.__module__ == "stewart._engine.elementary"  # bit casts: a value in, a value out
    if not isinstance(f, numba.core.registry.CPUDispatcher):
        return False
    if f in seen:
        return True
    seen.add(f)
    tree = ast.parse(textwrap.dedent(inspect.getsource(f.py_func))).body[0]
    module = inspect.getmodule(f.py_func)
    for n in ast.walk(tree):
        if isinstance(n, ast.Subscript):
            return False
        if isinstance(n, ast.Attribute) and not (isinstance(n.value, ast.Name) and n.value.id in _PURE_MODULES):
            return False
        if isinstance(n, ast.Call):
            g = n.func
            if isinstance(g, ast.Name):
                target = getattr(builtins, g.id, None) if g.id in _PURE_BUILTINS else getattr(module, g.id, None)
                if target is None or not _pure(target, seen):
                    return False
            elif not (isinstance(g, ast.Attribute) and isinstance(g.value, ast.Name) and g.value.id in _PURE_MODULES):
                return False
    return True


# --- fusion ----------------------------------------------------------------------------------------------
def _names(node, ctx) -> set:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ctx)}


def _mentions(node, name) -> bool:
    return name in _names(node, ast.Load)


def _summands(index) -> list:
    """The terms of a chain of ``+``."""
    terms, todo = [], [index]
    while todo:
        t = todo.pop()
        if isinstance(t, ast.BinOp) and isinstance(t.op, ast.Add):
            todo += [t.left, t.right]
        else:
            terms.append(t)
    return terms


def _lane_wise(index, lanes) -> bool:
    """Is ``index`` ``l`` plus a multiple of ``lanes`` (or a tuple ending in ``l``, the rest without ``l``)?"""
    if isinstance(index, ast.Tuple):
        *rest, last = index.elts
        return isinstance(last, ast.Name) and last.id == "l" and not any(_mentions(r, "l") for r in rest)
    terms = _summands(index)
    lane = [t for t in terms if isinstance(t, ast.Name) and t.id == "l"]
    if len(lane) != 1:
        return False
    for t in terms:
        if t is lane[0]:
            continue
        if _mentions(t, "l"):
            return False
        if isinstance(t, ast.Constant) and isinstance(t.value, int) and t.value % lanes == 0:
            continue
        if isinstance(t, ast.BinOp) and isinstance(t.op, ast.Mult) and any(
                isinstance(f, ast.Constant) and isinstance(f.value, int) and f.value % lanes == 0
                for f in (t.left, t.right)):
            continue
        return False
    return True


def _reduction(stmt):
    """The name ``w`` of a statement ``w = max(w, e)`` with an integer ``e`` (``... & constant``), else None."""
    if not (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name)):
        return None
    w, v = stmt.targets[0].id, stmt.value
    if (isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id == "max" and len(v.args) == 2
            and isinstance(v.args[0], ast.Name) and v.args[0].id == w and not _mentions(v.args[1], w)
            and isinstance(v.args[1], ast.BinOp) and isinstance(v.args[1].op, ast.BitAnd)):
        return w
    return None


def _why_not(loops, lanes, outside_reads) -> str | None:
    """Why the lane loops ``loops`` (their target renamed ``l``) may not run as one, or None."""
    bodies = [lp.body for lp in loops]
    written, read_fixed = set(), set()
    assigned = set()
    reductions = set()
    for body in bodies:
        for st in body:
            w = _reduction(st)
            if w is not None:
                reductions.add(w)
        for n in (m for st in body for m in ast.walk(st)):
            if isinstance(n, (ast.For, ast.While, ast.Break, ast.Continue, ast.Return)):
                return "a loop or jump inside a pass"
            if isinstance(n, ast.Subscript):
                if not isinstance(n.value, ast.Name):
                    return f"subscript of {ast.unparse(n.value)}"
                if _mentions(n.slice, "l"):
                    if not _lane_wise(n.slice, lanes):
                        return f"{ast.unparse(n)} is not its lane's element"
                    if isinstance(n.ctx, ast.Store):
                        written.add(n.value.id)
                else:
                    if isinstance(n.ctx, ast.Store):
                        return f"{ast.unparse(n)} is written by every lane"
                    read_fixed.add(n.value.id)
            if isinstance(n, ast.Call):
                f = _resolve(n.func)
                if f is None or not _pure(f):
                    return f"{ast.unparse(n.func)} is not known to write no memory"
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store):
                assigned.add(n.id)
            if isinstance(n, ast.AugAssign) and isinstance(n.target, ast.Name):
                return f"{n.target.id} is accumulated"
    if written & read_fixed:
        return f"{sorted(written & read_fixed)} written at a lane's element and read at a fixed one"
    if "l" in assigned:
        return "the lane is assigned"
    for name in assigned:
        if name in reductions:
            if any(_mentions(st, name) and _reduction(st) != name for body in bodies for st in body):
                return f"{name} is reduced and used otherwise"
            continue
        if name in outside_reads:
            return f"{name} is read after the passes"
        if not all(_assigned_first(body, name) for body in bodies if any(_mentions(st, name) for st in body)):
            return f"{name} is read before a pass assigns it"
    return None


def _rename_lane(loop):
    """``loop`` with its target and its uses named ``l``, and each index local assigned ``l + ...`` in it
    written out where it indexes (``i = 2880 + l; M[i] = ...`` becomes ``M[2880 + l] = ...``)."""
    old = loop.target.id
    if old != "l":
        for n in ast.walk(loop):
            if isinstance(n, ast.Name) and n.id == old:
                n.id = "l"
    index = {}  # an index local and its expression, while neither it nor a name it reads is assigned again
    for st in loop.body:
        for n in ast.walk(st):
            if isinstance(n, ast.Subscript) and isinstance(n.slice, ast.Name) and n.slice.id in index:
                n.slice = copy.deepcopy(index[n.slice.id])
        stored = _names(st, ast.Store)
        index = {k: v for k, v in index.items() if k not in stored and not _names(v, ast.Load) & stored}
        if (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)
                and _mentions(st.value, "l") and not _mentions(st.value, st.targets[0].id)):
            index[st.targets[0].id] = st.value
    return loop


def _assigned_first(stmts, name, assigned=False):
    """Is ``name`` assigned before every read of it in ``stmts``, on every path?

    Returns False when some path reads it first; otherwise ``(True, assigned)``, ``assigned`` saying
    whether every path has assigned it by the end (what the statements after ``stmts`` may rely on).
    """
    for st in stmts:
        if isinstance(st, ast.If):
            if _mentions(st.test, name) and not assigned:
                return False
            a = _assigned_first(st.body, name, assigned)
            b = _assigned_first(st.orelse, name, assigned)
            if a is False or b is False:
                return False
            assigned = assigned or (a[1] and b[1])
            continue
        value = st.value if isinstance(st, ast.Assign) else st
        targets = ast.Module(st.targets if isinstance(st, ast.Assign) else [], [])
        if (_mentions(value, name) or _mentions(targets, name)) and not assigned:
            return False
        assigned = assigned or name in _names(targets, ast.Store)
    return True, assigned


def _private(loop) -> set:
    """Names each iteration of the lane loop ``loop`` assigns before any read of them."""
    stored = {n.id for n in ast.walk(loop) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    return {name for name in stored if _assigned_first(loop.body, name)}


def _plain_assignment(st):
    """``(name, dump of e, names e reads)`` for ``name = e`` with ``e`` plain (no call, subscript or
    attribute) and not reading ``name``, else None."""
    if not (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)):
        return None
    if any(isinstance(n, (ast.Call, ast.Subscript, ast.Attribute)) for n in ast.walk(st.value)):
        return None
    name, reads = st.targets[0].id, _names(st.value, ast.Load)
    return None if name in reads else (name, ast.dump(st.value), reads)


def _drop_repeated(stmts):
    """``stmts`` without an assignment ``x = e`` that repeats the one before it in the same block, nothing
    between them having assigned ``x`` or a name ``e`` reads (``e`` plain), recursively."""
    out, last = [], {}  # name -> (dump of its plain expression, the names it reads), while it holds
    for st in stmts:
        for field in ("body", "orelse"):
            if isinstance(st, (ast.If, ast.For, ast.While)):
                setattr(st, field, _drop_repeated(getattr(st, field)))
        plain = _plain_assignment(st)
        if plain is not None and last.get(plain[0], (None,))[0] == plain[1]:
            continue
        stored = _names(st, ast.Store)
        last = {k: v for k, v in last.items() if k not in stored and not v[1] & stored}
        if plain is not None:
            last[plain[0]] = plain[1:]
        out.append(st)
    return out


def _drop_assignments(stmts, dead):
    """``stmts`` without the statements ``name = <literal>`` for the names ``dead`` (recursively)."""
    out = []
    for st in stmts:
        if (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)
                and st.targets[0].id in dead and isinstance(st.value, ast.Constant)):
            continue
        for field in ("body", "orelse"):
            if isinstance(st, (ast.If, ast.For, ast.While)):
                setattr(st, field, _drop_assignments(getattr(st, field), dead) or ([ast.Pass()] if field == "body" else []))
        out.append(st)
    return out


def _guarded(st):
    """``(c, loop)`` for a statement ``if c: <one lane loop>`` whose ``c`` is a plain expression (names,
    literals, arithmetic, comparisons) of names the loop does not assign, else None: its value is the
    same before the loop and at every lane."""
    if not (isinstance(st, ast.If) and not st.orelse and len(st.body) == 1 and getattr(st.body[0], "lane", False)):
        return None
    loop = st.body[0]
    plain = all(isinstance(n, (ast.Name, ast.Constant, ast.Compare, ast.BoolOp, ast.UnaryOp, ast.BinOp, ast.cmpop,
                               ast.boolop, ast.unaryop, ast.operator, ast.expr_context)) for n in ast.walk(st.test))
    stored = {n.id for n in ast.walk(loop) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    if not plain or _names(st.test, ast.Load) & stored or _mentions(st.test, "l"):
        return None
    return st.test, loop


def _hoistable(st, loops) -> bool:
    """May ``name = <plain expression>`` run before ``loops`` instead of after them? (They do not mention
    ``name``, nor assign a name it reads.)"""
    if not (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)):
        return False
    if not all(isinstance(n, (ast.Name, ast.Constant, ast.Compare, ast.BoolOp, ast.UnaryOp, ast.BinOp, ast.cmpop,
                              ast.boolop, ast.unaryop, ast.operator, ast.expr_context, ast.Call, ast.Attribute))
               for n in ast.walk(st.value)):
        return False
    calls = [n for n in ast.walk(st.value) if isinstance(n, ast.Call)]
    if any(_resolve(c.func) is None or not _pure(_resolve(c.func)) for c in calls):
        return False
    name = st.targets[0].id
    used = {n.id for lp in loops for n in ast.walk(lp) if isinstance(n, ast.Name)}
    stored = {n.id for lp in loops for n in ast.walk(lp) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    return name not in used and not (_names(st.value, ast.Load) & stored)


def _pass(loops, lanes):
    loop = ast.For(target=ast.Name("l", ast.Store()), iter=ast.Call(ast.Name("range", ast.Load()), [ast.Constant(lanes)], []),
                   body=[st for lp in loops for st in lp.body], orelse=[])
    loop.lane, loop.members = True, loops
    return loop


def _emit(run, lanes):
    """The statements of a run of passes ``[(guard or None, loop)]``: one pass, or, when some are guarded by
    one condition, that condition's two passes (``if c: <all> else: <the unguarded>``, unswitched)."""
    guard = next((g for g, _ in run if g is not None), None)
    if guard is None:
        return [_pass([lp for _, lp in run], lanes)]
    if len(run) == 1:
        return [ast.If(guard, [run[0][1]], [])]
    return [ast.If(guard, [_pass([lp for _, lp in run], lanes)], [_pass([lp for g, lp in run if g is None], lanes)])]


def fuse(stmts, lanes, outside_reads, log):
    """``stmts`` with each run of consecutive lane loops that may run as one made one (recursively).

    A lane loop under a plain condition (:func:`_guarded`) joins a run too; the run is then unswitched
    on it (:func:`_emit`), one condition per run. ``outside_reads(loops)`` gives the names read anywhere
    but in ``loops`` (a private read of another lane loop aside); ``log`` collects why a pass could not
    join the one before it.
    """
    out, run, hoisted = [], [], []

    def close():
        out.extend(hoisted + (_emit(run, lanes) if run else []))
        run.clear()
        hoisted.clear()

    for st in stmts:
        for field in ("body", "orelse"):
            if isinstance(st, (ast.If, ast.For, ast.While)) and not getattr(st, "lane", False):
                setattr(st, field, fuse(getattr(st, field), lanes, outside_reads, log))
        g = _guarded(st)
        member = (None, st) if getattr(st, "lane", False) else g
        if member is None:
            if run and _hoistable(st, [lp for _, lp in run]):
                hoisted.append(st)  # runs before the run's passes instead of after them: nothing of theirs is its
                continue
            close()
            out.append(st)
            continue
        guards = {ast.dump(x) for x, _ in run + [member] if x is not None}
        if run and len(guards) <= 1:
            loops = [lp for _, lp in run + [member]]
            why = _why_not(loops, lanes, outside_reads(loops))
            guard = next((x for x, _ in run + [member] if x is not None), None)
            stored = {n.id for lp in loops for n in ast.walk(lp) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
            if why is None and guard is not None and _names(guard, ast.Load) & stored:
                why = "a pass assigns what the condition reads"  # unswitched, it is read before them all
            if why is None:
                run.append(member)
                continue
            log.append(why)
        elif run:
            log.append("two conditions")
        close()
        run.append(member)
    close()
    return out


def fuse_passes(stmts, lanes: int, context=None):
    """``stmts`` with its passes over the lanes fused where that provably changes no number (:func:`fuse`).

    Parameters
    ----------
    stmts : list of ast.stmt
        Statements in which a loop over the lanes is a ``for`` marked ``lane = True`` (as the rewrite
        marks the loops ``for ... in range(lanes)`` it keeps), or written ``for l in range(<lanes>)``.
    lanes : int
        The lanes of a block: an element ``l + c`` is lane l's own when ``c`` is a multiple of it.
    context : list of ast.stmt, optional
        The whole code ``stmts`` belong to (default: ``stmts``), where a local assigned in a pass
        must not be read after it.

    Returns
    -------
    (list of ast.stmt, list of str)
        The statements, and why passes that follow one another were not fused.
    """
    whole = ast.Module(list(stmts) if context is None else list(context), [])
    for n in ast.walk(ast.Module(list(stmts), [])):
        if isinstance(n, ast.For) and isinstance(n.target, ast.Name) and n.target.id == "l" and ast.dump(n.iter) == \
                ast.dump(ast.parse(f"range({lanes})").body[0].value):
            n.lane = True
    for n in ast.walk(whole):
        if getattr(n, "lane", False):
            _rename_lane(n)
    # a read inside another lane loop that assigns the name first sees that loop's own value
    shadowed = set()
    for n in ast.walk(whole):
        if getattr(n, "lane", False):
            own = _private(n)
            shadowed |= {id(m) for m in ast.walk(n) if isinstance(m, ast.Name) and m.id in own}

    def outside_reads(members):
        inside = {id(n) for lp in members for n in ast.walk(lp)}
        return {n.id for n in ast.walk(whole) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)
                and id(n) not in inside and id(n) not in shadowed}

    log: list = []
    return fuse(list(stmts), lanes, outside_reads, log), log


def fused_lanes_source(maps: LinearMaps, modes_per_axis: int = 1, switches: dict | None = None,
                       lanes: int = LANES, *, fused: bool = True) -> str:
    """Python source of the loop of ``lanes`` lanes for the structure of ``maps``, its passes fused.

    Parameters
    ----------
    maps : LinearMaps
        The block's triplets (row offsets for ``lanes`` lanes); only their rows and bounds enter the source.
    modes_per_axis : int
        Sinusoids per wind axis.
    switches : dict, optional
        Values of :data:`SWITCHES` decided in the source (as in
        :func:`~stewart._engine.specialize.one_lane_source`).
    lanes : int
        Lanes of the block.
    fused : bool
        False: the passes left apart (the same rewrite otherwise: the measure of what fusing gains).

    Returns
    -------
    str
        A module defining ``run(V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)``,
        which does what the generic loop's ``run_linear_lanes`` does for such a block, and ``FUSION``,
        the passes per step and why the others were not fused.
    """
    modes_per_axis = check.integer("modes_per_axis", modes_per_axis, minimum=0)
    lanes = check.integer("lanes", lanes, minimum=2)
    switches = {k: check.boolean(f"switches[{k!r}]", v) for k, v in dict(switches or {}).items()}
    unknown = set(switches) - set(SWITCHES)
    if unknown:
        raise ValueError(f"switches: {sorted(unknown)} are not among {SWITCHES}")
    fn = _expanded_loop()
    fixed = {"lanes": lanes, "nm": modes_per_axis, **switches}
    sp = _LaneSpecializer((maps.dst, maps.src, maps.scale, maps.bounds), fixed, lanes)
    sp.propagate = _constant_locals(fn, sp.env)
    body = sp.block(fn.body[1:])
    loop = next(i for i, s in enumerate(body) if isinstance(s, ast.For) and getattr(s.target, "id", "") == "k")
    stmt = lambda text: ast.parse(text).body[0]  # noqa: E731
    load = [stmt(f"val{n} = val[{n}]") for n in sorted(sp.vals)]

    # a constant local's assignments, once every load of it is a literal, are dead
    loaded = {n.id for s in body for n in ast.walk(s) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    dead = sp.propagate - loaded
    body[loop].body = _drop_repeated(_drop_assignments(body[loop].body, dead))
    log: list = []
    if fused:
        body[loop].body, log = fuse_passes(body[loop].body, lanes, context=body)
    passes = sum(1 for n in ast.walk(body[loop]) if isinstance(n, ast.For) and getattr(n, "lane", False))
    fn.body = ([ast.Expr(ast.Constant("stewart._engine.loop.closed_loop for a block of lanes and one map structure, "
                                      "its passes over the lanes fused (generated by stewart._engine.fuse)."))]
               + body[:loop] + load + body[loop:])
    fn.name = "run"
    fn.args.args = [ast.arg(a) for a in ARGS]
    fn.decorator_list = [ast.parse('numba.njit(nogil=True, cache=True, error_model="numpy")').body[0].value]
    fn = ast.fix_missing_locations(fn)
    text = ast.unparse(fn)
    reasons = sorted(set(log))
    return (f"# generated by stewart._engine.fuse from stewart._engine.loop.closed_loop: do not edit\n"
            f"import math\n\nimport numba\n\n{_imports(_free_names(fn) - set(ARGS))}\n\n"
            f"#: passes over the lanes in the step loop, and why the ones left apart were not fused\n"
            f"FUSION = {(passes, reasons)!r}\n\n\n{text}\n")
