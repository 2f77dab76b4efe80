"""Sequences of primitives executed without stopping (issue #22; docs/sequence.md).

:class:`Sequence` chains fitted primitives, each with its own goal; ``cdmp.Planner(sequence,
limits=..., dt=...)`` builds a :class:`SequencePlanner` (``Planner.__new__`` dispatches on
``is_sequence``), which owns one inner :class:`~cdmp.online.planner.Planner` per segment and
steps the active one.

**Switching rule.** Segment ``i`` hands over to ``i + 1`` at the end of the first step after
which the executed pose is within ``switch_radius`` (m) of segment ``i``'s goal *and* within
``switch_angle`` (rad) of its orientation -- the goal as given to that step (it may move). With
``stop=True`` for segment ``i`` it hands over only once the arm is at rest at the goal: within
:data:`STOP_TOLERANCE` / :data:`STOP_ANGLE_TOLERANCE` and moving slower than :data:`REST_SPEED`
/ :data:`REST_ANGULAR_SPEED`. The last segment never hands over. So the intermediate goal is
passed within ``switch_radius`` (the executed pose at the switch is that close; docs/sequence.md
measures the closest approach, which is at most that).

**Across a switch** the next segment's planner is reset to the executed pose after the step and
to the executed twist of the step (its DMP's ``init_state`` takes the twist), and the previous
twist difference ``_dprev`` is carried over too. Its filter therefore bounds the first
acceleration ``(v[k+1] - v[k]) / dt`` and jerk against the twists actually emitted, exactly as
inside one primitive: the executed-reference contract ``p[k+1] = p[k] + dt v[k]`` and every
velocity, acceleration and jerk bound hold across the switches by the same induction as in
:mod:`cdmp.online.planner` (the set the filter projects onto contains the braking step from the
carried state, which the previous segment's filter produced under the same bounds).

**With the arm in the loop** (``cdmp.Planner(sequence, ..., robot=robot)``) every segment is a
:class:`~cdmp.online.robot_planner.RobotPlanner` and the next one *takes over* the arm
(:meth:`RobotPlanner.take_over`): it adopts the one joint stage -- the arm's configuration, last
joint velocity, last executed secant and its change -- and starts its DMP from the executed pose
``FK(q)`` and that secant. So the emitted pose stays ``FK(q)`` through the switch and the joint
velocity, position and acceleration boxes and the Cartesian balls of the first step are built from
the state the previous segment left, exactly as for any step inside one motion: every joint and
Cartesian bound holds across the switches by the robot planner's own induction. One arm, one joint
state: nothing is copied between segments, so nothing of it can be left behind.
"""

from __future__ import annotations

import math
from collections.abc import Sequence as _Seq

import numpy as np
from numpy.typing import ArrayLike

from ..errors import InvalidInputError, InvalidParameterError
from ..limits import Limits
from ..validate import number, unit_quaternion, vector
from .planner import Planner

__all__ = ["Sequence", "SequencePlanner", "SWITCH_RADIUS", "SWITCH_ANGLE", "STOP_TOLERANCE",
           "STOP_ANGLE_TOLERANCE", "REST_SPEED", "REST_ANGULAR_SPEED", "ROBOT_OPTIONS"]

#: m: default radius around an intermediate goal within which the next segment takes over.
SWITCH_RADIUS = 0.02
#: rad: default angle to an intermediate goal orientation within which the next segment takes over.
SWITCH_ANGLE = 0.1
#: Keywords of cdmp.Planner(sequence, robot=robot, ...) passed on to every segment's RobotPlanner.
ROBOT_OPTIONS = ("damping", "posture_gain", "orientation_weight", "joint_solver", "box_solver")
#: ``stop=True``: the arm is "at the goal" within these (m, rad) ...
STOP_TOLERANCE, STOP_ANGLE_TOLERANCE = 1e-3, 1e-2
#: ... and "at rest" below these speeds (m/s, rad/s) of the executed twist.
REST_SPEED, REST_ANGULAR_SPEED = 1e-3, 1e-2


