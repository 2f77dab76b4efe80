"""cdmp: composite (position + orientation) dynamic movement primitives with certified velocity limits.

Fit one demonstration, replay it toward new and moving goals, and keep the generated
linear and angular velocities inside a safe range. See README.md, DESIGN.md and
docs/architecture.md (the layers: model -> fitting, online, verification -> app).

``import cdmp`` loads only the exception tree; every other public name is imported on
first use (PEP 562), so heavy optional modules (matplotlib, Pinocchio, OSQP,
scipy.sparse) load only where they are needed.
"""

from __future__ import annotations

import importlib

from .errors import (
    CdmpError,
    CdmpWarning,
    CompilationError,
    EvaluationError,
    IncompatibleDemonstrationsError,
    InfeasibleLimitsError,
    InvalidDemonstrationError,
    InvalidInputError,
    InvalidParameterError,
    ModelFileError,
    OutputError,
    ProblemError,
    SolverError,
    UnreachableError,
)

__version__ = "0.1.0"

#: public name -> module that defines it (relative to this package)
_LAZY = {
    "Demonstration": ".demonstration",
    "Limits": ".limits", "Envelope": ".limits",
    "CompositeDMP": ".model.primitive", "DMPParams": ".model.params", "Trajectory": ".model.trajectory",
    "fit": ".fitting.fit",
    "Planner": ".online.planner", "Reference": ".online.planner", "SafetyFilter": ".online.filter",
    "Sequence": ".online.sequence",
    "Certificate": ".verification.certify", "certify": ".verification.certify",
    "largest_certified_envelope": ".verification.certify",
    "smallest_certified_time_scale": ".verification.certify",
    "Robot": ".online.robot", "place_demonstration": ".online.robot",
    "Sphere": ".online.obstacles", "Capsule": ".online.obstacles", "Box": ".online.obstacles",
    "HalfSpace": ".online.obstacles",
    "JointFilter": ".online.joint_filter", "ExecutionReport": ".online.execution",
    "execute": ".online.execution", "plot_execution": ".app.plot",
}
#: subpackages and modules reachable as attributes (``cdmp.quaternion.multiply``, ``cdmp.app``)
_MODULES = {"quaternion": ".quaternion", "batch": ".app.batch", "model": ".model", "fitting": ".fitting",
            "online": ".online",
            "verification": ".verification", "app": ".app", "io": ".io", "validate": ".validate",
            "choices": ".choices", "errors": ".errors", "limits": ".limits",
            "demonstration": ".demonstration"}

__all__ = [
    "CdmpError", "CdmpWarning", "CompilationError", "EvaluationError", "IncompatibleDemonstrationsError",
    "InfeasibleLimitsError",
    "InvalidDemonstrationError", "InvalidInputError", "InvalidParameterError", "ModelFileError", "OutputError",
    "ProblemError", "SolverError", "UnreachableError",
    *_LAZY, "quaternion", "__version__",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
    elif name in _MODULES:
        value = importlib.import_module(_MODULES[name], __name__)
    else:
        raise AttributeError(f"module 'cdmp' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | set(_MODULES))
