"""The arm inside the planner's loop: :class:`RobotPlanner` (``cdmp.Planner(model, ..., robot=robot)``).

Each :meth:`RobotPlanner.step`

1. takes the goal in and runs one compiled DMP step, exactly as :class:`cdmp.Planner` does;
2. runs the planner's exact Cartesian filter on the DMP's secant (from the executed pose to the
   DMP's pose after the step: this is the pose feedback), which gives the target twist within the
   Cartesian velocity, acceleration and jerk bounds (``filter="qp"`` or ``"temporal"``);
3. solves **one joint QP** over ``q'`` (:class:`cdmp.online.robot_step.JointStage`): track that
   twist subject to the joint velocity limits, the joint position limits over the next step, the
   optional ``Limits(joint_acceleration=...)`` (with the braking bound that keeps a joint able to
   stop before its position limit), and the Cartesian bounds on the *executed secant* of the
   forward kinematics, made exactly feasible after the solver;
4. integrates ``q <- q + dt q'``; the emitted pose **is** ``FK(q)`` and the emitted twist is the
   secant ``[(p(q_next) - p(q)) / dt; log(R(q_next) R(q)^T) / dt]``, so the executed-reference
   contract of :class:`cdmp.Planner` holds with the arm's own forward kinematics (to rounding), and
   every Cartesian bound is a bound on the differences of the poses the arm reaches;
5. when the joint stage or the Cartesian filter changed the motion, or the executed pose differs
   from the DMP's pose after the step by more than :data:`DEVIATION_TOL`, re-syncs the DMP to the
   executed pose and twist (phase and τ kept): when a joint limit releases there is no jump and
   no catching up.

**Obstacles** (``obstacles=``, :meth:`set_obstacles`): between 2 and 3 the planner's obstacle
stage changes the target twist as without a robot (aiming 1e-6 m outside the shapes), and the
joint QP of 3 carries the same barrier rows on the executed secant of ``FK``, checked exactly:
the keep-out is stated and checked on ``FK`` of the emitted joint positions
(:mod:`cdmp.online.robot_obstacles`, which also says what is guaranteed and what is not).
``ref.obstacle_clearance`` is the clearance of ``FK(q)`` to the shapes as given;
``planner.joint_stage.n_keep_out`` / ``n_unsafe`` count the keep-out fallbacks.

Singularities: the QP is damped (``damping``), so ``q'`` stays bounded (and the box bounds it
anyway): never a NaN. Unreachable goals (also a goal that leaves the workspace mid-run): the arm
goes as far as its limits let it and stays there, every bound holding; when the arm has moved
less than a quarter of the change of twist the DMP asked for (the DMP follows the executed motion,
so what it asks for is a change) for :data:`BLOCKED_AFTER` s in a row, ``ref.blocked`` is set
(``planner.blocked_steps`` counts such steps). An unreachable *start* raises
:class:`cdmp.UnreachableError` in :meth:`RobotPlanner.reset`.

**Starting while moving** (:meth:`RobotPlanner.take_over`, used by :class:`cdmp.Sequence`): the
arm's state is its :class:`~cdmp.online.robot_step.JointStage` (configuration, last joint
velocity, last executed secant and its change, the second-order prediction). A planner that takes
over from another *adopts that stage object* -- the same arm, nothing copied, so nothing of the
joint state can be left behind -- after checking that it enforces the same bounds, and starts its
DMP from the executed pose ``FK(q)`` and the executed secant (its Cartesian filter from the same
previous twist and twist difference). Its first step is then constrained exactly as a step inside
one motion: the joint velocity, position (braking bound) and acceleration boxes are built from the
carried ``q``, ``q'_prev``; the Cartesian balls from the carried secant and its change; the
induction that keeps every box non-empty and every bound exact runs on unchanged. (The other
design, one RobotPlanner whose DMP is swapped, would re-bind a planner's compiled functions,
layouts and buffers to another model inside one object; a planner per primitive that adopts the
arm keeps both classes as they are, and the public :meth:`reset` keeps starting at rest.)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .. import quaternion as Q
from ..errors import InvalidInputError, InvalidParameterError, UnreachableError
from ..limits import Limits
from ..validate import vector
from .filter import NO_BOUND
from .planner import Planner
from .reference import Reference
from .robot import Robot
from .robot_obstacles import KEEP_OUT_AIM, ObstacleJointStage, robot_horizon
from .robot_step import JointStage
from .step_functions import POST_INFO

__all__ = ["RobotPlanner", "DEVIATION_TOL", "START_TOL", "BLOCKED_AFTER", "RADIUS_MARGIN"]

#: m and rad: an executed pose further than this from the DMP's pose after the step re-syncs the DMP.
DEVIATION_TOL = 1e-10
#: m and rad: a given ``joint_position`` whose FK misses the given start pose by more raises.
START_TOL = 1e-6
#: s: the arm moving less than half of what the DMP asks for this long sets ``ref.blocked``.
BLOCKED_AFTER = 0.1
#: (m/s)²: a requested change of twist below this (squared) neither counts as stalled nor as moving.
STALL_FLOOR = 1e-18
#: The Cartesian filter aims this fraction inside each Cartesian radius, so that the joint
#: stage's exact secant (second order in dt) rarely needs the correction of step 3.
RADIUS_MARGIN = 1e-5

_ACTIVE, _FEASIBLE = POST_INFO.index("active"), POST_INFO.index("feasible")


def _angle(a, b) -> float:
    """Rotation angle between unit quaternions ``a``, ``b`` (wxyz), accurate near 0."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    # vector part of a * conj(b)
    x = -aw * bx + ax * bw - ay * bz + az * by
    y = -aw * by + ay * bw - az * bx + ax * bz
    z = -aw * bz + az * bw - ax * by + ay * bx
    w = aw * bw + ax * bx + ay * by + az * bz
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def _same_bounds(a: JointStage, b: JointStage) -> bool:
    """Whether two joint stages enforce the same bounds and solve the same QP."""
    same = a.robot is b.robot and a.dt == b.dt and (a.a_joint is None) == (b.a_joint is None) \
        and (a.brake is None) == (b.brake is None)
    for x, y in ((a.radii, b.radii), (a.a_joint, b.a_joint), (a.brake, b.brake), (a.w, b.w)):
        same = same and (x is None or np.array_equal(x, y))
    return same and (a.damping, a.k_post, a.solver, a.box_solver) == (b.damping, b.k_post, b.solver, b.box_solver)


