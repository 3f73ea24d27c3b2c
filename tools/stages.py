"""``make test``'s and ``make reproduce``'s driver: run the stages in order, stop at the first that fails, end
with a time table.

Usage: ``python3 tools/stages.py [--timings NAME] STAGE [STAGE ...]``, each stage a make target with
optional ``VAR=value`` words (``"test-report REPORT_FROM=build/nbval"``). The table (stage, wall seconds,
CPU seconds, result) is printed last, also after a failure or a Ctrl-C, and written to
``build/timings/NAME.json`` (``test`` by default; under ``$STEWART_OUTPUT_DIR`` where that is set, as
every file of a run elsewhere is); the exit code is the failing stage's. A Ctrl-C, a SIGTERM or a SIGHUP
to the driver, or the death of the make that execs it, stops the run: the stage's processes (a process group
of their own) get a SIGINT, the driver waits for them to finish their own clean-up (``make reproduce`` moves
nothing into place and says what it did not reproduce), then prints the table and exits 130, 143 or 129.
The CPU seconds are the user and system time of every process the
stage ran and waited for (``getrusage(RUSAGE_CHILDREN)``): on a shared machine whose speed moves from
hour to hour, the work a change saves shows there when the wall time hides it. Standard library only:
it runs before ``.venv`` exists.
"""
from __future__ import annotations

import json
import os
import resource
import shlex
import signal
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


#: The signals that stop a run as Ctrl-C does (a kill, a closed terminal), and the exit code each leaves.
STOPS = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


class _Stop(Exception):
    """A stopping signal came (:data:`STOPS`)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_stop(signum, frame):
    raise _Stop(signum)


def _die_with_parent() -> None:
    """Ask the kernel for a SIGTERM when the parent (make, which execs this driver) dies (Linux' PR_SET_PDEATHSIG).

    ``kill`` of ``make reproduce`` ends make at once, and make does not pass the signal on: without this the
    driver, the pipeline and its kernels went on unattached and committed the batch seconds later."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # not Linux: Ctrl-C, SIGTERM and SIGHUP to the driver still stop the run
        pass
    if os.getppid() == 1:  # the parent died before the request: no signal will come
        raise _Stop(signal.SIGTERM)


def _run(cmd: list[str]) -> tuple[int, int]:
    """The exit code of ``cmd``, waited for through a stopping signal, and which signal came (0: none).

    The stage runs in a process group of its own; a Ctrl-C, a SIGTERM or a SIGHUP to the driver is passed on
    to that whole group as a SIGINT, the stage's Ctrl-C (``make reproduce`` puts nothing in place and says what
    it did not reproduce), and the driver waits for its clean-up: ``subprocess.run`` would kill the stage 0.25 s
    after a Ctrl-C, before its own handlers had cleaned up."""
    p = subprocess.Popen(cmd, cwd=ROOT, process_group=0)
    came = 0
    while True:
        try:
            return p.wait(), came
        except (KeyboardInterrupt, _Stop) as stop:
            came = came or getattr(stop, "signum", signal.SIGINT)
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:  # the stage ended meanwhile
                pass


def main(argv: list[str], make=MAKE, out: Path | None = None) -> int:
    if argv[:1] == ["--timings"]:
        timings, argv = argv[1], argv[2:]
    else:
        timings = "test"
    rows, rc = [], 0
    t_all, cpu_all = time.perf_counter(), _children_cpu()
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise_stop)
    for stage in argv:
        t0, cpu0 = time.perf_counter(), _children_cpu()
        rc, came = _run([*make, *shlex.split(stage)])
        rc = STOPS[came] if came else rc  # a stage that ended well after a stopping signal still ends the run
        result = "ok" if rc == 0 else (f"interrupted ({signal.Signals(came).name})" if came else f"failed (exit {rc})")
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


def _help() -> str:
    return __doc__.split("\n\n")[1] + "\n"


if __name__ == "__main__":
    if set(sys.argv[1:]) & {"-h", "--help"}:  # not a stage: `--help` was once run as `make --help`
        print(_help(), end="")
        sys.exit(0)
    try:
        _die_with_parent()
    except _Stop:
        sys.exit(STOPS[signal.SIGTERM])
    sys.exit(main(sys.argv[1:]))
