"""``[robot]`` with ``[[sequence]]``: the chained primitives executed with the arm in the planner's loop.

:func:`cdmp.app.sequence_stage.solve_sequence` plans the sequence with
``SequencePlanner(..., robot=robot)`` (every segment a robot planner; the next one takes over the
arm's joint state at the switch, :mod:`cdmp.online.sequence`) and measures the joint reference as
the single-primitive robot stage does (:func:`cdmp.app.robot_stage.robot_stage`: the report's
``robot`` section, ``robot.png``, ``joint_trajectory.csv`` / ``.json``, the arm in ``view.html``).
This module holds the parts that are the sequence's own: the validation of ``[robot]`` beside
``[[sequence]]`` (:func:`check_sequence_robot`), the reachability of every segment's goal
(:func:`check_goals`), the per-step joint columns (:class:`JointColumns`) and the joint state at
each switch in the report's ``sequence`` entries (:func:`switch_joint_entries`).

The demonstrations and goals of a sequence are taken as given in the robot's base frame: one
placement per segment (``robot.place``, ``robot.tool_orientation``) would move each demonstration
by its own offset and break the chain, so those keys are refused here.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import ProblemError, UnreachableError, one_line

__all__ = ["check_sequence_robot", "check_goals", "JointColumns", "switch_joint_entries"]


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


class JointColumns:
    """The joint reference of a robot sequence planner, one row per step: what
    :class:`cdmp.app.plan_stage.PlannedTrajectory` holds with ``robot=`` (and
    :func:`cdmp.online.execution.loop_report` reads)."""

    def __init__(self, n: int, nj: int) -> None:
        z = np.empty
        self.joint_position, self.joint_velocity, self.joint_acceleration = z((n, nj)), z((n, nj)), z((n, nj))
        self.joint_active, self.step_seconds, self.deviation = np.zeros(n, bool), z(n), z(n)
        self._clock = time.perf_counter
        self._t0 = 0.0

    def start(self) -> None:
        """Call just before a step (its time is measured from here)."""
        self._t0 = self._clock()

    def record(self, k: int, ref, planner) -> None:
        """Row ``k`` from the step's reference and the planner after it."""
        self.step_seconds[k] = self._clock() - self._t0
        self.joint_position[k], self.joint_velocity[k] = ref.joint_position, ref.joint_velocity
        self.joint_acceleration[k] = ref.joint_acceleration
        self.joint_active[k] = planner.joint_stage.info.status != "free"
        self.deviation[k] = planner.deviation[0]

    def fields(self, planner, robot) -> dict:
        """Keyword arguments of :class:`~cdmp.app.plan_stage.PlannedTrajectory`."""
        return {"joint_position": self.joint_position, "joint_velocity": self.joint_velocity,
                "joint_acceleration": self.joint_acceleration, "joint_position_end": planner.joint_position,
                "joint_names": list(robot.joint_names), "joint_active": self.joint_active,
                "step_seconds": self.step_seconds, "deviation": self.deviation}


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
