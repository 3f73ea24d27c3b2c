"""Old public names kept for one release, each warning that it is going (PEP 562 module ``__getattr__``)."""
from __future__ import annotations

import warnings

__all__ = ["renamed"]


def renamed(module: str, aliases: dict):
    """A module ``__getattr__`` serving renamed attributes with a ``DeprecationWarning``.

    Parameters
    ----------
    module : str
        The module's ``__name__``.
    aliases : dict
        ``{old name: (new name, value, hint)}``; the hint ends the warning's message.

    Examples
    --------
    >>> import warnings
    >>> __getattr__ = renamed("m", {"OLD": ("NEW", 1, "same value")})
    >>> with warnings.catch_warnings(record=True) as w:
    ...     warnings.simplefilter("always")
    ...     __getattr__("OLD"), str(w[0].message)
    (1, 'm.OLD is renamed NEW (same value); the alias goes in the next release')
    """
    def __getattr__(name):
        if name in aliases:
            new, value, hint = aliases[name]
            warnings.warn(f"{module}.{name} is renamed {new} ({hint}); the alias goes in the next release",
                          DeprecationWarning, stacklevel=2)
            return value
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    return __getattr__
