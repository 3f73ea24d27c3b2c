"""The report's pieces without a browser: offline pages, MathML, staleness."""
import os
import re

import nbformat

from stewart.reproduction import report


def test_a_page_asks_the_network_for_nothing():
    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_markdown_cell("# T\n\nNormalized time $\\tilde\\tau = t\\sqrt{g/h_0}$ and\n\n$$x^2$$\n\n`$not math$`"),
        nbformat.v4.new_code_cell("ex.widget", outputs=[nbformat.v4.new_output(
            "execute_result", data={report.WIDGET: {"model_id": "x"}, "text/plain": "VBox()"}, execution_count=1)]),
    ])
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}}}
    report._prepare(nb)
    page, _ = report._exporter().from_notebook_node(nb, resources={"metadata": {"name": "t"}})
    assert not re.search(r"<script[^>]+src=", page), "a script fetched from elsewhere"
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", page), "a remote resource"
    assert page.count("<math") == 2 and 'display="block"' in page and "$not math$" in page
    assert "run this notebook in JupyterLab" in page and "VBox()" not in page


def test_stale_is_decided_by_the_execution_key_and_the_bytes_never_by_modification_times(tmp_path):
    import nbformat

    from stewart.reproduction import executions

    (tmp_path / "notebooks").mkdir()
    for name in ("01_a", "02_b", "03_c", "04_d"):
        nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(f"x = '{name}'")])
        nbformat.write(nb, tmp_path / "notebooks" / f"{name}.ipynb")
        (tmp_path / "results").mkdir(exist_ok=True)
        (tmp_path / "build" / "notebooks").mkdir(parents=True, exist_ok=True)
        (tmp_path / "results" / f"{name}.json").write_text("{}")
        nbformat.write(nb, tmp_path / "build" / "notebooks" / f"{name}.ipynb")
        key = executions.execution_key(tmp_path / "notebooks" / f"{name}.ipynb", tmp_path)
        executions.write_manifest(name, key, tmp_path, [f"results/{name}.json", f"build/notebooks/{name}.ipynb"])
    (tmp_path / "results" / "summary.md").write_text("# Paper vs reproduction\n")
    assert report.stale(tmp_path) == []
    old = (tmp_path / "results" / "01_a.json").stat().st_mtime - 100
    os.utime(tmp_path / "results" / "01_a.json", (old, old))  # older than its notebook: as fresh as before
    nb = nbformat.read(tmp_path / "notebooks" / "02_b.ipynb", as_version=4)
    nb.cells[0].source = "x = 'changed'"
    nbformat.write(nb, tmp_path / "notebooks" / "02_b.ipynb")  # its code changed: stale
    (tmp_path / "results" / "03_c.json").write_text('{"edited": 1}')  # its output is not the run's: stale
    (tmp_path / "environment.lock").write_text("a lock")  # ... and a new lock makes every key another
    assert report.stale(tmp_path) == ["01_a", "02_b", "03_c", "04_d"]
    (tmp_path / "environment.lock").unlink()
    assert report.stale(tmp_path) == ["02_b", "03_c"]


def test_a_page_shows_the_prose_as_it_is_now_and_the_outputs_of_the_run():
    # a markdown-only edit keeps the run (its key holds the code): the page takes the prose from the source
    def notebook(prose, code, outputs=False):
        params = nbformat.v4.new_code_cell("n = 10")
        params.metadata["tags"] = ["parameters"]
        cells = [nbformat.v4.new_markdown_cell(prose), params, nbformat.v4.new_code_cell(code)]
        if outputs:
            injected = nbformat.v4.new_code_cell("n = 3")
            injected.metadata["tags"] = ["injected-parameters"]
            cells.insert(2, injected)
            cells[-1].outputs = [nbformat.v4.new_output("stream", name="stdout", text="9\n")]
        return nbformat.v4.new_notebook(cells=cells)

    executed = notebook("# Old prose", "print(n * n)", outputs=True)
    source = notebook("# New prose, and a typo mended", "print(n * n)")
    source.cells.append(nbformat.v4.new_markdown_cell("A paragraph added at the end."))
    page = report.with_current_prose(executed, source)
    assert [c.cell_type for c in page.cells] == ["markdown", "code", "code", "code", "markdown"]
    assert page.cells[0].source == "# New prose, and a typo mended" and page.cells[-1].source.startswith("A paragraph")
    assert page.cells[2].metadata["tags"] == ["injected-parameters"]  # after the parameters cell, as it ran
    assert page.cells[3].outputs[0]["text"] == "9\n"
    assert executed.cells[0].source == "# Old prose"  # the executed copy itself is left as it is
    # no parameters cell: papermill put its injected cell first, and there it stays, a copy
    bare = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# Prose"), nbformat.v4.new_code_cell("print(n)")])
    ran = nbformat.v4.new_notebook(cells=[executed.cells[2], nbformat.v4.new_markdown_cell("# Old"), bare.cells[1]])
    page = report.with_current_prose(ran, bare)
    assert [c.source for c in page.cells] == ["n = 3", "# Prose", "print(n)"]
    page.cells[0].source = "n = 4"
    assert ran.cells[0].source == "n = 3"
    # code that is not the run's: the page is the run as it was
    other = notebook("# New prose", "print(n + n)")
    assert report.with_current_prose(executed, other) is executed
