"""make test's driver (tools/stages.py): stages in order, one beside another, a table at the end.

On a throwaway folder with its own Makefile and a copy of the driver, so that its stages are tiny and
their order is read off what they write.
"""
import json
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MAKEFILE = """\
first:
\t@echo first ran
slow:
\t@sleep 1; echo slow ended >> order; echo slow says hello
quick:
\t@echo quick ended >> order; echo quick says hello
broken:
\t@echo broken ended >> order; exit 3
last:
\t@echo last ran >> order
"""


def _drive(tmp_path, *stages):
    (tmp_path / "tools").mkdir(exist_ok=True)
    shutil.copy(ROOT / "tools" / "stages.py", tmp_path / "tools")
    (tmp_path / "Makefile").write_text(MAKEFILE)
    out = subprocess.run([sys.executable, str(tmp_path / "tools" / "stages.py"), *stages], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    order = (tmp_path / "order").read_text().split("\n")[:-1] if (tmp_path / "order").exists() else []
    return out, order, json.loads((tmp_path / "build" / "timings" / "test.json").read_text())


def test_a_stage_beside_another_runs_with_it_and_prints_after_it(tmp_path):
    out, order, table = _drive(tmp_path, "first", "slow", "+", "quick", "last")
    assert out.returncode == 0, out.stderr
    # quick started with slow (so it ended first), and last waited for both
    assert order == ["quick ended", "slow ended", "last ran"]
    # the terminal reads one stage at a time: quick's output after slow's, from its log
    assert out.stdout.index("slow says hello") < out.stdout.index("--- quick (ran beside slow) ---") \
        < out.stdout.index("quick says hello")
    assert (tmp_path / "build" / "timings" / "quick.log").read_text().strip() == "quick says hello"
    stages = [(s["stage"], s["result"], s.get("beside")) for s in table["stages"]]
    assert stages == [("first", "ok", None), ("slow", "ok", None), ("quick", "ok", "slow"), ("last", "ok", None)]
    assert "(beside slow)" in out.stdout.split("wall [s]")[-1]


def test_a_failure_beside_stops_before_the_next_stage_with_its_exit_code(tmp_path):
    out, order, table = _drive(tmp_path, "slow", "+", "broken", "last")
    assert out.returncode == 2  # make's, for a recipe that failed
    assert "last ran" not in order and "slow ended" in order  # the one beside it still ran to its end
    assert [(s["stage"], s["result"]) for s in table["stages"]] == [("slow", "ok"), ("broken", "failed (exit 2)")]


def test_a_plus_with_no_stage_on_one_side_is_refused(tmp_path):
    for argv in (["+", "first"], ["first", "+"], ["first", "+", "+", "last"]):
        (tmp_path / "tools").mkdir(exist_ok=True)
        shutil.copy(ROOT / "tools" / "stages.py", tmp_path / "tools")
        out = subprocess.run([sys.executable, str(tmp_path / "tools" / "stages.py"), *argv], cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
        assert out.returncode != 0 and "'+' must stand between two stages" in out.stderr, argv
