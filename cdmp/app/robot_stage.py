"""The robot stage: the ``[robot]`` arm, its report section, and the joint trajectory for a driver.

With ``[robot]``, :func:`cdmp.app.report.solve` plans with the arm in the planner's loop
(:func:`cdmp.app.plan_stage.planner_planner` with ``robot=``: joint limits in the same filter, the
reference is the forward kinematics of the joint reference); :func:`robot_stage` then measures the
joint reference (:func:`cdmp.online.execution.loop_report`). A trajectory without a joint
reference (e.g. from :func:`cdmp.app.plan_stage.rollout_planner`) is executed offline instead
(:func:`cdmp.execute`, the joint-space filter replaying it). :func:`write_joint_trajectory` writes
``t, q, q'`` as CSV and as JSON shaped like a ROS ``trajectory_msgs/JointTrajectory``.

Pinocchio is loaded by :class:`cdmp.Robot` when an arm is built, OSQP by the joint-space filter
when it runs; importing this module loads neither.
"""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Callable

import numpy as np

from ..demonstration import Demonstration
from ..errors import InvalidInputError
from ..io import atomic_write_json, atomic_write_text
from ..limits import Limits
from ..model.trajectory import Trajectory
from ..online.execution import ExecutionReport, execute, loop_report
from ..online.robot import Robot, place_demonstration
from .problem import Problem, no_progress

__all__ = ["load_robot", "robot_stage", "write_joint_trajectory", "joint_trajectory_message"]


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
    """The report's ``robot`` section for the planned trajectory.

    A trajectory with a joint reference (the arm in the planner's loop) is measured as it is; one
    without is executed offline through the joint-space filter (:func:`cdmp.execute`).

    Returns the :class:`cdmp.ExecutionReport` and the report's ``robot`` section
    (``name, joint_velocity_violations, joint_position_violations, peak_joint_velocity_ratio,
    max_tracking_error_position, max_tracking_error_orientation, joint_acceleration_violations,
    max_reference_fk_mismatch, in_loop`` and more)."""
    t0 = time.perf_counter()
    if getattr(traj, "joint_position", None) is not None:
        progress(f"measuring the joint reference of {robot.name} (the arm in the planner's loop)")
        ex = loop_report(robot, traj, limits)
        st = ex.step_seconds
        extra = {"mode": "loop", "step_p50_us": float(np.percentile(st, 50) * 1e6),
                 "step_p99_us": float(np.percentile(st, 99) * 1e6)}
    else:
        progress(f"executing on {robot.name} (joint-space filter, offline)")
        ex = execute(robot, traj, limits=limits)
        extra = {"mode": "offline"}
    section = {"frame": robot.frame, **ex.to_dict()["robot"], **extra, "seconds": time.perf_counter() - t0}
    progress(f"{section['joint_velocity_violations']} joint-velocity, {section['joint_position_violations']} "
             f"joint-position, {section['joint_acceleration_violations']} joint-acceleration violation(s); "
             f"reference vs FK {section['max_reference_fk_mismatch']:.3g} m")
    return ex, section


def joint_trajectory_message(traj, joint_names: list[str] | None = None) -> dict:
    """A dict shaped like a ROS ``trajectory_msgs/JointTrajectory``: ``joint_names`` and ``points``
    (``positions``, ``velocities``, ``accelerations``, ``time_from_start {sec, nanosec}``), one point
    per sample, plus the sample after the last step (at rest)."""
    Qs, QD = _joint_arrays(traj)
    names = list(joint_names or getattr(traj, "joint_names", None) or [f"joint{i + 1}" for i in range(Qs.shape[1])])
    t, dt = _times(traj)
    acc = getattr(traj, "joint_acceleration", None)
    acc = np.zeros((0, QD.shape[1])) if acc is None else np.asarray(acc, float)
    acc = np.vstack([acc, np.zeros((QD.shape[0] - acc.shape[0], QD.shape[1]))])
    points = []
    for k in range(t.size):
        sec = int(np.floor(t[k] + 1e-12))
        points.append({"positions": Qs[k].tolist(), "velocities": QD[k].tolist(),
                       "accelerations": acc[k].tolist(),
                       "time_from_start": {"sec": sec, "nanosec": int(round((t[k] - sec) * 1e9)) % 1_000_000_000}})
    return {"header": {"frame_id": ""}, "joint_names": names, "points": points}


def write_joint_trajectory(traj, csv_path: str | os.PathLike, json_path: str | os.PathLike | None = None,
                           joint_names: list[str] | None = None) -> None:
    """Write the joint reference of ``traj`` for a robot driver.

    ``csv_path``: header ``t, q_<name>..., qd_<name>...`` (s, rad, rad/s), one row per sample and a
    last row with the joint position after the last step; ``json_path``:
    :func:`joint_trajectory_message` (a ROS ``JointTrajectory``).

    Raises
    ------
    InvalidInputError : ``traj`` has no joint reference (plan with ``[robot]``)
    """
    Qs, QD = _joint_arrays(traj)
    names = list(joint_names or getattr(traj, "joint_names", None) or [f"joint{i + 1}" for i in range(Qs.shape[1])])
    t, _ = _times(traj)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t"] + [f"q_{n}" for n in names] + [f"qd_{n}" for n in names])
    for k in range(t.size):
        w.writerow([repr(float(t[k]))] + [repr(float(v)) for v in Qs[k]] + [repr(float(v)) for v in QD[k]])
    atomic_write_text(csv_path, buf.getvalue())
    if json_path is not None:
        atomic_write_json(json_path, joint_trajectory_message(traj, names))


def _joint_arrays(traj):
    q = getattr(traj, "joint_position", None)
    if q is None:
        raise InvalidInputError("this trajectory has no joint reference: plan with a [robot] section "
                                "(cdmp.Planner(..., robot=robot)) to export joint positions")
    Qs, QD = np.asarray(q, float), np.asarray(traj.joint_velocity, float)
    end = getattr(traj, "joint_position_end", None)
    if end is not None:                  # the sample after the last step, at rest
        Qs, QD = np.vstack([Qs, np.asarray(end, float)[None]]), np.vstack([QD, np.zeros((1, QD.shape[1]))])
    return Qs, QD


def _times(traj):
    t = np.asarray(traj.t, float)
    t = t - t[0]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    if getattr(traj, "joint_position_end", None) is not None:
        t = np.append(t, t[-1] + dt)
    return t, dt
