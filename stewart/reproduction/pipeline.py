"""Batch runner behind ``make reproduce``, ``make test`` (parameter runs), ``make record`` and ``make strip``.

Usage: ``python -m stewart.reproduction.pipeline {reproduce|params|record|strip} NOTEBOOK...``;
``python -m stewart.reproduction.pipeline clean-filter PATH`` is git's clean filter for notebooks (stdin to stdout);
``--help`` after any of them says more.

``reproduce`` is all-or-nothing: every notebook commits its outputs into one staging directory
(``STEWART_STAGE_DIR``), and only when all of them succeeded are the figures and results moved
into ``figures/`` and ``results/`` and ``results/summary.md`` written. A failed or interrupted
reproduction leaves the previous outputs as they were, says which notebook failed (its failing
cell's first line and the exception's last line, and the executed copy), and lists what was not
reproduced in ``results/INCOMPLETE``.
"""
from __future__ import annotations

import contextlib
import datetime
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from .. import paths
from . import executions
from ..progress import Board
from .results import atomic_write, move_tree, read_results, summary_text

KERNEL = "stewart"
CHECK = "NBVAL_CHECK_OUTPUT"
#: A non-default parameter set per notebook for ``make test``: proves the parameters cell works.
#: A notebook may instead carry its own set in its metadata, under ``stewart.test_parameters``.
TEST_PARAMETERS_FILE = paths.NOTEBOOKS / "test_parameters.json"
#: Notebooks that ``make test``'s Lab stage runs at their defaults (the explorer: its slider test moves
#: from them); it runs every other one with its test set and checks what :func:`param_run` checks.
LAB_AT_DEFAULTS = frozenset({"explore.ipynb"})


def test_parameters(src: Path, table: dict) -> dict:
    """The non-default set of notebook ``src``: its own metadata's, else ``table``'s entry."""
    import nbformat

    own = nbformat.read(src, as_version=4).metadata.get("stewart", {}).get("test_parameters")
    p = own if own is not None else table.get(src.stem)
    if not p:
        raise SystemExit(f"{src.name} has no non-default parameter set: add one to its metadata "
                         f"(stewart.test_parameters) or to {TEST_PARAMETERS_FILE.name}")
    return dict(p)


def kernel_manager_class(env: dict | None = None):
    """A kernel manager that talks to the kernel over IPC sockets in a private temporary directory.

    Over TCP without CurveZMQ keys ipykernel warns once per kernel that traffic is unencrypted;
    local sockets need no encryption, and the warning is not filtered but avoided. It is the
    asynchronous manager nbclient expects: with the blocking one nbclient's wait for output blocks
    its event loop, and a kernel that dies in a cell is never noticed. ``env`` is added to the
    kernel's environment (its own: notebooks that run at once in threads of one batch each get theirs).

    Parameters
    ----------
    env : dict, optional
        Environment variables of the kernel, beside this process's.

    Returns
    -------
    type
        A subclass of jupyter_client's ``AsyncKernelManager``.
    """
    from jupyter_client.manager import AsyncKernelManager
    from traitlets import default

    extra = dict(env or {})

    class IPCKernelManager(AsyncKernelManager):
        #: The private socket folders of this class's kernels, removed when the notebook's run ends (execute).
        folders: list = []

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            _LIVE_KERNELS.add(self)

        @default("transport")
        def _transport_default(self):
            return "ipc"

        @default("ip")
        def _ip_default(self):
            folder = tempfile.mkdtemp(prefix="stewart-kernel-")
            self.folders.append(folder)
            return os.path.join(folder, "kernel")

        async def start_kernel(self, **kw):
            if extra:
                kw["env"] = {**os.environ, **kw.get("env", {}), **extra}
            return await AsyncKernelManager.start_kernel(self, **kw)

    return IPCKernelManager


def _engine():
    """Papermill's nbclient engine, telling ``on_cell(k)`` as the k-th code cell (from 1) starts."""
    from papermill.engines import NBClientEngine, papermill_engines

    class ProgressEngine(NBClientEngine):
        @classmethod
        def execute_managed_notebook(cls, nb_man, kernel_name, on_cell=None, **kwargs):
            if on_cell is not None:
                start = nb_man.cell_start
                code = [i for i, c in enumerate(nb_man.nb.cells) if c.cell_type == "code"]

                def cell_start(cell, cell_index=None, **kw):
                    if cell_index in code:
                        on_cell(code.index(cell_index) + 1)
                    return start(cell, cell_index, **kw)
                nb_man.cell_start = cell_start
            return super().execute_managed_notebook(nb_man, kernel_name, **kwargs)

    papermill_engines.register("stewart", ProgressEngine)
    return "stewart"


#: Kernel managers of the running notebooks: an interrupt of the batch interrupts their kernels.
_LIVE_KERNELS: set = set()
_INTERRUPTED = []
#: Seconds a kernel has to answer an interrupt before it is killed (``STEWART_INTERRUPT_GRACE``).
INTERRUPT_GRACE = 10.0
_KILLER: list = []  # the one pending kill of an interrupted batch
_GRACE: list = []  # the batch's STEWART_INTERRUPT_GRACE, checked before it starts (environment_knobs)


def environment_knobs() -> dict:
    """The batch's environment knobs, checked before any work (a ``ValueError`` naming the variable).

    ``STEWART_JOBS`` (notebooks at once, an integer >= 1), ``STEWART_INTERRUPT_GRACE`` (seconds a kernel has to
    answer an interrupt, > 0) and ``STEWART_MEMORY_BUDGET`` (bytes, an integer >= 1): each read once, here, so a
    bad value is refused before a staging folder exists, not inside a Ctrl-C handler or a kernel.

    Returns
    -------
    dict
        ``jobs`` (None: the machine's cores), ``grace`` and ``memory_budget`` (None: half the available memory).
    """
    def read(name, cast, minimum, what):
        text = os.environ.get(name)
        if text is None or text == "":
            return None
        try:
            value = cast(text)
        except ValueError:
            value = None
        if value is None or not value >= minimum or (cast is float and not math.isfinite(value)):
            raise ValueError(f"{name} must be {what}, got {text!r}")
        return value
    grace = read("STEWART_INTERRUPT_GRACE", float, 1e-9, "a number of seconds > 0")
    return {"jobs": read("STEWART_JOBS", int, 1, "an integer >= 1 (notebooks at once)"),
            "grace": INTERRUPT_GRACE if grace is None else grace,
            "memory_budget": read("STEWART_MEMORY_BUDGET", lambda t: int(float(t)), 1, "a number of bytes >= 1")}


