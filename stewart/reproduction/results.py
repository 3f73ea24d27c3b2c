"""A notebook run's outputs (staged, then committed), its JSON results and the summary table."""
from __future__ import annotations

import ast
import dataclasses
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import paths
from ..paths import atomic_write
from ..records import Record

__all__ = ["Record", "Claim", "Run", "start", "atomic_write", "move_tree", "results_json", "read_results",
           "summary_table", "summary_text", "write_summary", "markdown_table", "FIGURE_METADATA", "CheckFailed",
           "require", "injected_parameters", "CLAIM_FIELDS", "ERRATUM_FIELDS", "schema_errors"]


@dataclass(frozen=True)
class Claim:
    """One checked claim of the paper.

    Parameters
    ----------
    claim : str
        What the paper says, in our words, with the equation or figure.
    paper : float
        The paper's value.
    reproduced : float
        The value this project measures or derives.
    unit : str
        Its unit ("s"; empty when it has none).
    rtol : float
        Relative tolerance for the verdict "reproduced". For order-of-magnitude claims
        (``log=True``) the tolerance is on log10 of the ratio.
    log : bool
        Compare orders of magnitude instead of values.
    """

    claim: str
    paper: float
    reproduced: float
    unit: str = ""
    rtol: float = 0.01
    log: bool = False

    @property
    def ratio(self) -> float:
        """The reproduced value over the paper's (inf where the paper's is 0 and ours is not)."""
        if self.paper == 0:
            return math.inf if self.reproduced != 0 else 1.0
        return self.reproduced / self.paper + 0.0  # no '-0' ratios

    @property
    def verdict(self) -> str:
        """The verdict: "reproduced" within ``rtol`` (of the ratio, or of its log10 with ``log``), else "differs"."""
        r = self.ratio
        if not math.isfinite(r) or r <= 0:
            return f"differs (ratio {r:.3g})"
        ok = abs(math.log10(r)) <= self.rtol if self.log else abs(r - 1.0) <= self.rtol
        return "reproduced" if ok else f"differs (ratio {r:.3g})"

    def as_dict(self) -> dict:
        """The claim as a results file holds it (:data:`CLAIM_FIELDS`).

        Returns
        -------
        dict
            Its fields, ratio and verdict.
        """
        return {"claim": self.claim, "paper": self.paper, "reproduced": self.reproduced,
                "unit": self.unit, "rtol": self.rtol, "log": self.log, "ratio": self.ratio,
                "verdict": self.verdict}


