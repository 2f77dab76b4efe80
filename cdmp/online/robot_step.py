"""The joint stage of :class:`cdmp.online.robot_planner.RobotPlanner`: one QP over ``q'`` per step.

Each step, :meth:`JointStage.step` is given the twist ``t = [v; w]`` the Cartesian filter
returned (the DMP's secant, already projected onto the Cartesian velocity, acceleration and jerk
bounds) and returns joint velocities ``q'`` solving

.. math::

    \\min_{q'} \\; \\|J q' + r - t\\|_W^2 + \\lambda \\|q' - k_{post} (q_{home} - q)\\|^2
    \\quad\\text{s.t.}\\quad lb \\le q' \\le ub, \\qquad S(q') \\in \\mathcal{C}

- ``lb, ub`` (:meth:`JointStage.bounds`): the joint velocity limits, the joint position limits
  over the next step (``q + dt q'`` in ``[lo, hi]``), with ``Limits(joint_acceleration=a)``
  ``|q' - q'_prev| <= a dt``, and, with a joint or a Cartesian acceleration bound, the braking
  bound ``dt q' + q'^2 / (2b) <= hi - q`` (and its mirror), ``b`` of :func:`cdmp.online.robot_functions.braking_rates`
  (``<= a``; its Cartesian effect ``|J_i| b_i`` within the Cartesian acceleration bounds at every
  configuration). Exact in discrete time: if ``q'_k`` meets the braking bound at ``q_k``, then
  ``q'_k - b dt`` meets it at ``q_{k+1} = q_k + dt q'_k`` (so the box is never empty, by
  induction from rest, and a position limit never asks a joint for more than ``b`` of
  deceleration);
- ``S(q') = [(p(q + dt q') - p(q)) / dt; log(R(q + dt q') R(q)^T) / dt]`` is the *executed secant*:
  the twist whose integration gives the forward kinematics of the next joint position exactly (the
  executed-reference contract of :class:`cdmp.Planner` with ``FK(q)`` as the pose);
  ``C`` the Cartesian bounds on it: ``|S_v| <= v_max``, ``|S_v - v_prev| <= a_max dt``,
  ``|S_v - v_prev - dv_prev| <= j_max dt²`` and the angular ones (balls; the braking-safe set of a
  jerk bound is enforced on ``t`` by the Cartesian filter only);
- ``r`` predicts the miss ``S(q') - J q'`` (second order in ``dt``, plus the bias of the damping
  and posture terms) by its value at the previous step, so that the executed secant meets ``t``
  to ``O(dt)`` of its rate of change.

How it is solved, and why every bound holds *exactly* (to rounding):

1. the unconstrained minimiser; when it lies in the box and its exact secant (one forward
   kinematics) meets ``C`` it is returned (``status "free"``: almost every step);
2. the box-constrained QP (exact: DAQP with the box as simple bounds, or the NumPy active set
   :func:`cdmp.online.dense_qp.box_qp`); if its secant meets ``C``: ``status "box"``;
3. otherwise the QP with each Cartesian ball linearised at ``J q' + r`` and replaced by its outer
   polytope (13 slab pairs, :func:`cdmp.online.dense_qp.sphere_directions`) is solved by
   ``solver`` (``"daqp"``, or a ``qpsolvers`` name; ``"segment"`` skips the QP and uses the box
   solution), and the result is made exactly feasible: the largest step on the segment from a
   feasible anchor (the previous ``q'`` clipped to the box, else the box point nearest 0) toward
   it whose exact secant meets ``C`` (closed form on the secants, checked with forward kinematics,
   bisection if the check fails): ``status "segment"``.

The joint box is never violated (every candidate is clipped to it). If no anchor meets ``C``
(the bounds conflict: e.g. on a non-redundant arm a joint held at its velocity limit while the
Jacobian turns the twist faster than a low Cartesian acceleration bound allows; a one-step filter
cannot slow down ahead of that), the joint bounds win, the candidate nearest to ``C`` is used and
``feasible`` is False (``status "infeasible"``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidParameterError
from ..limits import Limits
from ..model.compiled import compile_function
from ..validate import number
from .dense_qp import box_qp, perpendicular_reach, sphere_directions
from .robot import Robot, pinocchio
from .robot_functions import SOLVE_CONSTANTS, braking_rates, check_function, solve_function

__all__ = ["JointStage", "StageInfo", "JOINT_SOLVERS", "CHECK_TOL", "SEGMENT_BISECTIONS"]

#: Solvers of the linearised joint QP (step 3): DAQP directly, two ``qpsolvers`` backends, or none.
JOINT_SOLVERS = ("daqp", "proxqp", "osqp", "segment")
#: Relative rounding allowance of the exact checks of the secant against the Cartesian balls.
CHECK_TOL = 1e-12
#: Bisection steps of the segment search when the closed-form step fails the exact check.
SEGMENT_BISECTIONS = 30
_BIG = 1e30
#: The inner polytope: the slabs of the outer one scaled by the cosine of the directions'
#: covering angle (every unit vector u has max_k |d_k . u| >= 0.886), minus a margin.
INNER = 0.88
#: Solves of the inner QP per hard step: the first linearised at the box answer, each further one
#: at the previous answer's exact secant (an SQP step: the linearisation error of the first answer
#: can exceed the inner polytope's margin near a singularity).
INNER_ITERATIONS = 3
#: Iteration caps of the ``qpsolvers`` backends (an infeasible linearised QP must not stall the loop).
QPSOLVERS_OPTIONS = {"proxqp": {"max_iter": 1000, "eps_abs": 1e-9, "eps_rel": 0.0},
                     "osqp": {"max_iter": 4000, "eps_abs": 1e-9, "eps_rel": 1e-9}}


@dataclass
class StageInfo:
    """What the last :meth:`JointStage.step` did."""

    status: str = "free"        # "free", "box", "segment", "infeasible"
    joint_active: bool = False  # the joint box was binding
    feasible: bool = True       # every bound (joint and Cartesian) holds
    qp_calls: int = 0           # QP-solver calls this step (step 3)
    fk_calls: int = 0           # forward kinematics evaluated this step


class JointStage:
    """The per-step joint QP (module docstring) for ``robot`` at control period ``dt``.

    Parameters
    ----------
    robot : cdmp.Robot (its ``velocity_limits``, ``lower``, ``upper``, ``home``)
    dt : s
    limits : cdmp.Limits (the Cartesian bounds and ``joint_acceleration``)
    damping : lambda, (rad/s)^-2: keeps the QP strictly convex and ``q'`` bounded at singularities
    posture_gain : k_post, 1/s (acts in the null space of a redundant arm)
    orientation_weight : w_o, weight of rad/s against m/s in the twist error
    solver : one of :data:`JOINT_SOLVERS` (step 3); ``box_solver`` ``"daqp"`` or ``"active-set"`` (step 2)
    compile : as :class:`cdmp.Planner` (None: compiled C unless ``CDMP_NO_COMPILE=1``)
    """

    def __init__(self, robot: Robot, dt: float, limits: Limits, damping: float = 1e-6,
                 posture_gain: float = 1.0, orientation_weight: float = 1.0, solver: str = "daqp",
                 box_solver: str = "daqp", compile: bool | None = None) -> None:
        pin = pinocchio()
        self.robot, self.dt, self.n = robot, float(dt), robot.n
        n = self.n
        self.damping = number(damping, "damping", positive=True)
        self.k_post = number(posture_gain, "posture_gain", nonneg=True, unit="(1/s)")
        w_o = number(orientation_weight, "orientation_weight", positive=True)
        if solver not in JOINT_SOLVERS:
            raise InvalidParameterError(f"joint_solver must be one of {JOINT_SOLVERS}, got {solver!r}")
        if box_solver not in ("active-set", "daqp"):
            raise InvalidParameterError(f"box_solver must be 'active-set' or 'daqp', got {box_solver!r}")
        self.solver, self.box_solver = solver, box_solver
        if solver in ("proxqp", "osqp"):
            import qpsolvers
            if solver not in qpsolvers.available_solvers:
                raise InvalidParameterError(f"joint_solver {solver!r} is not installed; available: "
                                            f"{', '.join(qpsolvers.available_solvers)} (or 'daqp', 'segment')")
            self._qps = qpsolvers
        if solver == "daqp" or box_solver == "daqp":
            import daqp
            self._daqp = daqp
        self.w = np.array([1.0, 1.0, 1.0, w_o, w_o, w_o])
        self.qd_max = robot.velocity_limits.copy()
        self.lo, self.hi = robot.lower.copy(), robot.upper.copy()
        self.home = robot.home.copy()
        self.a_joint = limits.joint_acceleration_array(n)
        self.brake = braking_rates(robot, limits)
        L, big = limits, _BIG
        self.radii = np.array([b if b is not None else big for b in (
            L.linear_velocity, None if L.linear_acceleration is None else L.linear_acceleration * dt,
            None if L.linear_jerk is None else L.linear_jerk * dt * dt,
            L.angular_velocity, None if L.angular_acceleration is None else L.angular_acceleration * dt,
            None if L.angular_jerk is None else L.angular_jerk * dt * dt)], dtype=float)
        self._D = sphere_directions()
        self._model, self._data, self._fid = robot.model, robot.data, robot.frame_id
        self._lwa = pin.LOCAL_WORLD_ALIGNED
        self._jac, self._fk, self._upd = pin.computeFrameJacobian, pin.forwardKinematics, pin.updateFramePlacement
        self._log3 = pin.log3
        self._alloc(compile)
        self.info = StageInfo()
        self.n_steps = self.n_active = self.n_infeasible = self.n_segment = 0

    def _alloc(self, compile):
        n, z = self.n, np.zeros
        F = lambda *s: np.zeros(s, order="F")  # noqa: E731
        self._J, self._t, self._r, self._q, self._xp = F(6, n), z(6), z(6), z(n), z(n)
        self._rb = F(n, 6)
        for i, col in enumerate((self.home, self.qd_max, self.lo, self.hi,
                                 np.zeros(n) if self.a_joint is None else self.a_joint,
                                 np.zeros(n) if self.brake is None else self.brake)):
            self._rb[:, i] = col
        self._c = SOLVE_CONSTANTS.pack(damping=self.damping, posture_gain=self.k_post,
                                       orientation_weight=self.w[3], dt=self.dt)
        self._x, self._lb, self._ub, self._inbox, self._qn = z(n), z(n), z(n), z(1), z(n)
        self._H, self._g = F(n, n), z(n)
        f = compile_function(solve_function(n), compile=compile)
        self._call_solve = f.bind([self._J, self._t, self._r, self._q, self._xp, self._rb, self._c],
                                  [self._x, self._lb, self._ub, self._inbox, self._qn, self._H, self._g])
        self.p, self.R, self.pn, self.Rn = z(3), F(3, 3), z(3), F(3, 3)
        self.prev, self.dprev, self._rad = z(6), z(6), self.radii.copy()
        self.y_pos, self.y_quat, self.q_now, self._idt = z(3), z(4), z(4), np.array([1.0 / self.dt])
        self._s, self._viol, self.quat_next, self.dev = z(6), z(1), z(4), z(2)
        self.acceleration, self._r_next, self.stall = z(6), z(6), z(2)
        c = compile_function(check_function(), compile=compile)
        self._call_check = c.bind([self.p, self.R, self.pn, self.Rn, self.prev, self.dprev, self._rad,
                                   self.y_pos, self.y_quat, self.q_now, self._idt, self._t, self._r],
                                  [self._s, self._viol, self.quat_next, self.dev, self.acceleration,
                                   self._r_next, self.stall])

    # ------------------------------------------------------------------ state
    def reset(self, q0: np.ndarray) -> None:
        """Start at rest at ``q0`` (within the limits; checked by the caller)."""
        self.q = np.array(q0, dtype=float)
        M = self._placement(self.q)
        self.p[:], self.R[:] = M.translation, M.rotation
        self.x_prev = np.zeros(self.n)
        self._r[:] = 0.0
        self.prev[:] = 0.0
        self.dprev[:] = 0.0
        self.x = np.zeros(self.n)
        self.q_next = self.q.copy()
        self.pn[:], self.Rn[:] = self.p, self.R
        self.executed_twist = np.zeros(6)

    def advance(self) -> None:
        """Move to the configuration after the step (call once per step, after :meth:`step`):
        the pose, and the executed secant as the previous twist of the next step."""
        self.q = self.q_next
        self.p[:], self.R[:] = self.pn, self.Rn
        self.x_prev = self.x
        s = self.executed_twist
        np.subtract(s, self.prev, out=self.dprev)
        self.prev[:] = s

    def _placement(self, q):
        self._fk(self._model, self._data, q)
        return self._upd(self._model, self._data, self._fid)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The joint box ``(lb, ub)`` of the last step (module docstring); non-empty."""
        return self._lb.copy(), self._ub.copy()

    # ------------------------------------------------------------------ the exact secant and its check
    def _evaluate(self, x: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Forward kinematics after joint velocities ``x``: ``(S(x) (6,), violation, q_next)``;
        leaves the pose after the step in :attr:`pn`, :attr:`Rn` (and the quaternion, deviation)."""
        qn = np.minimum(np.maximum(self.q + self.dt * x, self.lo), self.hi)
        return self._check(qn)

    def _check(self, qn):
        M = self._placement(qn)
        self.pn[:], self.Rn[:] = M.translation, M.rotation
        self._call_check()
        self.info.fk_calls += 1
        return self._s.copy(), float(self._viol[0]), qn

    def secant(self, x: np.ndarray) -> np.ndarray:
        """The executed secant ``S(x)`` (6,) of joint velocities ``x`` from the current configuration."""
        return self._evaluate(np.asarray(x, float))[0]

    def violation(self, s: np.ndarray, velocity_only: bool = False) -> float:
        """Largest relative excess of a twist ``s`` (6,) over the Cartesian balls (<= 0: feasible);
        ``velocity_only``: over the two speed balls only."""
        worst = -1.0
        for part in (0, 1):
            u = s[3 * part:3 * part + 3]
            c1 = self.prev[3 * part:3 * part + 3]
            for k, d in enumerate((u, u - c1, u - c1 - self.dprev[3 * part:3 * part + 3])):
                if velocity_only and k:
                    break
                worst = max(worst, float(np.sqrt(d @ d)) / self.radii[3 * part + k] - 1.0)
        return worst

    # ------------------------------------------------------------------ one step
    def step(self, t: np.ndarray) -> np.ndarray:
        """Joint velocities (n,) for the target twist ``t`` (6,), given :attr:`prev` and
        :attr:`dprev` (the previous executed secant and its change), :attr:`y_pos`,
        :attr:`y_quat` (the DMP's pose after the step) and :attr:`q_now` (the current quaternion).
        Sets :attr:`x`, :attr:`executed_twist`, :attr:`q_next`, :attr:`pn`, :attr:`Rn`,
        :attr:`quat_next`, :attr:`dev` and :attr:`info`."""
        info, q = self.info, self.q
        info.qp_calls = info.fk_calls = 0
        self._J[:] = self._jac(self._model, self._data, q, self._fid, self._lwa)
        self._t[:], self._q[:], self._xp[:] = t, q, self.x_prev
        self._call_solve()
        self.n_steps += 1
        status, joint_active = "free", False
        x = self._x
        if self._inbox[0] != 0.0:             # (NaN fails the box test)
            s, viol, qn = self._check(self._qn.copy())
            x = x.copy()
        else:
            joint_active, status = True, "box"
            x = self._box(x)
            s, viol, qn = self._evaluate(x)
        feasible = True
        if viol > CHECK_TOL and status == "free":
            # one correction with this step's own second-order term r = S(x) - J x
            J = self._J
            x2 = np.linalg.solve(self._H, self._g - (J.T * self.w) @ (s - self._t))
            if (x2 >= self._lb).all() and (x2 <= self._ub).all():
                s2, v2, qn2 = self._evaluate(x2)
                if v2 <= CHECK_TOL:
                    x, s, viol, qn = x2, s2, v2, qn2
                else:
                    self._evaluate(x)          # (restore the pose buffers of x)
        if viol > CHECK_TOL:
            x, s, qn, status, feasible = self._constrained(x, s, viol, qn)
        self.n_active += status != "free"
        # the next step's prediction of S(x) - target: this step's whole miss when nothing bound
        # (second-order term, damping and posture bias), else the second-order term alone
        if status == "free":
            self._r[:] = self._r_next
        else:       # (every path evaluates its answer last: pn, Rn and the check's outputs are x's)
            self._r[:] = s - self._J @ x
        self.x, self.executed_twist, self.q_next = x, s, qn
        info.status, info.joint_active, info.feasible = status, joint_active, feasible
        return x

    def _box(self, x, g=None):
        """The box-constrained QP's minimiser (exact), clipped to the box (gradient ``g``, default
        this step's)."""
        lb, ub = self._lb, self._ub
        H, g = np.ascontiguousarray(self._H), (self._g if g is None else g)
        xb = None
        try:
            if self.box_solver == "daqp":
                xb, _, flag, _ = self._daqp.solve(H, -g, np.zeros((0, self.n)), ub.copy(), lb.copy(),
                                                  np.zeros(self.n, dtype=np.intc))
                xb = xb if flag > 0 else None
            else:
                xb = box_qp(H, g, lb, ub)
        except Exception:  # noqa: BLE001 - clip the unconstrained point instead (feasible too)
            xb = None
        if xb is None or not np.isfinite(xb).all():
            xb = x if np.isfinite(x).all() else np.zeros(self.n)
        return np.minimum(np.maximum(xb, lb), ub)

    def _constrained(self, x, s, viol, qn):
        """Step 3 of the module docstring: the linearised QP, then the segment from a feasible anchor."""
        self.n_segment += 1
        lb, ub = self._lb, self._ub
        cand, sc, vc, qc = x, s, viol, qn
        if self.solver != "segment":
            y = self._polytope_qp(x, s, lb, ub, 1.0)
            if y is not None:
                y = np.minimum(np.maximum(y, lb), ub)
                sy, vy, qy = self._evaluate(y)
                if vy <= CHECK_TOL:
                    return y, sy, qy, "segment", True
                cand, sc, vc, qc = y, sy, vy, qy

        last = []                       # the anchor evaluated last and its exact secant

        def anchors():                  # built lazily, the likeliest first
            if self.solver != "segment":
                xl, sl = x, s
                for _ in range(INNER_ITERATIONS):   # the inner QP, re-linearised at its own answer
                    yi = self._polytope_qp(xl, sl, lb, ub, INNER)
                    if yi is None:
                        break
                    yield np.minimum(np.maximum(yi, lb), ub)
                    xl, sl = last
            yield self._hold(x, s)
            xp = self.x_prev
            yield np.minimum(np.maximum(xp, lb), ub)
            for sig in self._slowdowns(xp):
                yield np.minimum(np.maximum(sig * xp, lb), ub)
            yield np.minimum(np.maximum(0.0, lb), ub)
        best, evaluated = (vc, cand, sc, qc), []
        for a in anchors():
            sa, va, qa = self._evaluate(a)
            if va <= CHECK_TOL:
                return (*self._segment(a, sa, qa, cand, sc), "segment", True)
            last[:] = a, sa
            evaluated.append((a, sa, qa))
            if va < best[0]:
                best = (va, a, sa, qa)
        self.n_infeasible += 1
        # no point meets every bound: the joint bounds hold, then the speed bounds if an anchor meets them
        if self.violation(best[2], velocity_only=True) > CHECK_TOL:
            for a, sa, qa in evaluated:
                if self.violation(sa, velocity_only=True) <= CHECK_TOL:
                    return (*self._segment(a, sa, qa, cand, sc, velocity_only=True), "infeasible", False)
        self._evaluate(best[1])
        return (*best[1:], "infeasible", False)

    def _hold(self, x, s):
        """The anchor that keeps the previous executed twist (the centre of the acceleration balls):
        the box QP toward ``prev - r``, ``r = S(x) - J x`` the second-order term of this step."""
        J = self._J
        JW = J.T * self.w
        g = self._g + JW @ (self.prev - self._t + self._r - (s - J @ x))
        try:
            y = np.linalg.solve(self._H, g)
        except np.linalg.LinAlgError:
            return np.minimum(np.maximum(0.0, self._lb), self._ub)
        if (y >= self._lb).all() and (y <= self._ub).all():
            return y
        return self._box(y, g)

    def joint_slowdown(self, xp):
        """The smallest ``sigma >= 0`` with ``sigma xp`` within the joint acceleration box around
        ``xp`` (0 without a joint acceleration bound, or at rest)."""
        m = np.abs(xp) > 0
        if self.a_joint is None or not m.any():
            return 0.0
        return max(0.0, 1.0 - float(np.min(self.a_joint[m] * self.dt / np.abs(xp[m]))))

    def _slowdowns(self, xp):
        """Factors ``sigma < 1`` for the anchors ``sigma x_prev``: the previous motion slowed by half
        the Cartesian acceleration bound, and as far as the joint acceleration box allows."""
        out = []
        if not (np.abs(xp) > 0).any():
            return out
        sig_j = self.joint_slowdown(xp)
        cut = 1.0
        for part in (0, 1):
            sp = float(np.linalg.norm(self.prev[3 * part:3 * part + 3]))
            rad = self.radii[3 * part + 1]
            if rad < _BIG and sp > 0:
                cut = min(cut, 0.5 * rad / sp)
        if cut < 1.0:
            out.append(max(1.0 - cut, sig_j))
        if self.a_joint is not None:
            out.append(sig_j)
        return out

    def _segment(self, a, sa, qa, c, sc, velocity_only=False):
        """The point of the segment ``a -> c`` farthest toward ``c`` whose exact secant meets the
        balls (``a`` feasible): closed form on the interpolated secants, then checked."""
        D = sc - sa
        lam = 1.0
        r = self.radii
        for part in (0, 1):
            sl = slice(3 * part, 3 * part + 3)
            Dp = D[sl]
            ap = float(Dp @ Dp)
            if ap <= 0.0:
                continue
            for k in range(1 if velocity_only else 3):
                rad = r[3 * part + k]
                if rad >= _BIG:
                    continue
                ctr = 0.0 if k == 0 else (self.prev[sl] if k == 1 else self.prev[sl] + self.dprev[sl])
                e0 = sa[sl] - ctr
                b = float(e0 @ Dp)
                disc = b * b - ap * (float(e0 @ e0) - rad * rad)
                lam = min(lam, max(0.0, (-b + np.sqrt(max(disc, 0.0))) / ap))
        lam *= 1.0 - 1e-9
        for _ in range(SEGMENT_BISECTIONS + 1):      # the closed form, then halvings toward a
            y = a + lam * (c - a)
            sy, vy, qy = self._evaluate(y)
            if (self.violation(sy, True) if velocity_only else vy) <= CHECK_TOL:
                return y, sy, qy
            lam *= 0.5
        sa, _, qa = self._evaluate(a)
        return a, sa, qa

    def _more_rows(self, J, r, shrink, rows, lo, hi):
        """Further rows of the linearised QP on ``y`` (a hook: :mod:`cdmp.online.robot_obstacles`)."""

    def _polytope_qp(self, x, s, lb, ub, shrink=1.0):
        """The QP with the balls linearised at ``J x + r`` (``r = S(x) - J x``) as polytopes: outer
        (``shrink`` 1) or inner (``shrink`` :data:`INNER`, inside the balls); None if it fails. In
        the inner QP a speed (acceleration) ball that the previous twist (twist change ``dprev``)
        nearly reaches, so that the feasible set pokes out of its inner polytope, is replaced by the
        slab ``|d . (u - c)| <= sqrt(r² - rho²)`` along ``d``, that twist (change), with ``c`` the
        ball's centre and ``rho`` a bound on the part of ``u - c`` orthogonal to ``d`` over the
        feasible set: the next ball's radius (the acceleration ball around ``prev``; the jerk ball
        around ``prev + dprev``, whose centre is on ``d``) or the joint box's reach, whichever is
        smaller; then ``|u - c|² <= (d . (u - c))² + rho² <= r²``."""
        J, H, g = self._J, np.ascontiguousarray(self._H), self._g
        r = s - J @ x
        D = self._D
        rows, lo, hi = [], [], []
        rad = self.radii
        for part in (0, 1):
            sl = slice(3 * part, 3 * part + 3)
            DJ = D @ J[sl]
            pv, dpv = self.prev[sl], self.dprev[sl]
            for k in range(3):
                rk = rad[3 * part + k]
                if rk >= _BIG:
                    continue
                ctr = np.zeros(3) if k == 0 else (pv if k == 1 else pv + dpv)
                w = pv if k == 0 else dpv         # (k < 2) the previous twist (change) from the centre
                nw = float(np.sqrt(w @ w)) if k < 2 and shrink < 1.0 else 0.0
                if nw > 0:
                    d = w / nw
                    dJ = d @ J[sl]
                    rho = min(rad[3 * part + k + 1], perpendicular_reach(J[sl], r[sl] - ctr, d, dJ, lb, ub))
                    if nw + rho > shrink * rk and rho < rk:
                        c, base = np.sqrt(rk * rk - rho * rho), d @ (r[sl] - ctr)
                        rows.append(dJ[None])
                        lo.append(np.array([-c - base]))
                        hi.append(np.array([c - base]))
                        continue
                rk = rk * shrink
                off = D @ (ctr - r[sl])
                rows.append(DJ)
                lo.append(off - rk)
                hi.append(off + rk)
        self._more_rows(J, r, shrink, rows, lo, hi)
        if not rows:
            return None
        A = np.ascontiguousarray(np.vstack(rows))
        bl, bu = np.concatenate([lb] + lo), np.concatenate([ub] + hi)
        self.info.qp_calls += 1
        try:
            if self.solver == "daqp":
                y, _, flag, _ = self._daqp.solve(H, -g, A, bu, bl, np.zeros(bu.size, dtype=np.intc),
                                                 primal_tol=1e-10)
                return y if flag > 0 and np.isfinite(y).all() else None
            y = self._qps.solve_qp(H, -g, np.vstack([A, -A]), np.concatenate([bu[self.n:], -bl[self.n:]]),
                                   lb=lb.copy(), ub=ub.copy(), solver=self.solver, initvals=x,
                                   **QPSOLVERS_OPTIONS[self.solver])
        except Exception:  # noqa: BLE001 - a solver failure: the segment from the anchor still applies
            return None
        return None if y is None or not np.isfinite(y).all() else np.asarray(y, float)
