"""Every parameters cell parses for papermill: each knob with its type and help, and no warnings.

``papermill --help-notebook`` reads ``name: type = value  # help`` per line; a line it cannot
parse is dropped with a warning ("Unable to parse line"), so its knob vanishes from the help and
from type-checked injection.
"""
import logging

import papermill as pm
import pytest

from stewart import paths

NOTEBOOKS = sorted(paths.NOTEBOOKS.glob("*.ipynb"))


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_papermill_lists_every_knob_with_type_and_help(nb, caplog):
    with caplog.at_level(logging.WARNING):
        inferred = pm.inspect_notebook(str(nb))
    assert not [r.getMessage() for r in caplog.records], "papermill could not parse the parameters cell"
    assert set(inferred) == set(paths.notebook_defaults(nb.stem))
    for name, p in inferred.items():
        assert p["inferred_type_name"] not in ("None", ""), f"{name} has no type for papermill"
        assert p["help"].strip(), f"{name} has no help text"
