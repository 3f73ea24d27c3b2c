"""The README is the front door: at most 120 lines, and its Python examples run as written."""
import re

from stewart import paths

README = (paths.ROOT / "README.md").read_text()


def test_the_readme_holds_at_most_120_lines_and_both_commands():
    assert len(README.splitlines()) <= 120
    assert "make reproduce" in README and "make test" in README


def test_every_python_example_of_the_readme_runs():
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks, "the README shows no Python example"
    for code in blocks:
        namespace: dict = {}
        exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 (our own README)
    tr, res = namespace["tr"], namespace["res"]
    assert tr.x.shape == (50001, 6) and tr.estimates["third"].z.shape == (50001, 3)  # as its comments say
    assert round(float(tr.t_seconds[-1]), 3) == 0.714
    assert res.metrics["third"].convergence_t.shape == (128, 3) and int(res.diverged.sum()) == 0


def test_the_readme_links_resolve():
    for target in re.findall(r"\]\(([^)#]+)\)", README):
        assert (paths.ROOT / target).exists(), target
