"""Build ``.venv`` from ``environment.lock``: fast, hash-checked, safe to run twice at once.

Run by ``make`` with the system ``python3`` (standard library only)::

    python3 tools/setup_venv.py [--installer uv|pip] [--venv .venv]

* An exclusive lock on ``<venv>.lock`` serializes concurrent set-ups: the second waits, finds the
  environment up to date (its stamp is newer than the lock and ``pyproject.toml``) and returns.
* The installer is uv, itself pinned with its sha256 in ``requirements-bootstrap.txt`` and
  installed into ``build/bootstrap``; every package then comes from ``environment.lock`` with
  ``--require-hashes``. Where uv cannot run (or ``STEWART_INSTALLER=pip``), pip installs the same
  lock with ``--no-deps`` (the lock is complete: ``tools/check_lock.py``) and ``pip check``, and says so.
* A failing installer ends with one line saying what failed and what to try, not a traceback.
* The stamp is written last: an interrupted set-up leaves no stamp, and the next one starts over.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "environment.lock"
BOOTSTRAP_LOCK = ROOT / "requirements-bootstrap.txt"
KERNEL = "stewart"


def _run(cmd, **kw):
    subprocess.run([str(c) for c in cmd], check=True, **kw)


def _up_to_date(venv: Path) -> bool:
    stamp = venv / ".stamp"
    if not stamp.exists() or not (venv / "bin" / "python").exists():
        return False
    newest = max(LOCK.stat().st_mtime, (ROOT / "pyproject.toml").stat().st_mtime, BOOTSTRAP_LOCK.stat().st_mtime)
    return stamp.stat().st_mtime >= newest


def _uv() -> Path | None:
    """uv from the bootstrap lock, installed once into build/bootstrap; None where it cannot run."""
    boot = ROOT / "build" / "bootstrap"
    uv = boot / "bin" / "uv"
    try:
        if not uv.exists():
            shutil.rmtree(boot, ignore_errors=True)
            _run([sys.executable, "-m", "venv", boot])
            _run([boot / "bin" / "python", "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                  "--require-hashes", "-r", BOOTSTRAP_LOCK])
        _run([uv, "--version"], stdout=subprocess.DEVNULL)
        return uv
    except (subprocess.CalledProcessError, OSError) as exc:
        print(f"setup: uv cannot run here ({exc}); installing with pip instead (slower, same lock and hashes)",
              file=sys.stderr)
        return None


def build(venv: Path, installer: str) -> float:
    t0 = time.perf_counter()
    shutil.rmtree(venv, ignore_errors=True)
    uv = _uv() if installer == "uv" else None
    py = venv / "bin" / "python"
    if uv is not None:
        env = dict(os.environ, VIRTUAL_ENV=str(venv))
        _run([uv, "venv", "--quiet", "--python", sys.executable, venv])
        # --compile-bytecode: pip writes every module's .pyc at install, uv does not by default; where
        # PYTHONDONTWRITEBYTECODE is set (as in this workplace's shells), no process would ever write them, and each
        # would compile what it imports again (a kernel's imports: 6.2 s of CPU instead of 1.9 s)
        _run([uv, "pip", "install", "--quiet", "--compile-bytecode", "--python", py, "--require-hashes", "-r", LOCK],
             env=env)
        _run([uv, "pip", "install", "--quiet", "--python", py, "--no-deps", "--no-build-isolation", "-e", ROOT],
             env=env)
    else:
        _run([sys.executable, "-m", "venv", venv])
        # --no-deps: the lock is the whole environment (tools/check_lock.py proves it resolves against its
        # own pins, in make test), and pip's resolver in hash mode mishandles a package wanted both with
        # and without extras (urllib3 and urllib3[socks]: pip issue 9644); pip check confirms the result
        _run([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--require-hashes", "--no-deps",
              "-r", LOCK])
        _run([py, "-m", "pip", "check", "--disable-pip-version-check"], stdout=subprocess.DEVNULL)
        _run([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
              "--no-build-isolation", "-e", ROOT])
    _run([py, "-m", "ipykernel", "install", "--sys-prefix", "--name", KERNEL, "--display-name", "Python (stewart)"],
         stdout=subprocess.DEVNULL)
    install_git_filter(venv)
    (venv / ".stamp").touch()
    return time.perf_counter() - t0


def install_git_filter(venv: Path) -> None:
    """Make git commit notebooks stripped, whatever JupyterLab saved (``.gitattributes`` names the filter).

    The command runs from the top of the work tree (git's rule for filters), so a venv inside the
    clone is named relative to it and the clone can move. A venv outside the clone (a scratch build,
    a test's) leaves the clone's filter alone: pointing it there would break every later commit of
    a notebook once that venv is gone. The venv's ``bin/python`` is named as it is, never resolved:
    uv and venv make it a symlink to the base interpreter, which lies outside the clone.
    """
    if not (ROOT / ".git").exists():
        return
    try:
        py = (Path(venv).resolve() / "bin" / "python").relative_to(ROOT.resolve())
    except ValueError:
        return
    _run(["git", "-C", ROOT, "config", "filter.stewart-notebook.clean",
          f"{py} -m stewart.reproduction.pipeline clean-filter %f"])


def main(argv=None) -> int:
    global LOCK
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--venv", default=str(ROOT / ".venv"))
    ap.add_argument("--installer", choices=("uv", "pip"), default=os.environ.get("STEWART_INSTALLER", "uv"))
    ap.add_argument("--lock", default=str(LOCK), help="the lock to install (environment.lock)")
    args = ap.parse_args(argv)
    LOCK = Path(args.lock).resolve()
    venv = Path(args.venv).resolve()
    venv.parent.mkdir(parents=True, exist_ok=True)
    with open(venv.with_name(venv.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a concurrent set-up waits here, then finds the stamp fresh
        if _up_to_date(venv):
            return 0
        try:
            seconds = build(venv, args.installer)
        except subprocess.CalledProcessError as exc:
            # the installer has said why above; one line says what failed and what to try, no traceback
            other = "pip" if args.installer == "uv" else "uv"
            print(f"setup: {Path(str(exc.cmd[0])).name} {' '.join(map(str, exc.cmd[1:3]))} failed (exit {exc.returncode}) "
                  f"building {venv.name} from {LOCK.name}; its message is above. Try again (a registry may have "
                  f"been unreachable), or STEWART_INSTALLER={other} make kernel, or rm -rf {venv.name} first",
                  file=sys.stderr)
            return 1
        print(f"setup: {venv.name} built from {LOCK.name} with {args.installer} in {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
