"""``make report``: the reproduction as a set of HTML pages that open from disk, with no network.

``build/report/index.html`` holds the paper-vs-reproduction table and the errata (from
``results/summary.md``), every figure with a one-line caption linking to its notebook's page, the
environment (Python, key packages, the lock's sha256, the CPU) and when and how long each notebook
ran. Each executed notebook (``build/notebooks/``, written by ``make reproduce``) becomes one page
with its figures embedded. Pages are nbconvert's JupyterLab template with its scripts removed
(``stewart/reproduction/templates/report``); the math is converted to MathML by latex2mathml, which browsers
render natively, so there is no MathJax to fetch. When a notebook's outputs are missing or are not
those of a run of its current execution key (:func:`stale`), ``make reproduce``'s batch runs first.

The report is built in a staging directory and moved into place whole: a failed build leaves the
previous report as it was.
"""
from __future__ import annotations

import datetime
import hashlib
import html
import json
import os
import platform
import re
import shutil
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

from PIL import Image

from .. import paths
from . import executions
from . import pipeline
from .results import schema_errors

__all__ = ["notebook_sources", "stale", "check_inputs", "ReportInputError", "math_to_mathml", "figures_of", "build",
           "with_current_prose", "main"]

TEMPLATES = Path(__file__).parent / "templates"
OUT = paths.BUILD / "report"
EXECUTED = paths.BUILD / "notebooks"
PACKAGES = ("numpy", "scipy", "sympy", "numba", "matplotlib", "jupyterlab", "nbconvert", "papermill", "nbval",
            "ipywidgets", "latex2mathml", "selenium")
WIDGET = "application/vnd.jupyter.widget-view+json"


