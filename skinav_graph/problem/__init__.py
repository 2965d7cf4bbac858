"""Layer 5, one run made ready for every solver: the ``model:`` settings (:mod:`.settings`), the static detection
and the initial alignment (:mod:`.alignment`) and the
:class:`~.problem.Problem` that gathers run, models and alignment (:mod:`.problem`). Built once per run and
handed to every solver, so that a comparison of solvers compares solvers.
"""
