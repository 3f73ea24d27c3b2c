"""``make lab``: this project's JupyterLab, the same for root and for a normal user.

Bound to localhost with a fresh token (printed with the URL), the ``stewart`` kernel as default,
and this repository's own settings (``lab/overrides.json``: no news pop-up, no update check, no
extension manager), with Lab's user settings and workspaces under ``build/lab/`` rather than the
user's home. ``--allow-root`` is passed only when the uid is 0. The committed notebooks stay clean
whatever is saved: see :func:`stewart.reproduction.pipeline.clean_filter`.

The token travels in the environment (``JUPYTER_TOKEN``, which only the process's owner can read
in ``/proc``), never on the command line (``/proc/<pid>/cmdline`` is world-readable). Nothing is
written under ``$HOME``: IPython's profile, Jupyter's data and runtime files, npm's cache and logs
(jupyter-lsp runs ``npm prefix -g``) and Matplotlib's cache all live under ``build/lab/``. A port
that is not a number or is already taken is refused in one line before any URL is printed.
Terminals are off (``ServerApp.terminals_enabled=False``): the notebooks and the explorer need no
shell, so the token opens kernels and files, never ``/api/terminals``.

Usage: ``python -m stewart.reproduction.lab [--port N] [--root DIR] [--token T]``
"""
from __future__ import annotations

import argparse
import os
import secrets
import socket
import sys
from pathlib import Path

from .. import _validate as check
from .. import paths

__all__ = ["command", "check_port", "state_dirs", "main"]

SETTINGS = paths.ROOT / "lab"
STATE = paths.BUILD / "lab"


def state_dirs() -> dict:
    """The environment variables that keep every piece of Lab's state under ``build/lab/``, not ``$HOME``.

    Returns
    -------
    dict
        Variable -> a directory under build/lab/.
    """
    return dict(JUPYTERLAB_SETTINGS_DIR=str(STATE / "user-settings"),
                JUPYTERLAB_WORKSPACES_DIR=str(STATE / "workspaces"),
                JUPYTER_RUNTIME_DIR=str(STATE / "runtime"), JUPYTER_DATA_DIR=str(STATE / "data"),
                JUPYTER_CONFIG_DIR=str(STATE / "config"), IPYTHONDIR=str(STATE / "ipython"),
                NPM_CONFIG_CACHE=str(STATE / "npm"), MPLCONFIGDIR=str(STATE / "matplotlib"))


def check_port(port) -> int:
    """``port`` as an integer in 1024..65535 that nothing on 127.0.0.1 listens on yet.

    Parameters
    ----------
    port : int or str
        What was given (``make lab PORT=...`` passes a string).

    Returns
    -------
    int
        The port.

    Raises
    ------
    TypeError, ValueError
        Not an integer, out of range, or in use, with the port named.
    """
    if isinstance(port, str):
        try:
            port = int(port.strip())
        except ValueError:
            raise ValueError(f"port must be an integer in 1024..65535, got {port!r}") from None
    port = check.integer("port", port, minimum=1024, maximum=65535)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise ValueError(f"port {port} on 127.0.0.1 is in use: choose another (make lab PORT=N)") from None
    return port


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
        The command line (no token on it).
    env : dict
        ``os.environ`` plus the repository-local Lab settings and state directories
        (:func:`state_dirs`) and the token (``JUPYTER_TOKEN``).
    url : str
        ``http://127.0.0.1:<port>/lab?token=<token>``.
    """
    port = check.integer("port", port, minimum=1024, maximum=65535)
    if not isinstance(root, (str, Path)):
        raise TypeError(f"root must be a path, got {type(root).__name__}")
    if not Path(root).is_dir():
        raise ValueError(f"root must be an existing directory, got {str(root)!r}")
    token = secrets.token_hex(24) if token is None else token
    if not isinstance(token, str) or not token.isalnum():
        raise ValueError(f"token must be letters and digits, got {token!r}")
    argv = [python, "-m", "jupyter", "lab", "--no-browser", "--ip=127.0.0.1", f"--port={port}",
            "--ServerApp.port_retries=0", f"--ServerApp.root_dir={Path(root).resolve()}",
            f"--LabApp.app_settings_dir={SETTINGS}",
            "--MappingKernelManager.default_kernel_name=stewart",
            "--ServerApp.terminals_enabled=False"]  # the notebooks and the explorer need no shell
    if os.geteuid() == 0:
        argv.append("--allow-root")
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}  # make exports agg; kernels draw inline
    env.update(state_dirs(), JUPYTER_TOKEN=token)
    env.pop("JUPYTER_TOKEN_FILE", None)
    return argv, env, f"http://127.0.0.1:{port}/lab?token={token}"


def main(argv=None) -> int:
    """``python -m stewart.reproduction.lab``: print the URL and become JupyterLab (the process is replaced).

    Parameters
    ----------
    argv : list of str, optional
        ``--port N`` (default ``$PORT`` or 8888), ``--root DIR``, ``--token T``; ``sys.argv`` by default.

    Returns
    -------
    int
        Only when it fails (an exit status): on success the process becomes JupyterLab.
    """
    ap = argparse.ArgumentParser(description="this project's JupyterLab")
    ap.add_argument("--port", default=os.environ.get("PORT") or "8888")
    ap.add_argument("--root", type=Path, default=paths.NOTEBOOKS)
    ap.add_argument("--token", default=None)
    args = ap.parse_args(argv)
    try:
        port = check_port(args.port)
    except (TypeError, ValueError) as exc:
        print(f"make lab: {exc}", file=sys.stderr)
        return 2
    cmd, env, url = command(port=port, root=args.root, token=args.token)
    for d in state_dirs().values():
        Path(d).mkdir(parents=True, exist_ok=True)
    print(f"JupyterLab for this project: {url}\n(stop with Ctrl-C)", flush=True)
    os.execvpe(cmd[0], cmd, env)


if __name__ == "__main__":
    sys.exit(main())
