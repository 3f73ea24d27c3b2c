"""Every path the project reads or writes, absolute from the repository root, and where a run goes.

* ``figures/`` and ``results/`` hold the default reproduction and nothing else: a notebook run
  writes there only when its parameters are the defaults of its own parameters cell.
* A run with other parameters (papermill's ``-p``/``-y`` included) writes under
  ``build/runs/<notebook>-<hash of its parameters>/``.
* ``STEWART_OUTPUT_DIR`` sends any run elsewhere; a relative value is relative to the
  repository root, wherever the process runs.
* The root is the checkout the package lies in, or ``STEWART_ROOT``; a package installed outside a
  checkout (a wheel) without ``STEWART_ROOT`` refuses, by name, to write an output (:func:`check_root`)
  and keeps its compiled code in the user's cache directory.
* Outputs are staged on the destination's own filesystem (:func:`staging_root`: ``build/staging/``
  for the repository, ``<destination>/.staging/`` elsewhere), so the final moves are renames, and
  move into place only when the run completes (:class:`stewart.reproduction.results.Run`);
  ``STEWART_STAGE_DIR`` makes a default run commit into a batch's own staging instead, which
  ``make reproduce`` moves into place once every notebook succeeded.
* Wall times and dates are not reproduced numbers: they go to ``build/timings/`` (:func:`timings_file`),
  never into ``results/``, so two reproductions compare equal byte for byte.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import tempfile
from pathlib import Path

__all__ = ["ROOT", "INSTALLED", "check_root", "NOTEBOOKS", "BUILD", "CACHE", "RUNS", "STAGING", "FIGURES", "RESULTS", "REPORT",
           "SCREENSHOTS", "output_dir_from_env", "resolve", "notebook_defaults", "parameters_hash", "run_dir",
           "is_default", "destination", "check_writable", "check_destination", "staging_root", "summary_file",
           "incomplete_file", "timings_file", "TIMINGS", "atomic_write", "exclusive"]

#: The checkout this package lies in, when it does (its notebooks beside it): an editable install.
_CHECKOUT = Path(__file__).resolve().parent.parent
#: Whether the package runs outside a checkout (a wheel installed into site-packages).
INSTALLED = bool({"site-packages", "dist-packages"} & set(_CHECKOUT.parts)) or not (_CHECKOUT / "notebooks").is_dir()
#: The root every output path is under: ``STEWART_ROOT`` when set, else the checkout. Installed outside a
#: checkout without ``STEWART_ROOT``, writing an output is refused by name (:func:`check_root`).
ROOT = Path(os.path.expanduser(os.environ["STEWART_ROOT"])).resolve() if os.environ.get("STEWART_ROOT") else _CHECKOUT
NOTEBOOKS = ROOT / "notebooks"
BUILD = ROOT / "build"
#: Compiled and derived code (generated loops, the SymPy derivation): not an output, so an installed package
#: without a root keeps it in the user's cache directory instead.
CACHE = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "stewart"
         if INSTALLED and not os.environ.get("STEWART_ROOT") else BUILD / "cache")
RUNS = BUILD / "runs"
STAGING = BUILD / "staging"
FIGURES = ROOT / "figures"
RESULTS = ROOT / "results"
REPORT = BUILD / "report"
SCREENSHOTS = BUILD / "screenshots"
TIMINGS = BUILD / "timings"


def resolve(path) -> Path:
    """An absolute path: a relative one is taken relative to the repository root.

    Parameters
    ----------
    path : str or Path
        A path, absolute or relative to the repository root.

    Returns
    -------
    Path
        Absolute, resolved.
    """
    p = Path(os.path.expanduser(str(path)))
    return (p if p.is_absolute() else ROOT / p).resolve()


def output_dir_from_env() -> Path | None:
    """``STEWART_OUTPUT_DIR`` as an absolute path, or None.

    Returns
    -------
    Path or None
        Absolute.
    """
    env = os.environ.get("STEWART_OUTPUT_DIR")
    return resolve(env) if env else None


def notebook_defaults(notebook: str) -> dict:
    """The parameters cell (papermill tag) of ``notebooks/<notebook>.ipynb``, evaluated: name -> value.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.

    Returns
    -------
    dict
        Each knob's default.
    """
    nb = json.loads((NOTEBOOKS / f"{notebook}.ipynb").read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code" and "parameters" in cell.get("metadata", {}).get("tags", []):
            ns: dict = {}
            exec("".join(cell["source"]), {}, ns)  # our own notebook's literal assignments
            return {k: v for k, v in ns.items() if not k.startswith("_")}
    raise ValueError(f"notebooks/{notebook}.ipynb has no cell tagged 'parameters'")


#: Knobs that say where a run executes, not what it computes (the same numbers whatever their value):
#: they never make a run non-default, nor enter its hash or its results file.
EXECUTION_KNOBS = ("scheduler",)


def _canonical(parameters: dict) -> str:
    def plain(v):
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return v
        if isinstance(v, (int, float)):
            return float(v)  # 1 and 1.0 are the same knob value
        return str(v)
    return json.dumps({k: plain(v) for k, v in parameters.items() if k not in EXECUTION_KNOBS}, sort_keys=True)


def parameters_hash(parameters: dict) -> str:
    """Short hash of a parameter set (canonical JSON; 1 and 1.0 hash alike).

    Parameters
    ----------
    parameters : dict
        A parameter set.

    Returns
    -------
    str
        Ten hex digits.
    """
    return hashlib.sha256(_canonical(parameters).encode()).hexdigest()[:10]


def run_dir(notebook: str, parameters: dict) -> Path:
    """``build/runs/<notebook>-<hash>``: where a run with non-default parameters writes.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's full parameter set.

    Returns
    -------
    Path
        Under build/runs/.
    """
    return RUNS / f"{notebook}-{parameters_hash(parameters)}"


def is_default(notebook: str, parameters: dict) -> bool:
    """Whether ``parameters`` are exactly the defaults of the notebook's parameters cell.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's full parameter set.

    Returns
    -------
    bool
        True for the defaults, 1 and 1.0 alike.
    """
    return _canonical(parameters) == _canonical(notebook_defaults(notebook))


def destination(notebook: str, parameters: dict) -> tuple[Path, bool]:
    """Where a run's ``figures/`` and ``results/`` go, and whether it is the default reproduction.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's full parameter set.

    Returns
    -------
    (Path, bool)
        The root of its figures/ and results/, and whether it is the default run.
    """
    check_root(f"the run of {notebook}")
    explicit = output_dir_from_env()
    default = is_default(notebook, parameters)
    if explicit is not None:
        return explicit, default
    if default:
        stage = os.environ.get("STEWART_STAGE_DIR")
        return (resolve(stage) if stage else ROOT), True
    return run_dir(notebook, parameters), False


def check_root(what: str = "an output") -> Path:
    """The root outputs go under; refused, by name, for a package installed outside a checkout without one.

    Parameters
    ----------
    what : str
        What is about to be written, for the message.

    Returns
    -------
    Path
        :data:`ROOT`.

    Raises
    ------
    RuntimeError
        Installed outside a checkout (a wheel) and ``STEWART_ROOT`` unset: its outputs would land in
        site-packages.
    """
    if INSTALLED and not os.environ.get("STEWART_ROOT"):
        raise RuntimeError(f"stewart is installed outside a checkout ({_CHECKOUT}), so {what} has no root to go "
                           "under: set STEWART_ROOT=<directory> (figures/, results/ and build/ go there), or run "
                           "from a clone of the repository")
    return ROOT


def check_writable(directory: Path) -> Path:
    """Create ``directory`` and prove it writable, before any work (``PermissionError`` naming it).

    Parameters
    ----------
    directory : Path
        The directory (created if missing).

    Returns
    -------
    Path
        The directory.
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory):
            pass
    except OSError as exc:
        raise PermissionError(f"output directory {directory} is not writable: {exc.strerror or exc}") from None
    return directory


