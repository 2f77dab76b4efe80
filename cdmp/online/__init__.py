"""The online layer: the 1 kHz planner, its safety filters, and execution on a robot arm.

- :mod:`~cdmp.online.planner`: :class:`Planner` and :class:`Reference`;
- :mod:`~cdmp.online.filter`: the exact projection onto the twist bounds;
- :mod:`~cdmp.online.robot`, :mod:`~cdmp.online.joint_filter`: Pinocchio kinematics (loaded
  when used) and the joint-space filter.
"""

from .filter import SafetyFilter
from .planner import Planner, Reference

__all__ = ["Planner", "Reference", "SafetyFilter"]
