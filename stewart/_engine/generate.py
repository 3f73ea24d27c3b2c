"""The generated loops: their text, their key, their file in the cache, compiled once.

Every loop that runs is a module written here from :func:`stewart._engine.loop.closed_loop`'s
source: the generic loop (:func:`generic`, one lane and LANES lanes) and the one-lane loop of one
map structure (:func:`one_lane`). Each is named by a hash of its own text and of every file of
the engine (:func:`stewart._engine.sources.files`), since Numba's cache checks only the generated
file itself; each is written whole, under a checksum, and never imported half-written or edited.
"""
from __future__ import annotations

import ast
import copy
import functools
import hashlib
import importlib
import importlib.util
import sys
import threading
from pathlib import Path

from .. import paths
from .sources import files
from .layout import FUSED_LANES, LinearMaps
from .weave import ARGS, _expanded_loop, _free_names, _imports, _loop_tree, _observer_modules, _refuse_layout, _weave
from .specialize import one_lane_source
from .fuse import fused_lanes_source

__all__ = ["generic", "inlined_closed_loop", "inlined_closed_loop_imports", "inlined_loop_source", "load_generated", "one_lane",
           "fused_lanes", "source_files", "ensure_compiled"]


#: First line of a generated module: the sha256 of everything after it.
_CHECKSUM = "# sha256: "


def _with_checksum(text: str) -> str:
    return f"{_CHECKSUM}{hashlib.sha256(text.encode()).hexdigest()}\n{text}"


def _intact(f: Path) -> bool:
    """Whether ``f`` is a generated module whose text matches the checksum on its first line."""
    try:
        head, _, body = f.read_text().partition("\n")
    except (OSError, UnicodeDecodeError):
        return False
    return head == f"{_CHECKSUM}{hashlib.sha256(body.encode()).hexdigest()}"


def load_generated(stem: str, source) -> object:
    """Import the module ``<cache>/<stem>.py``, writing it from ``source()`` first if it is missing or damaged.

    The file is written whole (to a unique temporary name, then renamed) so that a concurrent process
    never imports half of it, and its first line is the sha256 of the rest: a file truncated,
    overwritten or edited by hand fails that check and is written again (stderr says which), never
    imported as it is.

    Parameters
    ----------
    stem : str
        The module's file name without ``.py``; it must carry a hash of everything the module
        compiles, since Numba's cache of it is keyed on its own file only.
    source : callable
        Returns the module's text; called only when the file is missing or damaged.

    Returns
    -------
    module
        The imported module, registered in ``sys.modules`` as ``stewart_generated_<stem>``.
    """
    with _IMPORTING:  # threads of one ensemble may ask at once: one writes and imports, the others wait for it
        return _load_generated(stem, source)


#: Held while a generated module is written and imported: ``sys.modules`` holds it before it has run.
_IMPORTING = threading.RLock()


def _load_generated(stem, source):
    f = paths.CACHE / f"{stem}.py"
    if f.exists() and not _intact(f):
        print(f"{f} does not match its checksum (truncated or edited): written again", file=sys.stderr)
    if not _intact(f):
        paths.atomic_write(f, _with_checksum(source()))
    name = f"stewart_generated_{stem}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, f)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # Numba's on-disk cache re-imports the module by name
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]  # never served half-run
        raise
    return mod


def _inlined_loop(substitute: bool = True) -> ast.FunctionDef:
    if substitute:
        fn = _expanded_loop()
    else:
        fn = copy.deepcopy(_loop_tree())
        _refuse_layout(fn)
        _weave(fn)
    fn.decorator_list = [ast.parse('numba.njit(cache=True, error_model="numpy")').body[0].value]
    return ast.fix_missing_locations(fn)


def inlined_closed_loop() -> str:
    """The definition of ``closed_loop`` with its phases substituted (see :func:`inlined_loop_source`)."""
    return ast.unparse(_inlined_loop())


def inlined_closed_loop_imports() -> str:
    """The import lines :func:`inlined_closed_loop` needs (besides ``math``, ``numba`` and its ``plant``)."""
    return _imports(_free_names(_inlined_loop()) - set(ARGS) - {"lanes", "plant"})


