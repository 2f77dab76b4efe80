"""The plan stage: the task of ``[task]`` planned, then measured (:mod:`cdmp.app.metrics`).

A *planner* is a function ``planner(model, problem, limits) -> Trajectory``. Two are provided:

:func:`planner_planner` (the default)
    :class:`cdmp.Planner` with the safety filter of ``task.filter``, stepped at ``task.dt``
    toward the goal schedule of :meth:`cdmp.CompositeDMP.goal_sequence`.
:func:`rollout_planner`
    The open-loop :meth:`cdmp.CompositeDMP.rollout` (no safety filter).

The report names the planner by its ``method`` attribute (``"planner"``, ``"rollout"``), else by
its ``__name__``; a :func:`functools.partial` is named after the function it wraps, so
``partial(planner_planner, planner_class=MyPlanner)`` is reported as ``"planner"``.
"""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import CdmpWarning
from ..limits import Limits
from ..model.primitive import CompositeDMP
from ..model.trajectory import Trajectory
from ..online.planner import Planner
from .metrics import trajectory_metrics
from .obstacle_tables import ROBOT_OBSTACLES_NOTE, obstacle_metrics
from .problem import Problem, no_progress

__all__ = ["plan_stage", "planner_planner", "rollout_planner", "planner_method", "goal_schedule",
           "PlannerFunction", "PlannedTrajectory"]

#: ``planner(model, problem, limits) -> Trajectory``.
PlannerFunction = Callable[..., Trajectory]


@dataclass
class PlannedTrajectory(Trajectory):
    """A :class:`cdmp.Trajectory` of the planner's references, with what the planner reported per
    step: ``blocked`` and ``feasible`` (T,) bools, and whether the ``[[obstacles]]`` were given to
    its filter (``obstacles_enforced``)."""

    blocked: np.ndarray | None = None
    feasible: np.ndarray | None = None
    obstacles_enforced: bool = False
    #: with ``robot=``: the joint reference (T, n) at each sample (rad, rad/s, rad/s²), the joint
    #: position after the last step (n,), the arm's joint names, whether the joint QP was binding
    #: at each step (T,), the step times (T,) s and the executed poses' deviation from the DMP's (T,) m
    joint_position: np.ndarray | None = None
    joint_velocity: np.ndarray | None = None
    joint_acceleration: np.ndarray | None = None
    joint_position_end: np.ndarray | None = None
    joint_names: list | None = None
    joint_active: np.ndarray | None = None
    step_seconds: np.ndarray | None = None
    deviation: np.ndarray | None = None


def rollout_planner(model: CompositeDMP, problem: Problem, limits: Limits) -> Trajectory:
    """Plan ``[task]`` with the open-loop rollout (no safety filter): a :class:`cdmp.Trajectory`."""
    return model.rollout(**problem.rollout_kwargs(model))


rollout_planner.method = "rollout"


def goal_schedule(model: CompositeDMP, kw: dict) -> tuple[np.ndarray, np.ndarray]:
    """Times ``t`` (T,) and goal inputs ``U`` (n_goal, T) of the task keywords ``kw``
    (:meth:`cdmp.app.problem.Problem.rollout_kwargs`), as :meth:`cdmp.CompositeDMP.rollout` has them.

    The goal moves at constant velocity for ``goal_motion_duration`` s, then stands still; the
    default duration is ``time_scale * tau_d`` plus the motion time of a moving goal.
    """
    ori = model.has_orientation
    dt = kw.get("dt", 0.001)
    tm = kw.get("goal_motion_duration")
    gv = np.asarray(kw.get("goal_velocity", np.zeros(3)))
    wg = np.asarray(kw.get("goal_angular_velocity", np.zeros(3))) if ori else None
    moving = np.any(gv != 0) or (ori and np.any(wg != 0))
    duration = kw.get("duration")
    if duration is None:
        duration = kw.get("time_scale", 1.0) * model.tau_d + (tm if (moving and tm is not None) else 0.0)
    t = np.arange(int(round(duration / dt)) + 1) * dt
    g0 = np.asarray(kw.get("goal_position", model.goal_position), float)
    qg0 = kw.get("goal_orientation", model.goal_orientation) if ori else None
    return t, model.goal_sequence(t, g0, qg0, gv, wg, tm, dt)