def _on_interrupt(signum, frame):
    """SIGINT/SIGTERM: interrupt the running cell now (not when it ends), and remember why it stopped.

    An interrupt that lands in the kernel outside the cell's code (ipykernel then logs "KeyboardInterrupt
    caught in kernel." and never replies), or a cell that ignores SIGINT, would leave papermill waiting
    forever; so the kernels still alive after the grace period are killed, which papermill sees as a dead
    kernel within a second.
    """
    import threading

    _INTERRUPTED.append(signum)
    _signal_kernels(signal.SIGINT)  # what interrupt_kernel does for ipykernel, without an event loop
    if not _KILLER:
        grace = _GRACE[0] if _GRACE else INTERRUPT_GRACE
        _KILLER.append(threading.Timer(grace, _signal_kernels, args=(signal.SIGKILL, grace)))
        _KILLER[0].daemon = True
        _KILLER[0].start()


def _signal_kernels(signum: int, grace: float | None = None) -> None:
    """Send ``signum`` to every live kernel; with ``grace``, say which kernels it kills."""
    for km in list(_LIVE_KERNELS):
        process = getattr(getattr(km, "provisioner", None), "process", None)
        if process is None or process.poll() is not None:
            continue  # a kernel not started yet or already gone
        if grace is not None:
            print(f"kernel {process.pid} did not answer the interrupt within {grace:g} s: killed",
                  file=sys.stderr, flush=True)
        try:
            process.send_signal(signum)
        except OSError:  # it ended in between
            pass


def _end_interrupt() -> None:
    for timer in _KILLER:
        timer.cancel()
    _KILLER.clear()
    _INTERRUPTED.clear()


class NotebookFailed(RuntimeError):
    """A notebook of a batch failed: the message says where and why, in three lines."""


def _describe_failure(exc, executed: Path | None, name: str) -> str:
    cell = getattr(exc, "source", "") or ""
    first = next((ln for ln in cell.splitlines() if ln.strip() and not ln.strip().startswith("#")), cell.strip())
    last = f"{getattr(exc, 'ename', type(exc).__name__)}: {getattr(exc, 'evalue', str(exc))}".strip()
    # papermill's own errors (a full disk writing the copy, a dead kernel) carry no cell: say so, not "before"
    where = f"cell {getattr(exc, 'exec_count', '?')}: {first}" if cell else "outside the notebook's cells"
    if executed is None:
        copy = "no executed copy (it could not be written whole)"
    else:
        try:
            executed = executed.relative_to(paths.ROOT)
        except ValueError:
            pass
        copy = f"executed copy: {executed}"
    return f"FAILED {name}: {where}\n  {last.splitlines()[-1] if last else ''}\n  {copy}"


def _keep_failed(partial: Path, failed: Path) -> Path | None:
    """Keep papermill's partial copy as ``failed`` if it is a whole notebook; else remove it (None)."""
    import nbformat

    if not partial.exists():
        return None
    try:
        nbformat.read(partial, as_version=4)  # a disk that filled up mid-write leaves truncated JSON
    except Exception:
        partial.unlink(missing_ok=True)
        return None
    os.replace(partial, failed)
    return failed


def execute(src: Path, dst: Path, parameters: dict | None = None, env: dict | None = None,
            failed: Path | None = None, board=None) -> float:
    """Run ``src`` with papermill into ``dst`` (written only when it succeeds); returns the wall time.

    On failure the partial copy is kept as ``failed`` (default ``<dst stem>.failed.ipynb``) and
    :class:`NotebookFailed` says which cell failed and why.

    Parameters
    ----------
    src, dst : Path
        The notebook and its executed copy.
    parameters : dict, optional
        Papermill's parameters.
    env : dict, optional
        Environment of its kernel, beside this process's.
    failed : Path, optional
        Where a failed run's partial copy goes.
    board : stewart.progress.Board, optional
        Shown the notebook's cells as they start (and the kernel's ``STEWART_PROGRESS`` file).

    Returns
    -------
    float
        Seconds.
    """
    import nbformat
    import papermill as pm

    dst.parent.mkdir(parents=True, exist_ok=True)
    partial = dst.with_name(dst.stem + ".partial.ipynb")
    failed = failed or dst.with_name(dst.stem + ".failed.ipynb")
    failed.parent.mkdir(parents=True, exist_ok=True)
    failed.unlink(missing_ok=True)
    extra = {}
    if board is not None:
        cells = sum(c.cell_type == "code" for c in nbformat.read(src, as_version=4).cells)
        board.start(src.stem, cells, Path(env["STEWART_PROGRESS"]) if env and "STEWART_PROGRESS" in env else None)
        extra = {"engine_name": _engine(), "on_cell": lambda k: board.cell(src.stem, k)}
    t0 = time.perf_counter()
    manager = kernel_manager_class(env)
    try:
        pm.execute_notebook(str(src), str(partial), parameters=parameters or {}, kernel_name=KERNEL,
                            cwd=str(paths.NOTEBOOKS), progress_bar=False, log_output=False,
                            kernel_manager_class=manager, shutdown_kernel="immediate", **extra)
    except BaseException as exc:
        kept = _keep_failed(partial, failed)
        if isinstance(exc, KeyboardInterrupt) or _INTERRUPTED:
            raise KeyboardInterrupt from None
        raise NotebookFailed(_describe_failure(exc, kept, src.name)) from None
    finally:
        if board is not None:
            board.stop(src.stem)
        for folder in manager.folders:  # the kernel's sockets: it is shut down
            shutil.rmtree(folder, ignore_errors=True)
    if _INTERRUPTED:  # the signal came between two cells, or the cell ignored the interrupt
        _keep_failed(partial, failed)
        raise KeyboardInterrupt
    os.replace(partial, dst)
    return time.perf_counter() - t0


