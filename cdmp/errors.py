"""The exception tree of cdmp.

Every exception that cdmp raises on purpose derives from :class:`CdmpError`.
Each one carries a message that says what was wrong, where, and how to fix it.
The subclasses also derive from the closest built-in exception (``ValueError``,
``RuntimeError``, ``OSError``) so that generic handlers keep working.
"""

from __future__ import annotations

__all__ = [
    "CdmpError",
    "InvalidDemonstrationError",
    "IncompatibleDemonstrationsError",
    "InvalidParameterError",
    "InvalidInputError",
    "InfeasibleLimitsError",
    "SolverError",
    "UnreachableError",
    "ModelFileError",
    "ProblemError",
    "CompilationError",
    "EvaluationError",
    "OutputError",
    "CdmpWarning",
    "one_line",
]


class CdmpError(Exception):
    """Root of every error cdmp raises on purpose."""


class InvalidDemonstrationError(CdmpError, ValueError):
    """The demonstration samples cannot be used (NaN, shapes, time, quaternions...)."""


class IncompatibleDemonstrationsError(InvalidDemonstrationError):
    """Several demonstrations cannot make one skill: some have orientation and some not, or they
    are too different to align (different skills). ``residual`` holds each one's alignment
    residual (relative to the motion's extent) when that was the reason."""

    def __init__(self, message: str, residual: list | None = None):
        super().__init__(message)
        self.residual = None if residual is None else list(residual)


class InvalidParameterError(CdmpError, ValueError):
    """A DMP, fitting, limit or task parameter is out of its valid range."""


class InvalidInputError(CdmpError, ValueError):
    """A run-time input (start, goal, state) is malformed."""


class InfeasibleLimitsError(CdmpError, ValueError):
    """No weights (or no plan) can satisfy the requested limits.

    Attributes
    ----------
    smallest_feasible : dict
        The smallest bounds that can be met, keyed by limit name (when computed).
    feasible_time_scale : float or None
        The time scale at which the requested bounds become feasible (when computed).
    """

    def __init__(self, message: str, smallest_feasible: dict | None = None,
                 feasible_time_scale: float | None = None):
        super().__init__(message)
        self.smallest_feasible = dict(smallest_feasible or {})
        self.feasible_time_scale = feasible_time_scale


class SolverError(CdmpError, RuntimeError):
    """A numerical solver (IPOPT, OSQP) failed; ``status`` holds its status."""

    def __init__(self, message: str, status: str | None = None):
        super().__init__(message)
        self.status = status


class UnreachableError(CdmpError, ValueError):
    """A pose cannot be reached by the robot; ``distance`` says by how far."""

    def __init__(self, message: str, distance: float | None = None):
        super().__init__(message)
        self.distance = distance


class ModelFileError(CdmpError, OSError):
    """A model file is missing, malformed, truncated or of another schema version."""


class ProblemError(CdmpError, ValueError):
    """A problem file (TOML) is malformed; the message names the field."""


class CompilationError(CdmpError, RuntimeError):
    """Generated C code could not be compiled (cdmp falls back to interpreted code)."""


class EvaluationError(CdmpError, FloatingPointError):
    """A compiled or interpreted model function failed to evaluate (non-finite or invalid inputs)."""


class OutputError(CdmpError, OSError):
    """A result (model, report, trajectory, figure, output folder) cannot be written where asked;
    the message names the target, not a temporary file."""


class CdmpWarning(UserWarning):
    """Something was repaired (e.g. quaternion sign flips); the message says what and how often."""


def one_line(msg: object) -> str:
    """``msg`` as one line (white space folded): the form of every message cdmp prints."""
    return " ".join(str(msg).split()) or "(no message)"
