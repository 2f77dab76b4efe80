"""The online planner: one compiled DMP step per control period, behind a safety filter.

:class:`Planner` replays a fitted :class:`~cdmp.CompositeDMP` toward a goal that the
caller gives anew at every step (it may move, jump or stop). Each :meth:`Planner.step`

1. takes the goal in (validation, a NaN/inf goal holds the last valid one, a nearly
   unit quaternion is normalised) -- a compiled helper;
2. runs **one compiled RK4 step of the DMP** (``model.compiled("step")``: dynamics,
   moving-goal τ law of paper eqs. 20-22, goal extrapolated at its velocity inside
   the step), bound to preallocated buffers;
3. optionally slows the DMP's time (raises τ by a factor ``sigma >= 1``):
   ``filter="temporal"`` picks the time scale at which the DMP's own secant meets the
   limits (after Dahlin & Karayiannidis, RA-L 2021: keep the path, slow down; see
   :func:`cdmp.online.step_functions.post_function`; with a still goal never faster than its
   plan of the path ahead, :mod:`cdmp.online.look_ahead`), and phase stopping (Ijspeert et
   al. 2013) uses ``sigma = 1 + alpha d²`` with ``d`` the tracking error of the measured pose;
4. filters the DMP's *secant* -- the twist from the executed pose to the DMP's pose after the
   step -- (:mod:`cdmp.online.filter`: the exact projection onto ``|v| <= v_max``,
   ``|w| <= w_max``, ``|v - v_prev| <= a_max dt``, ``|w - w_prev| <= alpha_max dt`` and, with
   jerk bounds, the braking-safe jerk filter);
5. integrates the executed pose from the emitted twist (``p += v dt``, ``q <- exp(w dt/2) q``)
   and, when the filter changed the twist, sets the DMP state to what was executed before the
   next step (the model's compiled ``sync_state``; phase and τ kept): nothing winds up, and
   nothing jumps when the limit releases. A goal that jumps is handled the same way.

**The executed-reference contract**: for every step ``ref[k+1].position == ref[k].position +
dt * ref[k].velocity`` and ``ref[k+1].orientation == exp(dt * ref[k].angular_velocity / 2) *
ref[k].orientation`` (world frame, :func:`cdmp.quaternion.exp`), to rounding. The velocity,
acceleration (``(v[k] - v[k-1]) / dt``) and jerk bounds are therefore bounds on the poses'
first, second and third differences, from the first step (at rest before it, or at the
``reset`` twist); quaternions keep their hemisphere. Without active limits the poses are
:meth:`CompositeDMP.rollout`'s, sample for sample.

Why the bound holds: the emitted twist is the exact projection onto the bound set followed
by an exact scaling (see :mod:`cdmp.online.filter`); the set is never empty (the previous
executed twist, or with a jerk bound the braking step, lies inside it, by induction from
rest), so there is no solver tolerance.

The compiled helpers (goal intake; time scaling, filter and the executed pose) are built in
:mod:`cdmp.online.step_functions` from the model's own functions; :class:`Reference` lives in
:mod:`cdmp.online.reference`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..choices import FILTERS
from ..errors import InvalidInputError, InvalidParameterError
from ..limits import Limits
from ..model.compiled import compile_function
from ..model.primitive import CompositeDMP
from ..validate import choice, number, unit_quaternion, vector
from .filter import NO_BOUND
from .planner_inputs import GOAL_JUMP_TOL, InputHooks
from .planner_look_ahead import LOOK_AHEAD_STILL, LookAheadHooks
from .planner_obstacles import ObstacleHooks
from .reference import Reference
from .step_functions import (
    INTAKE_INFO,
    POST_CONSTANTS,
    POST_INFO,
    intake_function,
    post_function,
    rk4_decay,
)

__all__ = ["Planner", "Reference", "GOAL_JUMP_TOL", "LOOK_AHEAD_STILL"]


# The helpers' info vectors are unpacked from one tolist() per call, in their layouts' order.
assert tuple(INTAKE_INFO) == ("valid", "qnorm", "jump", "trusted")
assert tuple(POST_INFO) == ("sigma_new", "sigma_ps", "lag", "angular_lag", "tracking_error", "active",
                            "feasible", "finite")
_SIG_NEW, _ACTIVE, _FINITE = POST_INFO.index("sigma_new"), POST_INFO.index("active"), POST_INFO.index("finite")

#: Largest time scaling ``sigma`` (τ raised by at most this factor) of ``filter="temporal"``.
SIGMA_MAX = 100.0
#: RK4's stability limit on the negative real axis (``|h lambda|``), with a small margin.
RK4_STABLE = 2.7

class Planner(InputHooks, ObstacleHooks, LookAheadHooks):
    """Online planner: a compiled 1 kHz DMP step with a velocity-limit safety filter.

    Parameters
    ----------
    model : cdmp.CompositeDMP
    limits : cdmp.Limits or None (no bounds; the filter is then the identity)
    dt : control period, s
    filter : ``"qp"`` (exact projection of the twist onto the bounds, DMP state synced to
        the executed motion), ``"temporal"`` (raise τ so the DMP's own twist respects the
        bounds -- the path is kept for a static goal -- with the projection as a backstop)
        or ``"none"`` (the DMP's twist as it is)
    time_scale : κ of the τ law (2: twice as slow)
    phase_stopping : slow the DMP (τ and the velocity bounds divided by
        ``1 + phase_stop_gain d²``) when the measured pose lags the reference by ``d``
    phase_stop_gain : α, 1/m² (default 1e4: 1 cm of error halves the speed)
    phase_stop_rho : m/rad, weight of the orientation error in ``d`` (default: the model's ρ)
    compile : None (compiled C unless ``CDMP_NO_COMPILE=1``), False (interpreted CasADi)
    obstacles : list of cdmp.Sphere, Capsule, Box, HalfSpace (keep-out / keep-in barrier
        constraints on the executed position; :mod:`cdmp.online.obstacle_filter`, docs/obstacles.md)
    qp_solver : backend of the obstacle QP (``"daqp"``, or a ``qpsolvers`` name such as ``"proxqp"``)
    obstacle_escape, obstacle_horizon : the tangential term on/off; the barrier horizon (s, default v_max/a_max)
    robot : cdmp.Robot -- the arm inside the loop (joint limits in the filter; see ``RobotPlanner``)
    look_ahead : ``filter="temporal"`` with a still goal: plan the speed along the path ahead
        (:mod:`cdmp.online.look_ahead`; made by ``reset`` when it is given the goal, else at the
        first step (10-40 ms), and in shares of <= ~0.5 ms over ~0.2-0.4 s of steps whenever the goal
        has come to rest); False: the per-step choice only
    speed_up : with the look-ahead, how much faster than ``time_scale`` the temporal mode may run
        where the bounds leave room (sigma >= 1 / speed_up; default 1: only ever slower). Above 1
        the motion approaches the time-optimal one along the DMP's path. Not with jerk bounds.

    Examples
    --------
    >>> planner = Planner(model, Limits(0.25, 1.0), dt=0.001)     # doctest: +SKIP
    >>> planner.reset(p0, q0)
    >>> ref = planner.step(goal_position, goal_orientation, goal_velocity)
    """

    #: ``reset`` refuses a start inside an obstacle (False for a sequence's later segments, whose
    #: reset continues the motion: a shape that reached the tool is then handled as mid-motion)
    starts_motions = True

    def __new__(cls, model=None, *args, robot=None, **kwargs):
        """``Planner(model, robot=robot)`` builds :class:`cdmp.online.robot_planner.RobotPlanner`
        (the arm in the loop) and ``Planner(sequence, ...)`` :class:`cdmp.online.sequence.SequencePlanner`;
        both are subclasses, so ``isinstance(p, Planner)`` holds."""
        if cls is Planner:
            if getattr(model, "is_sequence", False):       # (with robot=: robot planners per segment)
                from .sequence import SequencePlanner
                cls = SequencePlanner
            elif robot is not None:
                from .robot_planner import RobotPlanner
                cls = RobotPlanner
        return super().__new__(cls)

    def __init__(self, model: CompositeDMP, limits: Limits | None = None, dt: float = 0.001,
                 filter: str = "qp", time_scale: float = 1.0, phase_stopping: bool = False,
                 phase_stop_gain: float = 1e4, phase_stop_rho: float | None = None,
                 compile: bool | None = None, obstacles=None, qp_solver: str = "daqp",
                 obstacle_escape: bool = True, obstacle_horizon: float | None = None, robot=None,
                 look_ahead: bool = True, speed_up: float = 1.0) -> None:
        if not hasattr(model, "compiled") or not hasattr(model, "param_vector"):
            raise InvalidParameterError("model must be a cdmp.CompositeDMP (from cdmp.fit)")
        if limits is None:
            limits = Limits()
        if not isinstance(limits, Limits):
            raise InvalidParameterError(f"limits must be a cdmp.Limits or None, got {type(limits).__name__}")
        self.model, self.limits, self.filter = model, limits, choice(filter, FILTERS, "filter")
        self.dt = number(dt, "dt", positive=True, hi=1.0, unit="s")
        self.time_scale = number(time_scale, "time_scale", positive=True)
        self.phase_stopping = bool(phase_stopping)
        self.phase_stop_gain = number(phase_stop_gain, "phase_stop_gain", nonneg=True, unit="(1/m²)")
        self.phase_stop_rho = (model.params.rho if phase_stop_rho is None else
                               number(phase_stop_rho, "phase_stop_rho", nonneg=True, unit="(m/rad)"))
        self.structure = st = model.structure
        self.orientation = st.orientation
        self._index_layouts()
        self._set_bounds()
        self._build_functions(compile)
        self._alloc()
        self._init_look_ahead(look_ahead, speed_up)
        self._reset_done = False
        # --- obstacles (docs/obstacles.md): the barrier QP after the ball filter
        self._obstacle_options = {"qp_solver": qp_solver, "escape": obstacle_escape, "horizon": obstacle_horizon}
        self._obstacles = None
        if obstacles is not None:
            self.set_obstacles(obstacles)

    # ------------------------------------------------------------------ set-up
    def _index_layouts(self):
        """Slices and indices of the model's vectors (looked up once, used every step)."""
        st, C = self.structure, POST_CONSTANTS
        S, G, O, Pz, T = st.state, st.goal, st.output, st.pose, st.twist
        self._i_x, self._i_tau, self._i_phase = S.index("x"), S.index("tau"), O.index("phase")
        self._jump_tol = np.inf if st.goal_filter else GOAL_JUMP_TOL    # a filtered goal needs no re-sync
        self._o_pos, self._o_vel, self._o_acc = O["position"], O["velocity"], O["acceleration"]
        self._g_pos, self._g_vel = G["position"], G["velocity"]
        self._p_pos, self._t_lin = Pz["position"], T["linear"]
        if self.orientation:
            self._o_ori, self._o_w, self._o_wd = O["orientation"], O["angular_velocity"], O["angular_acceleration"]
            self._g_ori, self._g_w = G["orientation"], G["angular_velocity"]
            self._p_ori, self._t_ang = Pz["orientation"], T["angular"]
        self._c_sigma, self._c_meas = C.index("sigma"), C.index("use_measured")
        self._c_look, self._c_sigma_min = C.index("look_ahead"), C.index("sigma_min")

    def _build_functions(self, compile):
        """The model's compiled step, sync, init and output, and the planner's own helpers."""
        model, st = self.model, self.structure

        def get(name, fn):
            if compile is False:
                return compile_function(fn, compile=False)
            return model.compiled(name) if name else compile_function(fn, compile=compile)
        sym = model.symbolic
        self._f_step = get("step", sym.step)
        self._f_sync = get("sync_state", sym.sync_state)
        self._f_init = get("init_state", sym.init_state)
        self._f_output = get("output", sym.output)
        self._f_intake = get(None, intake_function(st))
        self._f_post = get(None, post_function(st, jerk=self._use_filter and self._has_jerk,
                                               temporal=self.filter == "temporal"))
        self.backend = self._f_step.backend

    def _set_bounds(self):
        L, ori, dt = self.limits, self.orientation, self.dt
        lin = (L.linear_velocity, L.linear_acceleration, L.linear_jerk)
        ang = (L.angular_velocity, L.angular_acceleration, L.angular_jerk)
        self._has_bounds = any(b is not None for b in lin) or (ori and any(b is not None for b in ang))
        self._has_jerk = L.linear_jerk is not None or (ori and L.angular_jerk is not None)
        rad = lambda b, k=1.0: NO_BOUND if b is None else b * k  # noqa: E731
        self._radii = {"v_max": rad(L.linear_velocity), "a_max_dt": rad(L.linear_acceleration, dt),
                       "j_max_dt2": rad(L.linear_jerk, dt * dt),
                       "w_max": rad(L.angular_velocity), "alpha_max_dt": rad(L.angular_acceleration, dt),
                       "wj_max_dt2": rad(L.angular_jerk, dt * dt)}
        self._use_filter = self.filter != "none" and self._has_bounds
        self._use_timing_scale = (self.filter == "temporal" and self._has_bounds) or self.phase_stopping
        p = self.model.params
        self._tau_decay = rk4_decay(p.gamma * dt) if p.tau_adaptation else 1.0

    def _alloc(self):
        st = self.structure
        ns, ng, ny, npose, ntw = st.state.size, st.goal.size, st.output.size, st.pose.size, st.twist.size
        z = np.zeros
        self._s, self._s_next, self._y = z(ns), z(ns), z(ny)
        self._u, self._u_raw, self._u_last, self._u_ext, self._u_ext_next = (z(ng) for _ in range(5))
        self._u_chk, self._u_chk_next = z(ng), z(ng)
        self._intake_info = z(INTAKE_INFO.size)
        self._dt = np.array([self.dt])
        self._k_in = np.array([self.dt, 1.0])          # [dt, first step]
        self._P = z(st.params.size)
        self._keep = z(ns)              # the state whose phase, τ and goal filter a sync keeps
        # the executed pose now, and the executed twist of the step before (the sync's twist)
        self._pose, self._pose_next = z(npose), z(npose)
        self._meas = z(npose)
        self._prev, self._dprev, self._acc = z(ntw), z(ntw), z(ntw)
        self._c = z(POST_CONSTANTS.size)
        # the executed twist: the post function writes v and w (3 each, w zero without orientation)
        # into views of one buffer laid out as the twist, so that it is copied in one go
        lin = st.twist["linear"]
        self._vw, self._info = z(lin.stop + 3), z(POST_INFO.size)
        self._ve, self._we = self._vw[lin], self._vw[lin.stop:]
        self._vw_prev = self._vw[:ntw]            # the part that is the twist (a view, made once)
        b = lambda f, i, o: f.bind(i, o)  # noqa: E731
        self._call_step = b(self._f_step, [self._s, self._u, self._dt, self._P], [self._s_next, self._y])
        self._call_sync = b(self._f_sync, [self._keep, self._pose, self._prev, self._u, self._P], [self._s])
        self._call_init = b(self._f_init, [self._pose, self._prev, self._u, self._P], [self._s])
        self._call_intake = b(self._f_intake, [self._u_raw, self._u_last, self._u_ext, self._u_chk, self._k_in],
                              [self._u, self._u_ext_next, self._u_chk_next, self._intake_info])
        self._call_post = b(self._f_post, [self._y, self._u, self._meas, self._pose, self._prev, self._dprev,
                                           self._s_next, self._u_ext_next, self._c],
                            [self._ve, self._we, self._info, self._pose_next, self._acc])
        self._y_next = z(st.output.size)          # the DMP's outputs after the step (obstacle QP)
        self._call_output = b(self._f_output, [self._s_next, self._u_ext_next, self._P], [self._y_next])

    # ------------------------------------------------------------------ reset
    def reset(self, position: ArrayLike, orientation: ArrayLike | None = None, velocity: ArrayLike | None = None,
              angular_velocity: ArrayLike | None = None, time_scale: float | None = None,
              goal_position: ArrayLike | None = None, goal_orientation: ArrayLike | None = None) -> None:
        """Start a new motion from a pose (and twist; default at rest).

        The DMP state is set at the first :meth:`step` (its τ law needs the goal), exactly
        as :meth:`CompositeDMP.rollout` sets it.

        Parameters
        ----------
        position : (3,) m; orientation : (4,) wxyz (required for a composite model)
        velocity : (3,) m/s; angular_velocity : (3,) rad/s
        time_scale : κ for this motion (default: the planner's ``time_scale``, which is read here)
        goal_position, goal_orientation : the first step's goal, if known (optional): with
            ``filter="temporal"`` the plan of the path ahead, which the first step from rest
            would make (10-40 ms), is made here, before the control loop starts
        """
        if time_scale is not None:
            self.time_scale = number(time_scale, "time_scale", positive=True)
        self._check_stability()
        pose, twist = self.structure.pose, self.structure.twist
        p = vector(position, 3, "position")
        v = vector(velocity, 3, "velocity", np.zeros(3))
        if self.orientation:
            if orientation is None:
                raise InvalidInputError("orientation is required for a composite (position + "
                                        "orientation) model: give a unit quaternion [w, x, y, z]")
            q = unit_quaternion(orientation, "orientation")
            w = vector(angular_velocity, 3, "angular_velocity", np.zeros(3))
            self._pose[:] = pose.pack(position=p, orientation=q)
            self._prev[:] = twist.pack(linear=v, angular=w)
        else:
            if orientation is not None or angular_velocity is not None:
                raise InvalidInputError("orientation given, but this is a position-only model")
            q = None
            self._pose[:] = pose.pack(position=p)
            self._prev[:] = twist.pack(linear=v)
        self._P[:] = self.model.param_vector(p, q, self.time_scale)
        self._dprev[:] = 0.0                      # at rest, or moving at a constant twist, before
        self._k_in[1] = 1.0
        self._first, self._dirty, self._have_goal = True, False, False
        self._sigma, self._tau_nom, self._k = 1.0, 0.0, 0
        self._reset_done = True
        self.goal_holds = 0
        self.filter_steps = 0
        self.goal_velocity_distrusted = 0
        self.path_left = 0
        c = {"sigma": 1.0, "use_measured": 0.0, "alpha_ps": self.phase_stop_gain if self.phase_stopping else 0.0,
             "rho": self.phase_stop_rho, **self._radii,
             "temporal": 1.0 if self.filter == "temporal" and self._has_bounds else 0.0,
             "filter_on": 1.0 if self._use_filter else 0.0, "dt": self.dt, "sigma_max": SIGMA_MAX,
             "gamma": self.model.params.gamma if self.model.params.tau_adaptation else 0.0,
             "look_ahead": 0.0, "sigma_min": 1.0, "sigma_floor": 1.0 / self.speed_up}
        self._c[:] = POST_CONSTANTS.pack(**c)
        self._still = 0
        if self._look is not None:
            self._look.cancel()
        self._planned_for = None
        if goal_position is not None or goal_orientation is not None:
            self._plan_before(goal_position, goal_orientation)
        if self._obstacles is not None:
            self._obstacles.reset()
            if self.starts_motions:      # (a sequence's next segment continues one: not a start)
                self._obstacles.check_start(p)

    def _check_stability(self):
        """Refuse a ``dt`` at which one RK4 step of the DMP's spring (double eigenvalue
        ``-alpha_z / (2 τ)`` at the nominal ``τ = time_scale τ_d``) is unstable."""
        pr = self.model.params
        tau = self.time_scale * self.model.tau_d / self.speed_up        # the shortest τ it may run at
        h = self.dt * pr.alpha_z / (2.0 * tau)
        if h > RK4_STABLE:
            raise InvalidParameterError(
                f"dt = {self.dt:g} s is too large for this primitive at time_scale {self.time_scale:g}: "
                f"one RK4 step of its spring (alpha_z = {pr.alpha_z:g}, tau = {tau:g} s) diverges; "
                f"use dt <= {RK4_STABLE * 2.0 * tau / pr.alpha_z:.3g} s (1e-3 is typical) or a larger time_scale")

    # ------------------------------------------------------------------ step
    def step(self, goal_position: ArrayLike, goal_orientation: ArrayLike | None = None,
             goal_velocity: ArrayLike | None = None, goal_angular_velocity: ArrayLike | None = None,
             measured_position: ArrayLike | None = None, measured_orientation: ArrayLike | None = None) -> Reference:
        """Advance one control period toward the goal given now.

        Parameters
        ----------
        goal_position : (3,) m; goal_orientation : (4,) wxyz (composite models)
        goal_velocity : (3,) m/s, goal_angular_velocity : (3,) rad/s -- the goal's current
            motion (default still). Used by the τ law (τ_a') and to extrapolate the goal
            inside the step; a goal that moves without them is still tracked (the DMP is
            re-synced to the executed pose each step), just less smoothly.
        measured_position, measured_orientation : the robot's measured pose now (optional):
            drives phase stopping and the reported ``tracking_error``.

        Returns
        -------
        Reference for this instant; the executed pose advances by its twist over ``dt``.

        Raises
        ------
        InvalidInputError : wrong shapes, a quaternion far from unit norm, or a non-finite
            goal before any valid goal was given. A non-finite goal after a valid one is
            not an error: the last valid goal is held (still), ``goal_held`` is set and
            ``goal_holds`` counts such steps.
        """
        if not self._reset_done:
            raise InvalidInputError("call reset(position, orientation) before step()")
        sigma, info, held = self._prepare(goal_position, goal_orientation, goal_velocity, goal_angular_velocity,
                                          measured_position, measured_orientation)
        if self._obstacles is not None:
            self._filter_obstacles(info)
        ref = self._reference(sigma, info, held)
        self._advance(sigma, info)
        return ref

    def _prepare(self, goal_position, goal_orientation, goal_velocity, goal_angular_velocity,
                 measured_position, measured_orientation):
        """Steps 1-4 of the module docstring (goal and measurement intake, the re-sync, the DMP
        step, the time scaling and the filter): ``(sigma, info, held)``."""
        held, jump = self._take_goal(goal_position, goal_orientation, goal_velocity, goal_angular_velocity)
        if measured_position is None and measured_orientation is None:
            self._c[self._c_meas] = 0.0          # (the common case, without a call)
            meas_q_ref = False
        else:
            meas_q_ref = self._take_measurement(measured_position, measured_orientation)
        first = self._first
        if self._first or self._dirty or jump > self._jump_tol:
            self._resync(jump)
        if self._look is not None:
            self._plan_ahead(jump, first)
        self._dmp_step(self._sigma)
        sigma, info = self._scale_and_filter(meas_q_ref)
        return sigma, info, held

    def _resync(self, jump: float):
        """Set the DMP state: at the first step (from the reset pose and twist), after a
        filtered step or a goal jump (to the executed pose and twist, phase and τ kept)."""
        if self._first:
            self._call_init()
            self._tau_nom = self._s[self._i_tau]
            self._first = False
            return
        keep = self._keep
        keep[:] = self._s_next if self._dirty else self._s
        keep[self._i_tau] = self._tau_nom * self._sigma
        self._call_sync()

    def _dmp_step(self, sigma: float):
        """One compiled RK4 step of the DMP with τ = τ_nom sigma."""
        if sigma != 1.0:
            self._s[self._i_tau] = self._tau_nom * sigma
        self._call_step()

    def _scale_and_filter(self, meas_q_ref: bool):
        """Time scaling and the safety filter (compiled); re-runs the step at a new sigma.

        Returns ``(sigma, info)`` with ``info`` the values of :data:`POST_INFO`.
        """
        c = self._c
        if meas_q_ref:          # no measured orientation: no orientation error
            self._meas[self._p_ori] = self._pose[self._p_ori]
        sigma = c[self._c_sigma] = self._sigma
        self._call_post()
        info = self._info.tolist()
        sig_new = info[_SIG_NEW]
        if info[_FINITE] == 0.0:
            self._diverged()
        if self._use_timing_scale and sig_new != sigma:
            if abs(sig_new - 1.0) < 1e-12:
                sig_new = 1.0
            self._s[self._i_tau] = self._tau_nom * sig_new      # also when sig_new snapped to 1
            self._call_step()
            sigma = c[self._c_sigma] = sig_new
            self._call_post()        # filter the twist of this step's outputs, at sigma_new
            info = self._info.tolist()
            if info[_FINITE] == 0.0:
                self._diverged()
        return sigma, info

    def _diverged(self):
        raise InvalidInputError(
                f"the DMP step diverged (non-finite values) at t = {self._k * self.dt:g} s; "
                f"reduce dt (now {self.dt:g} s) or raise time_scale; call reset() to start again")

    def _reference(self, sigma: float, info: list, held: bool) -> Reference:
        """The :class:`Reference` of this step (copies of the buffers): the executed pose now and
        the executed twist over the step."""
        _, sig_ps, lag, alag, terr, active, feasible, _ = info
        active = active != 0.0
        slowed = sigma > sig_ps * (1.0 + 1e-12)
        pose, vw, dt = self._pose, self._vw.copy(), self.dt
        ac = self._acc.copy()                     # (twist - prev) / dt, from the post function
        ve, acc = vw[self._t_lin], ac[self._t_lin]
        if self.orientation:
            we, aacc = vw[self._t_ang], ac[self._t_ang]
            q = pose[self._p_ori].copy()
        else:
            we = aacc = q = None
        ref = Reference(self._k * dt, pose[self._p_pos].copy(), q, ve, we, acc, aacc, self._s[self._i_tau],
                        self._y[self._i_phase], active or slowed, sigma, lag, alag, terr, held, feasible != 0.0)
        if self._obstacles is not None:
            ref.blocked, ref.obstacle_clearance = self._obstacles.blocked, self._obstacles.clearance
        return ref

    def _advance(self, sigma: float, info: list):
        """Move on to the next step: nominal τ, the executed pose after the step (``p + dt v``,
        ``exp(dt w / 2) q``), previous twists, and the DMP state (its own after the step, or, when
        the filter changed the twist, marked for a re-sync to the executed pose and twist)."""
        tau_next = self._s_next[self._i_tau]
        self._tau_nom = tau_next if sigma == 1.0 else tau_next - self._tau_nom * (sigma - 1.0) * self._tau_decay
        self._sigma = sigma
        self._pose[:] = self._pose_next              # p + dt v, exp(dt w / 2) q (the post function)
        prev = self._prev
        np.subtract(self._vw_prev, prev, out=self._dprev)
        prev[:] = self._vw_prev                   # the executed twist is the next step's previous one
        if info[_ACTIVE] != 0.0:
            self.filter_steps += 1
            if self.filter == "temporal":
                self.path_left += 1
            self._dirty = True
        else:
            self._s[:] = self._s_next
            self._dirty = False
        self._u_ext[:] = self._u_ext_next
        self._k += 1
        if self._obstacles is not None:
            self._obstacles.advance()

    # ------------------------------------------------------------------ conveniences
    @property
    def t(self) -> float:
        """Time of the next step since :meth:`reset`, s."""
        return self._k * self.dt

    @property
    def state(self) -> np.ndarray:
        """A copy of the DMP state ``s`` (see :mod:`cdmp.model`) that the next step starts from
        (before any re-sync)."""
        return self._s.copy()
