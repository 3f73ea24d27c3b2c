"""Resolve ``environment.lock`` against its own pins, offline: what pip ``--require-hashes`` demands.

pip in hash-checking mode installs only what the lock pins with ``==``, and treats a dependency
asked for with extras (selenium's ``urllib3[socks]``) as a requirement of its own: unless the lock
pins ``urllib3[socks]==...``, pip stops with "all requirements must have their versions pinned"
(uv is more lenient, so a lock that uv installs can still fail pip). This check reads every locked
package's ``Requires-Dist`` from the environment installed from the lock and reports:

* a dependency that applies here (markers evaluated for this interpreter and the extras the lock
  asks of its parent) but is not in the lock, or whose pinned version it does not accept;
* a dependency asked with extras that its lock line does not carry;
* a locked package missing from the environment, or installed at another version.

Usage: ``python tools/check_lock.py [--lock environment.lock]`` with the environment's python;
exit 1 with one line per problem. :func:`problems` is what ``tests/pipeline/test_setup.py`` calls.
"""
from __future__ import annotations

import argparse
import importlib.metadata as md
import re
import sys
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(?:\[([^\]]*)\])?==([^\s\\;]+)", re.M)
#: Installed by the set-up itself, not from the lock's dependency graph.
_OWN = {"stewart"}


def pins(text: str) -> dict[str, tuple[Version, frozenset]]:
    """``{canonical name: (version, extras)}`` of every ``name[extras]==version`` line of a lock."""
    out = {}
    for m in _PIN.finditer(text):
        extras = frozenset(canonicalize_name(e) for e in (m.group(2) or "").split(",") if e.strip())
        out[canonicalize_name(m.group(1))] = (Version(m.group(3)), extras)
    return out


def _needs(dist, extras, env):
    """The requirements of an installed ``dist`` that apply here, its ``extras`` asked for."""
    for line in dist.requires or []:
        req = Requirement(line)
        if not req.marker or any(req.marker.evaluate(dict(env, extra=e)) for e in {"", *extras}):
            yield req


def entries(text: str) -> dict[str, str]:
    """``{canonical name: its whole entry}`` of a lock: the pin line with its hash and comment lines."""
    out, name = {}, None
    for line in text.splitlines(keepends=True):
        m = _PIN.match(line)
        if m:
            name = canonicalize_name(m.group(1))
            out[name] = line
        elif name and line[:1].isspace():
            out[name] += line
        else:
            name = None
    return out


def closure(lock_text: str, roots) -> str:
    """The part of a lock that installs ``roots`` and what they need here: a smaller lock, same pins and hashes.

    Read from the environment installed from the lock (as :func:`problems` is), so the result is only as
    right as that environment is the lock's; installing it with ``--require-hashes`` checks it whole.
    """
    locked, blocks = pins(lock_text), entries(lock_text)
    installed = {canonicalize_name(d.metadata["Name"]): d for d in md.distributions()}
    env = default_environment()
    todo, seen = [canonicalize_name(r) for r in roots], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        todo += [canonicalize_name(r.name) for r in _needs(installed[name], locked[name][1], env)]
    return "".join(blocks[n] for n in sorted(seen))


def problems(lock_text: str) -> list[str]:
    """Every way the lock fails to resolve against itself in this environment (empty: it resolves)."""
    locked = pins(lock_text)
    installed = {canonicalize_name(d.metadata["Name"]): d for d in md.distributions()}
    env = default_environment()
    out = []
    for name, (version, extras) in sorted(locked.items()):
        dist = installed.get(name)
        if dist is None:
            out.append(f"{name}=={version} is locked but not installed: the environment is not the lock's")
            continue
        if Version(dist.version) != version:
            out.append(f"{name} is locked at {version} but {dist.version} is installed")
        for req in _needs(dist, extras, env):
            dep = canonicalize_name(req.name)
            if dep not in locked:
                out.append(f"{name} needs {req}, which the lock does not pin")
                continue
            dep_version, dep_extras = locked[dep]
            if not req.specifier.contains(dep_version, prereleases=True):
                out.append(f"{name} needs {req}, but the lock pins {dep}=={dep_version}")
            missing = {canonicalize_name(e) for e in req.extras} - dep_extras
            if missing:
                out.append(f"{name} needs {req}: the lock pins {dep}=={dep_version} without "
                           f"[{','.join(sorted(missing))}], which pip --require-hashes refuses "
                           "(make lock passes uv --no-strip-extras)")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lock", default=str(ROOT / "environment.lock"))
    args = ap.parse_args(argv)
    found = problems(Path(args.lock).read_text())
    for p in found:
        print(f"environment.lock: {p}", file=sys.stderr)
    if not found:
        print(f"environment.lock: {len(pins(Path(args.lock).read_text()))} pins resolve against themselves")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