class JointColumns:
    """The joint reference of a robot planner (one primitive or a sequence), one row per step: what
    :class:`PlannedTrajectory` holds with ``robot=`` (and :func:`cdmp.online.execution.loop_report`
    reads)."""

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

    def fields(self, planner) -> dict:
        """Keyword arguments of :class:`PlannedTrajectory` (after the last step)."""
        return {"joint_position": self.joint_position, "joint_velocity": self.joint_velocity,
                "joint_acceleration": self.joint_acceleration, "joint_position_end": planner.joint_position,
                "joint_names": list(planner.robot.joint_names), "joint_active": self.joint_active,
                "step_seconds": self.step_seconds, "deviation": self.deviation}


def _step_through(planner, model: CompositeDMP, U: np.ndarray) -> dict[str, np.ndarray]:
    """Step ``planner`` once per column of ``U``; the references stacked along axis 0 (with a
    robot planner also ``"joints"``, its :class:`JointColumns`; else None)."""
    G = model.structure.goal
    ori = model.has_orientation
    n = U.shape[1]
    out = {"position": np.empty((n, 3)), "velocity": np.empty((n, 3)), "tau": np.empty(n),
           "phase": np.empty(n), "blocked": np.zeros(n, bool), "feasible": np.ones(n, bool)}
    if ori:
        out["orientation"], out["angular_velocity"] = np.empty((n, 4)), np.empty((n, 3))
    stage = getattr(planner, "joint_stage", None)
    joints = out["joints"] = None if stage is None else JointColumns(n, stage.n)
    for k in range(n):
        u = G.split(U[:, k])
        if joints is not None:
            joints.start()
        if ori:
            ref = planner.step(u["position"], u["orientation"], goal_velocity=u["velocity"],
                               goal_angular_velocity=u["angular_velocity"])
            out["orientation"][k], out["angular_velocity"][k] = ref.orientation, ref.angular_velocity
        else:
            ref = planner.step(u["position"], None, goal_velocity=u["velocity"])
        if joints is not None:
            joints.record(k, ref, planner)
        out["position"][k], out["velocity"][k] = ref.position, ref.velocity
        out["tau"][k], out["phase"][k] = ref.tau, ref.phase
        out["blocked"][k], out["feasible"][k] = getattr(ref, "blocked", False), getattr(ref, "feasible", True)
    return out


def planner_planner(model: CompositeDMP, problem: Problem, limits: Limits, *,
                    planner_class: type = Planner, robot=None) -> Trajectory:
    """Plan ``[task]`` with :class:`cdmp.Planner` (the safety filter of ``task.filter``), step by step.

    The goal follows the same schedule as :meth:`cdmp.CompositeDMP.goal_sequence` (constant
    velocity for ``goal_motion_duration`` s, then still). Returns a :class:`cdmp.Trajectory` of
    the references; accelerations are finite differences of the reference velocities.

    ``planner_class`` is anything with the :class:`cdmp.Planner` API of DESIGN §3
    (``planner_class(model, limits=, dt=, filter=, time_scale=)``, ``reset``, ``step``; with
    ``[[obstacles]]`` also ``obstacles=``). The obstacles are given to the planner unless
    ``task.filter`` is ``"none"`` (then they are only measured, with a :class:`cdmp.CdmpWarning`).

    ``robot`` (a :class:`cdmp.Robot`, the ``[robot]`` arm): the arm in the planner's loop
    (``Planner(..., robot=robot)``, :mod:`cdmp.online.robot_planner`), started at the inverse
    kinematics of the start pose; the final goal pose is checked by inverse kinematics first
    (:class:`cdmp.UnreachableError`, like :func:`cdmp.execute`). The trajectory then also holds the
    joint reference. With a robot, ``[[obstacles]]`` are kept out of by the tool frame's point (the
    forward kinematics of the emitted joint positions, :mod:`cdmp.online.robot_obstacles`); the
    arm's links are not checked against them (a :class:`cdmp.CdmpWarning` says so).
    """
    kw = problem.rollout_kwargs(model)
    ori = model.has_orientation
    dt = kw.get("dt", 0.001)
    t, U = goal_schedule(model, kw)
    filt = problem.task.get("filter", "qp")
    extra = {}
    if robot is not None:
        extra["robot"] = robot
        _check_goal(robot, model, U)
        if problem.obstacles and filt != "none":
            warnings.warn(ROBOT_OBSTACLES_NOTE.format(source=problem.source), CdmpWarning, stacklevel=2)
    if problem.obstacles and filt != "none":
        extra["obstacles"] = problem.make_obstacles()
    elif problem.obstacles:
        warnings.warn(f"{problem.source}: task.filter = 'none': the [[obstacles]] are measured but not "
                      "avoided; use filter 'qp' or 'temporal' to keep out of them", CdmpWarning, stacklevel=2)
    planner = planner_class(model, limits=limits, dt=dt, filter=filt, time_scale=kw.get("time_scale", 1.0),
                            **extra)
    planner.reset(kw.get("start_position", model.start_position),
                  kw.get("start_orientation", model.start_orientation) if ori else None)
    r = _step_through(planner, model, U)
    G = model.structure.goal
    joints = {} if r["joints"] is None else r["joints"].fields(planner)
    return PlannedTrajectory(**joints, t=t, position=r["position"], velocity=r["velocity"],
                      acceleration=np.gradient(r["velocity"], dt, axis=0),
                      orientation=r.get("orientation"), angular_velocity=r.get("angular_velocity"),
                      angular_acceleration=np.gradient(r["angular_velocity"], dt, axis=0) if ori else None,
                      tau=r["tau"], phase=r["phase"], goal_position=U[G["position"]].T.copy(),
                      goal_orientation=U[G["orientation"]].T.copy() if ori else None,
                      blocked=r["blocked"], feasible=r["feasible"], obstacles_enforced="obstacles" in extra)


