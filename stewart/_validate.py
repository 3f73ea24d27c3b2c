"""The package's one set of argument checks.

Every public function and every notebook's first code cell checks its inputs with these, before
any work. A wrong *type* raises ``TypeError`` and a wrong *value* ``ValueError``; each message
names the parameter, says what is allowed and shows what was given:

>>> positive("dt", -1.0)
Traceback (most recent call last):
...
ValueError: dt must be a finite number > 0, got -1.0
>>> positive("dt", "0.1")
Traceback (most recent call last):
...
TypeError: dt must be a real number, got str '0.1'
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

__all__ = ["scheduler", "real", "positive", "nonnegative", "in_range", "integer", "boolean", "choice", "array",
           "executor", "interval", "each", "optional"]


# Each check's docstring repeats the same two Parameters entries (name, value): numpydoc, help() and
# tests/conventions/test_docstrings.py read each function's own docstring, so the repetition is deliberate.


def _finite(name, value, ok, what: str) -> float:
    _type_real(name, value)
    v = float(value)
    if not (math.isfinite(v) and ok(v)):
        raise ValueError(f"{name} must be a finite number{what}, got {_show(value)}")
    return v


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def real(name: str, value) -> float:
    """A finite real number (bool excluded) as a float.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    float
        The value as a float.
    """
    return _finite(name, value, math.isfinite, "")


def positive(name: str, value) -> float:
    """A finite number > 0.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    float
        The value as a float.
    """
    return _finite(name, value, lambda v: v > 0, " > 0")


def nonnegative(name: str, value) -> float:
    """A finite number >= 0.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    float
        The value as a float.
    """
    return _finite(name, value, lambda v: v >= 0, " >= 0")


def in_range(name: str, value, low: float, high: float, *, closed: tuple[bool, bool] = (False, False)) -> float:
    """A finite number in the interval from ``low`` to ``high`` (open unless ``closed`` says otherwise).

    >>> in_range("p", 0.1, 0.0, 1.0)
    0.1

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    low, high : float
        The interval's ends.
    closed : (bool, bool)
        Whether each end is included.

    Returns
    -------
    float
        The value as a float.
    """
    _type_real(name, value)
    v = float(value)
    lo_ok = v >= low if closed[0] else v > low
    hi_ok = v <= high if closed[1] else v < high
    if not (math.isfinite(v) and lo_ok and hi_ok):
        brackets = ("[" if closed[0] else "(") + f"{low:g}, {high:g}" + ("]" if closed[1] else ")")
        raise ValueError(f"{name} must be in {brackets}, got {_show(value)}")
    return v


def integer(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """An integer (an int, or an integral NumPy integer; not a bool or a float) within bounds.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    minimum, maximum : int, optional
        Bounds, inclusive.

    Returns
    -------
    int
        The value as an int.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {_show(value)}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        if maximum is None:
            allowed = f">= {minimum}"
        elif minimum is None:
            allowed = f"<= {maximum}"
        else:
            allowed = f"in {minimum}..{maximum}"
        raise ValueError(f"{name} must be an integer {allowed}, got {_show(value)}")
    return v


