"""Obstacles with the arm in the planner's loop: the barrier rows on the executed secant of FK.

:class:`ObstacleJointStage` is the :class:`cdmp.online.robot_step.JointStage` of a
:class:`cdmp.online.robot_planner.RobotPlanner` built with ``obstacles=``. The design:

1. **Cartesian stage first**, as without a robot: the planner's obstacle stage
   (:class:`cdmp.online.obstacle_filter.ObstacleFilter`, docs/obstacles.md) changes the target
   twist so that its linear part ``v`` meets the barrier rows ``G v <= h`` built at the executed
   position ``p = FK(q)`` (``G = -n``, ``h = clearance / H + G u``, ``H`` the barrier horizon).
2. **The same rows in the joint QP, on the executed secant.** The emitted position after the step
   is ``p_next = FK(q + dt q')``, so the linear part of the executed secant is
   ``S_v(q') = (p_next - p) / dt``. The rows are put on ``S_v``: ``G S_v(q') <= h``. Because each
   clearance ``c_i`` is convex outside its shape (a half-space's affine) and ``n_i`` its gradient
   at ``p``, ``c_i(p_next) >= c_i(p) + n_i . (p_next - p)`` -- for *any* ``p_next``, however far
   from the line the FK curve bends -- so a secant meeting the rows gives
   ``c_i(p_next) >= c_i(p) (1 - dt / H) >= 0`` (moving shapes: at the shape moved by ``dt u``).
   The rows are linear in the secant, so they join the Cartesian balls of the joint stage's set
   ``C`` as they are: linearised in the QP (``G J_p y <= h - G r_v``, ``r`` the second-order term
   of the secant, :meth:`_more_rows`), and checked **exactly** on the secant of the forward
   kinematics of every candidate (:meth:`_check`: the violation is the largest of the balls'
   relative excess and ``max (G S_v - h) / v_scale``). Nothing is emitted that has not passed the
   check, except in the fallbacks of 3, which are reported.
3. **Fallbacks, keep-out first.** When no candidate of the joint stage meets every ball and row,
   its own fallback keeps the joint box and then the speed balls *and the rows* (the segment
   from an anchor that meets them; ``violation(velocity_only=True)`` includes the rows here):
   the Cartesian acceleration (and jerk) bounds give way, the step is reported
   (``feasible`` False, ``n_infeasible``). If even that found nothing that meets the rows,
   :meth:`_keep_out` tries the joint braking anchors (the box point nearest ``q' = 0``, the
   previous ``q'`` scaled down as far as the box allows, the previous ``q'``) and takes the first
   that meets the rows, else the one whose ``FK`` has the largest clearance (``n_keep_out`` counts
   these steps, ``n_unsafe`` those where no anchor met the rows).

**What is guaranteed.** Every step the planner does not report: the joint box, every Cartesian
bound on the executed secant and the barrier rows, exactly (to the checks' rounding allowance),
hence the keep-out ``c_i(FK(q_{k+1})) >= (1 - dt / H) c_i(FK(q_k))``, by induction from a start
outside every shape (``reset`` refuses a start inside). **Static shapes without a joint
acceleration bound: the keep-out holds on every step, reported or not**: ``q' = 0`` lies in the
joint box (the velocity box, the position box over the step and the braking bound all contain
0 for ``q`` within its limits), its secant is 0 and ``G 0 = 0 <= h = c / H`` for ``c >= 0``;
it also meets the speed balls. So the fallback of 3 always finds a step that keeps the rows,
the joint bounds and the speed bounds; only the Cartesian acceleration / jerk bounds can give
way, and such steps are reported. **Not guaranteed** (checked, reported, measured): with a
joint acceleration bound ``q' = 0`` may lie outside the box, and there is no joint-space
braking argument for an FK curve (the braking anchors are tried and checked); shapes that move
toward the tool can outrun the limits (as without a robot). Reaching the goal is not
guaranteed (``ref.blocked``).

**Horizon and aim.** The Cartesian stage aims at the shapes inflated by :data:`KEEP_OUT_AIM`
and inside the balls by the planner's ``RADIUS_MARGIN``, so that its twist lies strictly inside
what the joint stage checks; its horizon defaults to :data:`HORIZON_FACTOR` braking horizons
(:func:`robot_horizon`) and, with a joint acceleration bound, follows the joints' braking time
(:meth:`ObstacleJointStage.horizon`). Both were measured necessary (docs/robot.md): at one
braking horizon the joint stage reported 13 of 5000 steps of a sphere run with a joint velocity
limit binding; without the joint
braking time a joint acceleration bound with no Cartesian one let the tool into the sphere in 3
of 100 seeded trials.

Checked (tests/test_robot_obstacles.py, 100 seeded trials with a sphere in docs/robot.md): no
emitted pose inside a shape, 0 samples over any bound, no reported step, no keep-out fallback
outside the test that sets a shape onto the tool.

Cost: one extra NumPy product per step near a shape (``m`` rows x 3), none far away: the rows
are skipped when every shape is farther than ``1.01 H (v_max + u_max)`` (then the speed ball,
which every emitted step meets, implies them; the fallbacks of 3 always check them). Measured
~5-10 us per step on the Panda over the same run without obstacles (benchmarks/bench_robot_obstacles.py).
"""

