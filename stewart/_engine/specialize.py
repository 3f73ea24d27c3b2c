"""The one-run closed loop, derived from :func:`stewart._engine.loop.closed_loop` by partial evaluation.

:func:`~stewart._engine.loop.closed_loop` is the one body of the closed loop: its state lives in a flat
array ``V`` that the sparse triplets of :class:`~stewart._engine.LinearMaps` update through
indices known only at run time. For many lanes that is what vectorizes; for one lane it keeps
every state in memory, and because any store to ``V`` may alias any later load, the compiler
reloads them all at every step (``make bench``: 1.7x the fastest C loop, which keeps its state in
registers). This module writes the one-lane loop of a given map *structure* mechanically from
``closed_loop``'s own source, so there is still one body to read and edit:

* each call of a phase (an ``inline="always"`` function of :mod:`stewart._engine` called as a
  statement, as Numba inlines it into the generic loop) is replaced by the phase's body, its
  parameters renamed to the names passed and its own locals prefixed ``_<phase>_``;
* ``lanes`` is 1 and the integer constants of :mod:`stewart._engine` are literals;
* a loop over a constant range is unrolled (one whose body breaks or continues out of it is kept
  as a single pass), and a local that is a constant in each unrolled copy is propagated;
* each ``V[constant]`` becomes a local ``V<row>``, read once at entry and written back when the
  step loop ends (the :data:`~stewart._engine.SCRATCH_ROWS`, which no call reads from the last,
  neither), and so do the wind's sinusoids and offsets (the number of modes per axis is a literal too);
* each ``apply_maps`` call becomes the straight-line sum of its triplets (their rows are the
  structure, written into the source; their values are read from ``maps.vals`` once per call);
* the linear plant's call, which does nothing and never fails, is dropped, and so is the test of
  its failures;
* optionally, the loop's run-time switches (scheme, records, metrics, kinds of wind and noise) are
  literals, their untaken branches gone; the assignment of each fixed local becomes a check that
  raises ``ValueError`` for a run it was not written for.

The operations and their order are those of ``closed_loop`` with one lane, so the result (all of
``V`` but its scratch rows, the records, status and metrics) is the same to the last bit (tested).
The generated module lives in the cache directory under a name that hashes its own text and
every file of ``stewart/_engine/``, whose helpers it inlines; one structure (a model's zero pattern, the gains', the
feedback and the compensation) and one number of wind modes is one module, compiled once.
"""
from __future__ import annotations

import ast
import copy

from .. import _engine as kernels
from .. import _validate as check
from .layout import LinearMaps, SCRATCH_ROWS
from .plants import linear_plant
from .loop import plant
from .weave import ARGS, SWITCHES, SpecializationRefused
from .weave import _expanded_loop, _free_names, _imports, _jumps_out

__all__ = ["REGISTERS", "one_lane_source"]


def _constants() -> dict:
    """The integer constants of the engine, by name (what becomes a literal)."""
    return {k: v for k, v in vars(kernels).items()
            if isinstance(v, int) and not isinstance(v, bool) and not k.startswith("__")}


def _is_literal(node) -> bool:
    return all(not isinstance(n, (ast.Name, ast.Call, ast.Subscript, ast.Attribute, ast.Starred))
               for n in ast.walk(node))


def _literal(node):
    return ast.copy_location(ast.Constant(eval(compile(ast.Expression(node), "<fold>", "eval"), {})), node)