planner_planner.method = "planner"


def _check_goal(robot, model: CompositeDMP, U: np.ndarray) -> None:
    """The final goal pose of the schedule ``U`` is reachable (else :class:`cdmp.UnreachableError`)."""
    from ..errors import UnreachableError
    G = model.structure.goal.split(U[:, -1])
    try:
        robot.inverse_kinematics(G["position"], G.get("orientation"), restarts=4)
    except UnreachableError as e:
        raise UnreachableError(f"goal pose: {e}", distance=e.distance) from e


def planner_method(planner: PlannerFunction) -> str:
    """The name of ``planner`` in the report: its ``method`` attribute, else its ``__name__``
    (a :func:`functools.partial` is named after the function it wraps)."""
    while isinstance(planner, functools.partial):
        planner = planner.func
    return getattr(planner, "method", None) or getattr(planner, "__name__", "planner")


def plan_stage(model: CompositeDMP, problem: Problem, limits: Limits, planner: PlannerFunction | None = None,
               progress: Callable[[str], None] = no_progress) -> tuple[Trajectory, dict]:
    """Plan ``[task]`` and measure the result.

    Parameters
    ----------
    planner : ``planner(model, problem, limits) -> Trajectory`` (default :func:`planner_planner`)
    progress : callable taking one-line progress messages

    Returns
    -------
    trajectory : cdmp.Trajectory
    section : dict of :func:`cdmp.app.metrics.trajectory_metrics` plus ``method``, ``seconds``
        and ``filter``, and the obstacle entries of :func:`cdmp.app.obstacle_tables.obstacle_metrics`
        (``min_obstacle_distance``, ``obstacle_violations``, ``blocked_steps``, ...: measured on the
        emitted positions with the report's own geometry).
    """
    planner = planner or planner_planner
    method = planner_method(planner)
    problem.check_steps(model.tau_d)
    progress(f"planning the task ({method})")
    t0 = time.perf_counter()
    traj = planner(model, problem, limits)
    seconds = time.perf_counter() - t0
    section = {"method": method, **trajectory_metrics(traj, limits), "seconds": seconds}
    section.update(obstacle_metrics(problem.make_obstacles(), traj.t - traj.t[0], traj.position,
                                    getattr(traj, "blocked", None), getattr(traj, "feasible", None),
                                    getattr(traj, "obstacles_enforced", False)))
    if method == "rollout":
        section["filter"] = "none (open-loop rollout; the safety filter is not applied)"
    else:
        section["filter"] = problem.task.get("filter", "qp")
    eo = section["final_orientation_error"]
    progress(f"planned in {seconds:.2f} s: final error {section['final_position_error'] * 1e3:.3g} mm"
             + ("" if eo is None else f" / {eo:.3g} rad")
             + f", {section['limit_violations']} limit violation(s)"
             + ("" if not problem.obstacles else f", {section['obstacle_violations']} pose(s) inside an obstacle"))
    return traj, section