from __future__ import annotations

import numpy as np

from .obstacle_filter import barrier_horizon
from .robot_step import CHECK_TOL, JointStage

__all__ = ["ObstacleJointStage", "robot_horizon", "KEEP_OUT_AIM", "ROW_SELECT", "INNER_ROW_MARGIN", "HORIZON_FACTOR"]

#: Rows whose linearised bound ``h - G r`` exceeds this many ``v_scale`` cannot bind within the
#: QP's outer speed polytope (1.13 ``v_max``) and are left out of it.
ROW_SELECT = 2.0
#: The inner QP (``shrink < 1``) tightens each row by ``(1 - shrink)`` times this many ``v_scale``
#: (m/s), room for the linearisation error of its answer (as the inner polytopes of the balls).
INNER_ROW_MARGIN = 1e-3
#: m: the Cartesian obstacle stage keeps this much farther out (its shapes inflated), so that its
#: twist lies inside the rows the joint stage checks exactly, by ``KEEP_OUT_AIM / H`` (m/s): the
#: joint QP's secant, second order in dt, then meets them without the expensive step 3.
KEEP_OUT_AIM = 1e-6
#: The default barrier horizon with a robot, in braking horizons (:func:`robot_horizon`).
HORIZON_FACTOR = 2.0


def robot_horizon(limits, dt: float) -> float | None:
    """The default barrier horizon ``T`` (s) with a robot: :data:`HORIZON_FACTOR` times the braking
    horizon of :func:`cdmp.online.obstacle_filter.barrier_horizon` when there is a linear
    acceleration bound (None otherwise: the same default as without a robot).

    Without a robot the braking step ``v_prev (1 - a_max dt / |v_prev|)`` meets the rows at the
    horizon ``v_max / a_max``, with no room to spare at full speed: the rows and the acceleration
    ball then touch. The joint stage must hit that sliver with the secant of FK (second order in
    dt) and misses it; with twice the horizon the rows ask at most half the acceleration bound for
    braking and the sliver is a set with interior (measured on bottle2shelf, 5000 steps, with the
    aim of :data:`KEEP_OUT_AIM`: with joint 5 limited to half of its need 13 reported steps at the
    braking horizon, 0 at twice it; the unlimited arm 0 either way, 10 before the aim)."""
    if limits is None or limits.linear_acceleration is None or limits.linear_velocity is None:
        return None
    return HORIZON_FACTOR * (barrier_horizon(limits, dt) - dt)


