"""Joint-space safety filter and kinematic execution of a DMP reference on a robot arm.

Each control step, :meth:`JointFilter.step` returns joint velocities ``q'`` that solve the QP

.. math::

    \\min_{q'} \\; \\|J q' - t_{cmd}\\|_W^2 + \\lambda \\|q' - q'_{post}\\|^2

    \\text{s.t.}\\quad \\max(-\\dot q_{max}, (q_{lo} - q)/dt) \\le q' \\le \\min(\\dot q_{max}, (q_{hi} - q)/dt),
    \\quad \\|J_v q'\\| \\le v_{max}, \\quad \\|J_\\omega q'\\| \\le \\omega_{max}

with ``J`` the (6, n) ``LOCAL_WORLD_ALIGNED`` frame Jacobian, ``W = diag(1,1,1,w_o,w_o,w_o)``,
``t_cmd = twist_ref + K (pose_ref (-) pose)`` (feed-forward twist plus a pose-error feedback
that keeps the integrated tracking error from drifting), ``lambda`` a small damping (keeps the
QP strictly convex and the solution bounded at singularities) and
``q'_post = k_post (q_home - q)`` a weak posture preference (it only acts in the null space of
a redundant arm, up to O(lambda)).

How the solution is found, and why the bounds hold *exactly*:

1. the unconstrained minimiser ``(J^T W J + lambda I)^-1 (...)`` is computed; when it satisfies
   every bound (box and the two Euclidean norms) it *is* the QP's optimum, and is returned
   (``active = False``; the common case);
2. when only the box is violated, the box-constrained QP is solved exactly by an active-set
   method (:func:`box_qp`); if that point meets both balls it is the QP's optimum
   (``status == "box"``: the usual case of a binding joint limit);
3. otherwise OSQP (set up once, updated and warm-started each step) solves the QP with the two
   balls replaced by an outer polyhedral approximation (``|d_k . v| <= v_max`` over 13 direction
   pairs), then the result is clipped to the box and scaled by
   ``s = min(1, v_max/|J_v q'|, omega_max/|J_omega q'|)``. The box contains 0, so scaling keeps it:
   the returned ``q'`` satisfies every bound exactly (to floating-point rounding), whatever the
   solver's tolerance or status. A solver failure falls back to the clipped, scaled
   unconstrained solution (counted in ``fallbacks``); it never returns NaN.

:func:`execute` runs the filter along a :class:`cdmp.Trajectory` (kinematic simulation
``q <- q + q' dt``) and returns an :class:`ExecutionReport`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import quaternion as Q
from ..errors import InvalidInputError, InvalidParameterError, UnreachableError
from ..limits import Limits

__all__ = ["JointFilter", "ExecutionReport", "execute", "box_qp", "VIOLATION_TOL",
           "sphere_directions"]

#: Relative tolerance of the violation counters (floating-point rounding, not slack).
VIOLATION_TOL = 1e-9


def sphere_directions() -> np.ndarray:
    """13 unit directions (3 axes, 6 face diagonals, 4 body diagonals), one of each +/- pair.

    ``{v : |d_k . v| <= r}`` is a polytope that contains the ball of radius ``r`` (an outer
    approximation: its farthest point is at ``r / cos(alpha)``, ``alpha`` the covering angle).
    """
    d = []
    for v in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T:
        if not v.any():
            continue
        first = v[np.nonzero(v)[0][0]]
        if first > 0:
            d.append(v / np.linalg.norm(v))
    return np.array(d)


def box_qp(H, g, lb, ub, max_iter: int | None = None):
    """Exact solution of ``min 1/2 x^T H x - g^T x`` s.t. ``lb <= x <= ub`` (H positive definite,
    small and dense) by block principal pivoting on the active set.

    Each iteration fixes the variables of the current active set at their bounds, solves for the
    free ones, then moves primal-infeasible free variables to their violated bound and releases
    bound variables whose multiplier has the wrong sign. It stops when the KKT conditions hold
    (returns x) or after ``max_iter`` iterations (returns None: the caller uses OSQP).

    Parameters
    ----------
    H : (n, n) positive definite; g : (n,); lb, ub : (n,) with lb <= ub

    Returns
    -------
    x (n,) or None
    """
    n = g.shape[0]
    max_iter = 3 * n if max_iter is None else max_iter
    at_lo = np.zeros(n, dtype=bool)
    at_hi = np.zeros(n, dtype=bool)
    x = np.linalg.solve(H, g)
    tol = 1e-12 * (1.0 + np.abs(g).max())
    for _ in range(max_iter):
        at_lo |= x < lb
        at_hi |= x > ub
        at_lo &= ~at_hi
        fixed = at_lo | at_hi
        x = np.where(at_lo, lb, np.where(at_hi, ub, x))
        free = ~fixed
        if free.any():
            rhs = g[free] - H[np.ix_(free, fixed)] @ x[fixed]
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        grad = H @ x - g                      # KKT: grad_i >= 0 at lower, <= 0 at upper bounds
        bad_lo = at_lo & (grad < -tol)
        bad_hi = at_hi & (grad > tol)
        viol = free & ((x < lb - tol) | (x > ub + tol))
        if not (bad_lo.any() or bad_hi.any() or viol.any()):
            return np.minimum(np.maximum(x, lb), ub)
        at_lo &= ~bad_lo
        at_hi &= ~bad_hi
    return None


@dataclass
class StepInfo:
    """What the last :meth:`JointFilter.step` did."""

    active: bool = False           # some bound was binding (the unconstrained optimum was infeasible)
    scale: float = 1.0             # final Cartesian scaling factor (1 = none)
    status: str = "unconstrained"  # "unconstrained", OSQP status string, or "fallback: ..."
    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))  # J q' actually commanded


class JointFilter:
    """Per-step joint-velocity QP for a :class:`cdmp.robot.Robot` (see the module docstring).

    Parameters
    ----------
    robot : cdmp.robot.Robot (its ``velocity_limits``, ``lower``, ``upper``, ``home`` are used)
    dt : s, control period (the position bounds look one step ahead)
    limits : cdmp.Limits; its ``linear_velocity`` (m/s) and ``angular_velocity`` (rad/s) bound
        ``J q'`` (None: no Cartesian bound)
    damping : lambda, (rad/s)^-2 weight of ``|q' - q'_post|^2`` against the twist error
    gain_position, gain_orientation : K, 1/s, pose-error feedback gains (0: pure feed-forward)
    orientation_weight : w_o, weight of rad/s against m/s in the twist error
    posture_gain : k_post, 1/s
    eps : OSQP absolute and relative tolerance
    fast_path : return the unconstrained optimum when it is feasible (exact); False sends
        every step through OSQP (for tests and benchmarks)
    """

    def __init__(self, robot, dt: float, limits: Limits | None = None, damping: float = 1e-4,
                 gain_position: float = 20.0, gain_orientation: float = 20.0,
                 orientation_weight: float = 1.0, posture_gain: float = 1.0, eps: float = 1e-6,
                 fast_path: bool = True):
        import osqp
        import scipy.sparse as sp
        from .robot import _pin
        self._pin = _pin()
        self.robot = robot
        self.dt = float(dt)
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise InvalidParameterError(f"dt must be > 0 s, got {dt}")
        for k, v in (("damping", damping), ("orientation_weight", orientation_weight)):
            if not np.isfinite(v) or v <= 0:
                raise InvalidParameterError(f"{k} must be > 0, got {v}")
        for k, v in (("gain_position", gain_position), ("gain_orientation", gain_orientation),
                     ("posture_gain", posture_gain)):
            if not np.isfinite(v) or v < 0:
                raise InvalidParameterError(f"{k} must be >= 0 (1/s), got {v}")
        if gain_position * self.dt >= 1 or gain_orientation * self.dt >= 1:
            raise InvalidParameterError(
                f"feedback gains times dt must be < 1 (else the discrete loop overshoots): "
                f"{gain_position} * {self.dt}, {gain_orientation} * {self.dt}; lower the gains or dt")
        limits = Limits() if limits is None else limits
        if not isinstance(limits, Limits):
            raise InvalidParameterError(f"limits must be a cdmp.Limits, got {type(limits).__name__}")
        self.limits = limits
        self.v_max = limits.linear_velocity
        self.w_max = limits.angular_velocity
        self.damping = float(damping)
        self.fast_path = bool(fast_path)
        self.k_p, self.k_o = float(gain_position), float(gain_orientation)
        self.k_post = float(posture_gain)
        n = robot.n
        self.n = n
        self.w = np.array([1.0, 1.0, 1.0] + [float(orientation_weight)] * 3)
        self.qd_max = robot.velocity_limits.copy()
        self.lo, self.hi = robot.lower.copy(), robot.upper.copy()
        self.home = robot.home.copy()
        self._inv_dt = 1.0 / self.dt
        self._neg_qd_max = -self.qd_max
        self._lo_dt, self._hi_dt = self.lo / self.dt, self.hi / self.dt
        self._unit_w = bool(np.all(self.w == 1.0))
        self._v2 = None if self.v_max is None else self.v_max ** 2
        self._w2 = None if self.w_max is None else self.w_max ** 2
        self._quat, self._log3 = self._pin.Quaternion, self._pin.log3
        self.D = sphere_directions()
        blocks = [c for c in (self.v_max, self.w_max) if c is not None]
        m = self.D.shape[0]
        self.n_rows = n + m * len(blocks)
        self._A = np.zeros((self.n_rows, n))
        self._A[:n] = np.eye(n)
        self._l = np.full(self.n_rows, -1.0)
        self._u = np.full(self.n_rows, 1.0)
        r = n
        self._rows = {}
        for key, c in (("lin", self.v_max), ("ang", self.w_max)):
            if c is not None:
                self._rows[key] = slice(r, r + m)
                self._l[r:r + m], self._u[r:r + m] = -c, c
                r += m
        iu = np.triu_indices(n)
        order = np.lexsort((iu[0], iu[1]))            # CSC order of the upper triangle
        self._iu = (iu[0][order], iu[1][order])
        self._eye = np.eye(n)
        self._solver = osqp.OSQP()
        self._solver.setup(P=sp.csc_matrix(np.triu(np.ones((n, n)))), q=np.zeros(n),
                           A=sp.csc_matrix(np.ones((self.n_rows, n))), l=self._l, u=self._u,
                           verbose=False, eps_abs=eps, eps_rel=eps, polishing=False,
                           warm_starting=True, max_iter=4000)
        self.info = StepInfo()
        self.n_steps = 0
        self.n_active = 0
        self.n_fallbacks = 0

    # ------------------------------------------------------------------ one step
    def bounds(self, q):
        """Box ``(lower, upper)`` (n,) on ``q'``: velocity limits and the joint limits over the
        next step; always contains 0 (standing still is feasible)."""
        qs = q * self._inv_dt
        lb = np.maximum(self._neg_qd_max, self._lo_dt - qs)
        ub = np.minimum(self.qd_max, self._hi_dt - qs)
        return np.minimum(lb, 0.0, out=lb), np.maximum(ub, 0.0, out=ub)

    def command(self, p, R, twist_ref, pose_ref):
        """``t_cmd`` (6,): the reference twist plus the pose-error feedback."""
        t = np.array(twist_ref, dtype=float).reshape(6)
        if pose_ref is not None:
            p_ref, q_ref = pose_ref
            t[:3] += self.k_p * (p_ref - p)
            if q_ref is not None:
                R_ref = self._quat(Q.to_xyzw(q_ref)).toRotationMatrix()
                t[3:] += self.k_o * self._log3(R_ref @ R.T)
        return t

    def step(self, q, twist_ref, pose_ref=None) -> np.ndarray:
        """Joint velocities (n,) rad/s for configuration ``q`` (n,) tracking ``twist_ref``.

        Parameters
        ----------
        q : (n,) rad, current configuration (within the joint limits)
        twist_ref : (6,) ``[v (m/s), omega (rad/s)]`` world frame, at the end-effector frame
        pose_ref : ``(position (3,), orientation (4,) wxyz or None)`` of the reference at this
            step, for the feedback term; None: feed-forward only

        Returns
        -------
        q' (n,) within every bound; :attr:`info` says whether a bound was active.
        """
        q = np.asarray(q, dtype=float)
        p, R, J = self.robot.kinematics(q)
        t = self.command(p, R, twist_ref, pose_ref)
        return self._solve(q, J, t)

    def _feasible_point(self, x, lb, ub, Jl, Ja):
        """Clip ``x`` to the box, then scale it into both Cartesian balls (exact feasibility:
        the box contains 0, so scaling by s in [0, 1] keeps it). Returns ``(x, s)``."""
        x = np.minimum(np.maximum(x, lb), ub)
        sc = 1.0
        if self.v_max is not None:
            nv = float(np.linalg.norm(Jl @ x))
            if nv > self.v_max:
                sc = self.v_max / nv
        if self.w_max is not None:
            nw = float(np.linalg.norm(Ja @ x))
            if nw > self.w_max:
                sc = min(sc, self.w_max / nw)
        return (x * sc if sc < 1.0 else x), sc

    def _solve(self, q, J, t):
        lam = self.damping
        JW = J.T if self._unit_w else J.T * self.w          # (n, 6)
        H = JW @ J
        H.flat[::self.n + 1] += lam
        g = JW @ t
        if self.k_post:
            g += (lam * self.k_post) * (self.home - q)
        lb, ub = self.bounds(q)
        self.n_steps += 1
        info = self.info
        try:
            x = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            x = np.zeros(self.n)
        if not np.isfinite(x).all():
            x = np.zeros(self.n)
        Jl, Ja = J[:3], J[3:]
        ok = bool((x >= lb).all() and (x <= ub).all())
        box_ok = ok
        tw = J @ x
        if ok and self.v_max is not None:
            v = tw[:3]
            ok = float(v @ v) <= self._v2
        if ok and self.w_max is not None:
            w = tw[3:]
            ok = float(w @ w) <= self._w2
        if ok and self.fast_path:
            info.active, info.scale, info.status = False, 1.0, "unconstrained"
            info.twist = tw
            return x
        if not ok:
            self.n_active += 1
        if not box_ok and self.fast_path:
            # only the box violated so far: solve the box-constrained QP exactly (active set);
            # if that point meets both balls it is the optimum of the whole QP (its feasible set
            # lies inside the box), with no OSQP call
            xb = box_qp(H, g, lb, ub)
            if xb is not None:
                tb = J @ xb
                if ((self.v_max is None or float(tb[:3] @ tb[:3]) <= self._v2) and
                        (self.w_max is None or float(tb[3:] @ tb[3:]) <= self._w2)):
                    info.active, info.scale, info.status = True, 1.0, "box"
                    info.twist = tb
                    return xb
        A, l, u = self._A, self._l, self._u
        n = self.n
        l[:n], u[:n] = lb, ub
        if "lin" in self._rows:
            A[self._rows["lin"]] = self.D @ Jl
        if "ang" in self._rows:
            A[self._rows["ang"]] = self.D @ Ja
        if box_ok and self.fast_path:
            # inside the box, outside a ball: if it is also inside the outer polytope it is the
            # polytope-QP's optimum already (no OSQP call); only the final scaling remains
            r = A[n:] @ x
            if (r >= l[n:]).all() and (r <= u[n:]).all():
                x, sc = self._feasible_point(x, lb, ub, Jl, Ja)
                info.active, info.scale, info.status = True, sc, "scaled"
                info.twist = J @ x
                return x
        s = self._solver
        y = None
        try:
            s.update(q=-g, l=l, u=u, Px=H[self._iu], Ax=A.ravel(order="F"))
            res = s.solve(raise_error=False)
            status = str(res.info.status)
            y = np.asarray(res.x, dtype=float)
            solved = res.info.status_val in (1, 2) and np.isfinite(y).all()  # solved (inaccurate)
        except Exception as e:  # noqa: BLE001 - any solver trouble: use the safe candidates
            status, solved = f"{type(e).__name__}: {e}", False
        if solved:
            best, best_sc = self._feasible_point(y, lb, ub, Jl, Ja)
        else:
            # never fail: the best (by the QP's objective) of the projected candidates, where
            # 0 (standing still) is always feasible
            self.n_fallbacks += 1
            status = "fallback: " + status
            cands = ([y] if y is not None and np.isfinite(y).all() else []) + [x, np.zeros(n)]
            best, best_val, best_sc = None, np.inf, 1.0
            for c in cands:
                c, sc = self._feasible_point(c, lb, ub, Jl, Ja)
                val = 0.5 * float(c @ (H @ c)) - float(g @ c)
                if best is None or val < best_val:
                    best, best_val, best_sc = c, val, sc
        info.active, info.scale, info.status = not ok, best_sc, status
        info.twist = J @ best
        return best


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
    fallbacks : int, steps where OSQP failed and the safe fallback was used
    seconds : wall time of the run; step_seconds : (T,) per-step filter time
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

    @property
    def linear_speed(self) -> np.ndarray:
        return np.linalg.norm(self.twist[:, :3], axis=1)

    @property
    def angular_speed(self) -> np.ndarray:
        return np.linalg.norm(self.twist[:, 3:], axis=1)

    def max_tracking_error(self, when_free: bool = False):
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
        }

    def to_dict(self) -> dict:
        """The same entries nested: ``{"robot": {"name": ..., ...}}``."""
        return {"robot": {k.split(".", 1)[1]: v for k, v in self.summary().items()}}


def _reference_arrays(reference):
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


def execute(robot, reference, dt: float | None = None, limits: Limits | None = None, q0=None,
            joint_filter: JointFilter | None = None, check_goal: bool = True,
            **filter_options) -> ExecutionReport:
    """Execute a DMP reference on a robot: per-step :class:`JointFilter` then ``q += q' dt``.

    Parameters
    ----------
    robot : cdmp.robot.Robot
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
    spacing = float(np.median(np.diff(t)))
    if dt is None:
        dt = spacing
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0 or abs(dt - spacing) > 1e-9 * max(1.0, spacing):
        raise InvalidParameterError(f"dt = {dt} s must equal the reference's sample spacing {spacing} s "
                                    "(roll the DMP out with the control period)")
    ori = O is not None
    if q0 is None:
        try:
            q0 = robot.inverse_kinematics(P[0], O[0] if ori else None)
        except UnreachableError as e:
            raise UnreachableError(f"start pose: {e}", distance=e.distance) from e
    q = robot._q(q0).copy()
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
    f = joint_filter if joint_filter is not None else JointFilter(robot, dt, limits, **filter_options)
    T, n = t.shape[0], robot.n
    Qs = np.empty((T, n))
    QD = np.empty((T, n))
    TW = np.empty((T, 6))
    act = np.zeros(T, dtype=bool)
    st = np.empty(T)
    zeros3 = np.zeros(3)
    fb0 = f.n_fallbacks
    clock = time.perf_counter
    t_start = clock()
    for k in range(T):
        Qs[k] = q
        c0 = clock()
        tw = np.concatenate([V[k], W[k] if ori else zeros3])
        qd = f.step(q, tw, (P[k], O[k] if ori else None))
        st[k] = clock() - c0
        QD[k] = qd
        TW[k] = f.info.twist
        act[k] = f.info.active
        q = q + qd * dt
    seconds = clock() - t_start
    pos, quat = robot.forward_kinematics_path(Qs)
    if ori:
        e_o = Q.angle_between(O, quat)
        ref_o = O
    else:
        e_o = np.zeros(T)
        ref_o = quat
    e_p = np.linalg.norm(P - pos, axis=1)
    vl, lo, hi = f.qd_max, f.lo, f.hi
    tol = VIOLATION_TOL
    jv = int(np.count_nonzero(np.abs(QD) > vl * (1 + tol)))
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    Qall = np.vstack([Qs, q[None]])
    jp = int(np.count_nonzero((Qall < lo - tol * span) | (Qall > hi + tol * span)))
    cv = 0
    if f.v_max is not None:
        cv += int(np.count_nonzero(np.linalg.norm(TW[:, :3], axis=1) > f.v_max * (1 + tol)))
    if f.w_max is not None:
        cv += int(np.count_nonzero(np.linalg.norm(TW[:, 3:], axis=1) > f.w_max * (1 + tol)))
    p_end, o_end = robot.forward_kinematics(q)
    fpe = float(np.linalg.norm(p_end - g_final))
    foe = float(Q.angle_between(o_end, o_final)) if ori else 0.0
    return ExecutionReport(
        robot_name=robot.name, t=t, q=Qs, qdot=QD, position=pos, orientation=quat,
        reference_position=P.copy(), reference_orientation=ref_o.copy(), twist=TW,
        tracking_error_position=e_p, tracking_error_orientation=e_o, limit_active=act,
        velocity_limits=vl.copy(), lower=lo.copy(), upper=hi.copy(),
        linear_velocity_limit=f.v_max, angular_velocity_limit=f.w_max,
        peak_joint_velocity_ratio=np.abs(QD).max(axis=0) / vl,
        joint_velocity_violations=jv, joint_position_violations=jp, cartesian_violations=cv,
        final_position_error=fpe, final_orientation_error=foe, fallbacks=f.n_fallbacks - fb0,
        seconds=seconds, step_seconds=st)
