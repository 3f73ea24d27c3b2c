"""``make test``'s and ``make reproduce``'s driver: run the stages in order, stop at the first that fails, end
with a time table.

Usage: ``python3 tools/stages.py [--timings NAME] STAGE [STAGE ...]``, each stage a make target with
optional ``VAR=value`` words (``"test-report REPORT_FROM=build/nbval"``). The table (stage, wall seconds,
CPU seconds, result) is printed last, also after a failure or a Ctrl-C, and written to
``build/timings/NAME.json`` (``test`` by default; under ``$STEWART_OUTPUT_DIR`` where that is set, as
every file of a run elsewhere is); the exit code is the failing stage's. A Ctrl-C reaches the stage's
processes too (one process group): the driver waits for them to finish their own clean-up (``make
reproduce`` moves nothing into place and says what it did not reproduce), then prints the table and
exits 130. The CPU seconds are the user and system time of every process the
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


def _output_root() -> Path:
    """``$STEWART_OUTPUT_DIR`` (relative to the repository, ``~`` expanded) or the repository.

    ``stewart.paths.output_dir_from_env``'s rule, written again: this driver runs before ``.venv`` exists, where
    ``stewart`` cannot be imported."""
    env = os.environ.get("STEWART_OUTPUT_DIR")
    if not env:
        return ROOT
    p = Path(os.path.expanduser(env))
    return p if p.is_absolute() else ROOT / p


def _run(cmd: list[str]) -> tuple[int, bool]:
    """The exit code of ``cmd``, waited for through Ctrl-C (which its processes get too), and whether one came.

    ``subprocess.run`` would kill the stage 0.25 s after a Ctrl-C, before its own handlers had cleaned up."""
    p = subprocess.Popen(cmd, cwd=ROOT)
    interrupted = False
    while True:
        try:
            return p.wait(), interrupted
        except KeyboardInterrupt:
            interrupted = True


def main(argv: list[str], make=MAKE, out: Path | None = None) -> int:
    if argv[:1] == ["--timings"]:
        timings, argv = argv[1], argv[2:]
    else:
        timings = "test"
    rows, rc = [], 0
    t_all, cpu_all = time.perf_counter(), _children_cpu()
    for stage in argv:
        t0, cpu0 = time.perf_counter(), _children_cpu()
        rc, interrupted = _run([*make, *shlex.split(stage)])
        rc = 130 if interrupted and rc == 0 else rc  # a stage that ended well after a Ctrl-C still ends the run
        result = "ok" if rc == 0 else ("interrupted" if interrupted else f"failed (exit {rc})")
        rows.append((stage.split()[0], time.perf_counter() - t0, _children_cpu() - cpu0, result))
        if rc:
            break
    total, cpu = time.perf_counter() - t_all, _children_cpu() - cpu_all
    width = max(len(r[0]) for r in rows)
    print(f"\n{'stage':{width}s}  wall [s]  CPU [s]  result")
    for name, seconds, used, result in rows:
        print(f"{name:{width}s}  {seconds:8.1f}  {used:7.1f}  {result}")
    print(f"{'total':{width}s}  {total:8.1f}  {cpu:7.1f}  ({total / 60:.1f} min; {cpu / max(total, 1e-9):.2f} of "
          f"{os.cpu_count()} cores busy)")
    out = out or _output_root() / "build" / "timings" / f"{timings}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    part = out.with_name(f".{out.name}.{os.getpid()}")
    part.write_text(json.dumps({"stages": [{"stage": n, "wall_seconds": round(s, 1), "cpu_seconds": round(c, 1),
                                            "result": r} for n, s, c, r in rows],
                                "total_seconds": round(total, 1), "total_cpu_seconds": round(cpu, 1)}, indent=1) + "\n")
    os.replace(part, out)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
