"""``make test``'s driver: run its stages in order, stop at the first that fails, end with a time table.

Usage: ``python3 tools/stages.py STAGE [STAGE ...]``, each stage a make target with optional
``VAR=value`` words (``"test-report REPORT_FROM=build/nbval"``). The table (stage, wall seconds, result)
is printed last, also after a failure, and written to ``build/timings/test.json``; the exit code is the
failing stage's. Standard library only: it runs before ``.venv`` exists.
"""
from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str]) -> int:
    rows, rc = [], 0
    t_all = time.perf_counter()
    for stage in argv:
        t0 = time.perf_counter()
        rc = subprocess.run(["make", "--no-print-directory", *shlex.split(stage)], cwd=ROOT).returncode
        rows.append((stage.split()[0], time.perf_counter() - t0, "ok" if rc == 0 else f"failed (exit {rc})"))
        if rc:
            break
    total = time.perf_counter() - t_all
    width = max(len(r[0]) for r in rows)
    print(f"\n{'stage':{width}s}  wall [s]  result")
    for name, seconds, result in rows:
        print(f"{name:{width}s}  {seconds:8.1f}  {result}")
    print(f"{'total':{width}s}  {total:8.1f}  ({total / 60:.1f} min)")
    out = ROOT / "build" / "timings" / "test.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"stages": [{"stage": n, "wall_seconds": round(s, 1), "result": r} for n, s, r in rows],
                               "total_seconds": round(total, 1)}, indent=1) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