def _incomplete(done: list[str], missing: list[str], why: str, root: Path = paths.ROOT) -> Path | None:
    """Write ``<root>/results/INCOMPLETE``; where it cannot be written (a full disk), say so on stderr: None."""

    f = paths.incomplete_file(root)
    text = (f"make reproduce did not complete: {why}\n"
            f"not reproduced: {', '.join(missing)}\n"
            f"reproduced in that run but not moved into place: {', '.join(done) or 'none'}\n"
            "figures/ and results/ still hold the previous complete reproduction, if any.\n")
    try:
        return atomic_write(f, text)
    except OSError as exc:
        print(f"could not write {_shown(f)} ({exc.strerror or exc}); it would have said: "
              f"{text.splitlines()[0]}", file=sys.stderr, flush=True)
        return None


def _shown(f: Path) -> str:
    """``f`` relative to the repository where it lies inside it."""
    try:
        return str(f.relative_to(paths.ROOT))
    except ValueError:
        return str(f)


def _cause(exc: NotebookFailed) -> str:
    """The first two lines of a failure, one line: where it failed and the exception (a full disk's ENOSPC too)."""
    lines = [ln.strip() for ln in str(exc).splitlines()]
    return "; ".join(ln for ln in lines[:2] if ln)


def reproduce(notebooks: list[str], jobs: int | None = None, force: bool = False) -> int:
    """Run every notebook with its defaults; move the outputs into place only if all succeed.

    Notebooks are independent, so ``jobs`` of them (the machine's cores by default, or
    ``STEWART_JOBS``) run at once, each in its own kernel. The executed copies move into
    ``build/notebooks/`` with the outputs, so they always describe what ``figures/`` and
    ``results/`` hold; a failed notebook's copy is ``<name>.failed.ipynb``.

    A notebook whose execution key (:func:`stewart.reproduction.executions.execution_key`: its code cells, every
    file under ``stewart/``, the lock, the kernel) is that of the run whose outputs are in place, and
    whose outputs are still those bytes, is reused, not run again (``force``: every notebook runs).
    Every notebook's checked cells (``NBVAL_CHECK_OUTPUT``), run or reused, must print what the
    committed notebook records: one that does not fails the reproduction, naming the notebook and
    the cell (its executed copy is kept as ``<name>.changed.ipynb``, which ``make record`` takes).
    That batch is held back whole under the staging directory (``pending``, never in figures/ or
    results/). Once ``make record`` has taken its findings, the next reproduction adopts each of
    its notebooks whose key is still current and whose checked cells agree with the committed
    notebook, instead of running it again. While notebooks run, a status line shows each one's
    cell and elapsed time, and the progress its long computations report (:mod:`stewart.progress`).

    With ``STEWART_OUTPUT_DIR`` set, the whole reproduction (figures, results, summary, executed
    copies, timings) goes there instead of into the repository, all or nothing as well: the kernels
    commit into the batch's staging (the variable is withheld from them), never straight into it.
    """
    knobs = environment_knobs()
    _GRACE[:] = [knobs["grace"]]
    jobs = jobs or knobs["jobs"] or os.cpu_count() or 1
    root = paths.output_dir_from_env() or paths.ROOT
    paths.check_destination(root)
    paths.check_writable(root / "build" / "notebooks")
    srcs = [Path(nb).resolve() for nb in notebooks]  # here, not in the threads: papermill changes directory
    digest = executions.source_digest()
    keys = {src.stem: executions.execution_key(src) for src in srcs}
    checked_bytecode()
    staging = paths.staging_root(root)
    pending = staging / PENDING
    reused, adopted, todo = _plan(srcs, keys, force, root, pending)
    if not todo and not adopted:
        return _all_reused(reused, root)
    staging.mkdir(parents=True, exist_ok=True)
    batch = _Batch(srcs, keys, digest, root, jobs, Path(tempfile.mkdtemp(dir=staging, prefix="reproduce-")))
    try:
        batch.times.update(_adopt(adopted, pending, batch.stage))
        batch.done += [src.stem for src in reused + adopted]
        code = batch.run(todo)
        if code is None:
            code = batch.settle(reused, pending)
        if code is None:
            code = batch.move(todo + adopted)
    finally:
        shutil.rmtree(batch.stage, ignore_errors=True)
        if staging != paths.STAGING and staging.exists() and not any(staging.iterdir()):
            staging.rmdir()  # an output dir's own .staging, empty again
    if code is not None:
        return code
    paths.incomplete_file(root).unlink(missing_ok=True)
    shutil.rmtree(pending, ignore_errors=True)  # what it held is in place now, or outdated
    print(f"summary: {_shown(paths.summary_file(root))}   {len(srcs)} notebooks ({len(todo)} run, {len(reused)} "
          f"reused{f', {len(adopted)} adopted' if adopted else ''}), {jobs} at a time", flush=True)
    if batch.deferred:
        print(f"signal {batch.deferred[0]} came during the final move, which completed: the reproduction is whole",
              file=sys.stderr, flush=True)
        return 128 + batch.deferred[0]
    return 0


def heavy(nb) -> bool:
    """Whether notebook ``nb`` (an ``nbformat`` notebook) fills the machine by itself at its defaults (``"heavy":
    true`` in its ``stewart`` metadata): ``make test`` runs it at its test set, and ``make reproduce`` never
    beside another heavy one."""
    return bool(nb.metadata.get("stewart", {}).get("heavy", False))


def _startable(waiting: list[Path], running, slots: int, heavies: set) -> list[Path]:
    """The next notebooks to start, in order, on ``slots`` free slots: any light one, and one of ``heavies``
    only while no other of them runs.

    Two heavy notebooks side by side share both cores between four threads of ensembles and searches, and
    cost more than one after the other (measured on 2 cores: notebooks 09 and 10 took 472 s beside each
    other with the others, 863 CPU-s; 258 s and 146 s apart, 711 CPU-s).
    """
    busy = any(src in heavies for src in running)
    out = []
    for src in waiting:
        if len(out) == slots:
            break
        if src in heavies:
            if busy:
                continue
            busy = True
        out.append(src)
    return out


