"""cdmp: composite (position + orientation) dynamic movement primitives with certified velocity limits.

Fit one demonstration, replay it toward new and moving goals, and keep the generated
linear and angular velocities inside a safe range. See README.md and DESIGN.md.
"""

from .errors import (CdmpError, CdmpWarning, CompilationError, InfeasibleLimitsError,
                     InvalidDemonstrationError, InvalidInputError, InvalidParameterError,
                     ModelFileError, ProblemError, SolverError, UnreachableError)
from .demonstration import Demonstration
from .limits import Envelope, Limits
from .dmp import CompositeDMP, DMPParams, Trajectory, fit
from .planner import Planner, Reference
from .filter import SafetyFilter
from .certify import Certificate, certify, largest_certified_envelope, smallest_certified_time_scale
from .robot import Robot, place_demonstration
from .joint_filter import ExecutionReport, JointFilter, execute, plot_execution
from . import quaternion, problem, report, builtin

__version__ = "0.1.0"

__all__ = [
    "CdmpError", "CdmpWarning", "CompilationError", "InfeasibleLimitsError",
    "InvalidDemonstrationError", "InvalidInputError", "InvalidParameterError", "ModelFileError",
    "ProblemError", "SolverError", "UnreachableError",
    "Demonstration", "Limits", "Envelope", "CompositeDMP", "DMPParams", "Trajectory", "fit",
    "Planner", "Reference", "SafetyFilter",
    "Certificate", "certify", "largest_certified_envelope", "smallest_certified_time_scale",
    "Robot", "place_demonstration", "JointFilter", "ExecutionReport", "execute", "plot_execution",
    "quaternion", "problem", "report", "builtin", "__version__",
]
