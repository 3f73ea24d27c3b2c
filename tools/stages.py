"""``make test``'s driver: run its stages in order, stop at the first that fails, end with a time table.

Usage: ``python3 tools/stages.py STAGE [STAGE ...]``, each stage a make target with optional
``VAR=value`` words (``"test-report REPORT_FROM=build/nbval"``). The table (stage, wall seconds, CPU
seconds, result) is printed last, also after a failure, and written to ``build/timings/test.json``; the
exit code is the failing stage's. The CPU seconds are the user and system time of every process the
stage ran and waited for (``getrusage(RUSAGE_CHILDREN)``): on a shared machine whose speed moves from
hour to hour, the work a change saves shows there when the wall time hides it. Standard library only:
it runs before ``.venv`` exists.
"""
from __future__ import annotations

import json
import os
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAKE = ("make", "--no-print-directory")


def _children_cpu() -> float:
    """User + system seconds of every child process waited for so far (and of theirs)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main(argv: list[str], make=MAKE, out: Path | None = None) -> int:
    rows, rc = [], 0
    t_all, cpu_all = time.perf_counter(), _children_cpu()
    for stage in argv:
        t0, cpu0 = time.perf_counter(), _children_cpu()
        rc = subprocess.run([*make, *shlex.split(stage)], cwd=ROOT).returncode
        rows.append((stage.split()[0], time.perf_counter() - t0, _children_cpu() - cpu0,
                     "ok" if rc == 0 else f"failed (exit {rc})"))
        if rc:
            break
    total, cpu = time.perf_counter() - t_all, _children_cpu() - cpu_all
    width = max(len(r[0]) for r in rows)
    print(f"\n{'stage':{width}s}  wall [s]  CPU [s]  result")
    for name, seconds, used, result in rows:
        print(f"{name:{width}s}  {seconds:8.1f}  {used:7.1f}  {result}")
    print(f"{'total':{width}s}  {total:8.1f}  {cpu:7.1f}  ({total / 60:.1f} min; {cpu / max(total, 1e-9):.2f} of "
          f"{os.cpu_count()} cores busy)")
    out = out or ROOT / "build" / "timings" / "test.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"stages": [{"stage": n, "wall_seconds": round(s, 1), "cpu_seconds": round(c, 1),
                                           "result": r} for n, s, c, r in rows],
                               "total_seconds": round(total, 1), "total_cpu_seconds": round(cpu, 1)}, indent=1) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
