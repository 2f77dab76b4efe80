"""One-line progress messages from long library calls (C compilation, the constrained fit, certification).

The library calls :func:`say` at coarse milestones (a model structure compiled to C, an NLP round
solved, an envelope checked, certification parts started); nothing is printed unless a listener is set with
:func:`set_listener` -- the ``cdmp`` command sets its progress printer (silent with ``--quiet``).
A library user can do the same, e.g. ``cdmp.progress.set_listener(print)``, or use
:func:`listening` as a context manager.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

__all__ = ["say", "set_listener", "listening", "COMPILING"]

#: How the one-time C compilation of a model structure is announced (cdmp.model.compiled).
COMPILING = "compiling "

_LISTENER: Callable[[str], None] | None = None


def say(message: str) -> None:
    """Pass ``message`` to the listener, if one is set."""
    if _LISTENER is not None:
        _LISTENER(message)


def set_listener(listener: Callable[[str], None] | None) -> Callable[[str], None] | None:
    """Set the listener (None: silent); returns the previous one."""
    global _LISTENER
    old, _LISTENER = _LISTENER, listener
    return old


@contextlib.contextmanager
def listening(listener: Callable[[str], None] | None) -> Iterator[None]:
    """``with listening(print): cdmp.fit(...)``: the listener for the block, restored after."""
    old = set_listener(listener)
    try:
        yield
    finally:
        set_listener(old)
