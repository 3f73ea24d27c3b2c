"""What a notebook's default run depends on, and the record of the run that produced what is on disk.

A notebook's execution is keyed (:func:`execution_key`) by everything that can change what it
computes: its code cells (its parameters cell, so its defaults, among them), every file under
``stewart/``, ``environment.lock`` and the kernel that runs it (its name, its Python, the machine).
When ``make reproduce`` runs a notebook it records, beside the executed copy, a manifest
``build/notebooks/<notebook>.key.json``: the key and the sha256 of every file the run left
(``results/<notebook>.json``, its figures, the executed copy). A later ``make reproduce`` reuses a
notebook whose key is the same and whose files are still those bytes (:func:`reusable`), and
``make report`` calls a notebook stale by the same test, so neither is ever fooled by a file's
modification time: an edit of ``stewart/falsify/claims.py`` or of the lock changes every key, a notebook
edited and saved back unchanged changes none.
"""
from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import nbformat

from .. import paths

__all__ = ["KEY_VERSION", "PACKAGE", "source_files", "source_digest", "execution_key", "read_notebook", "manifest_file",
           "write_manifest", "read_manifest", "reusable"]

#: Bumped when what a key covers changes, so that no older manifest matches (2: the cells' tags, the package
#: wherever it is installed).
KEY_VERSION = 2


#: The package the kernels import: wherever it lives (a checkout, or an installed wheel's site-packages).
PACKAGE = Path(__file__).resolve().parent.parent


def source_files(root: Path = paths.ROOT) -> list[Path]:
    """Every file a notebook's run depends on besides the notebook: the package (no caches) and the lock.

    The package is the one this process imports, wherever it lives: with ``STEWART_ROOT`` set, an installed
    wheel's ``site-packages/stewart``, not ``<root>/stewart`` (which need not exist).

    Parameters
    ----------
    root : Path
        The repository (its ``environment.lock``).

    Returns
    -------
    list of Path
        Sorted, the package's first.
    """
    pkg = sorted(f for f in PACKAGE.rglob("*") if f.is_file() and "__pycache__" not in f.parts)
    return pkg + [root / "environment.lock"]


def _shown(f: Path, root: Path) -> str:
    """A source file's name in the key: relative to the package's parent or the root, whichever holds it."""
    for base in (PACKAGE.parent, root):
        try:
            return str(f.relative_to(base))
        except ValueError:
            continue
    return str(f)


def source_digest(root: Path = paths.ROOT) -> str:
    """The sha256 of every source file (:func:`source_files`), names and bytes, as they are on disk now.

    A run records it when its kernel starts and when it commits (:func:`stewart.reproduction.results.Run.commit`), and
    ``make reproduce`` refuses a run whose sources changed under it (:func:`stewart.reproduction.pipeline.reproduce`).

    Parameters
    ----------
    root : Path
        The repository.

    Returns
    -------
    str
        Hex digest.
    """
    h = hashlib.sha256()
    for f in source_files(root):
        h.update(_shown(f, root).encode() + b"\0" + (f.read_bytes() if f.exists() else b"") + b"\0")
    return h.hexdigest()


def _kernel() -> dict:
    """The kernel's identity: its name, its Python (this interpreter: the kernel is this venv's) and the machine."""
    return {"name": "stewart", "python": sys.version, "executable": str(Path(sys.executable).parent),
            "machine": platform.machine(), "processor": _cpu()}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def execution_key(src: Path, root: Path = paths.ROOT) -> str:
    """The sha256 of everything notebook ``src``'s default run depends on (module docstring).

    Parameters
    ----------
    src : Path
        The source notebook.
    root : Path
        The repository.

    Returns
    -------
    str
        Hex digest.
    """
    nb = read_notebook(src)
    h = hashlib.sha256(f"stewart execution key {KEY_VERSION}\n".encode())
    # the code and what execution obeys of each cell (its tags: skip-execution, raises-exception, parameters)
    h.update(json.dumps([[c.source, sorted(c.metadata.get("tags", []))] for c in nb.cells if c.cell_type == "code"]).encode())
    h.update(json.dumps(_kernel(), sort_keys=True).encode())
    h.update(source_digest(root).encode())
    return h.hexdigest()


def read_notebook(src: Path):
    """The notebook ``src``, or a ``ValueError`` that names it and says what is wrong (one line, no traceback chain).

    Parameters
    ----------
    src : Path
        A notebook file.

    Returns
    -------
    nbformat.NotebookNode
        The notebook (version 4).

    Raises
    ------
    ValueError
        ``src`` is not a readable notebook (a merge conflict's markers, truncated JSON, not a notebook).
    """
    try:
        return nbformat.read(src, as_version=4)
    except OSError as exc:
        raise ValueError(f"{src}: cannot be read ({exc.strerror or exc})") from None
    except Exception as exc:  # nbformat's NotJSONError, a schema error, a decoding error
        text = src.read_text(errors="replace")
        why = ("it holds merge-conflict markers (<<<<<<<): resolve the conflict" if "\n<<<<<<< " in "\n" + text
               else f"it is not a notebook's JSON ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})")
        raise ValueError(f"{src}: {why}") from None


def manifest_file(stem: str, root: Path = paths.ROOT) -> Path:
    """``<root>/build/notebooks/<stem>.key.json``.

    Parameters
    ----------
    stem : str
        The notebook's name without ``.ipynb``.
    root : Path
        The reproduction's root.

    Returns
    -------
    Path
        The manifest's path (whether or not it exists).
    """
    return root / "build" / "notebooks" / f"{stem}.key.json"


def _sha(f: Path) -> str:
    return hashlib.sha256(f.read_bytes()).hexdigest()


def write_manifest(stem: str, key: str, stage: Path, files: list[str]) -> Path:
    """Record, under the staged run ``stage``, the key and the sha256 of each of its ``files``.

    Parameters
    ----------
    stem : str
        The notebook.
    key : str
        Its :func:`execution_key`.
    stage : Path
        The root its outputs are staged under (``figures/``, ``results/``, ``build/notebooks/``).
    files : list of str
        Their paths relative to ``stage`` (the same relative to the reproduction's root once moved).

    Returns
    -------
    Path
        The staged manifest.
    """
    out = {"notebook": stem, "key": key, "outputs": {rel: _sha(stage / rel) for rel in sorted(files)}}
    return paths.atomic_write(manifest_file(stem, stage), json.dumps(out, indent=1, sort_keys=True) + "\n")


def read_manifest(stem: str, root: Path = paths.ROOT) -> dict | None:
    """The manifest of notebook ``stem`` under ``root``, or None (missing or unreadable).

    Parameters
    ----------
    stem : str
        The notebook.
    root : Path
        The reproduction's root.

    Returns
    -------
    dict or None
        ``notebook``, ``key`` and ``outputs`` (relative path -> sha256).
    """
    try:
        data = json.loads(manifest_file(stem, root).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("outputs"), dict) else None


def reusable(src: Path, key: str, root: Path = paths.ROOT) -> bool:
    """Whether ``root`` holds ``src``'s outputs from a run of the same ``key``, every file as it was written.

    Parameters
    ----------
    src : Path
        The source notebook.
    key : str
        Its current :func:`execution_key`.
    root : Path
        The reproduction's root.

    Returns
    -------
    bool
        True when every recorded output is there, as recorded, from a run of ``key``.
    """
    m = read_manifest(src.stem, root)
    if m is None or m.get("key") != key or not m["outputs"]:
        return False
    return all((root / rel).is_file() and _sha(root / rel) == sha for rel, sha in m["outputs"].items())