def _hand_over_shapes(old: Planner, new: Planner) -> None:
    """Give ``new`` the shapes of ``old`` where they are now: in place when both hold the same shape
    objects (set through the sequence planner: the common case, O(1); ``ObstacleSet.follow``),
    else by :meth:`Planner.set_obstacles` with the moved shapes."""
    if new.obstacle_filter is None or not new.obstacle_filter.set.follow(old.obstacle_filter.set):
        new.set_obstacles(old.obstacles)


def _flag(v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise InvalidParameterError(f"stop must be True or False (per segment), got {v!r:.60}")
    return bool(v)


class Sequence:
    """Primitives executed one after the other, each toward its own goal.

    Parameters
    ----------
    models : list of cdmp.CompositeDMP, all composite or all position-only
    goals : list of ``(position (3,), orientation (4,) wxyz or None)``, one per model: each
        segment's goal (the last one is the final goal). A goal given to ``planner.step``
        overrides the active segment's.
    stop : None (never), a bool (every intermediate goal), or one bool per segment: wait at
        rest at that segment's goal before the next one starts (ignored for the last)
    time_scale : None (the planner's), a number, or one κ per segment (None entries: the planner's)
    switch_radius : m, the next segment takes over within this distance of the goal (> 0; a
        number or one per segment)
    switch_angle : rad, ... and within this angle of its orientation (> 0; likewise)
    """

    is_sequence = True

    def __init__(self, models: _Seq, goals: _Seq, stop=None, time_scale=None,
                 switch_radius: float = SWITCH_RADIUS, switch_angle: float = SWITCH_ANGLE) -> None:
        if isinstance(models, (str, bytes)) or not isinstance(models, _Seq) or len(models) == 0:
            raise InvalidParameterError("models must be a non-empty list of cdmp.CompositeDMP (from cdmp.fit)")
        models = list(models)
        for i, m in enumerate(models):
            if not hasattr(m, "compiled") or not hasattr(m, "has_orientation"):
                raise InvalidParameterError(f"models[{i}] must be a cdmp.CompositeDMP (from cdmp.fit), "
                                            f"got {type(m).__name__}")
        ori = models[0].has_orientation
        odd = [i for i, m in enumerate(models) if m.has_orientation != ori]
        if odd:
            what = "position + orientation" if ori else "position-only"
            raise InvalidParameterError(
                f"every model of a Sequence must have the same structure: models[0] is {what}, "
                f"models{odd} are not; fit every segment with orientation, or every one without")
        n = len(models)
        if isinstance(goals, (str, bytes)) or not isinstance(goals, _Seq) or len(goals) != n:
            raise InvalidParameterError(f"goals must be a list of {n} (position, orientation) pairs, "
                                        f"one per model")
        self.models = models
        self.has_orientation = ori
        self.goals = [self._goal(i, g) for i, g in enumerate(goals)]
        self.stop = self._per_segment(stop, "stop", _flag, False)
        self.time_scale = self._per_segment(time_scale, "time_scale",
                                            lambda v: number(v, "time_scale", positive=True), None)
        self.switch_radius = self._per_segment(switch_radius, "switch_radius",
                                               lambda v: number(v, "switch_radius", positive=True, unit="m"),
                                               SWITCH_RADIUS)
        self.switch_angle = self._per_segment(switch_angle, "switch_angle",
                                              lambda v: number(v, "switch_angle", positive=True, unit="rad"),
                                              SWITCH_ANGLE)

    def _goal(self, i, g):
        if isinstance(g, np.ndarray) and g.shape == (3,) and not self.has_orientation:
            g = (g, None)
        if not isinstance(g, (tuple, list)) or len(g) != 2:
            raise InvalidParameterError(f"goals[{i}] must be a (position, orientation) pair, got {g!r:.80}")
        p = vector(g[0], 3, f"goals[{i}] position")
        if self.has_orientation:
            if g[1] is None:
                raise InvalidParameterError(f"goals[{i}]: an orientation [w, x, y, z] is required "
                                            "(the models have orientation)")
            return p, unit_quaternion(g[1], f"goals[{i}] orientation")
        if g[1] is not None:
            raise InvalidParameterError(f"goals[{i}]: orientation given, but the models are position-only; "
                                        "give (position, None)")
        return p, None

    def _per_segment(self, v, name, conv, default):
        n = len(self.models)
        if v is None:
            return [default] * n
        if isinstance(v, (bool, int, float, np.bool_, np.floating, np.integer)):
            return [conv(v)] * n
        if isinstance(v, (str, bytes)) or not isinstance(v, _Seq) or len(v) != n:
            raise InvalidParameterError(f"{name} must be one value or a list of {n} (one per segment), got {v!r:.80}")
        return [default if x is None else conv(x) for x in v]

    def __len__(self) -> int:
        return len(self.models)

    def __repr__(self) -> str:
        return (f"Sequence({len(self)} segments, stop={self.stop}, switch_radius={self.switch_radius} m, "
                f"switch_angle={self.switch_angle} rad)")


class SequencePlanner(Planner):
    """The planner of a :class:`Sequence`: one inner :class:`Planner` per segment, the active one
    stepped; built by ``cdmp.Planner(sequence, ...)`` with the arguments of :class:`Planner`.

    Attributes
    ----------
    sequence : the Sequence
    segments : list of the inner planners
    segment : index of the active segment (the one the next :meth:`step` runs)
    switches : list of dicts, one per switch so far: ``segment`` (the one that took over),
        ``t`` (s, time of its first step), ``position``, ``velocity``, ``distance`` (m) and
        ``angle`` (rad) to the goal handed over from, ``speed``, ``angular_speed``; with a robot
        also ``joint_position`` and ``joint_velocity`` (the joint state handed over)
    robot : the cdmp.Robot in the loop, or None

    With ``robot=`` (module docstring) the segments are robot planners sharing the arm; the
    keywords ``damping``, ``posture_gain``, ``orientation_weight``, ``joint_solver``,
    ``box_solver`` are those of :class:`~cdmp.online.robot_planner.RobotPlanner` (only with a
    robot), :meth:`reset` takes ``joint_position`` and the references carry the joint reference.
    """

    def __init__(self, model: Sequence, limits: Limits | None = None, dt: float = 0.001,
                 filter: str = "qp", time_scale: float = 1.0, phase_stopping: bool = False,
                 phase_stop_gain: float = 1e4, phase_stop_rho: float | None = None,
                 compile: bool | None = None, obstacles=None, qp_solver: str = "daqp",
                 obstacle_escape: bool = True, obstacle_horizon: float | None = None, robot=None,
                 **robot_options) -> None:
        if not getattr(model, "is_sequence", False) or not isinstance(model, Sequence):
            raise InvalidParameterError("SequencePlanner needs a cdmp.Sequence (use cdmp.Planner(model) for "
                                        "one primitive)")
        odd = sorted(set(robot_options) - set(ROBOT_OPTIONS))
        if odd:
            raise InvalidParameterError(f"unknown argument(s) {', '.join(odd)} of cdmp.Planner with a cdmp.Sequence")
        if robot_options and robot is None:
            raise InvalidParameterError(f"{', '.join(sorted(robot_options))}: only with robot= (the arm in the loop)")
        self.sequence = model
        self.robot = robot
        self.time_scale = number(time_scale, "time_scale", positive=True)
        kw = dict(limits=limits, dt=dt, filter=filter, phase_stopping=phase_stopping,
                  phase_stop_gain=phase_stop_gain, phase_stop_rho=phase_stop_rho, compile=compile,
                  obstacles=obstacles, qp_solver=qp_solver, obstacle_escape=obstacle_escape,
                  obstacle_horizon=obstacle_horizon)
        if robot is not None:          # (RobotPlanner checks robot)
            kw.update(robot=robot, **robot_options)
        self.segments = [Planner(m, time_scale=self._kappa(i), **kw) for i, m in enumerate(model.models)]
        for later in self.segments[1:]:      # their reset continues the motion at a switch
            later.starts_motions = False
        first = self.segments[0]
        self.model, self.limits, self.filter, self.dt = first.model, first.limits, first.filter, first.dt
        self.structure, self.orientation, self.backend = first.structure, first.orientation, first.backend
        self.phase_stopping = first.phase_stopping
        self._reset_done = False
        self._active, self._k, self.switches = 0, 0, []

    def _kappa(self, i: int) -> float:
        k = self.sequence.time_scale[i]
        return self.time_scale if k is None else k

    # ------------------------------------------------------------------ reset / step
    def reset(self, position: ArrayLike | None = None, orientation: ArrayLike | None = None,
              velocity: ArrayLike | None = None, angular_velocity: ArrayLike | None = None,
              time_scale: float | None = None, joint_position: ArrayLike | None = None) -> None:
        """Start segment 0 from a pose (and twist; default at rest); see :meth:`Planner.reset`.
        ``time_scale`` sets the κ of the segments that have none of their own. Segment 0 is told
        its goal from the sequence (``filter="temporal"`` plans its path here, before the loop).
        With a robot: as :meth:`RobotPlanner.reset` (at rest; the pose, or ``joint_position``)."""
        if time_scale is not None:
            self.time_scale = number(time_scale, "time_scale", positive=True)
        gp, gq = self.sequence.goals[0]
        first = self.segments[0]
        if self.robot is not None:
            first.reset(position, orientation, velocity, angular_velocity, time_scale=self._kappa(0),
                        joint_position=joint_position, goal_position=gp, goal_orientation=gq)
        elif joint_position is not None:
            raise InvalidInputError("joint_position: only with robot= (the arm in the loop)")
        else:
            if position is None:
                raise InvalidInputError("give the start position (and orientation) to reset()")
            first.reset(position, orientation, velocity, angular_velocity, time_scale=self._kappa(0),
                        goal_position=gp, goal_orientation=gq)
        self._active, self._k, self.switches = 0, 0, []
        self._reset_done = True

    def step(self, goal_position: ArrayLike | None = None, goal_orientation: ArrayLike | None = None,
             goal_velocity: ArrayLike | None = None, goal_angular_velocity: ArrayLike | None = None,
             measured_position: ArrayLike | None = None, measured_orientation: ArrayLike | None = None):
        """One control period of the active segment (see :meth:`Planner.step`).

        ``goal_position`` / ``goal_orientation`` None: the active segment's goal from the
        sequence; given: they override it for this step (so goals may move; give the goal's
        velocities too). The returned reference's ``segment`` is the segment that produced it and
        ``t`` the time since :meth:`reset`; :attr:`segment` may have moved on after the step.
        """
        if not self._reset_done:
            raise InvalidInputError("call reset(position, orientation) before step()")
        i = self._active
        gp, gq = self.sequence.goals[i]
        planner = self.segments[i]
        ref = planner.step(gp if goal_position is None else goal_position,
                           gq if goal_orientation is None else goal_orientation,
                           goal_velocity, goal_angular_velocity, measured_position, measured_orientation)
        ref.t = self._k * self.dt
        ref.segment = i
        self._k += 1
        if i + 1 < len(self.segments):
            d, a = self._goal_distance(planner)
            if self._hand_over(i, planner, d, a):
                self._switch(i + 1, d, a)
        return ref

    def _goal_distance(self, planner: Planner) -> tuple[float, float]:
        """Distance (m) and angle (rad) from the executed pose after the step to the goal of the step
        (as taken in: a held goal if the given one was not finite). Plain floats: this runs every step."""
        pose, u = planner._pose, planner._u
        d = math.dist(pose[planner._p_pos].tolist(), u[planner._g_pos].tolist())
        if not self.orientation:
            return d, 0.0
        q, g = pose[planner._p_ori].tolist(), u[planner._g_ori].tolist()
        if sum(a * b for a, b in zip(q, g)) < 0.0:           # the same rotation: the nearer sign
            g = [-b for b in g]
        # the rotation angle 4 atan2(|q - g|, |q + g|): accurate at small angles too (unit quaternions)
        return d, 4.0 * math.atan2(math.dist(q, g), math.hypot(*(a + b for a, b in zip(q, g))))

    def _hand_over(self, i: int, planner: Planner, d: float, a: float) -> bool:
        seq = self.sequence
        if not seq.stop[i]:
            return d <= seq.switch_radius[i] and a <= seq.switch_angle[i]
        tw = planner._prev
        if d > STOP_TOLERANCE or a > STOP_ANGLE_TOLERANCE:
            return False
        if np.linalg.norm(tw[planner._t_lin]) > REST_SPEED:
            return False
        return not self.orientation or np.linalg.norm(tw[planner._t_ang]) <= REST_ANGULAR_SPEED

    def _switch(self, j: int, d: float, a: float) -> None:
        """Start segment ``j`` from the executed pose and twist of the active one, carrying the
        previous twist difference (the jerk filter's state)."""
        old, new = self.segments[j - 1], self.segments[j]
        pose, tw = old._pose, old._prev
        p, v = pose[old._p_pos].copy(), tw[old._t_lin].copy()
        q = pose[old._p_ori].copy() if self.orientation else None
        w = tw[old._t_ang].copy() if self.orientation else None
        entry = {"segment": j, "t": self._k * self.dt, "position": p, "velocity": v, "distance": d, "angle": a,
                 "speed": float(np.linalg.norm(v)), "angular_speed": None if w is None else float(np.linalg.norm(w))}
        if old.obstacle_filter is not None:      # the shapes where they are now (moving ones moved on)
            _hand_over_shapes(old, new)
        if self.robot is not None:               # the arm: the next segment adopts its joint state
            js = old.joint_stage
            entry.update(joint_position=js.q.copy(), joint_velocity=js.x_prev.copy())
            new.take_over(old, time_scale=self._kappa(j))
        else:
            new.reset(p, q, v, w, time_scale=self._kappa(j))
            new._dprev[new._t_lin] = old._dprev[old._t_lin]
            if self.orientation:
                new._dprev[new._t_ang] = old._dprev[old._t_ang]
        self._active = j
        self.switches.append(entry)

    # ------------------------------------------------------------------ conveniences
    @property
    def segment(self) -> int:
        """Index of the active segment (the one the next :meth:`step` runs)."""
        return self._active

    @property
    def t(self) -> float:
        """Time of the next step since :meth:`reset`, s."""
        return self._k * self.dt

    @property
    def state(self) -> np.ndarray:
        """A copy of the active segment's DMP state."""
        return self.segments[self._active].state

    def _count(self, name: str) -> int:
        return sum(getattr(p, name, 0) for p in self.segments[:self._active + 1])

    filter_steps = property(lambda self: self._count("filter_steps"), doc="steps the filter changed, all segments")
    blocked_steps = property(lambda self: self._count("blocked_steps"), doc="with a robot: steps reported blocked")
    joint_infeasible_steps = property(lambda self: self._count("joint_infeasible_steps"),
                                      doc="with a robot: steps on which the joint stage could not meet every bound")

    @property
    def joint_stage(self):
        """With a robot: the arm's joint stage (one, shared by the segments; else None)."""
        return getattr(self.segments[self._active], "joint_stage", None)

    @property
    def joint_position(self) -> np.ndarray:
        """With a robot: the joint configuration the next step starts from (rad), a copy."""
        if self.robot is None:
            raise InvalidInputError("joint_position: this sequence planner has no robot")
        return self.segments[self._active].joint_position

    @property
    def deviation(self) -> tuple[float, float]:
        """With a robot: the active segment's executed pose against its DMP's (m, rad)."""
        return getattr(self.segments[self._active], "deviation", (0.0, 0.0))
    goal_holds = property(lambda self: self._count("goal_holds"), doc="steps with a held (non-finite) goal")
    goal_velocity_distrusted = property(lambda self: self._count("goal_velocity_distrusted"))
    path_left = property(lambda self: self._count("path_left"))

    def set_obstacles(self, obstacles) -> None:
        """Replace the keep-out / keep-in shapes of every segment (from the next step on; see
        :meth:`Planner.set_obstacles`). At a switch the next segment takes the shapes where they
        are then."""
        for planner in self.segments:
            planner.set_obstacles(obstacles)

    @property
    def obstacles(self) -> list:
        """The shapes where they are now (the active segment's)."""
        return self.segments[self._active].obstacles

    @property
    def obstacle_filter(self):
        """The active segment's obstacle stage (its counters count that segment's steps), or None."""
        return self.segments[self._active].obstacle_filter

    def __repr__(self) -> str:
        return f"SequencePlanner({self.sequence!r}, dt={self.dt:g}, filter={self.filter!r}, segment={self._active})"