class ObstacleJointStage(JointStage):
    """:class:`~cdmp.online.robot_step.JointStage` with the obstacle stage's barrier rows on the
    executed secant (module docstring). ``keep_out`` is the planner's
    :class:`~cdmp.online.obstacle_filter.ObstacleFilter` (its ``set.G``, ``set.h``, ``set.clr``,
    evaluated at this step's ``FK(q)`` by the Cartesian stage), or None (no rows)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        v = self.radii[0]
        self.v_scale = float(v) if v < 1e29 else 1.0
        self.keep_out = None
        self._rows = False
        self._set_id, self._u_max, self._lift = None, 0.0, 0.0
        self.n_keep_out = self.n_unsafe = self.n_row_steps = 0
        self._H_last = None                       # the previous step's horizon (horizon())

    def reset(self, q0: np.ndarray) -> None:
        super().reset(q0)
        self._H_last = None

    # ------------------------------------------------------------------ per step
    def step(self, t: np.ndarray) -> np.ndarray:
        """As :meth:`JointStage.step`, with the barrier rows when a shape is near (module docstring)."""
        f = self.keep_out
        self._rows = False
        if f is not None and f.set.size:
            S = f.set
            if self._set_id is not S:
                self._set_id = S
                self._u_max = max((float(np.linalg.norm(s.velocity)) for s in S.shapes), default=0.0)
            self._lift = S.inflate / f.H          # the rows of the true shapes: h + inflate / H
            far = self.radii[0] < 1e29 and S.min_clearance + S.inflate >= 1.01 * f.H * (self.v_scale + self._u_max)
            self._rows = not far
            self.n_row_steps += self._rows
        return super().step(t)

    def horizon(self, H0: float) -> float:
        """The barrier horizon ``H`` (s) of this step: ``H0`` (the obstacle stage's), or, with a joint
        acceleration bound, ``dt + HORIZON_FACTOR max_i |q'_i| / a_i`` (twice the time the joints
        need to stop from the previous ``q'`` at their bounds) when that is longer, growing by at
        most ``dt`` per step: the rows then slow the tool early enough for the *joints* to brake
        (without it, a joint acceleration bound with no Cartesian one let the tool reach a shape in
        3 of 100 seeded trials: the Cartesian stage braked at once, the joints could not). The
        growth limit keeps the rows from tightening faster than the braking step meets them (the
        induction of docs/obstacles.md allows ``H_k <= H_k-1 + dt`` at twice the braking horizon)."""
        if self.a_joint is None:
            return H0
        want = max(H0, self.dt + HORIZON_FACTOR * float(np.max(np.abs(self.x_prev) / self.a_joint)))
        H = self._H_last = want if self._H_last is None else min(want, self._H_last + self.dt)
        return H

    def row_violation(self, s: np.ndarray) -> float:
        """``max_i (G_i S_v - h_i) / v_scale`` of a secant ``s`` (6,) (<= 0: every row met)."""
        S = self.keep_out.set
        return (float((S.G @ s[:3] - S.h).max()) - self._lift) / self.v_scale

    def _check(self, qn):
        s, viol, qn = super()._check(qn)
        if self._rows:
            viol = max(viol, self.row_violation(s))
        return s, viol, qn

    def violation(self, s: np.ndarray, velocity_only: bool = False) -> float:
        """:meth:`JointStage.violation` and the rows (also with ``velocity_only``: speed and keep-out)."""
        w = super().violation(s, velocity_only)
        return max(w, self.row_violation(s)) if self._rows else w

    def _more_rows(self, J, r, shrink, rows, lo, hi):
        """The barrier rows linearised at ``J y + r``: ``G J_p y <= h - G r_v`` (inner QP: tightened)."""
        if not self._rows:
            return
        S = self.keep_out.set
        b = S.h + self._lift - S.G @ r[:3]
        sel = S.real & (b < ROW_SELECT * self.v_scale)
        if not sel.any():
            return
        if shrink < 1.0:
            b = b - (1.0 - shrink) * INNER_ROW_MARGIN * self.v_scale
        rows.append(S.G[sel] @ J[:3])
        hi.append(b[sel])
        lo.append(np.full(int(sel.sum()), -1e30))

    def _constrained(self, x, s, viol, qn):
        """The joint stage's step 3 (with the rows on whenever there are shapes: its fallbacks may
        leave the speed balls, which the far test relies on); then, if its answer misses a row,
        :meth:`_keep_out`."""
        f = self.keep_out
        if not self._rows and f is not None and f.set.size:
            self._rows = True
            viol = max(viol, self.row_violation(s))
        out = super()._constrained(x, s, viol, qn)
        if self._rows and self.row_violation(out[1]) > CHECK_TOL:
            return self._keep_out(out)
        return out

    def _keep_out(self, out):
        """The keep-out fallback (module docstring, 3): the first braking anchor whose exact secant
        meets the rows, else the candidate whose ``FK`` is farthest from the shapes."""
        self.n_keep_out += 1
        lb, ub = self._lb, self._ub
        xp = self.x_prev
        sig = self.joint_slowdown(xp)
        S = self.keep_out.set
        best, best_c = out, S.clearance_at(self.pn)       # (pn is the pose of out's answer)
        for a in (np.minimum(np.maximum(0.0, lb), ub), np.minimum(np.maximum(sig * xp, lb), ub),
                  np.minimum(np.maximum(xp, lb), ub)):
            sa, va, qa = self._evaluate(a)
            if self.row_violation(sa) <= CHECK_TOL:
                return a, sa, qa, "infeasible", False
            c = S.clearance_at(self.pn)
            if c > best_c:
                best, best_c = (a, sa, qa, "infeasible", False), c
        self.n_unsafe += 1
        self._evaluate(best[0])                           # (the pose buffers of the answer)
        return best[0], best[1], best[2], "infeasible", False
