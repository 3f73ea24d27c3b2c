"""Shared parameters written once: a docstring's marker line becomes their numpydoc entries, in the signature's order.

The run settings (:func:`stewart.settings.run_settings`) and the claim set-up
(:func:`stewart.falsify.claim_setup`) are keywords of many functions, each described once in a table;
the functions that take them carry a marker line (``%(run_settings)s``) where the entries go.
"""
from __future__ import annotations

__all__ = ["fill_parameters"]


def _entries(lines, indent):
    """Split the lines of a Parameters section into entries: (names, lines), each from its ``name : type`` line."""
    out = []
    for line in lines:
        head = line.startswith(indent) and not line.startswith(indent + " ") and line.strip()
        if head:
            names = [n.strip() for n in line.strip().split(" : ")[0].split(",")]
            out.append((names, [line]))
        elif out and line.strip():
            out[-1][1].append(line)
    return out


def fill_parameters(doc: str, marker: str, entries: dict, order) -> str:
    """``doc`` with its ``marker`` line replaced by ``entries``, and its Parameters in the order ``order``.

    A parameter the docstring describes itself keeps its own description; each other one of
    ``entries`` is written where the marker stood. Then every entry of the Parameters section is
    put at its parameter's place in ``order`` (the signature), as numpydoc asks.

    Parameters
    ----------
    doc : str
        A numpydoc docstring with exactly one ``marker`` line in its Parameters section.
    marker : str
        The line's text (``"%(run_settings)s"``).
    entries : dict of str to str
        Name -> its entry (``"name : type"``, then the description indented by four spaces).
    order : sequence of str
        The signature's parameters.

    Returns
    -------
    str
        The docstring with the entries.

    Raises
    ------
    ValueError
        ``doc`` has no marker line, or more than one.
    """
    lines = doc.splitlines()
    at = [i for i, line in enumerate(lines) if line.strip() == marker]
    if len(at) != 1:
        raise ValueError(f"a docstring that takes shared parameters needs exactly one {marker!r} line, found {len(at)}")
    indent = lines[at[0]][:len(lines[at[0]]) - len(lines[at[0]].lstrip())]
    start = max(i for i in range(at[0]) if lines[i].strip() == "Parameters") + 2  # after the header and its dashes
    stop = next((i - 1 for i in range(at[0] + 1, len(lines) - 1)
                 if lines[i].startswith(indent) and lines[i].strip() and set(lines[i + 1].strip()) == {"-"}), len(lines))
    section = [line for line in lines[start:stop] if line.strip() != marker]
    own = _entries(section, indent)
    documented = {n for names, _ in own for n in names}
    added = [([name], [indent + row for row in entries[name].splitlines()]) for name in entries if name not in documented]
    rank = {name: i for i, name in enumerate(order)}
    body = sorted(own + added, key=lambda e: min(rank.get(n, len(rank)) for n in e[0]))
    return "\n".join(lines[:start] + [row for _, rows in body for row in rows] + lines[stop:])