def notebook_sources(root: Path = paths.ROOT) -> list[Path]:
    """The notebooks ``make reproduce`` runs, in its order: ``NN_*.ipynb`` by name, then ``explore``.

    Parameters
    ----------
    root : Path
        The repository.

    Returns
    -------
    list of Path
        The source notebooks.
    """
    nbs = sorted((root / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    explore = root / "notebooks" / "explore.ipynb"
    return nbs + ([explore] if explore.exists() else [])


def stale(root: Path = paths.ROOT) -> list[str]:
    """Notebooks whose outputs in ``root`` are not those of a run of their current execution key.

    The test of ``make reproduce`` (:func:`stewart.reproduction.executions.reusable`): a notebook's code cells,
    every file under ``stewart/``, the lock and the kernel make its key, and its outputs must be the
    bytes that run left; a modification time decides nothing.

    Parameters
    ----------
    root : Path
        The repository.

    Returns
    -------
    list of str
        The stale notebooks' names (``summary`` when only the summary is missing).
    """
    out = [src.stem for src in notebook_sources(root)
           if not executions.reusable(src, executions.execution_key(src, root), root)]
    if not out and not paths.summary_file(root).exists():
        out.append("summary")  # written last by make reproduce: without it the batch never finished
    return out


class ReportInputError(ValueError):
    """An input of the report is missing or unreadable: the message names the file and what to run."""


def check_inputs(sources, figures: dict, root: Path = paths.ROOT) -> dict:
    """Read and check every input of the report before building anything; returns the timings.

    Parameters
    ----------
    sources : list of Path
        The source notebooks.
    figures : dict
        ``{source: [(figure name, caption), ...]}``.
    root : Path
        The repository.

    Returns
    -------
    dict
        The batch's timings (empty when it left none).

    Raises
    ------
    ReportInputError
        Naming the first file that is missing, empty or not what it should be, and ``make reproduce``.
    """
    import nbformat

    def bad(f: Path, what: str):
        return ReportInputError(f"{f.relative_to(root)} {what}: run make reproduce (or make clean first)")

    for src in sources:
        executed = root / "build" / "notebooks" / src.name
        try:
            nbformat.read(executed, as_version=4)
        except FileNotFoundError:
            raise bad(executed, "is missing") from None
        except Exception as exc:
            raise bad(executed, f"is not a whole notebook ({type(exc).__name__})") from None
        res = root / "results" / f"{src.stem}.json"
        try:
            data = json.loads(res.read_text())
        except FileNotFoundError:
            raise bad(res, "is missing") from None
        except (ValueError, UnicodeDecodeError) as exc:
            raise bad(res, f"is not valid JSON ({exc})") from None
        if not isinstance(data, dict) or data.get("notebook") != src.stem or "results" not in data:
            raise bad(res, "is not this notebook's results file")
        problems = schema_errors(data, src.stem)
        if problems:
            raise bad(res, f"does not follow the results schema ({'; '.join(problems[:3])})")
        for name, _ in figures[src]:
            png = root / "figures" / f"{name}.png"
            if not png.exists() or png.read_bytes()[:8] != b"\x89PNG\r\n\x1a\n":
                raise bad(png, "is missing or not a PNG")
            try:
                with Image.open(png) as im:
                    im.load()  # decoded whole: a file cut short keeps its signature but not its pixels
            except (OSError, SyntaxError, ValueError) as exc:
                raise bad(png, f"is not a whole PNG ({exc})") from None
    summary = paths.summary_file(root)
    if not summary.exists() or not summary.read_text().startswith("# "):
        raise bad(summary, "is missing or empty")
    timings = paths.timings_file("reproduce", root)
    if not timings.exists():
        return {}
    try:
        out = json.loads(timings.read_text())
        if not isinstance(out, dict):
            raise ValueError("not an object")
        return out
    except (ValueError, UnicodeDecodeError) as exc:
        raise bad(timings, f"is not valid JSON ({exc})") from None


#: ``run.savefig(fig, "name")``: how a notebook saves a figure (the name is its first group).
SAVEFIG = re.compile(r"savefig\([^,]+,\s*\"([^\"]+)\"\)")
_MATH = re.compile(r"(`+)(.+?)\1|\$\$(.+?)\$\$|\$(.+?)\$", re.S)


def math_to_mathml(text: str) -> str:
    """Replace ``$...$`` and ``$$...$$`` in markdown by MathML; code spans are left alone.

    Parameters
    ----------
    text : str
        Markdown.

    Returns
    -------
    str
        The markdown with MathML in place of its math.

    Examples
    --------
    >>> math_to_mathml("gain $L$ and `$x$`")
    'gain <math xmlns="http://www.w3.org/1998/Math/MathML" display="inline"><mrow><mi>L</mi></mrow></math> and `$x$`'
    """
    from latex2mathml.converter import convert

    def sub(m):
        if m.group(1):
            return m.group(0)
        display = m.group(3) is not None
        tex = m.group(3) if display else m.group(4)
        mathml = convert(tex.strip(), display="block" if display else "inline")
        return mathml.replace("\n", " ")
    return _MATH.sub(sub, text)


def figures_of(nb) -> list[tuple[str, str]]:
    """``(figure name, caption)`` for each ``run.savefig(fig, "name")`` of a notebook, in order.

    The caption is the notebook's title and the heading of the section that draws the figure.

    Parameters
    ----------
    nb : nbformat.NotebookNode
        The source notebook.

    Returns
    -------
    list of (str, str)
        Each figure's name and caption.
    """
    title, section, out = "", "", []
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            for line in cell.source.splitlines():
                if line.startswith("# ") and not title:
                    title = line[2:].strip()
                elif line.startswith("#"):
                    section = line.lstrip("#").strip()
        elif cell.cell_type == "code":
            for name in SAVEFIG.findall(cell.source):
                out.append((name, f"{title}" + (f": {section}" if section else "")))
    return out


def with_current_prose(executed, source):
    """The page of a notebook: ``source``'s cells, each code cell with ``executed``'s outputs.

    A notebook's execution key holds its code, not its markdown, so a run is reused after an edit of its
    prose alone; its page then shows the prose as it is now, and the outputs of the run. That holds only
    while the code cells are the run's, in the same order (the run's injected parameters aside, which
    stay after the parameters cell); otherwise the executed notebook is the page, as it ran.

    Parameters
    ----------
    executed, source : nbformat.NotebookNode
        The executed copy (``build/notebooks/``) and the notebook as it is in ``notebooks/``.

    Returns
    -------
    nbformat.NotebookNode
        The page's notebook (``executed`` itself when the code cells differ).
    """
    import nbformat

    ran = [c for c in executed.cells if c.cell_type == "code"
           and "injected-parameters" not in c.get("metadata", {}).get("tags", [])]
    code = [c for c in source.cells if c.cell_type == "code"]
    if [c.source for c in ran] != [c.source for c in code]:
        return executed
    injected = [c for c in executed.cells if "injected-parameters" in c.get("metadata", {}).get("tags", [])]
    cells, outputs = [], iter(ran)
    for cell in source.cells:
        if cell.cell_type != "code":
            cells.append(cell)
            continue
        cells.append(next(outputs))
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            cells += injected
            injected = []
    # injected still held: no parameters cell, and papermill put them first. from_dict copies every dict and
    # list on its way (the leaves are immutable), so the page shares nothing mutable with either notebook
    return nbformat.from_dict({**executed, "cells": injected + cells})


def _prepare(nb, root: Path = paths.ROOT) -> None:
    """Math to MathML; the saved figures shown where they are saved; a widget becomes a note.

    Batch runs draw with Agg (no inline pictures), so a cell calling ``run.savefig(fig, "name")``
    gets ``figures/name.png``, the very file the reproduction wrote, as its picture.
    """
    import base64

    import nbformat

    for cell in nb.cells:
        if cell.cell_type == "markdown":
            cell.source = math_to_mathml(cell.source)
        if cell.cell_type != "code":
            continue
        shown = any("image/png" in o.get("data", {}) for o in cell.get("outputs", []))
        for name in ([] if shown else SAVEFIG.findall(cell.source)):
            png = base64.b64encode((root / "figures" / f"{name}.png").read_bytes()).decode()
            cell.outputs.append(nbformat.v4.new_output("display_data", data={"image/png": png, "text/plain": name}))
        for o in cell.get("outputs", []):
            data = o.get("data", {})
            if WIDGET in data:
                o["data"] = {"text/markdown": "*An interactive widget: run this notebook in JupyterLab "
                                              "(`make lab`) to use it.*"}
            elif "text/markdown" in data:
                data["text/markdown"] = math_to_mathml(data["text/markdown"])
    nb.metadata.pop("widgets", None)


def _exporter():
    from nbconvert import HTMLExporter

    return HTMLExporter(template_name="report", extra_template_basedirs=[str(TEMPLATES)])


def _environment() -> list[tuple[str, str]]:
    lock = paths.ROOT / "environment.lock"
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    rows = [("Python", sys.version.split()[0]), ("platform", platform.platform()),
            ("CPU", f"{cpu}, {os.cpu_count()} cores"),
            ("environment.lock sha256", hashlib.sha256(lock.read_bytes()).hexdigest() if lock.exists() else
             "none under the root (an installed package: its versions below)")]
    for p in PACKAGES:
        try:
            rows.append((p, metadata.version(p)))
        except metadata.PackageNotFoundError:
            rows.append((p, "not installed"))
    return rows


def _table(rows, header) -> str:
    esc = lambda v: str(v).replace("|", "\\|")  # noqa: E731
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
                     + ["| " + " | ".join(esc(v) for v in r) + " |" for r in rows])


#: What to cite when CITATION.cff is not at hand (an installed package without its checkout).
PAPER = ("Position Stabilization of a Stewart Platform: High-Order Sliding Mode Observers Based Approach "
         "(the paper reproduced)")


def _citation() -> str:
    """The report's "How to cite" section: the paper, then this reproduction as its CITATION.cff says."""
    import re

    cff = paths.ROOT / "CITATION.cff"
    text = cff.read_text() if cff.exists() else ""

    def field(name, default):
        m = re.search(rf"^{name}:\s*\"?([^\"\n]+)\"?", text, flags=re.M)
        return m.group(1).strip() if m else default
    title = field("title", "Stewart platform, HOSM observers: an executable reproduction")
    version, date = field("version", "0.1.0"), field("date-released", "")
    out = ("## How to cite\n\nCite the paper this reproduces, *" + PAPER.split(" (")[0] + "*, and this "
           f"reproduction: The stewart reproduction project contributors, *{title}*, version {version}"
           f"{', ' + date[:4] if date else ''} (BSD-3-Clause).")
    if text:
        out += " Its `CITATION.cff`, which citation tools read:\n\n```yaml\n" + text.strip() + "\n```"
    return out


def _index(sources, figures: dict, timings: dict, root: Path = paths.ROOT, made_by: str = "`make reproduce`"):
    import nbformat

    md = nbformat.v4.new_markdown_cell
    summary = paths.summary_file(root).read_text().split("\n", 1)[1]  # drop its own title
    cells = [md("# Position stabilization of a Stewart platform: the reproduction\n\n"
                "An executable reproduction of *Position Stabilization of a Stewart Platform: High-Order "
                "Sliding Mode Observers Based Approach*. Built by `make report` from the outputs of "
                f"{made_by} (run {timings.get('date', 'at an unknown time')}); this page built "
                f"{datetime.datetime.now().isoformat(timespec='seconds')}. Times are normalized "
                "($\\tilde\\tau = t\\sqrt{g/h_0}$) unless they say seconds.\n\n"
                "Notebooks: " + " · ".join(f"[{s.stem}]({s.stem}.html)" for s in sources))]
    cells.append(md("## Paper vs reproduction\n" + summary))
    figs = ["## Figures\n"]
    for src in sources:
        for name, caption in figures[src]:
            figs.append(f'<figure class="stewart-figure" id="{name}"><a href="{src.stem}.html">'
                        f'<img src="figures/{name}.png" alt="{html.escape(name)}"></a>'
                        f'<figcaption><b>{html.escape(name)}</b> ({html.escape(caption)}): '
                        f'<a href="{src.stem}.html">notebook {src.stem}</a></figcaption></figure>\n')
    cells.append(md("\n".join(figs)))
    walls = timings.get("wall_seconds", {})
    cells.append(md("## When and how long\n\n" + _table(
        [(f"[{s.stem}]({s.stem}.html)", f"{walls[s.stem]:.1f}" if s.stem in walls else "n/a") for s in sources],
        ["notebook", "wall time of its last `make reproduce` run [s]"])
        + f"\n\n`make reproduce` ran {timings.get('jobs', '?')} notebooks at a time."))
    cells.append(md("## Environment\n\n" + _table(_environment(), ["what", "version"])))
    cells.append(md(_citation()))
    nb = nbformat.v4.new_notebook(cells=cells)
    nb.metadata["title"] = "Stewart platform HOSM observers: reproduction report"
    return nb


def build(out: Path = OUT, root: Path = paths.ROOT, made_by: str = "`make reproduce`") -> Path:
    """Write the report into ``out`` (whole, or not at all); returns the index page.

    Parameters
    ----------
    out : Path
        Where the report goes (``build/report``).
    root : Path
        Whose outputs it shows: ``figures/``, ``results/`` and ``build/notebooks/`` under it (the
        repository's, written by ``make reproduce``; ``build/nbval``'s in ``make test``).
    made_by : str
        What wrote those outputs, for the index page.

    Returns
    -------
    Path
        The index page.
    """
    import nbformat

    paths.check_root("the report")
    sources = notebook_sources()
    figures = {src: figures_of(nbformat.read(src, as_version=4)) for src in sources}
    timings = check_inputs(sources, figures, root)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        exporter = _exporter()
        (stage / "figures").mkdir()
        for src in sources:
            nb = with_current_prose(nbformat.read(root / "build" / "notebooks" / src.name, as_version=4),
                                    nbformat.read(src, as_version=4))
            _prepare(nb, root)
            body, _ = exporter.from_notebook_node(nb, resources={"metadata": {"name": src.stem},
                                                                 "stewart_notebook": src.stem})
            (stage / f"{src.stem}.html").write_text(body)
            for name, _caption in figures[src]:
                shutil.copy2(root / "figures" / f"{name}.png", stage / "figures" / f"{name}.png")
        index = _index(sources, figures, timings, root, made_by)
        _prepare(index, root)
        body, _ = exporter.from_notebook_node(index, resources={"metadata": {"name": "index"}})
        (stage / "index.html").write_text(body)
        old = out.with_name(f".{out.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        if out.exists():
            out.rename(old)
        stage.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return out / "index.html"


def main(argv=None) -> int:
    """``python -m stewart.reproduction.report [--from DIR]``: reproduce what is stale, build the report, print its size.

    Parameters
    ----------
    argv : list of str, optional
        ``--from DIR``: build from the outputs of a run that wrote under ``DIR`` (``make test``
        passes ``build/nbval``, whose notebooks nbval just executed with their defaults) instead of
        the reproduction's; nothing is re-run then, and a missing input is refused by name.

    Returns
    -------
    int
        The exit status.
    """
    import argparse

    ap = argparse.ArgumentParser(prog="python -m stewart.reproduction.report", description="the offline HTML report")
    ap.add_argument("--from", dest="source", default=None, help="outputs of another default run (build/nbval)")
    args = ap.parse_args(argv)
    try:
        paths.check_root("the report")
    except RuntimeError as exc:  # a wheel without STEWART_ROOT: one line that says what to set, no traceback
        print(f"python -m stewart.reproduction.report: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    root, made_by = paths.ROOT, "`make reproduce`"
    if args.source:
        root, made_by = paths.resolve(args.source), f"the notebooks as `make test` executed them ({args.source})"
    else:
        todo = stale()
        if todo:

            print(f"report: {', '.join(todo)} not reproduced from the current code, stewart/, lock and kernel: "
                  "running make reproduce first (it reruns only those)", flush=True)
            rc = pipeline.reproduce([str(s) for s in notebook_sources()])
            if rc:
                return rc
    try:
        index = build(root=root, made_by=made_by)
    except ReportInputError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 1
    size = sum(f.stat().st_size for f in index.parent.rglob("*") if f.is_file())
    print(f"report: {index.relative_to(paths.ROOT)} ({len(list(index.parent.glob('*.html')))} pages, "
          f"{size / 1e6:.1f} MB) from {made_by} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