def inlined_loop_source(substitute: bool = True) -> str:
    """Python source of a module defining ``closed_loop`` with every phase substituted, and its entry points.

    This is what every compiled loop runs: ``closed_loop`` with the added observers woven in
    (:func:`_weave`) and every phase substituted. Numba's own inlining of the phases
    (``inline="always"``) hands each phase's array arguments on through a new variable, which costs
    two reference-count updates per array per step (the generic loop of one lane 1.6x slower,
    ``make bench``); the phases substituted in the source cost nothing: the loop is one body again,
    as if written so. :mod:`stewart.symbolic` compiles the same body (:func:`inlined_closed_loop`)
    against its ``nonlinear_plant``.

    Parameters
    ----------
    substitute : bool
        False leaves the phases as calls, for Numba to inline: the same loop inlined independently
        (tests/engine/test_specialize.py compares the two to the last bit).

    Returns
    -------
    str
        A module defining ``closed_loop``, ``run_linear`` (one lane) and ``run_linear_lanes``
        (:data:`stewart._engine.LANES` lanes).
    """
    fn = _inlined_loop(substitute)
    entry = ("\n\n@numba.njit(nogil=True, cache=True, error_model=\"numpy\")\n"
             "def {name}(V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata):\n"
             "    return closed_loop({lanes}, V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)\n")
    imports = _imports((_free_names(fn) - set(ARGS) - {"lanes", "plant"}) | {"linear_plant", "LANES"})
    how = "its phases substituted" if substitute else "its phases left to Numba's inlining"
    return (f"# generated by stewart._engine.generate from stewart._engine.loop.closed_loop, {how}: do not edit\n"
            f"import math\n\nimport numba\n\n{imports}\n\n"
            f"plant = linear_plant\n\n\n{ast.unparse(fn)}\n" + entry.format(name="run_linear", lanes=1)
            + entry.format(name="run_linear_lanes", lanes="LANES"))


@functools.lru_cache(maxsize=2)
def generic(substitute: bool = True):
    """The compiled generic loop (:func:`inlined_loop_source`), generated and compiled once.

    Parameters
    ----------
    substitute : bool
        As in :func:`inlined_loop_source` (False: the tests' independent inlining).

    Returns
    -------
    module
        With ``run_linear`` (one lane) and ``run_linear_lanes`` (LANES lanes).
    """
    with _IMPORTING:  # ast.parse is not thread-safe in CPython 3.11 (a shared AST recursion counter, gh-106905)
        text = inlined_loop_source(substitute)
        return load_generated(f"generic_{_key(text)}", lambda: text)


def source_files() -> list:
    """The files every generated loop compiles code of: the engine's, and each added observer's kernels module.

    Returns
    -------
    list of pathlib.Path
        Every file of ``stewart/_engine/`` (:func:`stewart._engine.sources.files`), then each added
        observer's kernels module that lives elsewhere.
    """
    mine = files()
    return mine + [Path(m.__file__) for m, _ in _observer_modules().values() if Path(m.__file__).resolve() not in mine]


def _key(text: str) -> str:
    # the files too: the helpers the module calls (cbrt, sign, implicit_step, an observer's equations) are
    # compiled into it, and Numba's cache would not see them change
    return hashlib.sha256(text.encode() + b"".join(f.read_bytes() for f in source_files())).hexdigest()[:16]


@functools.lru_cache(maxsize=64)
def _compiled(structure: tuple, modes_per_axis: int, switches: tuple):
    dst, src, scale, bounds = structure
    maps = LinearMaps(dst=dst, src=src, scale=scale, vals=(), bounds=bounds)
    with _IMPORTING:  # threads may ask at once, and ast.parse is not thread-safe in CPython 3.11
        text = one_lane_source(maps, modes_per_axis, dict(switches))
        return load_generated(f"one_lane_{_key(text)}", lambda: text).run


