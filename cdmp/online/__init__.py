"""The online layer: the 1 kHz planner, its safety filters, and execution on a robot arm.

- :mod:`~cdmp.online.planner`: :class:`Planner` (one compiled DMP step per control period);
- :mod:`~cdmp.online.step_functions`: the planner's compiled helpers (goal intake, time
  scaling + filter, advancing), built from the model's own functions;
- :mod:`~cdmp.online.reference`: :class:`Reference`, what one planner step returns;
- :mod:`~cdmp.online.filter`: the exact projection onto the twist bounds;
- :mod:`~cdmp.online.robot`: Pinocchio kinematics (Pinocchio loaded when used);
- :mod:`~cdmp.online.dense_qp`: the exact box-constrained QP and the polytope directions;
- :mod:`~cdmp.online.joint_filter`: the joint-space filter (one QP per step);
- :mod:`~cdmp.online.execution`: :func:`~cdmp.online.execution.execute` and its report.

Imports point down: planner -> step_functions, reference, filter; execution -> joint_filter
-> dense_qp, robot.
"""

from .filter import SafetyFilter
from .planner import Planner
from .reference import Reference

__all__ = ["Planner", "Reference", "SafetyFilter"]