def _constant_locals(fn, constants) -> set:
    """Locals that are a constant wherever they are assigned, once the constant loops are unrolled.

    Such a local is only ever assigned by ``name = expr``, where ``expr`` involves nothing but
    literals, the module's constants, the targets of loops over constant ranges and other such
    locals (``pos = 2 * j``, ``xh = ROW_XS if o == 0 else ROW_XT``).
    """
    known = set(constants) | {"lanes"}
    _refuse_shadowing(fn, _constants())
    for n in ast.walk(fn):
        if isinstance(n, ast.For) and isinstance(n.iter, (ast.Call, ast.Tuple)):
            free = {m.id for m in ast.walk(n.iter) if isinstance(m, ast.Name)} - {"range"}
            if free <= known:
                known |= {m.id for m in ast.walk(n.target) if isinstance(m, ast.Name)}
    rhs: dict[str, list] = {}
    other = set()
    for n in ast.walk(fn):
        if isinstance(n, ast.Assign) and len(n.targets) == 1 and isinstance(n.targets[0], ast.Name):
            rhs.setdefault(n.targets[0].id, []).append(n.value)
        elif isinstance(n, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.For)):
            targets = n.targets if isinstance(n, ast.Assign) else [n.target]
            other |= {t.id for tg in targets for t in ast.walk(tg) if isinstance(t, ast.Name) and isinstance(t.ctx, ast.Store)}
    pure: set = set()
    while True:
        new = {name for name, values in rhs.items() if name not in other | pure and all(
            not any(isinstance(m, (ast.Call, ast.Subscript, ast.Attribute)) for m in ast.walk(v))
            and {m.id for m in ast.walk(v) if isinstance(m, ast.Name)} <= known | pure for v in values)}
        if not new:
            _refuse_conditional(fn, pure, known)
            return pure
        pure |= new


def _refuse_shadowing(fn, constants) -> None:
    """A local named like an integer constant of the engine would be replaced by the constant."""
    for n in ast.walk(fn):
        if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store) and n.id in constants:
            raise SpecializationRefused("local shadows a module constant",
                                        f"line {n.lineno} assigns {n.id}, which is {n.id} = {constants[n.id]}; "
                                        "every load of it would become that literal: rename the local")


def _refuse_conditional(fn, pure, known) -> None:
    """A constant local assigned more than once, once under a run-time condition.

    Propagation carries a local's value from its assignment to the loads that follow in the same
    copy of the unrolled body; an assignment under an ``if``, a ``while`` or a loop over a run-time
    range (between it and the nearest loop over a constant range) may or may not have run, so the
    value after it is not a constant. One such assignment alone is harmless (there is one value).
    """
    sites: dict[str, list] = {}

    def constant_for(node):
        if not isinstance(node, ast.For):
            return False
        free = {m.id for m in ast.walk(node.iter) if isinstance(m, ast.Name)} - {"range"}
        return isinstance(node.iter, (ast.Call, ast.Tuple)) and free <= known

    def walk(node, conditional):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Assign) and len(child.targets) == 1 and isinstance(child.targets[0], ast.Name) \
                    and child.targets[0].id in pure:
                sites.setdefault(child.targets[0].id, []).append((child.lineno, conditional))
            if constant_for(child):
                walk(child, False)
            else:
                walk(child, conditional or isinstance(child, (ast.If, ast.While, ast.For)))
    walk(fn, False)
    for name, where in sites.items():
        if len(where) > 1 and any(c for _, c in where):
            lines = ", ".join(str(line) for line, _ in where)
            raise SpecializationRefused("constant local reassigned under a condition",
                                        f"{name} is assigned at lines {lines} (of closed_loop's source), one of them "
                                        "under a run-time if, while or loop: its value there on is not a constant")


#: Arrays whose elements become locals wherever their index is a constant: the loop's state and
#: work rows, and the wind's sinusoids (advanced by rotation at every step) and offsets.
REGISTERS = ("V", "w_modes", "w_off")