def boolean(name: str, value) -> bool:
    """True or False (a NumPy bool too).

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    bool
        The value as a bool.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {_show(value)}")
    return bool(value)


def choice(name: str, value, options: Sequence):
    """One of ``options``.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    options : sequence
        The allowed values.

    Returns
    -------
    object
        The value, one of the options.
    """
    if not isinstance(value, str) and all(isinstance(o, str) for o in options):
        raise TypeError(f"{name} must be one of {tuple(options)}, got {type(value).__name__} {_show(value)}")
    if value not in options:
        raise ValueError(f"{name} must be one of {tuple(options)}, got {_show(value)}")
    return value


def array(name: str, value, shape: tuple, *, positive: bool = False) -> np.ndarray:
    """A finite float array of the given ``shape`` (``None`` in ``shape`` matches any length).

    >>> array("x0", [1, 2, 3, 4, 5, 6], (6,)).dtype
    dtype('float64')

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    shape : tuple
        The required shape; None matches any length.
    positive : bool
        Require every entry > 0.

    Returns
    -------
    ndarray
        A float copy of the value.
    """
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be an array of numbers with shape {_fmt_shape(shape)}, "
                        f"got {type(value).__name__} {_show(value)}")
    try:
        raw = np.asarray(value)
        if np.iscomplexobj(raw):  # float() would drop the imaginary part with a mere warning
            raise TypeError(f"{name} must be real, got complex entries {_show(value)}")
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        if "must be real" in str(exc):
            raise
        raise TypeError(f"{name} must be an array of numbers with shape {_fmt_shape(shape)}, "
                        f"got {_show(value)}") from None
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        raise ValueError(f"{name} must have shape {_fmt_shape(shape)}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {_show(value)}")
    if positive and not np.all(a > 0):
        raise ValueError(f"{name} must be positive, got {_show(value)}")
    return a


def executor(name: str, value):
    """None, or an object with a callable ``submit`` (a ``concurrent.futures.Executor``, dask's included).

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    object or None
        The value.
    """
    if value is not None and not callable(getattr(value, "submit", None)):
        raise TypeError(f"{name} must be None or an executor with a submit() method "
                        f"(concurrent.futures.Executor), got {type(value).__name__}")
    return value


#: Address schemes a dask scheduler listens on.
SCHEDULER_SCHEMES = ("tcp://", "tls://", "ucx://", "inproc://", "ws://", "wss://")


def scheduler(name: str, value):
    """None, ``"local"``, or a dask scheduler address (``"tcp://host:8786"``): where heavy work runs.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.

    Returns
    -------
    str or None
        The value.
    """
    if value is None:
        return None
    if not isinstance(value, str):
        raise TypeError(f"{name} must be None, \"local\" or a dask scheduler address (str), got {type(value).__name__}")
    if value != "local" and not (value.startswith(SCHEDULER_SCHEMES) and len(value) > value.index("//") + 2):
        raise ValueError(f"{name} must be None (this machine's threads), \"local\" (a dask LocalCluster here) or a "
                         f"dask scheduler address starting with one of {SCHEDULER_SCHEMES}, got {value!r}")
    return value


def interval(name: str, value, within: tuple[float, float] | None = None) -> tuple[float, float]:
    """A pair (start, end) of finite numbers with start < end, optionally inside ``within``.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    within : (float, float), optional
        Closed bounds the pair must lie in (a window inside a horizon [0, T], say).

    Returns
    -------
    (float, float)
        The pair as floats.

    Examples
    --------
    >>> interval("window", [6.0, 20.0], within=(0.0, 12.0))
    Traceback (most recent call last):
    ...
    ValueError: window must lie in [0, 12], got [6.0, 20.0]
    """
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) and not isinstance(value, np.ndarray):
        raise TypeError(f"{name} must be a pair (start, end), got {type(value).__name__} {_show(value)}")
    if len(value) != 2:
        raise ValueError(f"{name} must be a pair (start, end), got {len(value)} entries: {_show(value)}")
    lo, hi = real(f"{name}[0]", value[0]), real(f"{name}[1]", value[1])
    if not lo < hi:
        raise ValueError(f"{name} must be (start, end) with start < end, got {_show(value)}")
    if within is not None and not (within[0] <= lo and hi <= within[1]):
        raise ValueError(f"{name} must lie in [{within[0]:g}, {within[1]:g}], got {_show(value)}")
    return lo, hi


def each(name: str, values, check, **kwargs) -> list:
    """A non-empty list whose every entry passes ``check`` (named ``name[i]`` in its message).

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    values : object
        What was given; a list, tuple or array (a string is refused).
    check : callable
        One of this module's checks, applied as ``check(f"{name}[{i}]", v, **kwargs)``.
    **kwargs
        Passed to ``check``.

    Returns
    -------
    list
        The checked entries.

    Examples
    --------
    >>> each("eps_list", [1e-6, 1e-3], positive)
    [1e-06, 0.001]
    >>> each("eps_list", [1e-6, 0.0], positive)
    Traceback (most recent call last):
    ...
    ValueError: eps_list[1] must be a finite number > 0, got 0.0
    """
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise TypeError(f"{name} must be a list, got {type(values).__name__} {_show(values)}")
    values = list(values)
    if not values:
        raise ValueError(f"{name} must not be empty")
    return [check(f"{name}[{i}]", v, **kwargs) for i, v in enumerate(values)]


def optional(check, name: str, value, *args, **kwargs):
    """``None``, or ``check(name, value, ...)``.

    Parameters
    ----------
    check : callable
        The check to apply when ``value`` is not None.
    name : str
        The parameter's name, for the message.
    value : object
        What was given.
    *args, **kwargs
        Passed on to ``check``.

    Returns
    -------
    object or None
        None, or what ``check`` returns.
    """
    return None if value is None else check(name, value, *args, **kwargs)


def _type_real(name, value):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {_show(value)}")


def _fmt_shape(shape) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
