"""The application layer: problem files, built-in problems, the solve stages, reports, the ``cdmp``
command and figures.

Modules: :mod:`~cdmp.app.schema` (the fields of a problem file) and :mod:`~cdmp.app.problem`
(reading and validating one), :mod:`~cdmp.app.builtin` (built-in demonstrations and problems),
the stages :mod:`~cdmp.app.fit_stage`, :mod:`~cdmp.app.plan_stage`, :mod:`~cdmp.app.certify_stage`,
:mod:`~cdmp.app.robot_stage` and what they measure (:mod:`~cdmp.app.metrics`), the driver
:mod:`~cdmp.app.report` (``solve``, ``report.json``), :mod:`~cdmp.app.cli` (the ``cdmp`` command)
and :mod:`~cdmp.app.plot` (figures; matplotlib is imported only when drawing).

Nothing below this layer imports from it.
"""
