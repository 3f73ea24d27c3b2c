"""``make test``'s driver: run its stages in order, stop at the first that fails, end with a time table.

Usage: ``python3 tools/stages.py STAGE [+ STAGE] [STAGE ...]``, each stage a make target with optional
``VAR=value`` words (``"test-report REPORT_FROM=build/nbval"``). A stage after ``+`` runs beside the
one before it, started with it: its output goes to ``build/timings/<stage>.log`` and is printed whole
when both have ended, so the terminal reads one stage at a time. The next stage starts when both have
ended; a failure of either stops there. The table (stage, wall seconds, result) is printed last, also
after a failure, and written to ``build/timings/test.json``; the exit code is the first failing
stage's. Standard library only: it runs before ``.venv`` exists.
"""
from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TIMINGS = ROOT / "build" / "timings"


def groups(argv: list[str]) -> list[list[str]]:
    """The stages of ``argv`` in order, each group the stages that run at once (``a + b``: one group)."""
    out: list[list[str]] = []
    beside = False
    for word in argv:
        if word == "+":
            if not out or beside:
                raise SystemExit("stages: '+' must stand between two stages")
            beside = True
            continue
        if beside:
            out[-1].append(word)
        else:
            out.append([word])
        beside = False
    if beside:
        raise SystemExit("stages: '+' must stand between two stages")
    return out


def _make(stage: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(["make", "--no-print-directory", *shlex.split(stage)], cwd=ROOT, **kw)


def run_group(group: list[str]) -> list[tuple[str, float, int, str]]:
    """Start every stage of ``group`` at once; the first on the terminal, the others into their logs.

    Returns (name, wall seconds, exit code, beside) per stage, beside naming the stage it ran with.
    """
    t0 = time.perf_counter()
    first, *others = group
    TIMINGS.mkdir(parents=True, exist_ok=True)
    logs = {s: TIMINGS / f"{s.split()[0]}.log" for s in others}
    procs = {first: _make(first)}
    for s in others:
        print(f"{s.split()[0]}: running beside {first.split()[0]}, its output in "
              f"{logs[s].relative_to(ROOT)} (printed here when both have ended)", flush=True)
        with open(logs[s], "w") as log:
            procs[s] = _make(s, stdout=log, stderr=subprocess.STDOUT)
    ended: dict[str, tuple[float, int]] = {}
    try:
        while len(ended) < len(procs):
            for s, p in procs.items():
                if s not in ended and p.poll() is not None:
                    ended[s] = (time.perf_counter() - t0, p.returncode)
            time.sleep(0.2)
    except KeyboardInterrupt:  # Ctrl-C reached every stage too (one process group): let them end first
        for p in procs.values():
            p.wait()
        raise
    for s in others:
        print(f"\n--- {s.split()[0]} (ran beside {first.split()[0]}) ---", flush=True)
        sys.stdout.write(logs[s].read_text())
        sys.stdout.flush()
    return [(s.split()[0], *ended[s], "" if s == first else first.split()[0]) for s in group]


def main(argv: list[str]) -> int:
    rows, rc = [], 0
    t_all = time.perf_counter()
    for group in groups(argv):
        for row in run_group(group):
            rows.append(row)
            rc = rc or row[2]
        if rc:
            break
    total = time.perf_counter() - t_all
    width = max(len(r[0]) for r in rows)
    print(f"\n{'stage':{width}s}  wall [s]  result")
    for name, seconds, code, beside in rows:
        result = "ok" if code == 0 else f"failed (exit {code})"
        print(f"{name:{width}s}  {seconds:8.1f}  {result}" + (f" (beside {beside})" if beside else ""))
    print(f"{'total':{width}s}  {total:8.1f}  ({total / 60:.1f} min)")
    out = TIMINGS / "test.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"stages": [{"stage": n, "wall_seconds": round(s, 1),
                                           "result": "ok" if c == 0 else f"failed (exit {c})",
                                           **({"beside": b} if b else {})} for n, s, c, b in rows],
                               "total_seconds": round(total, 1)}, indent=1) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
