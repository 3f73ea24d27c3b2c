"""make lab's command line: localhost, a token, --allow-root only for root, repo-local settings."""
import json

import pytest

from stewart import lab, paths


def test_root_gets_allow_root_and_a_user_does_not(monkeypatch):
    monkeypatch.setattr(lab.os, "geteuid", lambda: 0)
    argv, _, _ = lab.command(port=9000, token="abc123")
    assert "--allow-root" in argv
    monkeypatch.setattr(lab.os, "geteuid", lambda: 1000)
    argv, env, url = lab.command(port=9000, token="abc123")
    assert "--allow-root" not in argv
    assert "--ip=127.0.0.1" in argv and "--port=9000" in argv and "--ServerApp.port_retries=0" in argv
    assert url == "http://127.0.0.1:9000/lab?token=abc123" and "--IdentityProvider.token=abc123" in argv
    assert "MPLBACKEND" not in env  # make exports agg for batch runs; Lab's kernels must draw inline
    assert env["JUPYTERLAB_SETTINGS_DIR"].startswith(str(paths.BUILD))


def test_a_fresh_token_each_time_and_bad_ports_refused():
    assert lab.command()[2] != lab.command()[2]
    with pytest.raises(ValueError, match=r"port must be an integer in 1024..65535, got 80"):
        lab.command(port=80)
    with pytest.raises(TypeError, match="port must be an integer"):
        lab.command(port="8888")


def test_the_settings_turn_off_news_and_update_checks():
    s = json.loads((lab.SETTINGS / "overrides.json").read_text())
    note = s["@jupyterlab/apputils-extension:notification"]
    assert note["fetchNews"] == "false" and note["checkForUpdates"] is False
