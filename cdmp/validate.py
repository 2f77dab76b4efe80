"""The one set of input validators: numbers, vectors, unit quaternions and choices.

Each raises the exception class it is given (default :class:`~cdmp.InvalidParameterError`)
with a message that names the input and says what it must be. Problem files use the same
functions with ``strict=True`` (plain TOML numbers only).
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Collection
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import InvalidInputError, InvalidParameterError

__all__ = ["number", "vector", "unit_quaternion", "choice", "UNIT_TOL"]

#: Quaternions whose norm is within this of 1 are normalised; others are rejected.
UNIT_TOL = 1e-2


def _say(name: str, msg: str) -> str:
    return f"{name} {msg}" if name else msg


def number(v: Any, name: str = "", *, positive: bool = False, nonneg: bool = False, integer: bool = False,
           lo: float | None = None, hi: float | None = None, unit: str = "", strict: bool = False,
           error: type[Exception] = InvalidParameterError) -> float:
    """``v`` as a finite ``float`` (``int`` with ``integer=True``) within the stated range.

    ``strict``: only real numbers are accepted (no strings, no booleans); otherwise anything
    ``float()`` accepts except booleans. Integers too large for a float are rejected, not
    overflowed.
    """
    if isinstance(v, (bool, np.bool_)) or (strict and not isinstance(v, numbers.Real)):
        raise error(_say(name, f"must be {'an integer' if integer else 'a number'}, got {v!r:.60}"))
    if integer and not isinstance(v, numbers.Integral):
        raise error(_say(name, f"must be an integer, got {v!r:.60}"))
    try:
        x = int(v) if integer else float(v)
        finite = math.isfinite(float(x))
    except OverflowError:
        raise error(_say(name, "is too large (more than 1e308)")) from None
    except (TypeError, ValueError):
        raise error(_say(name, f"must be a number, got {v!r:.60}")) from None
    if not finite:
        raise error(_say(name, f"must be finite, got {v!r}"))
    u = f" {unit}" if unit else ""
    if positive and not x > 0:
        raise error(_say(name, f"must be > 0{u}, got {v!r}"))
    if nonneg and x < 0:
        raise error(_say(name, f"must be >= 0{u}, got {v!r}"))
    if lo is not None and x < lo:
        raise error(_say(name, f"must be >= {lo}{u}, got {v!r}"))
    if hi is not None and x > hi:
        raise error(_say(name, f"must be <= {hi}{u}, got {v!r}"))
    return x


def vector(v: npt.ArrayLike | None, n: int, name: str = "", default: npt.ArrayLike | None = None, *,
           strict: bool = False, error: type[Exception] = InvalidInputError) -> np.ndarray | None:
    """``n`` finite numbers as a float array (a copy); ``None`` gives ``default`` (or None)."""
    if v is None:
        return None if default is None else np.array(default, dtype=float)
    if strict:
        if not isinstance(v, (list, tuple)):
            raise error(_say(name, f"must be a list of {n} numbers, got {v!r:.60}"))
        if len(v) != n:
            raise error(_say(name, f"must have {n} values, got {len(v)}"))
        return np.array([number(x, strict=True, error=error) for x in v], dtype=float)
    try:
        a = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError) as e:
        raise error(_say(name, f"must be {n} numbers, got {v!r:.60}")) from e
    if a.size != n:
        raise error(_say(name, f"must have {n} values, got {a.size}"))
    if not np.isfinite(a).all():
        raise error(_say(name, f"must be finite, got {a}"))
    return a


def unit_quaternion(q: npt.ArrayLike | None, name: str = "", default: npt.ArrayLike | None = None, *,
                    tol: float = UNIT_TOL, strict: bool = False,
                    error: type[Exception] = InvalidInputError) -> np.ndarray | None:
    """A unit quaternion ``[w, x, y, z]`` (normalised when its norm is within ``tol`` of 1)."""
    a = vector(q, 4, name, default, strict=strict, error=error)
    if a is None:
        return None
    nrm = float(np.linalg.norm(a))
    if abs(nrm - 1.0) > tol:
        raise error(_say(name, f"must be a unit quaternion [w, x, y, z] (norm 1 +- {tol:g}), "
                               f"its norm is {nrm:.6g}"))
    return a / nrm


def choice(v: Any, options: Collection[Any], name: str = "", *, error: type[Exception] = InvalidParameterError) -> str:
    """``v`` if it is one of ``options``; otherwise an error that lists them (and the nearest)."""
    if isinstance(v, str) and v in options:
        return v
    near = difflib.get_close_matches(str(v)[:100], [str(o) for o in options], n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    raise error(_say(name, f"must be one of {', '.join(repr(o) for o in options)}, got {v!r:.60}{hint}"))
