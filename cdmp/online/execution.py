"""Kinematic execution of a DMP reference on a robot arm, and its report.

:func:`execute` (the offline path) runs a :class:`~cdmp.online.joint_filter.JointFilter` along a
precomputed :class:`cdmp.Trajectory` (kinematic simulation ``q <- q + q' dt``) and returns an
:class:`ExecutionReport`: the joint path, its forward kinematics, the commanded twists, the
tracking errors and the number of samples beyond each bound (``plot_execution`` in
:mod:`cdmp.app.plot` draws it). :func:`loop_report` builds the same report from the samples of
the arm in the planner's loop (``cdmp.Planner(..., robot=robot)``, whose reference *is* the
forward kinematics of its joint reference).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from numpy.typing import ArrayLike

from .. import quaternion as Q
from ..errors import InvalidInputError, InvalidParameterError, UnreachableError
from ..limits import Limits
from ..model.trajectory import Trajectory
from .joint_filter import TWIST, JointFilter
from .robot import Robot

__all__ = ["ExecutionReport", "execute", "loop_report", "VIOLATION_TOL"]

#: Relative tolerance of the violation counters (floating-point rounding, not slack).
VIOLATION_TOL = 1e-9


@dataclass
class ExecutionReport:
    """The outcome of :func:`execute` (time along axis 0; SI units).

    Attributes
    ----------
    robot_name : str
    t : (T,) s
    q, qdot : (T, n) rad, rad/s: configuration at each sample and the velocity applied after it
    position, orientation : (T, 3), (T, 4) wxyz: FK of ``q``
    reference_position, reference_orientation : (T, 3), (T, 4)
    twist : (T, 6) ``J q'`` commanded at each sample
    tracking_error_position : (T,) m, ``|p_ref - p|``; tracking_error_orientation : (T,) rad
    limit_active : (T,) bool, a bound of the filter was binding at that step
    velocity_limits, lower, upper : (n,) the joint limits that were enforced
    peak_joint_velocity_ratio : (n,) ``max_t |q'_i| / qdot_max_i``
    joint_velocity_violations, joint_position_violations, cartesian_violations : int, samples
        (joint-samples for the joint counters) beyond a bound by more than ``VIOLATION_TOL``
    final_position_error, final_orientation_error : m, rad, FK at the end vs the final goal
    fallbacks : int, steps where OSQP failed and the safe fallback was used (in the loop: steps
        where the bounds conflicted and the planner reported ``feasible = False``)
    seconds : wall time of the run; step_seconds : (T,) per-step filter time (in the loop: the
        whole planner step)
    joint_acceleration_violations : int, joint-samples whose backward difference of ``q'`` (at rest
        before) exceeds ``Limits(joint_acceleration=...)`` (0 when it is not set)
    max_reference_fk_mismatch : m, ``max |reference_position - FK(q)|`` (in the loop: rounding;
        offline: the tracking error)
    in_loop : the report of the arm in the planner's loop (else of the offline :func:`execute`)
    """

    robot_name: str
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    reference_position: np.ndarray
    reference_orientation: np.ndarray
    twist: np.ndarray
    tracking_error_position: np.ndarray
    tracking_error_orientation: np.ndarray
    limit_active: np.ndarray
    velocity_limits: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    linear_velocity_limit: float | None
    angular_velocity_limit: float | None
    peak_joint_velocity_ratio: np.ndarray
    joint_velocity_violations: int
    joint_position_violations: int
    cartesian_violations: int
    final_position_error: float
    final_orientation_error: float
    fallbacks: int
    seconds: float
    step_seconds: np.ndarray
    joint_acceleration_violations: int = 0
    max_reference_fk_mismatch: float = 0.0
    in_loop: bool = False

    @property
    def linear_speed(self) -> np.ndarray:
        """``|v|`` of the commanded twist, (T,) m/s."""
        return np.linalg.norm(self.twist[:, TWIST["linear"]], axis=1)

    @property
    def angular_speed(self) -> np.ndarray:
        """``|omega|`` of the commanded twist, (T,) rad/s."""
        return np.linalg.norm(self.twist[:, TWIST["angular"]], axis=1)

    def max_tracking_error(self, when_free: bool = False) -> tuple[float, float]:
        """``(position m, orientation rad)`` maxima; ``when_free``: only over samples at which no
        bound was active since the start (before the first active step)."""
        ep, eo = self.tracking_error_position, self.tracking_error_orientation
        if when_free:
            k = int(np.argmax(self.limit_active)) if self.limit_active.any() else ep.size
            ep, eo = ep[:max(k, 1)], eo[:max(k, 1)]
        return float(ep.max()), float(eo.max())

    def summary(self) -> dict:
        """Flat ``report.json`` entries, keys ``robot.*``."""
        mp, mo = self.max_tracking_error()
        return {
            "robot.name": self.robot_name,
            "robot.joint_velocity_violations": int(self.joint_velocity_violations),
            "robot.joint_position_violations": int(self.joint_position_violations),
            "robot.cartesian_violations": int(self.cartesian_violations),
            "robot.peak_joint_velocity_ratio": [float(v) for v in self.peak_joint_velocity_ratio],
            "robot.max_tracking_error_position": mp,
            "robot.max_tracking_error_orientation": mo,
            "robot.final_position_error": float(self.final_position_error),
            "robot.final_orientation_error": float(self.final_orientation_error),
            "robot.limit_active_steps": int(np.count_nonzero(self.limit_active)),
            "robot.solver_fallbacks": int(self.fallbacks),
            "robot.joint_acceleration_violations": int(self.joint_acceleration_violations),
            "robot.max_reference_fk_mismatch": float(self.max_reference_fk_mismatch),
            "robot.in_loop": bool(self.in_loop),
        }

    def to_dict(self) -> dict:
        """The same entries nested: ``{"robot": {"name": ..., ...}}``."""
        return {"robot": {k.split(".", 1)[1]: v for k, v in self.summary().items()}}


def _reference_arrays(reference):
    """``(t, P, V, O, W)`` of a trajectory, checked (O, W None without orientation)."""
    try:
        t = np.asarray(reference.t, float)
        P = np.asarray(reference.position, float)
        V = np.asarray(reference.velocity, float)
        O = None if reference.orientation is None else np.asarray(reference.orientation, float)
        W = None if reference.angular_velocity is None else np.asarray(reference.angular_velocity, float)
    except AttributeError as e:
        raise InvalidInputError("reference must be a cdmp.Trajectory (t, position, velocity, "
                                f"orientation, angular_velocity): {e}") from e
    T = t.shape[0]
    if T < 2 or P.shape != (T, 3) or V.shape != (T, 3):
        raise InvalidInputError(f"reference arrays must be (T, 3) with T = {T} >= 2 samples")
    if (O is None) != (W is None) or (O is not None and (O.shape != (T, 4) or W.shape != (T, 3))):
        raise InvalidInputError("reference orientation (T, 4) and angular_velocity (T, 3) go together")
    for a in (t, P, V) + ((O, W) if O is not None else ()):
        if not np.isfinite(a).all():
            raise InvalidInputError("reference contains non-finite values")
    return t, P, V, O, W


def _control_period(t, dt):
    spacing = float(np.median(np.diff(t)))
    dt = spacing if dt is None else dt
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        dt = np.nan
    if not np.isfinite(dt) or dt <= 0 or abs(dt - spacing) > 1e-9 * max(1.0, spacing):
        raise InvalidParameterError(f"dt = {dt} s must equal the reference's sample spacing {spacing} s "
                                    "(roll the DMP out with the control period)")
    return dt


def _start_and_goal(robot, reference, P, O, q0, check_goal):
    """Start configuration (IK of the first pose unless given) and the final goal pose (checked)."""
    ori = O is not None
    if q0 is None:
        try:
            q0 = robot.inverse_kinematics(P[0], O[0] if ori else None)
        except UnreachableError as e:
            raise UnreachableError(f"start pose: {e}", distance=e.distance) from e
    q = robot.check_configuration(q0).copy()
    if not robot.within_limits(q):
        raise InvalidInputError(f"q0 = {q} lies outside the joint limits [{robot.lower}, {robot.upper}]")
    gp = getattr(reference, "goal_position", None)
    go = getattr(reference, "goal_orientation", None)
    g_final = P[-1] if gp is None else np.asarray(gp, float)[-1]
    o_final = (O[-1] if ori else None) if go is None else np.asarray(go, float)[-1]
    if check_goal:
        try:
            robot.inverse_kinematics(g_final, o_final, q0=q, restarts=4)
        except UnreachableError as e:
            raise UnreachableError(f"goal pose: {e}", distance=e.distance) from e
    return q, g_final, o_final


def _run(f, q, P, V, O, W, dt):
    """The control loop: ``(Qs, QD, TW, active, step_seconds, q_end, seconds)``."""
    T, n = P.shape[0], q.size
    Qs, QD, TW = np.empty((T, n)), np.empty((T, n)), np.empty((T, TWIST.size))
    act = np.zeros(T, dtype=bool)
    st = np.empty(T)
    ori = O is not None
    ref_twist = np.zeros((T, TWIST.size))
    ref_twist[:, TWIST["linear"]] = V
    if ori:
        ref_twist[:, TWIST["angular"]] = W
    clock = time.perf_counter
    t_start = clock()
    for k in range(T):
        Qs[k] = q
        c0 = clock()
        qd = f.step(q, ref_twist[k], (P[k], O[k] if ori else None))
        st[k] = clock() - c0
        QD[k] = qd
        TW[k] = f.info.twist
        act[k] = f.info.active
        q = q + qd * dt
    return Qs, QD, TW, act, st, q, clock() - t_start


def _violations(f, Qs, QD, TW, q_end):
    """Samples beyond each bound by more than :data:`VIOLATION_TOL`: joint velocity, joint
    position (joint-samples, the final configuration included) and Cartesian."""
    vl, lo, hi, tol = f.qd_max, f.lo, f.hi, VIOLATION_TOL
    jv = int(np.count_nonzero(np.abs(QD) > vl * (1 + tol)))
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    Qall = np.vstack([Qs, q_end[None]])
    jp = int(np.count_nonzero((Qall < lo - tol * span) | (Qall > hi + tol * span)))
    cv = 0
    if f.v_max is not None:
        cv += int(np.count_nonzero(np.linalg.norm(TW[:, TWIST["linear"]], axis=1) > f.v_max * (1 + tol)))
    if f.w_max is not None:
        cv += int(np.count_nonzero(np.linalg.norm(TW[:, TWIST["angular"]], axis=1) > f.w_max * (1 + tol)))
    return jv, jp, cv


def _joint_acceleration_violations(QD, a_joint, dt):
    if a_joint is None:
        return 0
    acc = np.diff(np.vstack([np.zeros(QD.shape[1]), QD]), axis=0) / dt
    return int(np.count_nonzero(np.abs(acc) > a_joint * (1 + VIOLATION_TOL) + 64 * np.finfo(float).eps / dt))


def loop_report(robot: Robot, trajectory, limits: Limits | None = None, seconds: float = 0.0) -> ExecutionReport:
    """The :class:`ExecutionReport` of the arm in the planner's loop.

    Parameters
    ----------
    robot : the arm the planner ran (its limits are the ones checked)
    trajectory : the planner's samples with ``joint_position`` (T, n), ``joint_velocity`` (T, n),
        ``joint_position_end`` (n,), ``joint_active`` (T,), ``feasible`` (T,), ``step_seconds`` (T,)
        (:class:`cdmp.app.plan_stage.PlannedTrajectory` of ``planner_planner(..., robot=robot)``)
    limits : the Cartesian bounds (on the emitted twist) and ``joint_acceleration``

    The poses are recomputed here as the forward kinematics of the joint reference, so
    ``tracking_error_*`` and ``max_reference_fk_mismatch`` measure the emitted reference against
    what the arm's kinematics give for its joint reference.
    """
    limits = Limits() if limits is None else limits
    t = np.asarray(trajectory.t, float)
    Qs, QD = np.asarray(trajectory.joint_position, float), np.asarray(trajectory.joint_velocity, float)
    q_end = np.asarray(trajectory.joint_position_end, float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    P = np.asarray(trajectory.position, float)
    O = None if trajectory.orientation is None else np.asarray(trajectory.orientation, float)
    pos, quat = robot.forward_kinematics_path(Qs)
    TW = np.zeros((t.size, TWIST.size))
    TW[:, TWIST["linear"]] = trajectory.velocity
    if O is not None:
        TW[:, TWIST["angular"]] = trajectory.angular_velocity
    f = SimpleNamespace(qd_max=robot.velocity_limits, lo=robot.lower, hi=robot.upper,
                        v_max=limits.linear_velocity, w_max=limits.angular_velocity)
    jv, jp, cv = _violations(f, Qs, QD, TW, q_end)
    ep = np.linalg.norm(P - pos, axis=1)
    eo = Q.angle_between(O, quat) if O is not None else np.zeros(t.size)
    p_end, o_end = robot.forward_kinematics(q_end)
    gp = getattr(trajectory, "goal_position", None)
    go = getattr(trajectory, "goal_orientation", None)
    g_final = P[-1] if gp is None else np.asarray(gp, float)[-1]
    feasible = getattr(trajectory, "feasible", None)
    active = getattr(trajectory, "joint_active", None)
    st = getattr(trajectory, "step_seconds", None)
    return ExecutionReport(
        robot_name=robot.name, t=t, q=Qs, qdot=QD, position=pos, orientation=quat,
        reference_position=P.copy(), reference_orientation=(O if O is not None else quat).copy(), twist=TW,
        tracking_error_position=ep, tracking_error_orientation=eo,
        limit_active=np.zeros(t.size, bool) if active is None else np.asarray(active, bool),
        velocity_limits=robot.velocity_limits.copy(), lower=robot.lower.copy(), upper=robot.upper.copy(),
        linear_velocity_limit=limits.linear_velocity, angular_velocity_limit=limits.angular_velocity,
        peak_joint_velocity_ratio=np.abs(QD).max(axis=0) / robot.velocity_limits,
        joint_velocity_violations=jv, joint_position_violations=jp, cartesian_violations=cv,
        final_position_error=float(np.linalg.norm(p_end - g_final)),
        final_orientation_error=(float(Q.angle_between(o_end, np.asarray(go, float)[-1]))
                                 if (O is not None and go is not None) else 0.0),
        fallbacks=0 if feasible is None else int(np.count_nonzero(~np.asarray(feasible, bool))),
        seconds=float(seconds), step_seconds=np.zeros(t.size) if st is None else np.asarray(st, float),
        joint_acceleration_violations=_joint_acceleration_violations(
            QD, limits.joint_acceleration_array(robot.n), dt),
        max_reference_fk_mismatch=float(ep.max()), in_loop=True)


def execute(robot: Robot, reference: Trajectory, dt: float | None = None, limits: Limits | None = None,
            q0: ArrayLike | None = None,
            joint_filter: JointFilter | None = None, check_goal: bool = True,
            **filter_options) -> ExecutionReport:
    """Execute a DMP reference on a robot: per-step :class:`JointFilter` then ``q += q' dt``.

    Parameters
    ----------
    robot : cdmp.online.robot.Robot
    reference : cdmp.Trajectory (e.g. from ``model.rollout``), sampled every ``dt``
    dt : s; default the reference's sample spacing (must match it)
    limits : cdmp.Limits, Cartesian bounds on ``J q'``
    q0 : (n,) start configuration; default IK of the reference's first pose (seeded at
        ``robot.home``)
    joint_filter : a ready filter (then ``limits``/``filter_options`` are ignored)
    check_goal : check by IK that the final goal pose is reachable before running
    filter_options : passed to :class:`JointFilter` (gains, damping, ...)

    Raises
    ------
    UnreachableError : the start or the final goal pose is out of reach (message: by how far)
    InvalidInputError : malformed reference, ``q0`` outside the joint limits
    """
    t, P, V, O, W = _reference_arrays(reference)
    dt = _control_period(t, dt)
    ori = O is not None
    q, g_final, o_final = _start_and_goal(robot, reference, P, O, q0, check_goal)
    f = joint_filter if joint_filter is not None else JointFilter(robot, dt, limits, **filter_options)
    fb0 = f.n_fallbacks
    Qs, QD, TW, act, st, q, seconds = _run(f, q, P, V, O, W, dt)
    pos, quat = robot.forward_kinematics_path(Qs)
    e_o = Q.angle_between(O, quat) if ori else np.zeros(t.shape[0])
    jv, jp, cv = _violations(f, Qs, QD, TW, q)
    p_end, o_end = robot.forward_kinematics(q)
    return ExecutionReport(
        robot_name=robot.name, t=t, q=Qs, qdot=QD, position=pos, orientation=quat,
        reference_position=P.copy(), reference_orientation=(O if ori else quat).copy(), twist=TW,
        tracking_error_position=np.linalg.norm(P - pos, axis=1), tracking_error_orientation=e_o,
        limit_active=act, velocity_limits=f.qd_max.copy(), lower=f.lo.copy(), upper=f.hi.copy(),
        linear_velocity_limit=f.v_max, angular_velocity_limit=f.w_max,
        peak_joint_velocity_ratio=np.abs(QD).max(axis=0) / f.qd_max,
        joint_velocity_violations=jv, joint_position_violations=jp, cartesian_violations=cv,
        final_position_error=float(np.linalg.norm(p_end - g_final)),
        final_orientation_error=float(Q.angle_between(o_end, o_final)) if ori else 0.0,
        fallbacks=f.n_fallbacks - fb0, seconds=seconds, step_seconds=st,
        joint_acceleration_violations=_joint_acceleration_violations(
            QD, f.limits.joint_acceleration_array(robot.n), dt),
        max_reference_fk_mismatch=float(np.linalg.norm(P - pos, axis=1).max()))