class RobotPlanner(Planner):
    """:class:`cdmp.Planner` with the arm in the loop (module docstring).

    Built by ``cdmp.Planner(model, limits=..., dt=..., filter=..., robot=robot)``; takes the
    :class:`cdmp.Planner` arguments (``obstacles``: kept out of by ``FK(q)``, the tool frame's
    point, :mod:`cdmp.online.robot_obstacles`; the default ``obstacle_horizon`` is twice the
    braking horizon there) and

    Parameters
    ----------
    robot : cdmp.Robot (its joint velocity and position limits are enforced)
    damping : lambda of the joint QP, (rad/s)^-2
    posture_gain : 1/s, null-space pull toward ``robot.home`` (redundant arms; default 0: the
        minimum-norm joint velocities. A pull starts at full strength on the first step, so give
        ``Limits(joint_acceleration=...)`` with it)
    orientation_weight : weight of rad/s against m/s in the twist error
    joint_solver : ``"daqp"`` (default), ``"proxqp"``, ``"osqp"`` (``qpsolvers``) or ``"segment"``
        (no QP) for steps where a Cartesian bound and the joint box bind together; ``box_solver``
        ``"daqp"`` (default: ~2x faster here) or ``"active-set"`` for the box-only QP
        (benchmarks/bench_robot_loop.py)

    With ``filter="none"`` the Cartesian bounds are not enforced, the joint limits still are.
    ``ref.joint_position``, ``ref.joint_velocity``, ``ref.joint_acceleration`` are ``q`` now, the
    ``q'`` applied over the step and ``(q' - q'_prev) / dt``; ``planner.joint_stage.info`` says what
    the joint QP did (``status``, ``joint_active``, ``feasible``) and :attr:`deviation` how far the
    executed pose is from the DMP's.
    """

    def __init__(self, model, limits: Limits | None = None, dt: float = 0.001, filter: str = "qp",
                 time_scale: float = 1.0, phase_stopping: bool = False, phase_stop_gain: float = 1e4,
                 phase_stop_rho: float | None = None, compile: bool | None = None, obstacles=None,
                 qp_solver: str = "daqp", obstacle_escape: bool = True, obstacle_horizon: float | None = None,
                 robot: Robot | None = None, damping: float = 1e-6, posture_gain: float = 0.0,
                 orientation_weight: float = 1.0, joint_solver: str = "daqp",
                 box_solver: str = "daqp") -> None:
        if not isinstance(robot, Robot):
            raise InvalidParameterError(f"robot must be a cdmp.Robot (cdmp.Robot.load('panda')), got "
                                        f"{type(robot).__name__}")
        super().__init__(model, limits, dt, filter, time_scale, phase_stopping, phase_stop_gain, phase_stop_rho,
                         compile, None, qp_solver, obstacle_escape, obstacle_horizon)
        self.robot = robot
        # the Cartesian obstacle stage aims inside the shapes and balls the joint stage checks exactly
        # and, by default, with twice the braking horizon (robot_obstacles.robot_horizon)
        self._obstacle_options.update(inflate=KEEP_OUT_AIM, aim=RADIUS_MARGIN)
        if obstacle_horizon is None:
            self._obstacle_options["horizon"] = robot_horizon(self.limits, self.dt)
        lim = self.limits
        self.limits.joint_acceleration_array(robot.n)          # checks the number of entries
        if self.filter == "none":                # joint limits only
            lim = Limits(joint_acceleration=self.limits.joint_acceleration)
        self.joint_stage = ObstacleJointStage(robot, self.dt, lim, damping=damping, posture_gain=posture_gain,
                                              orientation_weight=orientation_weight, solver=joint_solver,
                                              box_solver=box_solver, compile=compile)
        self._t6 = np.zeros(6)
        self._ntw = self.structure.twist.size
        self.deviation = (0.0, 0.0)
        self._H0 = None
        if obstacles is not None:
            self.set_obstacles(obstacles)

    def set_obstacles(self, obstacles) -> None:
        """As :meth:`cdmp.Planner.set_obstacles`; the shapes are kept out of by the Cartesian stage
        and by the joint stage's rows on ``FK`` (:mod:`cdmp.online.robot_obstacles`)."""
        super().set_obstacles(obstacles)
        self.joint_stage.keep_out = self._obstacles
        if self._H0 is None:
            self._H0 = self._obstacles.H          # (the horizon of each step: JointStage.horizon)

    def _set_bounds(self):
        super()._set_bounds()
        for k, v in self._radii.items():     # aim slightly inside (the joint stage checks exactly)
            if v < NO_BOUND:
                self._radii[k] = v * (1.0 - RADIUS_MARGIN)

    # ------------------------------------------------------------------ reset
    def reset(self, position: ArrayLike | None = None, orientation: ArrayLike | None = None,
              velocity: ArrayLike | None = None, angular_velocity: ArrayLike | None = None,
              time_scale: float | None = None, joint_position: ArrayLike | None = None,
              goal_position: ArrayLike | None = None, goal_orientation: ArrayLike | None = None) -> None:
        """Start a new motion at rest, from a joint configuration or a pose.

        Parameters
        ----------
        position, orientation : the start pose (m; wxyz). Without ``joint_position`` the start
            configuration is its inverse kinematics seeded at ``robot.home``
            (:class:`cdmp.UnreachableError` if out of reach); with it, may be omitted, and must
            agree with ``FK(joint_position)`` to :data:`START_TOL` (m, rad).
        joint_position : (n,) rad within the joint limits
        velocity, angular_velocity : must be None or zero (with a robot the motion starts at rest)
        time_scale, goal_position, goal_orientation : as :meth:`cdmp.Planner.reset`

        To start while the arm moves, see :meth:`take_over`. The planner's start pose is
        ``FK(q0)`` exactly (the reference is the forward kinematics).
        """
        robot, ori = self.robot, self.orientation
        for name, v in (("velocity", velocity), ("angular_velocity", angular_velocity)):
            if v is not None and np.any(vector(v, 3, name) != 0.0):
                raise InvalidInputError(f"{name}: with robot= reset() starts at rest; give None (reset "
                                        "once the arm has stopped, or continue a moving arm with take_over)")
        if orientation is not None and not ori:
            raise InvalidInputError("orientation given, but this is a position-only model")
        if joint_position is None:
            if position is None:
                raise InvalidInputError("give the start pose (position, orientation) or joint_position")
            if ori and orientation is None:
                raise InvalidInputError("orientation is required for a composite (position + orientation) "
                                        "model: give a unit quaternion [w, x, y, z], or joint_position")
            try:
                q0 = robot.inverse_kinematics(position, orientation if ori else None, q0=robot.home)
            except UnreachableError as e:
                raise UnreachableError(f"start pose: {e}", distance=e.distance) from e
        else:
            q0 = robot.check_configuration(joint_position).copy()
            if not robot.within_limits(q0):
                raise InvalidInputError(f"joint_position {q0} lies outside the joint limits "
                                        f"[{robot.lower}, {robot.upper}]")
        p0, quat0 = robot.forward_kinematics(q0)
        if joint_position is not None and position is not None:
            ep = float(np.linalg.norm(vector(position, 3, "position") - p0))
            eo = float(Q.angle_between(Q.normalize(vector(orientation, 4, "orientation")), quat0)) \
                if (ori and orientation is not None) else 0.0
            if ep > START_TOL or eo > START_TOL:
                raise InvalidInputError(
                    f"joint_position puts the tool {ep:.3g} m / {eo:.3g} rad away from the given start pose "
                    f"(tolerance {START_TOL:g}); give matching values, or only joint_position (the pose is "
                    "then its forward kinematics), or only the pose (then its inverse kinematics is used)")
        super().reset(p0, quat0 if ori else None, None, None, time_scale, goal_position, goal_orientation)
        self.joint_stage.reset(q0)
        self._R_hold = self.joint_stage.R.copy()
        self._stall = 0
        self.blocked_steps = 0
        self.joint_infeasible_steps = 0
        self.deviation = (0.0, 0.0)

    def take_over(self, other: RobotPlanner, time_scale: float | None = None,
                  goal_position: ArrayLike | None = None, goal_orientation: ArrayLike | None = None) -> None:
        """Start this planner's motion where ``other``'s arm is now, moving as it moves.

        ``other`` (a RobotPlanner of the same model structure and arm, after its last
        :meth:`step`) must not be stepped afterwards: this planner adopts its joint stage (the
        arm's joint state, module docstring), starts its DMP from the executed pose and twist
        (the last executed secant; :meth:`cdmp.Planner.reset` with ``velocity``) and carries the
        previous twist difference, so that its first step's acceleration and jerk are bounded
        against the twists actually emitted. ``time_scale``, ``goal_position``,
        ``goal_orientation``: as :meth:`cdmp.Planner.reset`.

        Raises
        ------
        InvalidParameterError : ``other`` is not a RobotPlanner with the same structure, or its
            joint stage enforces other bounds (another arm, dt, limits or joint options)
        InvalidInputError : ``other`` has not been reset
        """
        if not isinstance(other, RobotPlanner) or other.structure.twist.size != self.structure.twist.size \
                or other.orientation != self.orientation:
            raise InvalidParameterError("take_over needs a RobotPlanner of a model with the same structure "
                                        "(both with orientation, or both position-only)")
        if not other._reset_done:
            raise InvalidInputError("the planner taken over from has not started: reset it (and step it) first")
        js = other.joint_stage
        if not _same_bounds(js, self.joint_stage):
            raise InvalidParameterError("take_over: the other planner's arm is constrained differently (robot, "
                                        "dt, limits, filter or joint options differ); build both planners with "
                                        "the same robot= and arguments")
        pose, tw = other._pose, other._prev
        q = pose[other._p_ori].copy() if self.orientation else None
        w = tw[other._t_ang].copy() if self.orientation else None
        super().reset(pose[other._p_pos].copy(), q, tw[other._t_lin].copy(), w, time_scale,
                      goal_position, goal_orientation)
        self._pose[:] = pose                     # bit for bit FK(q) (reset normalises the quaternion)
        self._prev[:] = tw
        self._dprev[:] = other._dprev            # the jerk filter's state
        self.joint_stage = js
        js.keep_out = self._obstacles            # this planner's shapes (the sequence hands them over)
        self._R_hold = other._R_hold             # position-only: the orientation held since the start
        self._stall = other._stall
        self.blocked_steps = 0
        self.joint_infeasible_steps = 0
        self.deviation = other.deviation

    # ------------------------------------------------------------------ step
    def step(self, goal_position: ArrayLike, goal_orientation: ArrayLike | None = None,
             goal_velocity: ArrayLike | None = None, goal_angular_velocity: ArrayLike | None = None,
             measured_position: ArrayLike | None = None, measured_orientation: ArrayLike | None = None) -> Reference:
        """One control period (see :meth:`cdmp.Planner.step` and the module docstring); the
        reference also holds ``joint_position``, ``joint_velocity``, ``joint_acceleration``."""
        if not self._reset_done:
            raise InvalidInputError("call reset(position, orientation) or reset(joint_position=q0) before step()")
        sigma, info, held = self._prepare(goal_position, goal_orientation, goal_velocity, goal_angular_velocity,
                                          measured_position, measured_orientation)
        q_now = self.joint_stage.q
        if self._obstacles is not None:          # the Cartesian obstacle stage, at p = FK(q)
            # (it aims at inflated shapes; whether the true ones are kept out is the joint stage's
            # exact check, which decides ``feasible`` in _joint_step)
            self._obstacles.H = self.joint_stage.horizon(self._H0)
            self._filter_obstacles(info)
        moved = self._joint_step(info)
        ref = self._reference(sigma, info, held)
        js = self.joint_stage
        ref.joint_position, ref.joint_velocity = q_now.copy(), js.x.copy()
        ref.joint_acceleration = (js.x - js.x_prev) * (1.0 / self.dt)
        if moved is not None:
            self._stall = 0 if moved else self._stall + 1
        ref.blocked = self._stall * self.dt >= BLOCKED_AFTER or ref.blocked
        if self._obstacles is not None:          # the clearance of FK(q) to the shapes as given
            ref.obstacle_clearance += KEEP_OUT_AIM
        self.blocked_steps += ref.blocked
        dirty = info[_ACTIVE] != 0.0 or max(self.deviation) > DEVIATION_TOL
        self._advance(sigma, info)
        self._dirty = self._dirty or dirty
        js.advance()
        return ref

    def _joint_step(self, info: list) -> bool | None:
        """The joint QP on the Cartesian filter's twist; writes the executed secant, the pose
        after the step (FK) and the acceleration into the planner's buffers. Returns whether the
        arm made at least a quarter of the change of twist the DMP asked for (None: it asked for
        none)."""
        js, t, dt = self.joint_stage, self._t6, self.dt
        t[:] = self._vw[:6]
        self._call_output()              # the DMP's pose after the step (y_next)
        y = self._y_next
        js.y_pos[:] = y[self._o_pos]
        if self.orientation:
            js.y_quat[:] = y[self._o_ori]
            js.q_now[:] = self._pose[self._p_ori]
        else:                            # position-only: hold the start orientation
            t[3:] = js._log3(self._R_hold @ js.R.T) * (1.0 / dt)
            js.y_quat[:] = js.q_now[:] = (1.0, 0.0, 0.0, 0.0)
        js.step(t)
        s, st = js.executed_twist, js.info
        self._pose_next[self._p_pos] = js.pn
        if self.orientation:
            self._pose_next[self._p_ori] = js.quat_next
            self.deviation = (float(js.dev[0]), float(js.dev[1]))
        else:
            self.deviation = (float(js.dev[0]), 0.0)
        ntw = self._ntw
        if ntw == 6:
            self._vw[:] = s
            self._acc[:] = js.acceleration
        else:
            self._vw[:3] = s[:3]
            self._acc[:] = js.acceleration[:3]
        # the joint stage's exact check of the emitted step decides ``feasible`` (the Cartesian
        # filter's own flag is on its margin-shrunk radii from the executed twist: not a bound on
        # what is emitted; with jerk bounds it fired on steps that met every bound)
        info[_FEASIBLE] = 1.0 if st.feasible else 0.0
        if st.status != "free":
            info[_ACTIVE] = 1.0
            if not st.feasible:
                self.joint_infeasible_steps += 1
        aa, ag = js.stall.tolist()           # |asked change of twist|², asked . realised
        if aa <= STALL_FLOOR:
            return None
        return ag >= 0.25 * aa

    # ------------------------------------------------------------------ conveniences
    @property
    def joint_position(self) -> np.ndarray:
        """The joint configuration the next step starts from (rad), a copy."""
        return self.joint_stage.q.copy()
