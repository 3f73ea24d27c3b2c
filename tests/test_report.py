"""The report's pieces without a browser: offline pages, MathML, staleness."""
import os
import re

import nbformat

from stewart import report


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


def test_stale_names_what_is_missing_or_older_than_its_notebook(tmp_path):
    (tmp_path / "notebooks").mkdir()
    (tmp_path / "results").mkdir()
    (tmp_path / "build" / "notebooks").mkdir(parents=True)
    for name in ("01_a", "02_b", "03_c"):
        (tmp_path / "notebooks" / f"{name}.ipynb").write_text("{}")
    for name in ("01_a", "02_b"):
        (tmp_path / "build" / "notebooks" / f"{name}.ipynb").write_text("{}")
        (tmp_path / "results" / f"{name}.json").write_text("{}")
    old = (tmp_path / "results" / "02_b.json").stat().st_mtime - 100
    os.utime(tmp_path / "results" / "02_b.json", (old, old))
    assert report.stale(tmp_path) == ["02_b", "03_c"]