def check_destination(root: Path) -> Path:
    """Prove both halves of a destination writable, ``figures/`` and ``results/``, before any work.

    A run commits into both: checking only the root would let the figures move and the results fail.

    Parameters
    ----------
    root : Path
        The directory that receives ``figures/`` and ``results/``.

    Returns
    -------
    Path
        The root.
    """
    for sub in ("figures", "results"):
        check_writable(root / sub)
    return root


def staging_root(root: Path) -> Path:
    """Where a run bound for ``root`` stages its files: on ``root``'s filesystem, so committing renames.

    ``build/staging`` for the repository itself; ``<root>/.staging`` for any other destination (a run
    directory, ``STEWART_OUTPUT_DIR`` on a tmpfs, a batch's stage), which a rename into ``root``
    never crosses a device from.

    Parameters
    ----------
    root : Path
        The destination.

    Returns
    -------
    Path
        The staging directory on the destination's filesystem.
    """
    return STAGING if Path(root).resolve() == ROOT else Path(root) / ".staging"


def timings_file(name: str, root: Path = ROOT) -> Path:
    """``<root>/build/timings/<name>.json``: a run's wall times (not part of the reproduction).

    Parameters
    ----------
    name : str
        A notebook's stem, or ``reproduce`` for the batch.
    root : Path
        The reproduction's (or a run's) root.

    Returns
    -------
    Path
        Whether or not it exists.
    """
    return root / "build" / "timings" / f"{name}.json"


# summary_file and incomplete_file have the same shape (one file under <root>/results): kept as two
# named functions so that every caller says which file it means.
def summary_file(root: Path = ROOT) -> Path:
    """``<root>/results/summary.md``.

    Parameters
    ----------
    root : Path
        The reproduction's root.

    Returns
    -------
    Path
        Whether or not it exists.
    """
    return root / "results" / "summary.md"


def incomplete_file(root: Path = ROOT) -> Path:
    """``<root>/results/INCOMPLETE``: what a partial ``make reproduce`` did not reproduce.

    Parameters
    ----------
    root : Path
        The reproduction's root.

    Returns
    -------
    Path
        Whether or not it exists.
    """
    return root / "results" / "INCOMPLETE"


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it, racing other threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


@contextlib.contextmanager
def exclusive(lock: Path):
    """Hold an exclusive lock on the file ``lock`` for the ``with`` block: work done once per machine.

    Pytest's workers and the notebooks' kernels start at once and would each do the same cold work
    (compile a generated loop, derive the model in SymPy). The first process takes the lock and does
    it; every other waits, then finds the result written and reads it. The lock is released when the
    block ends, also on an error. Where the lock file cannot be created (a read-only cache), the
    block runs unlocked, each process doing the work, as it would without this.

    Parameters
    ----------
    lock : Path
        The lock file, beside what it guards (created, with its directory, when missing).

    Yields
    ------
    bool
        Whether the lock is held.
    """
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        f = open(lock, "a")
    except OSError:
        f = None
    if f is None:
        yield False
        return
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released when the file closes
        yield True


def atomic_write(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same directory and ``os.replace``:
    a reader sees the old file or the new one, never a part.

    The file gets the usual mode (0644 under umask 022), not the 0600 of a temporary file.

    Parameters
    ----------
    path : Path
        The file.
    text : str
        Its whole content.

    Returns
    -------
    Path
        The file, written.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
