"""docs/ARCHITECTURE.md's list of the package's layers is the one tests/test_layers.py enforces."""
import re
from pathlib import Path

from test_layers import LAYERS

DOC = Path(__file__).resolve().parent.parent / "docs" / "ARCHITECTURE.md"


def _documented_layers() -> list:
    text = " ".join(DOC.read_text().split())
    listed = re.search(r"layers, declared once in `tests/test_layers.py` \(bottom to top: (.*?)\): every import", text)
    assert listed, "ARCHITECTURE.md lost its list of the layers"
    body = listed.group(1).split("; `tests/test_architecture_doc.py`")[0]
    return [set(re.findall(r"`([\w.]+)`", layer)) for layer in body.split(";")]


def test_the_documented_layers_are_the_enforced_ones():
    assert _documented_layers() == LAYERS