def _clean(obj):
    if hasattr(obj, "as_dict") and callable(obj.as_dict):
        return _clean(obj.as_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _clean(dataclasses.asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def results_json(notebook: str, data: dict, claims=(), errata=()) -> str:
    """The results file's text (sorted keys, so runs are byte-comparable).

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    data : dict
        Every number the notebook reports.
    claims : sequence of Claim
        The paper's claims it checks.
    errata : sequence of Erratum
        Where the paper's printed equations or numbers disagree.

    Returns
    -------
    str
        JSON, ending in a newline.
    """
    payload = {"notebook": notebook, "claims": [_clean(c) for c in claims],
               "errata": [e.as_dict() for e in errata], "results": _clean(data)}
    return json.dumps(payload, indent=1, sort_keys=True) + "\n"


#: A number in a results file: a JSON number, or the string a non-finite float becomes (:func:`_clean`).
_NON_FINITE = ("inf", "-inf", "nan")
_TYPES = {"str": (str,), "float": (int, float), "bool": (bool,)}
#: The fields of a claim in a results file and their JSON types: the :class:`Claim` fields, then what
#: :meth:`Claim.as_dict` derives (the ratio, the verdict).
CLAIM_FIELDS = {**{f.name: f.type for f in dataclasses.fields(Claim)}, "ratio": "float", "verdict": "str"}
#: The fields of an erratum in a results file (:class:`stewart.errata.Erratum`), all text.
ERRATUM_FIELDS = ("where", "printed", "correct", "note")


def _typed(value, kind: str) -> bool:
    if kind == "float":
        return (isinstance(value, (int, float)) and not isinstance(value, bool)) or value in _NON_FINITE
    return isinstance(value, _TYPES[kind])


def schema_errors(data, notebook: str) -> list[str]:
    """What in a results file's content breaks the one schema of :func:`results_json` (empty: nothing).

    ``{"notebook": <its stem>, "claims": [claim, ...], "errata": [erratum, ...], "results": {...}}``,
    each claim with exactly the :data:`CLAIM_FIELDS` of their types, each erratum the
    :data:`ERRATUM_FIELDS`, as text.

    Parameters
    ----------
    data : object
        The parsed JSON.
    notebook : str
        The notebook the file belongs to.

    Returns
    -------
    list of str
        One line per problem, naming the field.
    """
    if not isinstance(data, dict) or data.get("notebook") != notebook:
        return [f"is not {notebook}'s results file (no \"notebook\": {notebook!r})"]
    out = [f"{key!r} is not {kind}" for key, kind in (("claims", "a list"), ("errata", "a list"), ("results", "an object"))
           if not isinstance(data.get(key), list if kind == "a list" else dict)]
    for i, c in enumerate(data.get("claims") if isinstance(data.get("claims"), list) else []):
        if not isinstance(c, dict) or set(c) != set(CLAIM_FIELDS):
            out.append(f"claims[{i}] must have the fields {sorted(CLAIM_FIELDS)}")
            continue
        out += [f"claims[{i}].{k} must be {'a number' if kind == 'float' else kind}, got {c[k]!r}"
                for k, kind in CLAIM_FIELDS.items() if not _typed(c[k], kind)]
    for i, e in enumerate(data.get("errata") if isinstance(data.get("errata"), list) else []):
        if not isinstance(e, dict) or set(e) != set(ERRATUM_FIELDS) or not all(isinstance(v, str) for v in e.values()):
            out.append(f"errata[{i}] must have the text fields {list(ERRATUM_FIELDS)}")
    return out


def move_tree(src: Path, dst: Path) -> list[Path]:
    """Move every file under ``src`` to the same place under ``dst``: all of them, or none.

    Each move is a rename (``src`` must be on ``dst``'s filesystem: :func:`stewart.paths.staging_root`);
    a file it replaces is first renamed aside. If any step fails or is interrupted, the files already
    moved go back to ``src`` and the replaced ones are restored, then the error is raised: the
    destination holds the old set or the new one, never a mix. ``*.json`` files move last, so a
    results file present means its figures are. ``src`` itself is left for the caller to remove.

    Parameters
    ----------
    src : Path
        The staged tree.
    dst : Path
        Its destination.

    Returns
    -------
    list of Path
        The files now under ``dst``.
    """
    # hidden top-level entries are the mechanism's own (.backup-*, a batch's runs' .staging)
    files = sorted(f for f in src.rglob("*") if f.is_file() and not f.relative_to(src).parts[0].startswith("."))
    files.sort(key=lambda f: f.suffix == ".json")
    backup = Path(tempfile.mkdtemp(dir=src, prefix=".backup-"))
    done: list[tuple[Path, Path, bool]] = []  # (staged, target, had an old file)
    try:
        for f in files:
            rel = f.relative_to(src)
            target = dst / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            old = target.exists()
            if old:
                (backup / rel).parent.mkdir(parents=True, exist_ok=True)
                os.replace(target, backup / rel)
            try:
                os.replace(f, target)
            except BaseException:
                if old:
                    os.replace(backup / rel, target)
                raise
            done.append((f, target, old))
    except BaseException:
        for f, target, old in reversed(done):
            os.replace(target, f)
            if old:
                os.replace(backup / f.relative_to(src), target)
        raise
    finally:
        shutil.rmtree(backup, ignore_errors=True)
    return [t for _, t, _ in done]


def injected_parameters() -> list[str] | None:
    """The names papermill injected into this kernel (its ``# Parameters`` cell), or None without one.

    Papermill only warns about a name the parameters cell lacks and runs on, so a misspelled knob
    (``-p Tt 5``) would give a default run; :class:`Run` refuses it by name instead. Read from the
    kernel's own input history: the injected cell is executed like any other.

    Returns
    -------
    list of str or None
        The names, in order.
    """
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover - IPython ships with every kernel of ours
        return None
    ip = get_ipython()
    if ip is None:
        return None
    for src in ip.history_manager.input_hist_raw:
        if src.startswith("# Parameters\n"):
            return [t.id for node in ast.parse(src).body if isinstance(node, ast.Assign)
                    for t in node.targets if isinstance(t, ast.Name)]
    return None


#: PNG and PDF metadata fixed, so figures are byte-reproducible.
FIGURE_METADATA = {"png": {"Software": None}, "pdf": {"Creator": None, "Producer": None, "CreationDate": None}}


class Run:
    """One notebook run's outputs: staged while it works, moved into place by :meth:`commit`.

    Created by :func:`start` in a notebook's first code cell, which decides the destination
    (:func:`stewart.paths.destination`) and proves it writable before any work. Figures and the
    results file are written into ``build/staging/``; a run that fails or is interrupted never
    reaches :meth:`commit`, so nothing it made lands in ``figures/`` or ``results/``.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's parameters, recorded in the results file.

    Attributes
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's parameters, recorded in the results file.
    default : bool
        Whether they are the notebook's defaults (the reproduction).
    destination : Path
        The directory that receives ``figures/`` and ``results/``.
    staging : Path
    """

    def __init__(self, notebook: str, parameters: dict):
        self.notebook = notebook
        # where it ran (paths.EXECUTION_KNOBS) is not what it computed: not in the results file
        self.parameters = {k: v for k, v in parameters.items() if k not in paths.EXECUTION_KNOBS}
        known = paths.notebook_defaults(notebook)
        unknown = sorted(set(injected_parameters() or ()) - set(known))
        if unknown:
            raise ValueError(f"{', '.join(unknown)}: not a parameter of notebooks/{notebook}.ipynb "
                             f"(its parameters cell has {', '.join(known)})")
        self.destination, self.default = paths.destination(notebook, self.parameters)
        paths.check_destination(self.destination)
        root = paths.staging_root(self.destination)
        root.mkdir(parents=True, exist_ok=True)
        _remove_abandoned(root, notebook)
        self.staging = Path(tempfile.mkdtemp(dir=root, prefix=f"{notebook}-{os.getpid()}-"))
        self.committed = False
        self.walls: dict[str, float] = {}

    def figure_path(self, name: str, ext: str) -> Path:
        """Where figure ``name`` lands once the run is committed.

        Parameters
        ----------
        name : str
            The figure's name.
        ext : str
            "png" or "pdf".

        Returns
        -------
        Path
            Under the destination's ``figures/``.
        """
        return self.staging / "figures" / f"{name}.{ext}"

    def savefig(self, fig, name: str) -> None:
        """Save ``fig`` as ``<name>.png`` and ``.pdf`` (fixed style and metadata) into the staging.

        Refused (:class:`stewart.plotting.IllegibleFigure`) when its tick labels collide or a series
        drawn as points holds a non-finite value (:func:`stewart.plotting.legibility_problems`).

        Returns nothing, so that a notebook cell ending with it shows the figure and no paths;
        :meth:`figure_path` names the files.

        Parameters
        ----------
        fig : matplotlib.figure.Figure
            The figure.
        name : str
            Its name (the files' stem).
        """
        from .. import plotting  # Matplotlib: imported when a figure is saved

        problems = plotting.legibility_problems(fig)
        if problems:  # every saved figure is checked, so nbval and make reproduce test them all
            raise plotting.IllegibleFigure(f"figure {name}: " + "; ".join(problems))
        for ext in ("png", "pdf"):
            f = self.figure_path(name, ext)
            f.parent.mkdir(parents=True, exist_ok=True)
            with plotting.style():
                fig.savefig(f, format=ext, metadata=FIGURE_METADATA[ext])

    def write(self, data: dict, claims=(), errata=()) -> Path:
        """Stage ``results/<notebook>.json``: every number, the claims for the summary, the errata.

        Parameters
        ----------
        data : dict
            Every number the notebook reports (its parameters are added).
        claims : sequence of Claim
            The paper's claims it checks.
        errata : sequence of Erratum
            Where the paper's printed equations or numbers disagree.

        Returns
        -------
        Path
            The staged file.
        """
        data = dict(data)
        data.setdefault("parameters", self.parameters)
        f = self.staging / "results" / f"{self.notebook}.json"
        return atomic_write(f, results_json(self.notebook, data, claims, errata))

    def wall(self, **seconds: float) -> None:
        """Record wall times (``name=seconds``), committed to ``<destination>/build/timings/<notebook>.json``.

        Wall times vary run to run, so they never enter the results file, which stays byte-identical.

        Parameters
        ----------
        **seconds : float
            Each wall time by name.
        """
        self.walls.update({k: float(v) for k, v in seconds.items()})

    def commit(self) -> Path:
        """Move the staged figures, then the results file, into the destination, all or none.

        Returns
        -------
        Path
            The destination.
        """
        if self.committed:
            raise RuntimeError(f"run {self.notebook} is already committed")
        try:
            if self.walls:  # they travel with the outputs they time: <destination>/build/timings/
                atomic_write(paths.timings_file(self.notebook, self.staging),
                             json.dumps({"notebook": self.notebook, "wall_seconds": self.walls}, indent=1) + "\n")
            move_tree(self.staging, self.destination)
        finally:
            shutil.rmtree(self.staging, ignore_errors=True)
            _remove_if_empty(self.staging.parent)
        self.committed = True
        return self.destination

    def __repr__(self):
        kind = "default reproduction" if self.default else "non-default run"
        return f"Run({self.notebook!r}: {kind} -> {self.destination})"


def _remove_abandoned(root: Path, notebook: str) -> None:
    """Remove the staging of earlier runs of ``notebook`` whose process is gone (killed mid-run)."""
    for d in root.glob(f"{notebook}-*-*"):
        try:
            pid = int(d.name[len(notebook) + 1:].split("-")[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _alive(pid):
            shutil.rmtree(d, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_if_empty(d: Path) -> None:
    if d != paths.STAGING:
        try:
            d.rmdir()
        except OSError:
            pass


def start(notebook: str, parameters: dict) -> Run:
    """Begin a notebook run: see :class:`Run`.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    parameters : dict
        The run's parameters (every knob).

    Returns
    -------
    Run
        Staging its outputs until :meth:`Run.commit`.

    Raises
    ------
    RuntimeError
        The package is installed outside a checkout and ``STEWART_ROOT`` is unset
        (:func:`stewart.paths.check_root`).
    """
    paths.check_root(f"the run of {notebook}")
    return Run(notebook, parameters)


def read_results(notebook: str, root: Path = paths.ROOT) -> dict:
    """The results file of a notebook, parsed.

    Parameters
    ----------
    notebook : str
        Stem of the notebook.
    root : Path
        The reproduction's (or a run's) root.

    Returns
    -------
    dict
        The parsed JSON.
    """
    return json.loads((root / "results" / f"{notebook}.json").read_text())


def summary_table(results: list[dict]) -> str:
    """Markdown table: one row per claim of every notebook's results.

    Parameters
    ----------
    results : list of dict
        Results files' contents.

    Returns
    -------
    str
        Markdown, ending in a newline.
    """
    rows = [dict(c, notebook=res["notebook"]) for res in results for c in res.get("claims", [])]
    return markdown_table(rows, ["notebook", "claim", "paper", "reproduced", "unit", "verdict"]) + "\n"


def summary_text(files: list[Path], made_by: str = "`make reproduce`") -> str:
    """``results/summary.md``'s text: every claim and erratum of the results files ``files``.

    Parameters
    ----------
    files : list of Path
        Results files (``results/<notebook>.json``).
    made_by : str
        What ran the notebooks, for the first line.

    Returns
    -------
    str
        Markdown: the claims' table, then the errata's.
    """
    results = [json.loads(p.read_text()) for p in files]
    text = f"# Paper vs reproduction\n\nGenerated by {made_by} from `results/*.json`.\n\n"
    text += summary_table(results)
    errata = [dict(notebook=r["notebook"], **e) for r in results for e in r.get("errata", [])]
    if errata:
        text += "\n## Errata\n\n" + markdown_table(errata, ["notebook", "where", "printed", "correct", "note"]) + "\n"
    return text


def write_summary(root: Path = paths.ROOT, made_by: str = "`make reproduce`") -> Path:
    """Collect every ``<root>/results/*.json`` into ``<root>/results/summary.md`` (atomically).

    Parameters
    ----------
    root : Path
        The reproduction's root.
    made_by : str
        What ran the notebooks (:func:`summary_text`).

    Returns
    -------
    Path
        The summary file.
    """
    return atomic_write(paths.summary_file(root), summary_text(sorted((root / "results").glob("*.json")), made_by))


def markdown_table(rows: list[dict], columns: list[str] | None = None, digits: int = 4) -> str:
    """Rows of dicts as a Markdown table; floats to ``digits`` significant digits.

    Parameters
    ----------
    rows : list of dict
        One per row.
    columns : list of str, optional
        Keys of the columns; those of the first row by default.
    digits : int
        Significant digits of floats.

    Returns
    -------
    str
        Markdown.

    Examples
    --------
    >>> print(markdown_table([{"|dw/dtau| <=": 0.6, "fails": False}]))
    | \\|dw/dtau\\| <= | fails |
    |---|---|
    | 0.6 | False |
    """
    columns = columns or list(rows[0])

    def cell(v):
        if isinstance(v, float):
            return f"{v:.{digits}g}"
        return str(v).replace("|", "\\|")  # GFM's escaped pipe: |x0| stays |x0|, in a cell

    # a header is a cell too: an unescaped "|dw/dtau| <=" split the header row and the table was not drawn
    out = ["| " + " | ".join(cell(c) for c in columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(cell(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join(out)


class CheckFailed(AssertionError):
    """A check a notebook relies on failed: the run stops, and nothing it made is committed."""


def require(condition, message: str) -> None:
    """Fail the run (:class:`CheckFailed`) unless ``condition`` holds.

    Parameters
    ----------
    condition : bool
        What must hold.
    message : str
        Why the run stops.
    """
    if not bool(condition):
        raise CheckFailed(message)
