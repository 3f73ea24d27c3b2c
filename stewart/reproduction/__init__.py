"""The reproduction tooling, apart from the science: what turns the notebooks into figures, results and a report.

* :mod:`~stewart.reproduction.results`: a notebook run's staged, atomic outputs (:func:`results.start`,
  :class:`results.Run`: ``write``, ``savefig``, ``commit``) and the results' schema;
* :mod:`~stewart.reproduction.executions`: the execution key of a notebook (its code, the package,
  the lock, the kernel) and the manifest of what its run wrote;
* :mod:`~stewart.reproduction.pipeline`: ``make reproduce``, ``make params``, ``make record`` and git's
  clean filter (``python -m stewart.reproduction.pipeline``);
* :mod:`~stewart.reproduction.report`: ``make report``, the offline HTML report (its templates here);
* :mod:`~stewart.reproduction.lab`: ``make lab``.

The science (``stewart.*`` outside this folder) never imports it; a notebook imports
:mod:`~stewart.reproduction.results` to write its outputs.
"""
