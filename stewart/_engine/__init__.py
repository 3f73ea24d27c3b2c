"""The compiled engine: the paper's step equations, the closed loop, and the loops generated from it.

One file per concern, bottom to top (``tests/conventions/test_layers.py`` declares the order):

* :mod:`~stewart._engine.sources`: the engine's files, their hash, and Numba's cache keyed on all
  of them (an edit of any file recompiles every cached kernel);
* :mod:`~stewart._engine.elementary`: :func:`fma`, :func:`cbrt`, :func:`sincos`, :func:`sign`,
  :func:`root`;
* :mod:`~stewart._engine.layout`: the counts, the observers' registry (:data:`ADDED_OBSERVERS`),
  the rows of the loop's array V and the typed tuples the loop takes;
* :mod:`~stewart._engine.equations`: the paper's step equations, one function each (observers
  (7) and (14), injection (11), filter (12), Euler, the wind's rotation, the implicit corrections);
* :mod:`~stewart._engine.signals`: the offline differentiators and filter, the noise, the record times;
* :mod:`~stewart._engine.plants`: the linear plant (2) and the nonlinear Lagrangian plant;
* :mod:`~stewart._engine.phases`: the phases of one step;
* :mod:`~stewart._engine.loop`: :func:`closed_loop`, the one body of the loop;
* :mod:`~stewart._engine.high_gain`: an added observer's kernels (the extended high-gain observer);
* :mod:`~stewart._engine.weave`, :mod:`~stewart._engine.specialize`, :mod:`~stewart._engine.fuse`,
  :mod:`~stewart._engine.generate`: the added observers woven in and the phases substituted, the
  one-lane loop by partial evaluation, the loop of a block of lanes with its passes fused, and the
  generated modules that are what runs.

This package's namespace is the kernels' one namespace (every public name of the files from
``sources`` to ``loop``): what a generated module imports, and the names the specializer reads
its constants from. The weaver, specializer and generator are imported as modules.
"""
from . import sources  # first: registers the cache locators before any kernel is decorated
from .elementary import *  # noqa: F403
from .layout import *  # noqa: F403
from .equations import *  # noqa: F403
from .signals import *  # noqa: F403
from .plants import *  # noqa: F403
from .phases import *  # noqa: F403
from .loop import *  # noqa: F403
from . import elementary, equations, layout, loop, phases, plants, signals
from .sources import source_of

__all__ = ["source_of", *elementary.__all__, *layout.__all__, *equations.__all__, *signals.__all__,
           *plants.__all__, *phases.__all__, *loop.__all__]
