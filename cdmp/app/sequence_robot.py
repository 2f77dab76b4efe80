"""``[robot]`` with ``[[sequence]]``: the chained primitives executed with the arm in the planner's loop.

:func:`cdmp.app.sequence_stage.solve_sequence` plans the sequence with
``SequencePlanner(..., robot=robot)`` (every segment a robot planner; the next one takes over the
arm's joint state at the switch, :mod:`cdmp.online.sequence`) and measures the joint reference as
the single-primitive robot stage does (:func:`cdmp.app.robot_stage.robot_stage`: the report's
``robot`` section, ``robot.png``, ``joint_trajectory.csv`` / ``.json``, the arm in ``view.html``).
This module holds the parts that are the sequence's own: the validation of ``[robot]`` beside
``[[sequence]]`` (:func:`check_sequence_robot`), the reachability of every segment's goal
(:func:`check_goals`) and the joint state at
each switch in the report's ``sequence`` entries (:func:`switch_joint_entries`).

The demonstrations and goals of a sequence are taken as given in the robot's base frame: one
placement per segment (``robot.place``, ``robot.tool_orientation``) would move each demonstration
by its own offset and break the chain, so those keys are refused here.
"""

from __future__ import annotations

import numpy as np

from ..errors import ProblemError, UnreachableError, one_line

__all__ = ["check_sequence_robot", "check_goals", "switch_joint_entries"]


def check_sequence_robot(data: dict, source: str) -> None:
    """``[robot]`` beside ``[[sequence]]`` (the raw problem table): ``place`` and
    ``tool_orientation`` must keep the demonstrations as they are, and the motion starts at rest."""
    robot = data.get("robot")
    if not isinstance(robot, dict):
        return
    for key, keep in (("place", "none"), ("tool_orientation", "keep")):
        if key in robot and robot[key] != keep:
            raise ProblemError(one_line(
                f"{source}: robot.{key}: {robot[key]!r} is not supported with [[sequence]] (each segment's "
                f"demonstration would be moved by its own offset and the chain would break); give the "
                f"demonstrations and goals in the robot's base frame and remove robot.{key} (or set "
                f"{key} = {keep!r})"))
    task = data.get("task")
    if isinstance(task, dict):
        for key in ("start_velocity", "start_angular_velocity"):
            v = task.get(key)
            if isinstance(v, list) and any(x != 0 for x in v if isinstance(x, (int, float))):
                raise ProblemError(one_line(f"{source}: task.{key}: with [robot] the arm starts at rest; remove "
                                            f"task.{key} (or set it to [0, 0, 0])"))


def check_goals(robot, models, U) -> None:
    """Every segment's goal pose at the end of its schedule is reachable (else
    :class:`cdmp.UnreachableError` naming the segment), checked before the loop runs."""
    for i, (m, u) in enumerate(zip(models, U)):
        G = m.structure.goal.split(u[:, -1])
        try:
            robot.inverse_kinematics(G["position"], G.get("orientation"), restarts=4)
        except UnreachableError as e:
            raise UnreachableError(f"sequence[{i}] goal pose: {e}", distance=e.distance) from e


def switch_joint_entries(traj, switch: dict, window: slice, dt: float, robot) -> dict:
    """The joint state handed over at ``switch`` (an entry of ``planner.switches``) and the joint
    reference's peaks within ``window`` of it: ``switch_joint_position``, ``switch_joint_velocity``
    (rad, rad/s), ``peak_joint_velocity_ratio_at_switch`` (largest ``|q'_i| / q'_max,i``) and
    ``peak_joint_acceleration_at_switch`` (rad/s², the largest backward difference of the joint
    velocities, at rest before the start), all read from the emitted joint positions."""
    q = np.vstack([traj.joint_position, traj.joint_position_end[None]])
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(np.vstack([np.zeros(q.shape[1]), qd]), axis=0) / dt
    return {"switch_joint_position": np.asarray(switch["joint_position"]).tolist(),
            "switch_joint_velocity": np.asarray(switch["joint_velocity"]).tolist(),
            "peak_joint_velocity_ratio_at_switch": float((np.abs(qd[window]) / robot.velocity_limits).max()),
            "peak_joint_acceleration_at_switch": float(np.abs(qdd[window]).max())}
