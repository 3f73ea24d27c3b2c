"""The mixin of the package's result dataclasses (a bottom layer: every study may use it).

A result is a frozen dataclass whose ``as_dict()`` is what a results file holds of it: every field,
recursively as plain dicts, but those marked not to save (:func:`unsaved`: a wall time, a trajectory,
the set-up a search ran with) and, where marked so (:func:`optional`), those that are None.
"""
from __future__ import annotations

import copy
import dataclasses

__all__ = ["Record", "unsaved", "optional"]


def unsaved(**kw):
    """A dataclass field that ``as_dict()`` leaves out (a wall time, a trajectory, a set-up, bulk arrays).

    Parameters
    ----------
    **kw
        Further arguments of :func:`dataclasses.field` (``default``, ``repr``, ...).

    Returns
    -------
    dataclasses.Field
        Marked not to save.
    """
    return dataclasses.field(metadata={"save": False}, **kw)


def optional(**kw):
    """A dataclass field that ``as_dict()`` leaves out when it is None.

    Parameters
    ----------
    **kw
        Further arguments of :func:`dataclasses.field`.

    Returns
    -------
    dataclasses.Field
        Marked to be left out when None.
    """
    return dataclasses.field(metadata={"omit_none": True}, **kw)


def _plain(value):
    """``value`` as :func:`dataclasses.asdict` turns a field's value, but a record by its own ``as_dict()``."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return value.as_dict() if isinstance(value, Record) else dataclasses.asdict(value)
    if isinstance(value, (list, tuple)) and not hasattr(value, "_fields"):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return copy.deepcopy(value)


class Record:
    """Mixin of the package's result dataclasses: ``as_dict()`` is its saved fields, recursively."""

    def as_dict(self) -> dict:
        """The fields, recursively, as plain dicts and lists (for results files and tables).

        Fields made with :func:`unsaved` are left out, and those made with :func:`optional` when None.

        Returns
        -------
        dict
            One entry per saved field.
        """
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not f.metadata.get("save", True) or (value is None and f.metadata.get("omit_none")):
                continue
            out[f.name] = _plain(value)
        return out
