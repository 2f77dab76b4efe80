"""The application layer: problem files, built-in problems, reports, the ``cdmp`` command and figures.

Nothing below this layer imports from it.
"""
