"""make lab's command line: localhost, a token, --allow-root only for root, repo-local settings."""
import json

import pytest

from stewart import paths
from stewart.reproduction import lab


def test_root_gets_allow_root_and_a_user_does_not(monkeypatch):
    monkeypatch.setattr(lab.os, "geteuid", lambda: 0)
    argv, _, _ = lab.command(port=9000, token="abc123")
    assert "--allow-root" in argv
    monkeypatch.setattr(lab.os, "geteuid", lambda: 1000)
    argv, env, url = lab.command(port=9000, token="abc123")
    assert "--allow-root" not in argv
    assert "--ip=127.0.0.1" in argv and "--port=9000" in argv and "--ServerApp.port_retries=0" in argv
    assert url == "http://127.0.0.1:9000/lab?token=abc123" and env["JUPYTER_TOKEN"] == "abc123"
    assert not [a for a in argv if "abc123" in a]  # /proc/<pid>/cmdline is world-readable
    assert "MPLBACKEND" not in env  # make exports agg for batch runs; Lab's kernels must draw inline
    assert env["JUPYTERLAB_SETTINGS_DIR"].startswith(str(paths.BUILD))


def test_a_fresh_token_each_time_and_bad_ports_refused():
    assert lab.command()[2] != lab.command()[2]
    with pytest.raises(ValueError, match=r"port must be an integer in 1024..65535, got 80"):
        lab.command(port=80)
    with pytest.raises(TypeError, match="port must be an integer"):
        lab.command(port="8888")
    with pytest.raises(ValueError, match="root must be an existing directory"):
        lab.command(root=paths.ROOT / "no-such-dir")
    with pytest.raises(TypeError, match="root must be a path"):
        lab.command(root=3)


def test_the_settings_turn_off_news_and_update_checks():
    s = json.loads((lab.SETTINGS / "overrides.json").read_text())
    note = s["@jupyterlab/apputils-extension:notification"]
    assert note["fetchNews"] == "false" and note["checkForUpdates"] is False


def test_ports_that_are_not_numbers_or_taken_are_refused_in_one_line():
    import socket
    import subprocess
    import sys

    with pytest.raises(ValueError, match=r"port must be an integer in 1024..65535, got 'abc'"):
        lab.check_port("abc")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        with pytest.raises(ValueError, match=rf"port {taken} on 127.0.0.1 is in use"):
            lab.check_port(taken)
        for port in ("abc", str(taken)):  # as make lab PORT=... runs it: one line, no URL, no traceback
            p = subprocess.run([sys.executable, "-m", "stewart.reproduction.lab", "--port", port], capture_output=True, text=True,
                               cwd=paths.ROOT, timeout=60)
            assert p.returncode == 2 and "token=" not in p.stdout and "Traceback" not in p.stderr
            assert p.stderr.count("\n") == 1 and p.stderr.startswith("make lab: "), p.stderr


def _cmdlines() -> list[bytes]:
    """The command line of every process on the machine (what any local user can read)."""
    from pathlib import Path

    out = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            out.append((d / "cmdline").read_bytes())
        except OSError:
            pass
    return out


def test_lab_keeps_its_token_off_every_command_line_and_writes_nothing_under_home(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    import urllib.request

    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JUPYTER", "IPYTHON", "XDG_", "MPL", "NPM_"))}
    env["HOME"] = str(home)
    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.Popen([sys.executable, "-m", "stewart.reproduction.lab", "--port", str(port)], env=env, cwd=paths.ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        url = p.stdout.readline().split(": ", 1)[1].strip()
        base, token = url.split("/lab?token=")
        auth = {"Authorization": f"token {token}"}
        deadline = time.monotonic() + 90
        while True:
            try:
                urllib.request.urlopen(urllib.request.Request(f"{base}/api/status", headers=auth), timeout=2)
                break
            except OSError:
                assert p.poll() is None and time.monotonic() < deadline, "JupyterLab did not start"
                time.sleep(0.3)
        req = urllib.request.Request(f"{base}/api/kernels", data=b'{"name": "stewart"}', method="POST",
                                     headers=dict(auth, **{"Content-Type": "application/json"}))
        kid = __import__("json").loads(urllib.request.urlopen(req, timeout=30).read())["id"]
        mine = str(lab.STATE / "runtime").encode()  # its kernels' connection files (a browser test's Lab has its own)
        while not [c for c in _cmdlines() if b"ipykernel" in c and mine in c]:
            assert time.monotonic() < deadline, "the kernel did not start"
            time.sleep(0.3)
        while not (lab.STATE / "ipython" / "profile_default").exists():  # the kernel's IPython profile
            assert time.monotonic() < deadline, "the kernel made no IPython profile under build/lab"
            time.sleep(0.3)
        time.sleep(2.0)  # what a started kernel writes, it writes at start-up: give it the time to
        cmdlines = _cmdlines()
        assert [c for c in cmdlines if f"--port={port}".encode() in c]  # Lab
        assert not [c for c in cmdlines if token.encode() in c]
        # terminals are off: the token opens no shell (was: POST /api/terminals gave one)
        import urllib.error
        term = urllib.request.Request(f"{base}/api/terminals", data=b"{}", method="POST",
                                      headers=dict(auth, **{"Content-Type": "application/json"}))
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(term, timeout=30)
        assert refused.value.code == 404
        assert not [c for c in _cmdlines() if b"terminado" in c or (b"bash" in c and mine in c)]
        urllib.request.urlopen(urllib.request.Request(f"{base}/api/kernels/{kid}", method="DELETE", headers=auth),
                               timeout=30)
    finally:
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(timeout=30)
    assert sorted(str(f.relative_to(home)) for f in home.rglob("*")) == []
