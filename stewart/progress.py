"""Progress of the long computations, shown where a person waits for them, never in a notebook's saved outputs.

A long function (a worst-case search, a study, a big ensemble) reports through :class:`Progress`:

* in a batch (``make reproduce``), whose pipeline gives each kernel ``STEWART_PROGRESS=<file>``, it
  writes its state there (a small JSON object, at most once a second), and the pipeline's status line
  on the terminal shows it beside the notebook's cell (:class:`Board`); nothing reaches the cell's outputs;
* interactively (``progress=True`` in JupyterLab or a script), it is a tqdm bar;
* otherwise it is silent.
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time
from pathlib import Path

__all__ = ["ENV", "Progress", "Board", "read"]

#: The environment variable naming a kernel's progress file (set by :mod:`stewart.reproduction.pipeline`).
ENV = "STEWART_PROGRESS"


class Progress:
    """One long computation's progress: ``total`` units (runs, points), ``desc`` what it is.

    Parameters
    ----------
    total : int
        Units to do.
    desc : str
        What the computation is, for the status line or the bar.
    enabled : bool
        Show a tqdm bar when no batch collects the progress (``progress=True`` of the caller).
    """

    def __init__(self, total: int, desc: str, enabled: bool = False):
        self.total, self.desc, self.done, self.note = int(total), desc, 0, ""
        self.file = os.environ.get(ENV) or None
        self.bar = None
        self._last = 0.0
        if self.file is None and enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, desc=desc, unit="run", leave=False)
        self._write(force=True)

    def update(self, n: int, note: str = "") -> None:
        """Count ``n`` more units done.

        Parameters
        ----------
        n : int
            Units just done.
        note : str
            A short state (e.g. the best margin so far).
        """
        self.done += int(n)
        self.note = note
        if self.bar is not None:
            self.bar.update(n)
            if note:
                self.bar.set_postfix_str(note)
        self._write()

    def close(self) -> None:
        """End it: the bar closes, the batch's status line drops it."""
        if self.bar is not None:
            self.bar.close()
        self._write(force=True, finished=True)

    def _write(self, force: bool = False, finished: bool = False) -> None:
        if self.file is None or (not force and time.monotonic() - self._last < 1.0):
            return
        self._last = time.monotonic()
        state = {"desc": self.desc, "done": self.done, "total": self.total, "note": self.note, "finished": finished}
        tmp = f"{self.file}.{os.getpid()}.tmp"
        try:
            Path(tmp).write_text(json.dumps(state))
            os.replace(tmp, self.file)
        except OSError:  # a progress line is never worth failing a computation for
            Path(tmp).unlink(missing_ok=True)


def read(file: Path) -> dict | None:
    """The last state a kernel wrote to its progress ``file``, or None.

    Parameters
    ----------
    file : Path
        A kernel's ``STEWART_PROGRESS``.

    Returns
    -------
    dict or None
        ``desc``, ``done``, ``total``, ``note``, ``finished``.
    """
    try:
        return json.loads(Path(file).read_text())
    except (OSError, ValueError):
        return None


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m}m{s:02d}s" if m else f"{s}s"


class Board:
    """The batch's status line: each running notebook's cell (k of n), its elapsed time and its progress file.

    ``start(name, cells, file)`` when a notebook starts, ``cell(name, k)`` as each code cell starts,
    ``stop(name)`` when it ends. A thread prints the line every ``every`` seconds (in place on a
    terminal, a new line otherwise, every ``every_log`` seconds).

    Parameters
    ----------
    stream : file, optional
        Where the line goes (stderr by default).
    every, every_log : float
        Seconds between two lines on a terminal, and in a log.
    """

    def __init__(self, stream=None, every: float = 2.0, every_log: float = 30.0):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every = every if self.tty else every_log
        self.running: dict = {}
        self.lock = threading.Lock()
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stopped.set()
        self.thread.join(timeout=5)
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()

    def start(self, name: str, cells: int, file: Path | None = None) -> None:
        """A notebook starts.

        Parameters
        ----------
        name : str
            The notebook.
        cells : int
            Its code cells.
        file : Path, optional
            Its kernel's progress file (``STEWART_PROGRESS``).
        """
        with self.lock:
            self.running[name] = {"t0": time.monotonic(), "cells": cells, "cell": 0, "file": file}

    def cell(self, name: str, k: int) -> None:
        """Notebook ``name`` starts its k-th code cell (from 1).

        Parameters
        ----------
        name : str
            The notebook.
        k : int
            The cell.
        """
        with self.lock:
            if name in self.running:
                self.running[name]["cell"] = k

    def stop(self, name: str) -> None:
        """Notebook ``name`` ended (or failed): it leaves the status line.

        Parameters
        ----------
        name : str
            The notebook.
        """
        with self.lock:
            self.running.pop(name, None)

    def say(self, text: str) -> None:
        """Print a line of its own, clearing the status line on a terminal first.

        Parameters
        ----------
        text : str
            What to say.
        """
        with self.lock:
            self.stream.write(("\r\033[K" if self.tty else "") + text + "\n")
            self.stream.flush()

    def line(self) -> str:
        """The status line now.

        Returns
        -------
        str
            Each running notebook's cell, elapsed time and reported progress (empty: none runs).
        """
        parts = []
        with self.lock:
            items = list(self.running.items())
        for name, r in items:
            text = f"{name} cell {r['cell']}/{r['cells']} {_clock(time.monotonic() - r['t0'])}"
            state = read(r["file"]) if r["file"] is not None else None
            if state and not state.get("finished"):
                text += f" [{state['desc']}: {state['done']}/{state['total']}{' ' + state['note'] if state['note'] else ''}]"
            parts.append(text)
        return "running: " + " | ".join(parts) if parts else ""

    def _loop(self):
        while not self.stopped.wait(self.every):
            text = self.line()
            if not text:
                continue
            with self.lock:
                if self.tty:
                    self.stream.write("\r\033[K" + text[:200])
                else:
                    self.stream.write(text + "\n")
                self.stream.flush()
