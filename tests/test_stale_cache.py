"""Compiled code follows every edit: a fresh process sees an edited kernel helper, and its revert.

Numba's on-disk cache checks only the file that defines a cached function. Every kernel the loops
call lives in stewart/_kernels.py, so an edit there must reach the next process; the generated
nonlinear module and the one-lane loops (stewart._specialize) are named by hashes that cover _kernels.py. The test edits a temporary copy of the
package, so the repository's own caches are never touched.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = (
    "from stewart import _specialize as specialize, model, simulation, symbolic;"
    "tr = simulation.simulate(model.paper_model(), T=0.05, dt=1e-3);"
    "spec = simulation.RunSpec.build(model.paper_model(), T=0.05, dt=1e-3);"
    "inp = spec.kernel_inputs(); inp.run(specialize.one_lane(inp.maps, 1), spec);"  # the one-lane loop too
    "one = float(abs(inp.records.zeq).max());"
    "assert one == float(abs(tr.zeq_second).max()), one;"
    "print(one, symbolic._module_key())"
)


def _run(pkg: Path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["PYTHONPATH"] = str(pkg)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=pkg, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    value, key = out.stdout.split()
    return float(value), key


@pytest.fixture()
def package_copy(tmp_path):
    shutil.copytree(ROOT / "stewart", tmp_path / "stewart", ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def test_an_edited_kernel_helper_and_its_revert_reach_the_next_process(package_copy):
    kernels = package_copy / "stewart" / "_kernels.py"
    original = kernels.read_text()
    edited = original.replace("return 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)",
                              "return 0.5 if e > 0.0 else (-0.5 if e < 0.0 else 0.0)")
    assert edited != original, "the probe edit no longer matches kernels.sign"

    before, key_before = _run(package_copy)  # compiles and fills the copy's cache
    assert before == pytest.approx(1.1)  # the injection (11) is alpha_1 sign(e), alpha_1 = 1.1
    assert list((package_copy / "stewart" / "__pycache__").glob("_kernels.*.nbi")), "nothing was cached"

    kernels.write_text(edited)
    after_edit, key_edit = _run(package_copy)
    assert after_edit == pytest.approx(0.55)  # the edited sign is served, not the cached one
    assert key_edit != key_before  # and the nonlinear module is regenerated

    kernels.write_text(original)
    after_revert, key_revert = _run(package_copy)
    assert after_revert == pytest.approx(1.1)  # the revert is served, not the edited cache
    assert key_revert == key_before