class _Specializer(ast.NodeTransformer):
    def __init__(self, structure, fixed):
        self.dst, self.src, self.scale, self.bounds = structure
        self.env = _constants()
        self.fixed = dict(fixed)  # locals that are literals here (lanes = 1, the wind's modes per axis)
        self.env.update(self.fixed)
        self.used: dict[str, set] = {a: set() for a in REGISTERS}
        self.stored: set[str] = set()
        self.vals: set[int] = set()
        self.propagate: set[str] = set()
        self.in_step_loop = False

    def visit_Call(self, node):
        if self.in_step_loop:
            for a in [*node.args, *(k.value for k in node.keywords)]:
                if isinstance(a, ast.Name) and a.id in REGISTERS:
                    raise SpecializationRefused(
                        f"{a.id} reaches a call inside the step loop",
                        f"line {node.lineno}: {ast.unparse(node)}; the one-lane loop holds {a.id}'s elements in "
                        "locals and writes them back only after the loop, so the call would read stale memory: "
                        "inline it, or pass it the elements it needs")
        self.generic_visit(node)
        return node

    # --- expressions: substitute, fold, and turn V[row] into a local
    def visit_Name(self, node):
        if isinstance(node.ctx, ast.Load) and node.id in self.env:
            return ast.copy_location(ast.Constant(self.env[node.id]), node)
        return node

    def _fold(self, node):
        self.generic_visit(node)
        return _literal(node) if _is_literal(node) else node

    visit_BinOp = visit_UnaryOp = visit_Compare = visit_BoolOp = _fold

    def visit_IfExp(self, node):
        test = self.visit(node.test)
        if isinstance(test, ast.Constant):
            return self.visit(node.body if test.value else node.orelse)
        node.test, node.body, node.orelse = test, self.visit(node.body), self.visit(node.orelse)
        return node

    def visit_Subscript(self, node):
        self.generic_visit(node)
        if isinstance(node.value, ast.Name) and node.value.id in REGISTERS:
            name = node.value.id
            if not (isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, int)):
                raise SpecializationRefused("index not a constant",
                                            f"{name} indexed by {ast.unparse(node.slice)!r} (line {node.lineno})")
            self.used[name].add(node.slice.value)
            if isinstance(node.ctx, ast.Store):
                self.stored.add(name)
            return ast.copy_location(ast.Name(self.local(name, node.slice.value), node.ctx), node)
        return node

    def local_names(self) -> set:
        """The locals that stand for array elements."""
        return {self.local(a, i) for a in REGISTERS for i in self.used[a]}

    @staticmethod
    def local(array: str, i: int) -> str:
        return f"{array}{i}" if array == "V" else f"{array}_{i}"

    # --- statements
    def block(self, stmts, scoped=True):
        saved = dict(self.env) if scoped else None
        out = []
        for s in stmts:
            r = self.visit(s)
            out.extend(r if isinstance(r, list) else ([r] if r is not None else []))
            if (isinstance(r, ast.Assign) and isinstance(r.targets[0], ast.Name) and r.targets[0].id in self.propagate
                    and isinstance(r.value, ast.Constant)):
                self.env[r.targets[0].id] = r.value.value  # a constant in this copy of the body
        if scoped:
            self.env = saved
        return out

    def visit_Assign(self, node):
        target = node.targets[0] if len(node.targets) == 1 else None
        # failed = plant(...): the linear plant does nothing and never fails
        if isinstance(node.value, ast.Call) and isinstance(node.value.func, ast.Name) and node.value.func.id == "plant":
            if plant is not linear_plant:
                raise SpecializationRefused("linear plant only", "only the linear plant's loop is specialized")
            if not isinstance(target, ast.Name):
                raise SpecializationRefused("plant call form", f"{ast.unparse(node)}: the plant's result must be one name")
            self.env[target.id] = 0
            return None
        # a fixed local's assignment becomes a check that the run is the one this loop was written for
        if isinstance(target, ast.Name) and target.id in self.fixed:
            return self._guard(target.id, node.value)
        if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
            pairs = list(zip(target.elts, node.value.elts))
            fixed = [(t.id, v) for t, v in pairs if isinstance(t, ast.Name) and t.id in self.fixed]
            if fixed:
                rest = [(t, v) for t, v in pairs if not (isinstance(t, ast.Name) and t.id in self.fixed)]
                node.targets = [ast.Tuple([t for t, _ in rest], ast.Store())]
                node.value = ast.Tuple([v for _, v in rest], ast.Load())
                self.generic_visit(node)
                return [node] + [g for g in (self._guard(n, v) for n, v in fixed) if g is not None]
        self.generic_visit(node)
        return node

    def _guard(self, name, value):
        if name == "lanes":
            return None  # lanes = constant(lanes): not an argument here
        v = self.fixed[name]
        return ast.parse(f"if ({ast.unparse(value)}) != {v!r}:\n"
                         f"    raise ValueError('this loop was written for {name} = {v!r}')").body[0]

    def visit_Expr(self, node):
        call = node.value
        if isinstance(call, ast.Call) and isinstance(call.func, ast.Name):
            if call.func.id == "apply_maps":
                return self._triplets(call)
        self.generic_visit(node)
        return node

    def _triplets(self, call):
        """The statements of an ``apply_maps`` call: :meth:`_triplet` of each of its triplets, in order."""
        if call.keywords or len(call.args) != 10:
            raise SpecializationRefused("apply_maps called in another form",
                                        f"line {call.lineno}: {ast.unparse(call)}; the specializer reads its bounds and "
                                        "'scaled' as the 6th to 8th of its 10 positional arguments")
        lo, hi, scaled = (self.visit(a) for a in call.args[5:8])
        index = [a.slice.value if isinstance(a, ast.Subscript) and isinstance(a.slice, ast.Constant) else None
                 for a in (lo, hi)]
        if None in index or not isinstance(scaled, ast.Constant):
            raise SpecializationRefused("apply_maps bounds", f"{ast.unparse(call)}: bounds not of the form bnd[constant]")
        out = []
        for n in range(self.bounds[index[0]], self.bounds[index[1]]):
            self.vals.add(n)
            out.append(self._triplet(n, int(self.dst[n]), int(self.src[n]), int(self.scale[n]), scaled.value))
        return out

    def _triplet(self, n, d, s, c, scaled):
        """Triplet n's statement: apply_maps' one-lane line, V[d] = fma(v * V[s], V[c], V[d]) or fma(v, V[s], V[d])."""
        self.used["V"].update((d, s, c) if scaled else (d, s))
        term = f"val{n} * V{s}, V{c}" if scaled else f"val{n}, V{s}"
        return ast.parse(f"V{d} = fma({term}, V{d})").body[0]

    def visit_If(self, node):
        test = self.visit(node.test)
        if isinstance(test, ast.Constant):
            return self.block(node.body if test.value else node.orelse, scoped=False) or None
        node.test, node.body, node.orelse = test, self.block(node.body), self.block(node.orelse)
        return node

    def visit_While(self, node):
        node.test, node.body = self.visit(node.test), self.block(node.body)
        return node

    def visit_For(self, node):
        if getattr(node.target, "id", None) == "k" and not self.in_step_loop:
            self.in_step_loop = True
            try:
                return self.visit_For(node)
            finally:
                self.in_step_loop = False
        node.iter = self.visit(node.iter)
        values = self._values(node.iter)
        if values is None:
            node.body = self.block(node.body)
            return node
        if _jumps_out(node.body):
            if len(values) != 1:
                raise SpecializationRefused("unrolled loop that breaks",
                                            f"for {ast.unparse(node.target)}: a loop that breaks is unrolled only for one pass")
            body = self._bound(node.target, values[0], node.body)
            return ast.For(target=ast.Name("_", ast.Store()), iter=ast.parse("range(1)").body[0].value,
                           body=body or [ast.Pass()], orelse=[])
        out = []
        for v in values:
            out.extend(self._bound(node.target, v, node.body))
        return out

    @staticmethod
    def _values(it):
        if isinstance(it, ast.Call) and isinstance(it.func, ast.Name) and it.func.id == "range" \
                and all(isinstance(a, ast.Constant) for a in it.args):
            return list(range(*(a.value for a in it.args)))
        if isinstance(it, ast.Tuple) and _is_literal(it):
            return list(ast.literal_eval(it))
        return None

    def _bound(self, target, value, body):
        saved = dict(self.env)
        names = [target] if isinstance(target, ast.Name) else list(target.elts)
        for name, v in zip(names, [value] if isinstance(target, ast.Name) else value):
            self.env[name.id] = v
        out = self.block(copy.deepcopy(body), scoped=False)
        self.env = saved
        return out


