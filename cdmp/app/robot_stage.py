"""The robot stage: the ``[robot]`` arm, and the planned reference executed on it.

Pinocchio is loaded by :class:`cdmp.Robot` when an arm is built, OSQP by the joint-space filter
when it runs; importing this module loads neither.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from ..demonstration import Demonstration
from ..limits import Limits
from ..model.trajectory import Trajectory
from ..online.execution import ExecutionReport, execute
from ..online.robot import Robot, place_demonstration
from .problem import Problem, no_progress

__all__ = ["load_robot", "robot_stage"]



def load_robot(problem: Problem, demo: Demonstration) -> tuple[Robot, Demonstration]:
    """The ``[robot]`` arm, and the demonstration placed in its workspace when asked.

    ``robot.place = "start" | "middle"`` translates the demonstration so that its start (or the
    midpoint of start and end) lies at the arm's home pose (``"none"``, the default: the
    demonstration is already in the robot's base frame); ``robot.tool_orientation = "home"``
    rotates all orientations by one constant rotation so that the first is the home orientation.
    """
    r = problem.robot
    if "urdf" in r:
        robot = Robot.from_urdf(problem.path(r["urdf"]), frame=r.get("frame"))
    else:
        robot = Robot.load(r["name"], frame=r.get("frame"))
    place = r.get("place", "none")
    if place != "none" or r.get("tool_orientation", "keep") != "keep":
        demo = place_demonstration(demo, robot, anchor="start" if place == "none" else place,
                                   orientation=r.get("tool_orientation", "keep"))
    return robot, demo


def robot_stage(robot: Robot, problem: Problem, traj: Trajectory, limits: Limits,
                progress: Callable[[str], None] = no_progress) -> tuple[ExecutionReport, dict]:
    """Execute the planned reference on the arm (joint-space QP filter, kinematic simulation).

    Returns the :class:`cdmp.ExecutionReport` and the report's ``robot`` section
    (``name, joint_velocity_violations, joint_position_violations, peak_joint_velocity_ratio,
    max_tracking_error_position, max_tracking_error_orientation`` and more)."""
    progress(f"executing on {robot.name} (joint-space filter)")
    t0 = time.perf_counter()
    ex = execute(robot, traj, limits=limits)
    section = {"frame": robot.frame, **ex.to_dict()["robot"], "seconds": time.perf_counter() - t0}
    progress(f"executed in {section['seconds']:.2f} s: {section['joint_velocity_violations']} joint-velocity and "
             f"{section['joint_position_violations']} joint-position violation(s), tracking error "
             f"{1e3 * section['max_tracking_error_position']:.3g} mm")
    return ex, section
