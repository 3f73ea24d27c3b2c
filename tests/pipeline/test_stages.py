"""``make test``'s stage table (tools/stages.py): each stage's wall and CPU seconds, and a stop at the first failure."""
import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

STAGE = """import sys, time
what, seconds = sys.argv[1], float(sys.argv[2])
t = time.process_time()
if what == "burn":
    while time.process_time() - t < seconds:
        pass
elif what == "sleep":
    time.sleep(seconds)
else:
    sys.exit(3)
"""


def _stages():
    spec = importlib.util.spec_from_file_location("stages", ROOT / "tools" / "stages.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_each_stage_counts_the_cpu_of_its_processes_and_the_first_failure_ends_the_table(tmp_path, capsys):
    script = tmp_path / "stage.py"
    script.write_text(STAGE)
    out = tmp_path / "test.json"
    # a stage here is this script, not a make target: its process burns or sleeps a known time, or fails
    rc = _stages().main(["burn 0.4", "sleep 0.4", "fail 0", "burn 5"], make=(sys.executable, str(script)), out=out)
    assert rc == 3
    table = json.loads(out.read_text())
    burn, sleep, fail = table["stages"]  # the stage after the failure never ran
    assert [s["stage"] for s in table["stages"]] == ["burn", "sleep", "fail"]
    assert [s["result"] for s in table["stages"]] == ["ok", "ok", "failed (exit 3)"]
    # the burning process used at least its 0.4 s of CPU; the sleeping one waited 0.4 s and used little of it
    assert burn["cpu_seconds"] >= 0.4 and sleep["wall_seconds"] >= 0.4
    assert burn["cpu_seconds"] - sleep["cpu_seconds"] > 0.25
    # the total holds its stages' CPU; each of the four numbers is rounded to 0.1 s in the file (0.05 each at most)
    assert table["total_cpu_seconds"] >= burn["cpu_seconds"] + sleep["cpu_seconds"] + fail["cpu_seconds"] - 0.2 - 1e-9
    printed = capsys.readouterr().out.splitlines()
    assert printed[-5].split() == ["stage", "wall", "[s]", "CPU", "[s]", "result"]
    assert printed[-1].startswith("total") and "cores busy" in printed[-1]


def test_a_named_table_goes_to_its_own_file_under_the_output_dir(tmp_path, monkeypatch):
    script = tmp_path / "stage.py"
    script.write_text(STAGE)
    monkeypatch.setenv("STEWART_OUTPUT_DIR", str(tmp_path / "elsewhere"))
    assert _stages().main(["--timings", "reproduce-stages", "sleep 0.1"], make=(sys.executable, str(script))) == 0
    table = json.loads((tmp_path / "elsewhere" / "build" / "timings" / "reproduce-stages.json").read_text())
    assert [s["stage"] for s in table["stages"]] == ["sleep"]
    assert not list((tmp_path / "elsewhere" / "build" / "timings").glob(".*"))  # written whole, then moved


INTERRUPTIBLE = """import os, signal, sys, time
def cleanup(signum, frame):  # a stage's own clean-up after Ctrl-C (make reproduce's: put nothing in place)
    time.sleep(1.0)
    open(sys.argv[2], "w").write("cleaned up")
    sys.exit(130)
signal.signal(signal.SIGINT, cleanup)
open(sys.argv[1], "w").close()
time.sleep(60)
"""


def test_a_ctrl_c_waits_for_the_stage_to_clean_up_then_prints_the_table(tmp_path):
    import os
    import signal
    import subprocess
    import time

    script, started, done = tmp_path / "stage.py", tmp_path / "started", tmp_path / "done"
    script.write_text(INTERRUPTIBLE)
    # Python's own Ctrl-C handler, as in a terminal's foreground job: a process whose parent ignores SIGINT keeps
    # it ignored (under a fresh clone's CI the driver got no KeyboardInterrupt; not reproduced outside that tree)
    driver = ("import importlib.util, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
              "spec = importlib.util.spec_from_file_location('stages', sys.argv[1]); "
              "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
              "sys.exit(m.main([sys.argv[2]], make=(sys.executable, sys.argv[3]), out=__import__('pathlib').Path(sys.argv[4])))")
    p = subprocess.Popen([sys.executable, "-c", driver, str(ROOT / "tools" / "stages.py"), f"{started} {done}",
                          str(script), str(tmp_path / "t.json")], stdout=subprocess.PIPE, text=True,
                         start_new_session=True)  # its own process group, as a terminal's foreground job is
    deadline = time.monotonic() + 60
    while not started.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C does: the driver and its stage get it at once
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 130
    assert done.read_text() == "cleaned up"  # the stage was not killed before its clean-up ended
    assert "interrupted" in out.splitlines()[-2] and out.splitlines()[-1].startswith("total")


def _driver_code(*, die_with_parent=False):
    """A driver process as make runs it: Python's own Ctrl-C handler, then stages.main on the test's stage script."""
    return ("import importlib.util, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "spec = importlib.util.spec_from_file_location('stages', sys.argv[1]); "
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
            + ("m._die_with_parent(); " if die_with_parent else "")
            + "sys.exit(m.main([sys.argv[2]], make=(sys.executable, sys.argv[3]), out=__import__('pathlib').Path(sys.argv[4])))")


def _wait_for(f, seconds=60):
    import time

    deadline = time.monotonic() + seconds
    while not f.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert f.exists(), f"{f} did not appear in {seconds} s"


def test_a_sigterm_or_sighup_to_the_driver_stops_the_stage_as_a_ctrl_c_does(tmp_path):
    import signal
    import subprocess

    for sig, code in ((signal.SIGTERM, 143), (signal.SIGHUP, 129)):
        script, started, done = tmp_path / "stage.py", tmp_path / f"started{sig}", tmp_path / f"done{sig}"
        script.write_text(INTERRUPTIBLE)
        p = subprocess.Popen([sys.executable, "-c", _driver_code(), str(ROOT / "tools" / "stages.py"), f"{started} {done}",
                              str(script), str(tmp_path / "t.json")], stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
        _wait_for(started)
        p.send_signal(sig)  # to the driver alone, as `kill` does: before, the stage went on unattached
        out, _ = p.communicate(timeout=60)
        assert p.returncode == code
        assert done.read_text() == "cleaned up"  # the stage got its Ctrl-C and was waited for
        assert f"interrupted ({sig.name})" in out.splitlines()[-2]


def test_when_the_make_that_runs_the_driver_dies_the_stage_is_stopped_and_waited_for(tmp_path):
    import os
    import signal
    import subprocess

    script, started, done, table = tmp_path / "stage.py", tmp_path / "started", tmp_path / "done", tmp_path / "t.json"
    script.write_text(INTERRUPTIBLE)
    driver = [sys.executable, "-c", _driver_code(die_with_parent=True), str(ROOT / "tools" / "stages.py"),
              f"{started} {done}", str(script), str(table)]
    # the parent stands for make: killed, it passes nothing on (make reproduce's `kill $!`)
    parent = subprocess.Popen([sys.executable, "-c", f"import subprocess; subprocess.Popen({driver!r}).wait()"],
                              start_new_session=True)
    _wait_for(started)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    _wait_for(table)  # the driver lives on just long enough: it stops the stage, waits, writes its table
    assert done.read_text() == "cleaned up"
    assert json.loads(table.read_text())["stages"][0]["result"] == "interrupted (SIGTERM)"


def test_help_is_help_and_runs_no_stage(tmp_path):
    import subprocess

    env = {**__import__("os").environ, "STEWART_OUTPUT_DIR": str(tmp_path)}  # where a table would go
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "stages.py"), "--help"], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("Usage: ")
    assert not (tmp_path / "build").exists()  # before, `make --help` ran as a stage and its table replaced test.json