def one_lane_source(maps: LinearMaps, modes_per_axis: int = 1, switches: dict | None = None, *,
                    loop_source: str | None = None, phase_sources: dict | None = None) -> str:
    """Python source of the one-lane closed loop for the structure of ``maps`` (see the module).

    Parameters
    ----------
    maps : LinearMaps
        The run's triplets; only their rows and bounds enter the source, not their values.
    modes_per_axis : int
        Sinusoids per wind axis (:attr:`stewart._engine.WindState.modes_per_axis`; 0 for a
        sampled wind).
    switches : dict, optional
        Values of some of :data:`SWITCHES` (``closed_loop``'s locals of those names: the implicit
        scheme, records, metrics, a sampled wind, sampled or uniform noise); their branches are
        decided in the source, and the loop refuses, naming the switch, a run that differs.
    loop_source : str, optional
        Another source of the loop (an edited ``closed_loop``, for the tests of the refusals).
    phase_sources : dict, optional
        Other sources of phases by name (edited phases, for the tests of the refusals).

    Returns
    -------
    str
        A module defining ``run(V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk,
        pdata)``, which does what the generic loop's ``run_linear`` (:func:`generic`) does for such a run.

    Raises
    ------
    SpecializationRefused
        The loop breaks a rule the rewrite rests on (named in the message): V or another register
        array passed to a call inside the step loop, a local named like a constant of the engine,
        a constant local reassigned under a condition, a non-constant index, ``apply_maps`` in
        another form, no docstring first, no single step loop ``for k in ...``.
    """
    modes_per_axis = check.integer("modes_per_axis", modes_per_axis, minimum=0)
    switches = dict(switches or {})
    unknown = set(switches) - set(SWITCHES)
    if unknown:
        raise ValueError(f"switches: {sorted(unknown)} are not among {SWITCHES}")
    switches = {k: check.boolean(f"switches[{k!r}]", v) for k, v in switches.items()}
    fn = _expanded_loop(loop_source, phase_sources)
    fixed = {"lanes": 1, "nm": modes_per_axis, **switches}
    sp = _Specializer((maps.dst, maps.src, maps.scale, maps.bounds), fixed)
    sp.propagate = _constant_locals(fn, sp.env)
    body = sp.block(fn.body[1:])
    doc = ast.Expr(ast.Constant("stewart._engine.loop.closed_loop with one lane, for one map structure "
                                "(generated by stewart._engine.generate)."))
    loop = next(i for i, s in enumerate(body) if isinstance(s, ast.For) and getattr(s.target, "id", "") == "k")
    if not isinstance(body[-1], ast.Return) or any(isinstance(n, ast.Return) for s in body[:-1] for n in ast.walk(s)):
        raise SpecializationRefused("one return, last", "closed_loop must end in its only return")
    stmt = lambda text: ast.parse(text).body[0]  # noqa: E731
    # V is an argument: read at entry; the wind's arrays and the values are unpacked before the loop
    # scratch rows are neither read nor written back: a value kept for the write-back would stay
    # live across every step
    carried = [i for i in sorted(sp.used["V"]) if i not in SCRATCH_ROWS]
    load_v = [stmt(f"V{i} = V[{i}]") for i in carried]
    load = [stmt(f"{sp.local(a, i)} = {a}[{i}]") for a in REGISTERS[1:] for i in sorted(sp.used[a])]
    load += [stmt(f"val{n} = val[{n}]") for n in sorted(sp.vals)]
    store = [stmt(f"V[{i}] = V{i}") for i in carried if "V" in sp.stored]
    store += [stmt(f"{a}[{i}] = {sp.local(a, i)}") for a in REGISTERS[1:] if a in sp.stored for i in sorted(sp.used[a])]
    # written back as the step loop ends: what follows it (the one run's divergence) takes V whole
    after = body[loop + 1:-1]
    if any(isinstance(n, ast.Name) and n.id in sp.local_names() for s in after for n in ast.walk(s)):
        raise SpecializationRefused("state read after the step loop", "closed_loop reads a state row after its step loop")
    fn.body = [doc] + load_v + body[:loop] + load + [body[loop]] + store + after + body[-1:]
    fn.name = "run"
    fn.args.args = [ast.arg(a) for a in ARGS]
    fn.decorator_list = [ast.parse('numba.njit(nogil=True, cache=True, error_model="numpy")').body[0].value]
    fn = ast.fix_missing_locations(fn)
    text = ast.unparse(fn)
    return (f"# generated by stewart._engine.generate from stewart._engine.loop.closed_loop: do not edit\n"
            f"import math\n\nimport numba\n\n{_imports(_free_names(fn) - set(ARGS))}\n\n\n{text}\n")


