"""docs/ARCHITECTURE.md's list of the package's layers is the one tests/conventions/test_layers.py enforces."""
import re
from pathlib import Path

from test_layers import LAYERS

DOC = Path(__file__).resolve().parents[2] / "docs" / "ARCHITECTURE.md"


def _documented_layers() -> list:
    text = " ".join(DOC.read_text().split())
    listed = re.search(r"layers, declared once in `tests/conventions/test_layers.py` \(bottom to top: (.*?)\): every import", text)
    assert listed, "ARCHITECTURE.md lost its list of the layers"
    body = listed.group(1).split("; `tests/conventions/test_architecture_doc.py`")[0]
    return [set(re.findall(r"`([\w.]+)`", layer)) for layer in body.split(";")]


def test_the_documented_layers_are_the_enforced_ones():
    assert _documented_layers() == LAYERS


def test_every_test_file_is_in_a_kind_folder_that_tests_readme_describes():
    tests = DOC.parent.parent / "tests"
    described = set(re.findall(r"^\| `(\w+)/` \|", (tests / "README.md").read_text(), flags=re.M))
    on_disk = {p.name for p in tests.iterdir() if p.is_dir() and any(p.glob("test_*.py"))}
    assert described == on_disk
    assert not list(tests.glob("test_*.py")), "a test file outside the kind folders: put it in one"