class _Batch:
    """One reproduction's notebooks run in their stage: each step returns an exit code to stop with, or None.

    ``run`` executes the notebooks ``jobs`` at a time (Ctrl-C and SIGTERM interrupt the running cells,
    then the same cleanup); ``settle`` compares the checked cells and the sources with those at the
    start; ``move`` puts everything in place in one step, signals deferred until it is over.
    """

    def __init__(self, srcs: list[Path], keys: dict, digest: str, root: Path, jobs: int, stage: Path):
        self.srcs, self.names, self.keys, self.digest = srcs, [src.stem for src in srcs], keys, digest
        self.root, self.jobs, self.stage = root, jobs, stage
        self.times: dict[str, float] = {}
        self.done: list[str] = []
        self.changed: list[tuple] = []
        self.deferred: list[int] = []

    def one(self, src: Path, board) -> tuple[Path, float]:
        """Execute one notebook into its own stage, whose manifest lists exactly its files."""
        mine = self.stage / src.stem
        env = {"STEWART_STAGE_DIR": str(mine), "STEWART_PROGRESS": str(self.stage / f"{src.stem}.progress")}
        seconds = execute(src, mine / "build" / "notebooks" / src.name, env=env, board=board,
                          failed=self.root / "build" / "notebooks" / f"{src.stem}.failed.ipynb")
        files = [str(f.relative_to(mine)) for f in sorted(mine.rglob("*")) if f.is_file()]
        executions.write_manifest(src.stem, self.keys[src.stem], mine, files)
        return src, seconds

    def incomplete(self, why: str, code: int) -> int:
        """Write ``results/INCOMPLETE`` (what was reproduced, what not, why) and say so; return ``code``."""
        f = _incomplete(self.done, [n for n in self.names if n not in self.done], why, self.root)
        where = f"see {_shown(f)}" if f else "results/INCOMPLETE could not be written"
        print(f"INCOMPLETE: {len(self.done)} of {len(self.names)} notebooks reproduced; nothing moved into "
              f"figures/ or results/; {where}", flush=True)
        return code

    def run(self, todo: list[Path]) -> int | None:
        """Execute ``todo`` in a thread pool of kernels; a failure or an interrupt stops them all."""
        import concurrent.futures as cf

        import nbformat

        previous = {sig: signal.signal(sig, _on_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        pool = cf.ThreadPoolExecutor(max_workers=self.jobs)
        try:
            with Board() as board, _kernel_environment():
                try:
                    waiting, running, heavies = list(todo), {}, {src for src in todo if heavy(nbformat.read(src, as_version=4))}
                    while waiting or running:
                        for src in _startable(waiting, running.values(), self.jobs - len(running), heavies):
                            waiting.remove(src)
                            running[pool.submit(self.one, src, board)] = src
                        finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                        for f in finished:
                            del running[f]
                            src, seconds = f.result()
                            self.times[src.stem] = seconds
                            self.done.append(src.stem)
                            book = self.stage / src.stem / "build" / "notebooks" / src.name
                            self.changed += checked_differences(src, book)
                            board.say(f"{src.name:32s} {seconds:7.1f} s (wall)")
                except (NotebookFailed, KeyboardInterrupt) as exc:
                    _on_interrupt(None, None)  # stop the other notebooks' cells too
                    pool.shutdown(wait=True, cancel_futures=True)
                    if isinstance(exc, NotebookFailed):
                        print(exc, file=sys.stderr)
                        return self.incomplete(_cause(exc), 1)
                    running = [n for n in self.names if n not in self.done][:self.jobs]
                    return self.incomplete(f"interrupted during {', '.join(running)}", 130)
                finally:
                    pool.shutdown(wait=True)
                    _end_interrupt()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return None

    def settle(self, reused: list[Path], pending: Path) -> int | None:
        """Refuse a batch whose sources moved; hold back one whose checked cells changed.

        Ctrl-C or SIGTERM here (no kernel left to interrupt) ends the batch as incomplete, nothing moved.
        """
        previous = {sig: signal.signal(sig, signal.default_int_handler) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            books = self.root / "build" / "notebooks"
            self.changed += [d for src in reused for d in checked_differences(src, books / src.name)]
            moved = _changed_sources(self.digest, self.srcs, self.keys)
            if moved:  # the key at the start is not what ran: nothing of this batch may be recorded under it
                print(f"SOURCES CHANGED during the run ({moved}): nothing moved into figures/ or results/; run "
                      "make reproduce again", file=sys.stderr, flush=True)
                return self.incomplete(f"the sources changed during the run ({moved})", 1)
            if self.changed:
                _keep_changed(self.changed, self.stage, self.root)
                _hold_back(self.stage, self.times, pending)
                return _report_changed(self.changed, self.root)
        except KeyboardInterrupt:
            return self.incomplete("interrupted before the final move", 130)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return None

    def move(self, ran: list[Path]) -> int | None:
        """Every notebook succeeded: one move of everything; a signal meanwhile waits until it is over."""
        previous = {sig: signal.signal(sig, lambda signum, frame: self.deferred.append(signum))
                    for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            _finish(self.stage, [src.stem for src in ran], self.names, self.times, self.jobs, self.root)
        except OSError as exc:
            print(f"the final move failed ({exc}); figures/ and results/ are as they were", file=sys.stderr)
            return self.incomplete(f"the final move failed: {exc.strerror or exc}", 1)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        return None


@contextlib.contextmanager
def _kernel_environment():
    """Withhold ``STEWART_OUTPUT_DIR`` from the kernels (they commit into their stage), restore both after."""
    saved = {k: os.environ.get(k) for k in ("STEWART_STAGE_DIR", "STEWART_OUTPUT_DIR")}
    os.environ.pop("STEWART_OUTPUT_DIR", None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _plan(srcs: list[Path], keys: dict, force: bool, root: Path, pending: Path) -> tuple[list, list, list]:
    """Which notebooks are reused (their outputs in place), adopted (held back in ``pending``) and run."""
    reused = [] if force else [src for src in srcs if executions.reusable(src, keys[src.stem], root)]
    for src in reused:
        print(f"{src.name:32s}  reused: unchanged since its last run (its key, code, stewart/, lock, kernel)",
              flush=True)
    rest = [src for src in srcs if src not in reused]
    adopted = [] if force else [src for src in rest if _adoptable(src, keys[src.stem], pending)]
    return reused, adopted, [src for src in rest if src not in adopted]


def _changed_sources(digest: str, srcs: list[Path], keys: dict) -> str:
    """What changed since the batch began: the package or the lock (its digest), or a notebook's code; "" if nothing."""
    if executions.source_digest() != digest:
        return "stewart/ or environment.lock"
    edited = [src.name for src in srcs if executions.execution_key(src) != keys[src.stem]]
    return ", ".join(edited)


def checked_bytecode() -> int:
    """Compile the package with checked-hash bytecode (PEP 552), which Python validates against each source's bytes.

    A ``.pyc`` keyed by its source's modification time and size is served after an edit that keeps both
    (``touch -r``, ``cp -p``, ``rsync -t``, ``tar x``): the kernels then ran the old code under the new key.
    A checked-hash ``.pyc`` is recompiled whenever its source's bytes differ. Only a module whose ``.pyc``
    is not already checked against its current bytes is compiled (``compileall`` would rewrite every
    hash-based file on every run, as it compares timestamp headers only). Nothing is written where the
    package's folders are read-only (an installed wheel may be) or full: the import still compiles.

    Returns
    -------
    int
        How many modules were compiled.
    """
    import importlib.util
    import py_compile

    compiled = 0
    for src in sorted(executions.PACKAGE.rglob("*.py")):
        pyc = Path(importlib.util.cache_from_source(str(src)))
        if _checked_against(pyc, src.read_bytes()):
            continue
        try:
            py_compile.compile(str(src), cfile=str(pyc), doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.CHECKED_HASH)
            compiled += 1
        except (OSError, py_compile.PyCompileError):
            pass  # read-only, full, or a syntax error the import will report with its traceback
    return compiled


def _checked_against(pyc: Path, source: bytes) -> bool:
    """Whether ``pyc`` is checked-hash bytecode of exactly ``source`` (PEP 552 header: magic, flags 0b11, hash)."""
    import importlib.util

    try:
        with open(pyc, "rb") as f:
            head = f.read(16)
    except OSError:
        return False
    return (len(head) == 16 and head[:4] == importlib.util.MAGIC_NUMBER
            and int.from_bytes(head[4:8], "little") == 0b11 and head[8:] == importlib.util.source_hash(source))


def _adopt(adopted: list[Path], pending: Path, stage: Path) -> dict:
    """Move each adopted run into the batch's ``stage`` as if it had just run; its wall time from when it ran."""
    seconds = _pending_seconds(pending)
    for src in adopted:  # a finished run held back only because its findings changed, which make record took since
        os.replace(pending / src.stem, stage / src.stem)
        print(f"{src.name:32s}  adopted: the held-back run of its current key, its checked findings now the "
              "committed ones (not run again)", flush=True)
    return {src.stem: seconds.get(src.stem) for src in adopted}


def _all_reused(reused: list[Path], root: Path) -> int:
    """Every notebook reused: compare their checked cells, rewrite the summary only if its text changed."""
    changed = [d for src in reused for d in checked_differences(src, root / "build" / "notebooks" / src.name)]
    if changed:
        return _report_changed(changed, root, reused=True)
    current = current_notebooks()
    summary = summary_text(sorted(p for p in (root / "results").glob("*.json") if p.stem in current))  # as _finish
    if not paths.summary_file(root).exists() or paths.summary_file(root).read_text() != summary:
        atomic_write(paths.summary_file(root), summary)
    paths.incomplete_file(root).unlink(missing_ok=True)
    print(f"summary: {_shown(paths.summary_file(root))}   {len(reused)} notebooks, all reused", flush=True)
    return 0


def _keep_changed(changed: list[tuple], stage: Path, root: Path) -> None:
    """Keep the runs whose checked findings changed, for make record (which then takes them, not a new run)."""
    for d in changed:
        staged = stage / d[0] / "build" / "notebooks" / f"{d[0]}.ipynb"
        if staged.exists():
            shutil.copy2(staged, root / "build" / "notebooks" / f"{d[0]}.changed.ipynb")
            shutil.copy2(executions.manifest_file(d[0], stage / d[0]),
                         root / "build" / "notebooks" / f"{d[0]}.changed.key.json")


#: Under the staging directory: a batch that finished but was held back because checked findings changed.
PENDING = "pending"


def _hold_back(stage: Path, times: dict, pending: Path) -> None:
    """Keep a finished batch's stage (every notebook's outputs and manifest) as ``pending``, replacing any older one.

    It is not the reproduction: nothing of it is in figures/ or results/. Once ``make record`` has taken
    the changed findings, the next ``make reproduce`` adopts each notebook of it whose key is still current
    and whose checked cells now agree with the committed notebook (:func:`_adoptable`), instead of running
    it again.
    """
    atomic_write(stage / "seconds.json", json.dumps(times, indent=1, sort_keys=True) + "\n")
    shutil.rmtree(pending, ignore_errors=True)
    os.replace(stage, pending)


def _pending_seconds(pending: Path) -> dict:
    try:
        return json.loads((pending / "seconds.json").read_text())
    except (OSError, ValueError):
        return {}


def _adoptable(src: Path, key: str, pending: Path) -> bool:
    """Whether ``pending`` holds a whole run of ``src`` under ``key`` whose checked cells match the committed ones."""
    mine = pending / src.stem
    executed = mine / "build" / "notebooks" / src.name
    return executions.reusable(src, key, mine) and executed.is_file() and not checked_differences(src, executed)


def _report_changed(changed: list[tuple], root: Path, reused: bool = False) -> int:
    """Say, per notebook and cell, which checked finding changed; write INCOMPLETE; rc 1."""
    for name, cell, first, want, got in changed:
        print(f"CHANGED {name}.ipynb: checked cell {cell} ({first}) printed\n    {got!r}\n  where the committed "
              f"notebook records\n    {want!r}", file=sys.stderr)
    names = sorted({c[0] for c in changed})
    hint = ("the outputs in place no longer match the committed notebook" if reused else
            "nothing moved into figures/ or results/; if the change is intended, make record takes the new numbers "
            "from build/notebooks/<name>.changed.ipynb")
    _incomplete([], names, f"checked findings changed in {', '.join(names)} ({hint})", root)
    print(f"CHANGED: a checked finding of {', '.join(names)} differs from the committed notebook; {hint}", flush=True)
    return 1


def _sanitize(text: str) -> str:
    """``text`` with notebooks/sanitize.cfg's substitutions, as nbval compares it."""
    import configparser
    import re

    cfg = configparser.ConfigParser()
    cfg.read(paths.NOTEBOOKS / "sanitize.cfg")
    for section in cfg.sections():
        text = re.sub(cfg[section]["regex"], cfg[section]["replace"], text)
    return text


def checked_differences(src: Path, executed: Path) -> list[tuple]:
    """The checked cells of ``src`` whose text in the executed copy differs from what ``src`` records.

    Parameters
    ----------
    src : Path
        The committed (source) notebook, with its checked cells' recorded outputs.
    executed : Path
        A run of it.

    Returns
    -------
    list of (notebook, cell number, the cell's first line, recorded text, printed text)
        The cell number counts code cells from 1, as nbval's ``Cell`` items (from 0) plus one.
    """
    import nbformat

    def texts(nb):
        code = [c for c in nb.cells if c.cell_type == "code"]
        return {i: (c.source, _sanitize("".join(o.get("text", "") for o in c.get("outputs", [])
                                                if o.get("output_type") == "stream")))
                for i, c in enumerate(code, 1) if CHECK in c.source}
    want = texts(nbformat.read(src, as_version=4))
    got = texts(nbformat.read(executed, as_version=4))
    out = []
    for i, (source, text) in want.items():
        printed = got.get(i, (source, None))[1]
        if printed != text:
            first = next((ln for ln in source.splitlines() if ln.strip() and CHECK not in ln), "").strip()[:80]
            out.append((src.stem, i, first, text, printed))
    return out


def _finish(stage: Path, ran: list[str], names: list[str], times: dict, jobs: int, root: Path = paths.ROOT) -> None:
    """Merge the notebooks' stages, stage the summary and the batch's wall times beside them, move it all into ``root``."""

    whole = stage / "all"
    for name in ran:
        for f in sorted((stage / name).rglob("*")):
            if f.is_file():
                target = whole / f.relative_to(stage / name)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(f, target)
    try:  # the notebooks reused keep the wall times of the run that made their outputs
        walls = json.loads(paths.timings_file("reproduce", root).read_text()).get("wall_seconds", {})
    except (OSError, ValueError, AttributeError):
        walls = {}
    walls = {n: w for n, w in walls.items() if n in names} | {n: times[n] for n in ran}
    atomic_write(paths.timings_file("reproduce", whole), json.dumps(
        {"date": datetime.datetime.now().isoformat(timespec="seconds"), "jobs": jobs,
         "wall_seconds": dict(sorted(walls.items()))}, indent=1) + "\n")
    # the summary covers every current notebook's results file once this batch is in place
    current = current_notebooks()
    files = {p.name: p for p in sorted((root / "results").glob("*.json")) if p.stem in current}
    files.update({p.name: p for p in sorted((whole / "results").glob("*.json"))})
    atomic_write(paths.summary_file(whole), summary_text([files[k] for k in sorted(files)]))
    stale = _stale_outputs(ran, whole, root, current)
    move_tree(whole, root)
    for f in stale:  # outputs a notebook's last run no longer makes, or of a notebook that is gone
        f.unlink(missing_ok=True)


def current_notebooks() -> set:
    """The stems of the notebooks the reproduction holds: every ``notebooks/*.ipynb``.

    Returns
    -------
    set of str
        A results file or a manifest of any other name is a notebook's that is gone.
    """
    return {p.stem for p in paths.NOTEBOOKS.glob("*.ipynb")}


def _stale_outputs(ran: list[str], whole: Path, root: Path, current: set) -> list[Path]:
    """Files in ``root`` that ``figures/`` and ``results/`` must not keep once the batch ``whole`` is in place.

    A notebook that ran replaces its earlier outputs: whatever its last manifest lists that this run did not
    make (a figure renamed in code) goes. A notebook that is gone takes its outputs and manifest with it.
    """
    out = []
    for m in sorted((root / "build" / "notebooks").glob("*.key.json")):
        stem = m.name[:-len(".key.json")]
        old = executions.read_manifest(stem, root)
        if old is None or (stem in current and stem not in ran):
            continue
        made = set() if stem not in current else set((executions.read_manifest(stem, whole) or {}).get("outputs", {}))
        out += [root / rel for rel in old["outputs"] if rel not in made and not (whole / rel).exists()]
        if stem not in current:
            out.append(m)
    return out


def full_parameters(notebook: str, overrides: dict) -> dict:
    """A notebook's defaults with ``overrides`` applied: what its run records and hashes."""
    p = paths.notebook_defaults(notebook)
    unknown = set(overrides) - set(p)
    if unknown:
        raise SystemExit(f"{notebook}: {sorted(unknown)} are not parameters of its parameters cell")
    p.update(overrides)
    return p


def parameters_not_honoured(notebook: str, where: Path, wanted: dict) -> list[str]:
    """Each of ``wanted`` that the run's results under ``where`` do not record as given (empty: all are).

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    where : Path
        The run's root (its ``results/<notebook>.json``).
    wanted : dict
        The parameters the run was given.
    """
    got = read_results(notebook, where)["results"].get("parameters", {})
    # where a run executed (paths.EXECUTION_KNOBS) is deliberately not recorded: nothing to compare
    return [f"{k}={v!r} (results say {got.get(k)!r})" for k, v in wanted.items()
            if k not in paths.EXECUTION_KNOBS and got.get(k) != v]


def param_run(notebook) -> tuple[float, Path]:
    """Run one notebook with its non-default test set; check the set reached its results.

    Parameters
    ----------
    notebook : str or Path
        The source notebook.

    Returns
    -------
    seconds : float
        Wall time.
    where : Path
        Its run directory, ``build/runs/<notebook>-<hash>/``.

    Raises
    ------
    NotebookFailed
        The run failed, or a parameter is not what its results record.
    """

    src = Path(notebook).resolve()
    p = test_parameters(src, json.loads(TEST_PARAMETERS_FILE.read_text()))
    where = paths.run_dir(src.stem, full_parameters(src.stem, p))
    seconds = execute(src, paths.BUILD / "params-run" / src.name, p)
    wrong = parameters_not_honoured(src.stem, where, p)
    if wrong:
        raise NotebookFailed(f"{src.name}: parameters not honoured: {', '.join(wrong)}")
    return seconds, where


def params(notebooks: list[str], jobs: int | None = None) -> int:
    """Run each notebook once with its non-default test set (:func:`param_run`), ``jobs`` at a time.

    The runs are non-default, so they write under ``build/runs/<notebook>-<hash>/`` and leave
    ``figures/`` and ``results/`` alone (checked). Every run finishes; each failure is reported.
    """
    import concurrent.futures as cf

    jobs = jobs or environment_knobs()["jobs"] or os.cpu_count() or 1
    before = reproduction_snapshot()
    srcs = [Path(nb).resolve() for nb in notebooks]  # here, not in the threads: papermill changes directory
    saved = os.environ.pop("STEWART_OUTPUT_DIR", None)  # once for every kernel: a run's own env is per process
    failed = 0
    try:
        with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(param_run, src): src for src in srcs}
            for f in cf.as_completed(futures):
                try:
                    seconds, where = f.result()
                except NotebookFailed as exc:
                    print(exc, file=sys.stderr)
                    failed += 1
                    continue
                print(f"{futures[f].name:32s} {seconds:7.1f} s (wall)  parameters honoured, outputs in "
                      f"{where.relative_to(paths.ROOT)}", flush=True)
    finally:
        if saved is not None:
            os.environ["STEWART_OUTPUT_DIR"] = saved
    if reproduction_snapshot() != before:
        raise SystemExit("a non-default run changed figures/ or results/")
    return 1 if failed else 0


def reproduction_snapshot() -> dict:
    """``figures/`` and ``results/`` byte for byte (path -> bytes): what a non-default run must leave as it was."""
    return {str(f): f.read_bytes() for d in (paths.FIGURES, paths.RESULTS) for f in sorted(d.glob("*")) if f.is_file()}


#: The notebook metadata a committed notebook keeps: the kernel every notebook opens with, no versions.
KERNELSPEC = {"display_name": "Python (stewart)", "language": "python", "name": KERNEL}


def strip_notebook(nb, recorded: dict | None = None) -> None:
    """Make ``nb`` what is committed: no outputs but the checked numbers, no machine or session metadata.

    Outputs go, but those of NBVAL_CHECK_OUTPUT cells, which keep their text and the execution
    count of a fresh top-to-bottom run (the cell's ordinal among the code cells). Cell metadata keeps
    its tags only; the notebook keeps its kernelspec (always ``stewart``), ``language_info.name``
    and its ``stewart`` settings. What JupyterLab adds (counts, images, widget state, ``scrolled``,
    ``collapsed``, ``trusted``, the kernel's version) is dropped.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        Changed in place.
    recorded : dict, optional
        ``{cell source: outputs}`` of the checked cells as recorded (by :func:`record`): used in
        place of ``nb``'s own outputs for those cells, so exploring in JupyterLab cannot change
        the numbers nbval checks. None keeps ``nb``'s outputs.
    """
    ordinal = 0
    for cell in nb.cells:
        tags = cell.metadata.get("tags")
        cell.metadata = {"tags": tags} if tags else {}
        if cell.cell_type != "code":
            cell.pop("outputs", None)
            cell.pop("execution_count", None)
            continue
        ordinal += 1
        if CHECK in cell.source:
            if recorded is not None and cell.source in recorded:
                cell.outputs = recorded[cell.source]
            # nbval compares every output of a checked cell: only printed text belongs there
            kinds = {o.get("output_type") for o in cell.outputs} - {"stream"}
            if kinds:
                raise ValueError(f"a {CHECK} cell has {sorted(kinds)} outputs; print its numbers and move "
                                 f"figures and tables to another cell:\n{cell.source}")
            # nbval treats a cell without an execution count as unrun: keep one, the fresh run's
            cell.execution_count = ordinal if cell.outputs else None
        else:
            cell.execution_count = None
            cell.outputs = []
    own = nb.metadata.get("stewart")
    nb.metadata = {"kernelspec": dict(KERNELSPEC), "language_info": {"name": "python"}}
    if own:
        nb.metadata["stewart"] = own
    nb.nbformat, nb.nbformat_minor = 4, 5


def strip(notebooks: list[str]) -> int:
    """``make strip``: strip each notebook in place, keeping its checked outputs."""
    import nbformat

    for f in notebooks:
        nb = nbformat.read(f, as_version=4)
        strip_notebook(nb)
        nbformat.write(nb, f)
    return 0


def _checked_outputs(text: str) -> dict:
    import nbformat

    nb = nbformat.reads(text, as_version=4)
    return {c.source: c.outputs for c in nb.cells if c.cell_type == "code" and CHECK in c.source}


def clean_filter(argv: list[str]) -> int:
    """Git's clean filter for ``notebooks/*.ipynb`` (installed by the set-up): stdin to stdout, stripped.

    The checked cells keep the outputs staged in git's index (``git show :<path>``), so whatever a
    person runs in JupyterLab, the committed notebook stays the clean, nbval-checked one. Only
    :func:`record` (``make record``), which sets ``STEWART_RECORD=1`` and stages what it recorded,
    changes those outputs. A file git does not know yet keeps its own.
    """
    import subprocess

    import nbformat

    text = sys.stdin.read()
    nb = nbformat.reads(text, as_version=4)
    recorded = None
    if argv and os.environ.get("STEWART_RECORD") != "1":
        staged = subprocess.run(["git", "show", f":{argv[0]}"], capture_output=True, text=True)
        if staged.returncode == 0:
            recorded = _checked_outputs(staged.stdout)
    strip_notebook(nb, recorded)
    sys.stdout.write(nbformat.writes(nb) + "\n")
    return 0


def _recorded_run(src: Path) -> Path | None:
    """An executed copy of ``src`` from a run of its current execution key: the changed copy a
    reproduction kept (``<name>.changed.ipynb``), else the one in place; None when neither matches."""
    key = executions.execution_key(src)
    out = paths.BUILD / "notebooks"
    for copy, manifest in ((out / f"{src.stem}.changed.ipynb", out / f"{src.stem}.changed.key.json"),
                           (out / src.name, executions.manifest_file(src.stem))):
        try:
            if copy.exists() and json.loads(manifest.read_text()).get("key") == key:
                return copy
        except (OSError, ValueError):
            continue
    return None


def record(notebooks: list[str]) -> int:
    """Record each source notebook's checked numbers, strip it and stage it.

    The numbers come from a run of the notebook's current execution key when there is one (the copy
    a reproduction kept because a checked finding changed, or the executed copy in place): nothing
    is computed twice. Otherwise the notebook is executed in place. Staging (``git add``, with
    ``STEWART_RECORD=1`` so the clean filter takes the new numbers) is how a recorded number enters
    the repository; exploring in JupyterLab never does.

    Parameters
    ----------
    notebooks : list of str
        Source notebooks.

    Returns
    -------
    int
        The exit status.
    """
    import subprocess

    import nbformat
    from nbclient import NotebookClient

    for f in notebooks:
        nb = nbformat.read(f, as_version=4)
        t0 = time.perf_counter()
        run = _recorded_run(Path(f).resolve())
        if run is not None:
            ran = [c for c in nbformat.read(run, as_version=4).cells if c.cell_type == "code"]
            for cell, done in zip([c for c in nb.cells if c.cell_type == "code"], ran):
                cell.outputs = done.outputs if CHECK in cell.source else []
            how = f"from {_shown(run)} (a run of its current code, stewart/, lock and kernel: not run again)"
        else:
            NotebookClient(nb, kernel_name=KERNEL, timeout=3600, kernel_manager_class=kernel_manager_class(),
                           resources={"metadata": {"path": str(paths.NOTEBOOKS)}}).execute()
            how = "by running it"
        strip_notebook(nb)
        nbformat.write(nb, f)
        print(f"recorded {f} {how} in {time.perf_counter() - t0:.1f} s")
    if (paths.ROOT / ".git").exists():
        subprocess.run(["git", "add", "--", *notebooks], cwd=paths.ROOT, check=True,
                       env=dict(os.environ, STEWART_RECORD="1"))
        print("staged (git add):", " ".join(notebooks))
    return 0


COMMANDS = {"reproduce": reproduce, "params": params, "record": record, "strip": strip,
            "clean-filter": clean_filter}


def parser():
    """The command line of ``python -m stewart.reproduction.pipeline``: one subcommand per batch, each with ``--help``.

    Returns
    -------
    argparse.ArgumentParser
    """
    import argparse

    top = argparse.ArgumentParser(prog="python -m stewart.reproduction.pipeline", description=__doc__.split("\n\n")[0],
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    helps = {"reproduce": "run every notebook with its defaults; move figures/, results/ and the summary into place "
                          "only if all succeed (make reproduce)",
             "params": "run each notebook once with its non-default test set, outputs under build/runs/ (make params)",
             "record": "execute the source notebooks in place, strip and stage them (make record)",
             "strip": "strip outputs and metadata from notebooks in place, keeping the checked numbers (make strip)"}
    for name, text in helps.items():
        cmd = sub.add_parser(name, help=text, description=text)
        cmd.add_argument("notebooks", nargs="+", metavar="NOTEBOOK", help="a notebook file (.ipynb)")
        if name == "reproduce":
            cmd.add_argument("--force", action="store_true", help="run every notebook, even those whose execution "
                             "key (code, stewart/, lock, kernel) matches the outputs in place")
    cmd = sub.add_parser("clean-filter", help="git's clean filter for notebooks: a notebook on stdin, stripped on stdout",
                         description="git's clean filter for notebooks: a notebook on stdin, stripped on stdout")
    cmd.add_argument("path", nargs="?", help="the notebook's path in the repository (git passes %%f)")
    return top


def main(argv: list[str]) -> int:
    """Run the subcommand of ``argv`` (see :func:`parser`); ``--help`` prints and exits before any work.

    Parameters
    ----------
    argv : list of str
        The arguments after the program name.

    Returns
    -------
    int
        The exit status.
    """
    args = parser().parse_args(argv)
    try:
        if args.command != "clean-filter":
            paths.check_root(f"make {args.command}'s outputs")
        return _command(args)
    except (ValueError, RuntimeError) as exc:  # a bad knob, a damaged notebook, no root: one line, no traceback
        print(f"python -m stewart.reproduction.pipeline {args.command}: {exc}", file=sys.stderr)
        return 2


def _command(args) -> int:
    if args.command == "clean-filter":
        return clean_filter([args.path] if args.path else [])
    bad = [nb for nb in args.notebooks if not nb.endswith(".ipynb") or not Path(nb).is_file()]
    if bad:
        raise SystemExit(f"python -m stewart.reproduction.pipeline {args.command}: not a notebook file: {', '.join(bad)}")
    if args.command == "reproduce":
        return reproduce(args.notebooks, force=args.force)
    return COMMANDS[args.command](args.notebooks)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
