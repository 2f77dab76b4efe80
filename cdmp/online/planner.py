"""The online planner: one compiled DMP step per control period, behind a safety filter.

:class:`Planner` replays a fitted :class:`~cdmp.CompositeDMP` toward a goal that the
caller gives anew at every step (it may move, jump or stop). Each :meth:`Planner.step`

1. takes the goal in (validation, a NaN/inf goal holds the last valid one, a nearly
   unit quaternion is normalised) -- a compiled helper;
2. runs **one compiled RK4 step of the DMP** (``model.compiled("step")``: dynamics,
   moving-goal τ law of paper eqs. 20-22, goal extrapolated at its velocity inside
   the step), bound to preallocated buffers;
3. optionally slows the DMP's time (raises τ by a factor ``sigma >= 1``):
   ``filter="temporal"`` picks the smallest ``sigma`` for which the DMP's own twist
   respects the limits (Dahlin & Karayiannidis, RA-L 2021: keep the path, slow
   down), and phase stopping (Ijspeert et al. 2013) uses ``sigma = 1 + alpha d²``
   with ``d`` the tracking error of the measured pose;
4. filters the twist (:mod:`cdmp.filter`: the exact projection onto
   ``|v| <= v_max``, ``|w| <= w_max`` and, if set, ``|v - v_prev| <= a_max dt``,
   ``|w - w_prev| <= alpha_max dt``) -- the emitted twist satisfies the bounds to
   one rounding;
5. when the filter changed the twist, integrates the executed pose itself
   (``p += v dt``, ``q <- exp(w dt/2) q``) and, before the next step, sets the DMP
   state to what was executed with the model's compiled ``sync_state`` (phase and
   τ kept, errors and velocities from the executed pose and twist): nothing winds
   up, and nothing jumps when the limit releases. A goal that moves other than its
   stated velocity says (a jump, or a goal given without velocity) is handled the
   same way, so the reference stays continuous.

When the filter never acts and the goal moves as its stated velocity says, the
DMP state is never touched and the planner reproduces :meth:`CompositeDMP.rollout`
step for step.

Why the bound holds: the emitted twist is the exact projection onto the bound set
followed by an exact scaling (see :mod:`cdmp.filter`); the set is never empty
because the previous executed twist lies inside it (for the velocity bounds), so
the QP is always feasible and there is no solver tolerance.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .. import quaternion as Q
from ..model.compiled import compile_function
from ..validate import number, vector
from ..errors import InvalidInputError, InvalidParameterError
from .filter import NO_BOUND, two_ball_projection_sx
from ..limits import Limits
from ..model.layout import OUTPUT_NAMES, Structure

__all__ = ["Planner", "Reference", "FILTERS"]

FILTERS = ("qp", "temporal", "none")

#: A goal whose pose differs from the previous goal extrapolated at its velocity by more
#: than this (m, or quaternion components) is treated as a jump (the DMP state is re-synced).
GOAL_JUMP_TOL = 1e-10
#: Quaternions whose norm is within this of 1 are normalised; others are rejected.
UNIT_TOL = 1e-2
#: temporal mode aims this fraction inside the bound (so that rounding never needs the backstop)
TEMPORAL_MARGIN = 1e-9


class Reference:
    """The reference of one planner step (SI units; arrays are the planner's copies).

    Attributes
    ----------
    t : s since :meth:`Planner.reset`
    position : (3,) m; orientation : (4,) wxyz or None
    velocity : (3,) m/s; angular_velocity : (3,) rad/s or None -- the executed (filtered) twist
    acceleration, angular_acceleration : (3,) -- the DMP's when the filter did not act,
        else the backward difference of the executed velocities
    tau : the DMP's temporal scaling used in this step (s), including any slow-down
    phase : x
    filter_active : the filter changed the DMP's twist, or slowed its time (temporal)
    time_scaling : sigma >= 1, the factor by which τ was raised (temporal, phase stopping)
    lag : m, distance from the reference to the goal; angular_lag : rad
    tracking_error : m (+ rho rad), measured pose vs reference (0 without a measurement)
    goal_held : the given goal was not finite, the last valid one was used
    feasible : False if the velocity and acceleration bounds could not both be met (the
        velocity bound was kept); only happens for a start velocity above the limit
    """

    __slots__ = ("t", "position", "orientation", "velocity", "angular_velocity", "acceleration",
                 "angular_acceleration", "tau", "phase", "filter_active", "time_scaling", "lag",
                 "angular_lag", "tracking_error", "goal_held", "feasible")

    def __init__(self, t, position, orientation, velocity, angular_velocity, acceleration,
                 angular_acceleration, tau, phase, filter_active, time_scaling, lag, angular_lag,
                 tracking_error, goal_held, feasible):
        self.t = t
        self.position = position
        self.orientation = orientation
        self.velocity = velocity
        self.angular_velocity = angular_velocity
        self.acceleration = acceleration
        self.angular_acceleration = angular_acceleration
        self.tau = tau
        self.phase = phase
        self.filter_active = filter_active
        self.time_scaling = time_scaling
        self.lag = lag
        self.angular_lag = angular_lag
        self.tracking_error = tracking_error
        self.goal_held = goal_held
        self.feasible = feasible

    def __repr__(self):
        return (f"Reference(t={self.t:.4f}, position={self.position}, velocity={self.velocity}, "
                f"tau={self.tau:.4g}, phase={self.phase:.4g}, filter_active={self.filter_active})")


# --------------------------------------------------------------------------- helpers (CasADi)
def _angle(qa, qb):
    """Rotation angle between two unit quaternions (sign-insensitive), rad."""
    r = Q.multiply(qa, Q.conjugate(qb))
    return 2.0 * ca.atan2(ca.sqrt(ca.sumsqr(r[1:4])), ca.fabs(r[0]))


@lru_cache(maxsize=8)
def _intake_function(ori: bool) -> ca.Function:
    """(u_raw, u_last, u_ext) -> (u, u_ext_next(dt), info=[valid, |q|, jump])."""
    ng = 13 if ori else 6
    ur, ul, ue = (ca.SX.sym(n, ng) for n in ("u_raw", "u_last", "u_ext"))
    dt = ca.SX.sym("dt")
    valid = 1
    for i in range(ng):
        valid = valid * (ca.fabs(ur[i]) < 1e300)          # false for NaN and inf
    if ori:
        qn = ca.sqrt(ca.sumsqr(ur[6:10]))
        qu = ur[6:10] / ca.fmax(qn, 1e-300)
        good = ca.vertcat(ur[0:6], qu, ur[10:13])
        held = ca.vertcat(ul[0:3], ca.SX.zeros(3), ul[6:10], ca.SX.zeros(3))
    else:
        qn = ca.SX(1.0)
        good = ur
        held = ca.vertcat(ul[0:3], ca.SX.zeros(3))
    u = ca.if_else(valid, good, held)
    jump = ca.mmax(ca.fabs(u[0:3] - ue[0:3]))
    ext = [u[0:3] + dt * u[3:6], u[3:6]]
    if ori:
        dq = ca.fmin(ca.mmax(ca.fabs(u[6:10] - ue[6:10])), ca.mmax(ca.fabs(u[6:10] + ue[6:10])))
        jump = ca.fmax(jump, dq)
        ext += [Q.multiply(Q.exp(dt * u[10:13] / 2), u[6:10]), u[10:13]]
    return ca.Function("cdmp_plan_intake" + ("" if ori else "_p"), [ur, ul, ue, dt],
                       [u, ca.vertcat(*ext), ca.vertcat(valid, qn, jump)])


@lru_cache(maxsize=8)
def _post_function(ori: bool) -> ca.Function:
    """Time scaling (phase stopping, temporal), the safety filter and the lags, in one call.

    Inputs: ``y`` (the step's outputs, computed with τ = τ_nom sigma_used), ``u``, the
    measured pose, the previous executed twist, and
    the state after the step and the goal extrapolated to then, and
    ``c = [sigma_used, use_measured, alpha_ps, rho, v_max, a_max dt, w_max, alpha_max dt,
    temporal, filter_on, dt]``.

    The DMP's twist is affine in 1/τ (``v = g' - z_p/τ``, ``w = R(E) w_g + J(e_o) z_o/τ``),
    so the twist at a new ``sigma`` follows from ``y`` exactly, without another step.

    Outputs: the executed twist ``v``, ``w`` and ``info = [sigma_new, sigma_ps, lag,
    angular_lag, tracking_error, active, feasible, finite, cap_w]``.
    """
    sl = OUTPUT_NAMES(ori)
    ny = 21 if ori else 11
    ng = 13 if ori else 6
    y, u = ca.SX.sym("y", ny), ca.SX.sym("u", ng)
    meas = ca.SX.sym("meas", 7 if ori else 3)
    prev = ca.SX.sym("prev", 6 if ori else 3)
    s_next = ca.SX.sym("s_next", 14 if ori else 8)
    u_next = ca.SX.sym("u_next", ng)
    c = ca.SX.sym("c", 11)
    sig, use_m, alpha, rho, vmax, adt, wmax, aldt, temporal, filter_on, dt = (c[i] for i in range(11))
    p = y[sl["position"][0]:sl["position"][1]]
    v = y[sl["velocity"][0]:sl["velocity"][1]]
    g, gd = u[0:3], u[3:6]
    lag = ca.norm_2(g - p)
    d2 = ca.sumsqr(meas[0:3] - p)
    if ori:
        q = y[sl["orientation"][0]:sl["orientation"][1]]
        w = y[sl["angular_velocity"][0]:sl["angular_velocity"][1]]
        qg, wg = u[6:10], u[10:13]
        alag = _angle(qg, q)
        d2 = d2 + (rho * _angle(meas[3:7], q)) ** 2
        E = Q.multiply(q, Q.conjugate(qg))                 # q = E * q_g
        wfix = Q.rotate(E, wg)                             # the part of w that τ does not scale
    else:
        alag = ca.SX(0.0)
    d2 = use_m * d2
    sig_ps = 1.0 + alpha * d2                              # Ijspeert et al. 2013 phase stopping

    def cap(bound, dtb, pv):
        # phase stopping lowers the bound, but never faster than the acceleration bound allows
        return ca.fmin(bound, ca.fmax(bound / sig_ps, ca.norm_2(pv) - dtb))
    cap_v = cap(vmax, adt, prev[0:3])
    mu_ps = sig / sig_ps          # velocity scale factor relative to the outputs y

    def mu_for(vel, fixed, bound, acc):
        # largest mu <= mu_ps with |fixed + mu (vel - fixed)| <= bound (1 - margin) - |acc| dt/2:
        # the DMP's own pose increment over the step then stays within bound dt as well, so
        # the backstop need not act (acc scales with mu² at most; mu_ps² is conservative)
        wv = vel - fixed
        a = ca.sumsqr(wv)
        b = ca.dot(fixed, wv)
        cb = ca.fmax(bound * (1.0 - TEMPORAL_MARGIN) - 0.5 * dt * ca.norm_2(acc) * mu_ps ** 2,
                     0.5 * bound)
        cc = ca.sumsqr(fixed) - cb * cb
        ok = ca.norm_2(fixed + mu_ps * wv) <= cb
        disc = ca.fmax(b * b - a * cc, 0.0)
        root = (-b + ca.sqrt(disc)) / ca.fmax(a, 1e-300)
        return ca.if_else(ok, mu_ps, ca.if_else(cc >= 0, mu_ps, ca.fmin(mu_ps, root)))

    mu = mu_for(v, gd, cap_v, y[sl["acceleration"][0]:sl["acceleration"][1]])
    if ori:
        cap_w = cap(wmax, aldt, prev[3:6])
        wdot = y[sl["angular_acceleration"][0]:sl["angular_acceleration"][1]]
        mu = ca.fmin(mu, mu_for(w, wfix, cap_w, wdot))
    else:
        cap_w = ca.SX(NO_BOUND)
    mu = ca.if_else(temporal, ca.fmax(mu, 1e-6 * mu_ps), mu_ps)
    sig_new = sig / mu
    # the twist at sigma_new, then the exact projection onto the bounds
    v_s = gd + mu * (v - gd)
    ve, fv = two_ball_projection_sx(v_s, cap_v, prev[0:3], adt)
    ve = ca.if_else(filter_on, ve, v_s)
    changed = ca.sum1(ca.fabs(ve - v_s))
    feasible = ca.if_else(filter_on, fv, 1.0)
    outs = [ve]
    if ori:
        w_s = wfix + mu * (w - wfix)
        we, fw = two_ball_projection_sx(w_s, cap_w, prev[3:6], aldt)
        we = ca.if_else(filter_on, we, w_s)
        changed = changed + ca.sum1(ca.fabs(we - w_s))
        feasible = feasible * ca.if_else(filter_on, fw, 1.0)
        outs.append(we)
    else:
        outs.append(ca.SX.zeros(3))
    # the DMP's own pose after the step (RK4) must not move further than the bounds allow
    # either (a sample inside the bound can still accelerate past it within the step); if it
    # would, the step is executed at the filtered twist instead
    over = ca.norm_2(u_next[0:3] - s_next[2:5] - p) > cap_v * dt
    if ori:
        q_next = Q.multiply(Q.exp(-s_next[8:11] / 2), u_next[6:10])
        over = ca.logic_or(over, _angle(q_next, q) > cap_w * dt)
    active = ca.logic_or(changed > 0, filter_on * over)
    finite = ca.fabs(ca.sum1(ca.vertcat(*outs)) + lag + alag + sig_new + ca.sum1(s_next)) < 1e300
    info = ca.vertcat(sig_new, sig_ps, lag, alag, ca.sqrt(d2), active, feasible, finite, cap_w)
    return ca.Function("cdmp_plan_post" + ("" if ori else "_p"), [y, u, meas, prev, s_next, u_next, c],
                       outs + [info])


@lru_cache(maxsize=8)
def _advance_function(ori: bool) -> ca.Function:
    """(pose, twist, acc, dt) -> (pose after dt at the twist, twist + acc dt)."""
    pose = ca.SX.sym("pose", 7 if ori else 3)
    tw = ca.SX.sym("twist", 6 if ori else 3)
    acc = ca.SX.sym("acc", 6 if ori else 3)
    dt = ca.SX.sym("dt")
    parts = [pose[0:3] + dt * tw[0:3]]
    if ori:
        qn = Q.multiply(Q.exp(dt * tw[3:6] / 2), pose[3:7])
        parts.append(qn / ca.sqrt(ca.sumsqr(qn)))
    return ca.Function("cdmp_plan_advance" + ("" if ori else "_p"), [pose, tw, acc, dt],
                       [ca.vertcat(*parts), tw + dt * acc])


def _rk4_decay(h: float) -> float:
    """Factor by which one RK4 step of ``d' = -k d`` scales ``d`` (``h = k dt``)."""
    return 1.0 - h + h * h / 2.0 - h ** 3 / 6.0 + h ** 4 / 24.0


# --------------------------------------------------------------------------- the planner
class Planner:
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

    Examples
    --------
    >>> planner = Planner(model, Limits(0.25, 1.0), dt=0.001)     # doctest: +SKIP
    >>> planner.reset(p0, q0)
    >>> ref = planner.step(goal_position, goal_orientation, goal_velocity)
    """

    def __init__(self, model, limits: Limits | None = None, dt: float = 0.001, filter: str = "qp",
                 time_scale: float = 1.0, phase_stopping: bool = False, phase_stop_gain: float = 1e4,
                 phase_stop_rho: float | None = None, compile: bool | None = None):
        if not hasattr(model, "compiled") or not hasattr(model, "param_vector"):
            raise InvalidParameterError("model must be a cdmp.CompositeDMP (from cdmp.fit)")
        if limits is None:
            limits = Limits()
        if not isinstance(limits, Limits):
            raise InvalidParameterError(f"limits must be a cdmp.Limits or None, got {type(limits).__name__}")
        if filter not in FILTERS:
            raise InvalidParameterError(f"filter must be one of {FILTERS}, got {filter!r}")
        dt = _number("dt", dt)
        if dt <= 0 or dt > 1.0:
            raise InvalidParameterError(f"dt must be in (0, 1] s, got {dt}")
        ts = _number("time_scale", time_scale)
        if ts <= 0:
            raise InvalidParameterError(f"time_scale must be > 0, got {time_scale}")
        gain = _number("phase_stop_gain", phase_stop_gain)
        if gain < 0:
            raise InvalidParameterError(f"phase_stop_gain must be >= 0 (1/m²), got {phase_stop_gain}")
        rho = model.params.rho if phase_stop_rho is None else _number("phase_stop_rho", phase_stop_rho)
        if rho < 0:
            raise InvalidParameterError(f"phase_stop_rho must be >= 0 (m/rad), got {phase_stop_rho}")
        self.model, self.limits, self.dt, self.filter = model, limits, dt, filter
        self.time_scale, self.phase_stopping = ts, bool(phase_stopping)
        self.phase_stop_gain, self.phase_stop_rho = gain, rho
        st: Structure = model.structure
        self.orientation = ori = st.orientation
        self._sl = OUTPUT_NAMES(ori)

        def get(name, fn):
            if compile is False:
                return compile_function(fn, compile=False)
            return model.compiled(name) if name else compile_function(fn, compile=compile)
        sym = model.symbolic
        self._f_step = get("step", sym.step)
        self._f_sync = get("sync_state", sym.sync_state)
        self._f_init = get("init_state", sym.init_state)
        self._f_out = get("output", sym.output)
        self._f_intake = get(None, _intake_function(ori))
        self._f_post = get(None, _post_function(ori))
        self._f_adv = get(None, _advance_function(ori))
        self.backend = self._f_step.backend

        L = limits
        self._has_bounds = (L.linear_velocity is not None or L.linear_acceleration is not None or
                            (ori and (L.angular_velocity is not None or L.angular_acceleration is not None)))
        rad = lambda b, k=1.0: NO_BOUND if b is None else b * k  # noqa: E731
        self._radii = [rad(L.linear_velocity), rad(L.linear_acceleration, dt),
                       rad(L.angular_velocity), rad(L.angular_acceleration, dt)]
        self._use_filter = filter != "none" and self._has_bounds
        self._use_timing_scale = (filter == "temporal" and self._has_bounds) or self.phase_stopping
        self._tau_decay = _rk4_decay(model.params.gamma * dt) if model.params.tau_adaptation else 1.0
        self._alloc()
        self._reset_done = False

    # ------------------------------------------------------------------ buffers
    def _alloc(self):
        st = self.model.structure
        ns, ng, ny = st.n_state, st.n_goal, st.n_out
        npose, ntw = (7, 6) if self.orientation else (3, 3)
        z = np.zeros
        self._s, self._s_next, self._y = z(ns), z(ns), z(ny)
        self._u, self._u_raw, self._u_last, self._u_ext, self._u_ext_next = (z(ng) for _ in range(5))
        self._intake_info = z(3)
        self._dt = np.array([self.dt])
        self._P = z(self.model.symbolic.layout.size)
        self._xt = z(2)
        self._pose, self._twist, self._acc = z(npose), z(ntw), z(ntw)
        self._pose_next, self._twist_next = z(npose), z(ntw)
        self._meas = z(npose)
        self._prev = z(ntw)
        self._c = z(11)
        self._ve, self._we, self._info = z(3), z(3), z(9)
        self._y_ext = z(ny)
        b = lambda f, i, o: f.bind(i, o)  # noqa: E731
        self._call_step = b(self._f_step, [self._s, self._u, self._dt, self._P], [self._s_next, self._y])
        self._call_sync = b(self._f_sync, [self._xt, self._pose, self._twist, self._u, self._P], [self._s])
        self._call_init = b(self._f_init, [self._pose, self._twist, self._u, self._P], [self._s])
        self._call_out = b(self._f_out, [self._s, self._u_ext, self._P], [self._y_ext])
        self._call_intake = b(self._f_intake, [self._u_raw, self._u_last, self._u_ext, self._dt],
                              [self._u, self._u_ext_next, self._intake_info])
        self._call_post = b(self._f_post, [self._y, self._u, self._meas, self._prev, self._s_next,
                                           self._u_ext_next, self._c],
                            [self._ve, self._we, self._info])
        self._call_adv = b(self._f_adv, [self._pose, self._twist, self._acc, self._dt],
                           [self._pose_next, self._twist_next])

    # ------------------------------------------------------------------ reset
    def reset(self, position, orientation=None, velocity=None, angular_velocity=None, time_scale=None):
        """Start a new motion from a pose (and twist; default at rest).

        The DMP state is set at the first :meth:`step` (its τ law needs the goal), exactly
        as :meth:`CompositeDMP.rollout` sets it.

        Parameters
        ----------
        position : (3,) m; orientation : (4,) wxyz (required for a composite model)
        velocity : (3,) m/s; angular_velocity : (3,) rad/s
        time_scale : κ for this motion (default: the planner's ``time_scale``, which is read here)
        """
        ori = self.orientation
        if time_scale is not None:
            ts = _number("time_scale", time_scale)
            if ts <= 0:
                raise InvalidParameterError(f"time_scale must be > 0, got {time_scale}")
            self.time_scale = ts
        p = _finite("position", position, 3)
        v = np.zeros(3) if velocity is None else _finite("velocity", velocity, 3)
        if ori:
            if orientation is None:
                raise InvalidInputError("orientation is required for a composite (position + "
                                        "orientation) model: give a unit quaternion [w, x, y, z]")
            q = _finite("orientation", orientation, 4)
            n = float(np.linalg.norm(q))
            if abs(n - 1.0) > UNIT_TOL:
                raise InvalidInputError(f"orientation must be a unit quaternion [w, x, y, z], its norm is {n:.6g}")
            q = q / n
            w = np.zeros(3) if angular_velocity is None else _finite("angular_velocity", angular_velocity, 3)
            self._pose[:] = np.concatenate([p, q])
            self._twist[:] = np.concatenate([v, w])
        else:
            if orientation is not None or angular_velocity is not None:
                raise InvalidInputError("orientation given, but this is a position-only model")
            q = None
            self._pose[:] = p
            self._twist[:] = v
        self._P[:] = self.model.param_vector(p, q, self.time_scale)
        self._prev[:] = self._twist
        self._first = True
        self._dirty = False
        self._have_goal = False
        self._sigma = 1.0
        self._tau_nom = 0.0
        self._k = 0
        self._reset_done = True
        self.goal_holds = 0
        self.filter_steps = 0
        self._c[:] = [1.0, 0.0, self.phase_stop_gain if self.phase_stopping else 0.0, self.phase_stop_rho,
                      *self._radii, 1.0 if self.filter == "temporal" and self._has_bounds else 0.0,
                      1.0 if self._use_filter else 0.0, self.dt]

    # ------------------------------------------------------------------ step
    def step(self, goal_position, goal_orientation=None, goal_velocity=None, goal_angular_velocity=None,
             measured_position=None, measured_orientation=None) -> Reference:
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
        ori = self.orientation
        ur = self._u_raw
        try:
            ur[0:3] = goal_position
            ur[3:6] = 0.0 if goal_velocity is None else goal_velocity
            if ori:
                if goal_orientation is None:
                    raise InvalidInputError("goal_orientation is required for a composite model")
                ur[6:10] = goal_orientation
                ur[10:13] = 0.0 if goal_angular_velocity is None else goal_angular_velocity
            elif goal_orientation is not None or goal_angular_velocity is not None:
                raise InvalidInputError("goal orientation given, but this is a position-only model")
        except (ValueError, TypeError) as e:
            raise InvalidInputError(f"goal inputs must be vectors of 3 (position, velocities) "
                                    f"and 4 (quaternion) numbers: {e}") from e
        self._call_intake()
        valid, qnorm, jump = self._intake_info.tolist()
        held = valid == 0.0
        if held:
            if not self._have_goal:
                raise InvalidInputError("the first goal must be finite (there is no earlier goal to hold)")
            self.goal_holds += 1
        else:
            if ori and abs(qnorm - 1.0) > UNIT_TOL:
                raise InvalidInputError(f"goal_orientation must be a unit quaternion [w, x, y, z], "
                                        f"its norm is {qnorm:.6g}")
            self._u_last[:] = self._u
            self._have_goal = True

        c = self._c
        if measured_position is None and measured_orientation is not None:
            raise InvalidInputError("measured_orientation needs measured_position as well")
        if measured_position is not None:
            meas = self._meas
            try:
                meas[0:3] = measured_position
                if ori and measured_orientation is not None:
                    meas[3:7] = measured_orientation
            except (ValueError, TypeError) as e:
                raise InvalidInputError(f"measured pose must be 3 (+4) numbers: {e}") from e
            if not np.isfinite(meas[0:3]).all() or (
                    ori and measured_orientation is not None and not np.isfinite(meas[3:7]).all()):
                raise InvalidInputError("measured pose must be finite")
            c[1] = 1.0
            meas_q_ref = ori and measured_orientation is None
        else:
            c[1] = 0.0
            meas_q_ref = False

        s = self._s
        sigma = self._sigma
        if self._first:
            self._call_init()
            self._tau_nom = s[1]
            self._first = False
        elif self._dirty:
            self._xt[0] = self._s_next[0]
            self._xt[1] = self._tau_nom * sigma
            self._call_sync()
        elif jump > GOAL_JUMP_TOL:
            # the goal did not move as its velocity said: re-sync to the current kinematics
            self._call_out()
            ye = self._y_ext
            self._pose[0:3] = ye[0:3]
            self._twist[0:3] = ye[3:6]
            if ori:
                self._pose[3:7] = ye[9:13]
                self._twist[3:6] = ye[13:16]
            self._xt[0] = s[0]
            self._xt[1] = self._tau_nom * sigma
            self._call_sync()
        if sigma != 1.0:
            s[1] = self._tau_nom * sigma
        self._call_step()

        # time scaling (temporal, phase stopping), safety filter, lags: one compiled call
        if meas_q_ref:          # no measured orientation: no orientation error
            self._meas[3:7] = self._y[9:13]
        c[0] = sigma
        self._call_post()
        sig_new, sig_ps, lag, alag, terr, active, feasible, finite, _ = self._info.tolist()
        if finite == 0.0:
            raise InvalidInputError(
                f"the DMP step diverged (non-finite values) at t = {self._k * self.dt:g} s; "
                f"reduce dt (now {self.dt:g} s) or raise time_scale; call reset() to start again")
        if self._use_timing_scale and sig_new != sigma:
            if abs(sig_new - 1.0) < 1e-12:
                sig_new = 1.0
            s[1] = self._tau_nom * sig_new
            self._call_step()
            sigma = c[0] = sig_new
            self._call_post()        # filter the twist of this step's outputs, at sigma_new
            _, sig_ps, lag, alag, terr, active, feasible, finite, _ = self._info.tolist()
            if finite == 0.0:
                raise InvalidInputError("the DMP step diverged (non-finite values); reduce dt")
        y = self._y
        active = active != 0.0
        slowed = sigma > sig_ps * (1.0 + 1e-12)
        yc = y.copy()
        ve = self._ve.copy()
        prev = self._prev
        dt = self.dt
        if ori:
            we = self._we.copy()
            if active:
                acc = (ve - prev[0:3]) / dt
                aacc = (we - prev[3:6]) / dt
            else:
                acc = yc[6:9]
                aacc = yc[16:19]
            ref = Reference(self._k * dt, yc[0:3], yc[9:13], ve, we, acc, aacc, s[1], yc[20],
                            active or slowed, sigma, lag, alag, terr, held, feasible != 0.0)
        else:
            acc = (ve - prev[0:3]) / dt if active else yc[6:9]
            ref = Reference(self._k * dt, yc[0:3], None, ve, None, acc, None, s[1], yc[10],
                            active or slowed, sigma, lag, alag, terr, held, feasible != 0.0)

        # advance
        if sigma == 1.0:
            self._tau_nom = self._s_next[1]
        else:
            self._tau_nom = self._s_next[1] - self._tau_nom * (sigma - 1.0) * self._tau_decay
        self._sigma = sigma
        prev[0:3] = ve
        if ori:
            prev[3:6] = we
        if active:
            self.filter_steps += 1
            pose, tw, a = self._pose, self._twist, self._acc
            pose[0:3] = yc[0:3]
            tw[:] = prev
            a[0:3] = yc[6:9]
            if ori:
                pose[3:7] = yc[9:13]
                a[3:6] = yc[16:19]
            self._call_adv()
            pose[:] = self._pose_next
            tw[:] = self._twist_next
            self._dirty = True
        else:
            s[:] = self._s_next
            self._dirty = False
        self._u_ext[:] = self._u_ext_next
        self._k += 1
        return ref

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


def _number(name, v) -> float:
    return number(v, name)


def _finite(name, v, n):
    """``n`` finite numbers as a float array, or InvalidInputError (shared with rollout)."""
    return vector(v, n, name)