def one_lane(maps: LinearMaps, modes_per_axis: int = 1, **switches):
    """The compiled one-lane loop for the structure of ``maps`` (generated and compiled once).

    Parameters
    ----------
    maps : LinearMaps
        The run's triplets, with row offsets for one lane.
    modes_per_axis : int
        Sinusoids per wind axis of the runs it will take (:func:`one_lane_source`).
    **switches : bool
        Values of :data:`SWITCHES` to decide in the source (:func:`one_lane_source`).

    Returns
    -------
    callable
        ``run(V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)``, the same
        call as the generic loop's ``run_linear`` (:func:`generic`), bit for bit, for the runs it was written for.

    Examples
    --------
    >>> from stewart.model import paper_model
    >>> from stewart.runner import linear_maps
    >>> from stewart.control import paper_gains
    >>> run = one_lane(linear_maps(paper_model(), paper_gains()), 1, implicit=False)
    >>> run.__name__
    'run'
    """
    return _compiled(tuple(tuple(int(v) for v in a) for a in (maps.dst, maps.src, maps.scale, maps.bounds)),
                     modes_per_axis, tuple(sorted(switches.items())))


@functools.lru_cache(maxsize=64)
def _compiled_fused(structure: tuple, modes_per_axis: int, switches: tuple, lanes: int):
    dst, src, scale, bounds = structure
    maps = LinearMaps(dst=dst, src=src, scale=scale, vals=(), bounds=bounds)
    with _IMPORTING:
        text = fused_lanes_source(maps, modes_per_axis, dict(switches), lanes)
        return load_generated(f"fused_{_key(text)}", lambda: text).run


def fused_lanes(maps: LinearMaps, modes_per_axis: int = 1, lanes: int = FUSED_LANES, **switches):
    """The compiled loop of ``lanes`` lanes for the structure of ``maps``, its passes fused (generated and
    compiled once; :func:`stewart._engine.fuse.fused_lanes_source`).

    Parameters
    ----------
    maps : LinearMaps
        The block's triplets, with row offsets for ``lanes`` lanes.
    modes_per_axis : int
        Sinusoids per wind axis of the runs it will take.
    lanes : int
        Lanes of a block.
    **switches : bool
        Values of :data:`SWITCHES` to decide in the source.

    Returns
    -------
    callable
        ``run(V, k_start, k_stop, cfg, maps, wind, noise, rec, met, status, wk, pdata)``, the call of the
        generic loop's ``run_linear_lanes`` (:func:`generic`) for ``lanes`` lanes, bit for bit, for the
        blocks it was written for.

    Examples
    --------
    >>> from stewart.model import paper_model
    >>> from stewart.runner import linear_maps
    >>> from stewart.control import paper_gains
    >>> run = fused_lanes(linear_maps(paper_model(), paper_gains(), lanes=FUSED_LANES), 1, implicit=False)
    >>> run.__name__
    'run'
    """
    return _compiled_fused(tuple(tuple(int(v) for v in a) for a in (maps.dst, maps.src, maps.scale, maps.bounds)),
                           modes_per_axis, tuple(sorted(switches.items())), lanes)


def ensure_compiled(dispatcher, args) -> None:
    """Compile ``dispatcher`` for the types of ``args``, or load it from Numba's cache: once per machine.

    Pytest's workers and the notebooks' kernels start at once and would each compile the same
    generated loop cold (6 to 36 s). The first process to need an overload takes a lock on a file
    beside the generated module (:func:`stewart.paths.exclusive`), compiles it and writes Numba's cache;
    every other waits for the lock, then loads what was written instead of compiling again. Without a
    writable cache directory the lock is skipped (each process compiles, as Numba would).

    Parameters
    ----------
    dispatcher : numba dispatcher
        A compiled loop of a generated module (``run``, ``run_linear``, ``run_linear_lanes``).
    args : tuple
        The arguments of the call that follows.
    """
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    if sig in dispatcher.overloads:
        return
    module = sys.modules.get(dispatcher.py_func.__module__)
    where = Path(getattr(module, "__file__", "") or "")
    if not where.name:
        dispatcher.compile(sig)
        return
    with paths.exclusive(where.with_suffix(".lock")):
        dispatcher.compile(sig)
