"""The environment set-up: concurrent builds are serialized, and a broken uv falls back to pip."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import check_lock  # noqa: E402
import setup_venv  # noqa: E402


def _git_filter() -> str:
    return subprocess.run(["git", "-C", str(ROOT), "config", "--get", "filter.stewart-notebook.clean"],
                          capture_output=True, text=True).stdout


def test_two_setups_at_once_both_succeed_and_build_once(tmp_path):
    # the part of the lock the set-up itself needs (the kernel's registration, the editable install): the
    # serialization is the same for 31 packages as for 162, and the whole lock is what CI's own set-up installs
    # (and tests/pipeline/test_wheel.py into a scratch venv); the whole of it here cost 27 s of a worker
    lock = tmp_path / "environment.lock"
    lock.write_text(check_lock.closure((ROOT / "environment.lock").read_text(), ["ipykernel", "setuptools", "wheel"]))
    venv = tmp_path / ".venv"
    filter_before = _git_filter()
    cmd = [sys.executable, str(ROOT / "tools" / "setup_venv.py"), "--venv", str(venv), "--lock", str(lock)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [o[1][-2000:] for o in outs]
    built = [o[0] for o in outs if "built from environment.lock" in o[0]]
    assert len(built) == 1  # the second waited on the lock and found the environment fresh
    check = subprocess.run([str(venv / "bin" / "python"), "-c", "import importlib.metadata as m, importlib.util as u;"
                            "print(u.find_spec('stewart').origin, m.version('ipykernel'))"],  # found, not imported
                           capture_output=True, text=True, cwd=tmp_path)
    assert check.stdout.split() == [str(ROOT / "stewart" / "__init__.py"),  # the editable install of this clone
                                    str(check_lock.pins(lock.read_text())["ipykernel"][0])], check.stderr
    assert (venv / "share" / "jupyter" / "kernels" / "stewart" / "kernel.json").is_file()  # the kernel registered
    assert _git_filter() == filter_before  # a venv outside the clone leaves the clone's notebook filter alone


def test_uv_that_cannot_install_falls_back_to_pip_with_a_message(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "requirements-bootstrap.txt"
    bad.write_text("uv==0.13.8 --hash=sha256:" + "0" * 64 + "\n")  # a hash no wheel has
    monkeypatch.setattr(setup_venv, "BOOTSTRAP_LOCK", bad)
    monkeypatch.setattr(setup_venv, "ROOT", tmp_path)
    assert setup_venv._uv() is None
    assert "installing with pip instead" in capsys.readouterr().err


def test_the_lock_resolves_against_its_own_pins_as_pip_requires():
    # pip --require-hashes (the fallback) installs only what is pinned, extras included: nothing may be missing
    assert check_lock.problems((ROOT / "environment.lock").read_text()) == []


def test_a_lock_that_drops_the_extras_pip_needs_is_caught():
    import re

    text = (ROOT / "environment.lock").read_text()
    stripped = re.sub(r"^([A-Za-z0-9._-]+)\[[^\]]*\]==", r"\1==", text, flags=re.M)  # what uv wrote before
    found = check_lock.problems(stripped)
    assert any("urllib3[socks]" in p and "pip --require-hashes refuses" in p for p in found), found


def test_a_failing_installer_says_in_one_line_what_failed_and_what_to_try(tmp_path):
    lock = tmp_path / "environment.lock"
    lock.write_text("this is not a requirement ===\n")
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "setup_venv.py"), "--venv", str(tmp_path / ".venv"),
                        "--installer", "pip", "--lock", str(lock)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("setup: ") and "failed (exit " in last, last
    assert "STEWART_INSTALLER=uv make kernel" in last and "environment.lock" in last
