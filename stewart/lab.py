"""``make lab``: this project's JupyterLab, the same for root and for a normal user.

Bound to localhost with a fresh token (printed with the URL), the ``stewart`` kernel as default,
and this repository's own settings (``lab/overrides.json``: no news pop-up, no update check, no
extension manager), with Lab's user settings and workspaces under ``build/lab/`` rather than the
user's home. ``--allow-root`` is passed only when the uid is 0. The committed notebooks stay clean
whatever is saved: see :func:`stewart.pipeline.clean_filter`.

Usage: ``python -m stewart.lab [--port N] [--root DIR] [--token T]``
"""
from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path

from . import _validate as check
from . import paths

__all__ = ["command", "main"]

SETTINGS = paths.ROOT / "lab"


def command(*, port: int = 8888, root: Path = paths.NOTEBOOKS, token: str | None = None,
            python: str = sys.executable) -> tuple[list[str], dict, str]:
    """The JupyterLab command line, its environment and its URL.

    Parameters
    ----------
    port : int
        Port on 127.0.0.1 (1024..65535); Lab fails rather than pick another one, so the URL printed
        is the URL served.
    root : Path
        Directory Lab serves (the notebooks by default).
    token : str, optional
        Access token; a random one by default.
    python : str
        Interpreter of the environment (the project's ``.venv``).

    Returns
    -------
    argv : list of str
    env : dict
        ``os.environ`` plus the repository-local Lab settings.
    url : str
        ``http://127.0.0.1:<port>/lab?token=<token>``.
    """
    port = check.integer("port", port, minimum=1024, maximum=65535)
    token = secrets.token_hex(24) if token is None else token
    if not isinstance(token, str) or not token.isalnum():
        raise ValueError(f"token must be letters and digits, got {token!r}")
    argv = [python, "-m", "jupyter", "lab", "--no-browser", "--ip=127.0.0.1", f"--port={port}",
            "--ServerApp.port_retries=0", f"--ServerApp.root_dir={Path(root).resolve()}",
            f"--IdentityProvider.token={token}", f"--LabApp.app_settings_dir={SETTINGS}",
            "--MappingKernelManager.default_kernel_name=stewart"]
    if os.geteuid() == 0:
        argv.append("--allow-root")
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}  # make exports agg; kernels draw inline
    env.update(JUPYTERLAB_SETTINGS_DIR=str(paths.BUILD / "lab" / "user-settings"),
               JUPYTERLAB_WORKSPACES_DIR=str(paths.BUILD / "lab" / "workspaces"),
               JUPYTER_RUNTIME_DIR=str(paths.BUILD / "lab" / "runtime"))
    return argv, env, f"http://127.0.0.1:{port}/lab?token={token}"


def main(argv=None) -> int:
    """``python -m stewart.lab``: print the URL and become JupyterLab (the process is replaced).

    Parameters
    ----------
    argv : list of str, optional
        ``--port N`` (default ``$PORT`` or 8888), ``--root DIR``, ``--token T``; ``sys.argv`` by default.
    """
    ap = argparse.ArgumentParser(description="this project's JupyterLab")
    ap.add_argument("--port", type=int, default=int(os.environ.get("PORT") or 8888))
    ap.add_argument("--root", type=Path, default=paths.NOTEBOOKS)
    ap.add_argument("--token", default=None)
    args = ap.parse_args(argv)
    cmd, env, url = command(port=args.port, root=args.root, token=args.token)
    print(f"JupyterLab for this project: {url}\n(stop with Ctrl-C)", flush=True)
    os.execvpe(cmd[0], cmd, env)


if __name__ == "__main__":
    sys.exit(main())
