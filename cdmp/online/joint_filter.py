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
   method (:func:`cdmp.online.dense_qp.box_qp`); if that point meets both balls it is the QP's optimum
   (``status == "box"``: the usual case of a binding joint limit);
3. otherwise OSQP (set up once, updated and warm-started each step) solves the QP with the two
   balls replaced by an outer polyhedral approximation (``|d_k . v| <= v_max`` over 13 direction
   pairs), then the result is clipped to the box and scaled by
   ``s = min(1, v_max/|J_v q'|, omega_max/|J_omega q'|)``. The box contains 0, so scaling keeps it:
   the returned ``q'`` satisfies every bound exactly (to floating-point rounding), whatever the
   solver's tolerance or status. A solver failure falls back to the clipped, scaled
   unconstrained solution (counted in ``fallbacks``); it never returns NaN.

:func:`cdmp.online.execution.execute` runs the filter along a :class:`cdmp.Trajectory`
(kinematic simulation ``q <- q + q' dt``) and returns an ``ExecutionReport``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from .. import quaternion as Q
from ..errors import InvalidParameterError
from ..limits import Limits
from ..model.layout import Structure
from ..validate import number
from .dense_qp import box_qp, sphere_directions
from .robot import Robot, pinocchio

__all__ = ["JointFilter", "StepInfo", "TWIST"]

#: ``[v; omega]``, a robot's twist and the rows of its ``LOCAL_WORLD_ALIGNED`` frame Jacobian:
#: the composite model's twist layout.
TWIST = Structure(1, orientation=True).twist
_LIN, _ANG = TWIST["linear"], TWIST["angular"]


@dataclass
class StepInfo:
    """What the last :meth:`JointFilter.step` did."""

    active: bool = False           # some bound was binding (the unconstrained optimum was infeasible)
    scale: float = 1.0             # final Cartesian scaling factor (1 = none)
    status: str = "unconstrained"  # "unconstrained", "box", "scaled", OSQP status string, or "fallback: ..."
    twist: np.ndarray = field(default_factory=lambda: np.zeros(TWIST.size))  # J q' actually commanded


class JointFilter:
    """Per-step joint-velocity QP for a :class:`cdmp.online.robot.Robot` (see the module docstring).

    Parameters
    ----------
    robot : cdmp.online.robot.Robot (its ``velocity_limits``, ``lower``, ``upper``, ``home`` are used)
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

    def __init__(self, robot: Robot, dt: float, limits: Limits | None = None, damping: float = 1e-4,
                 gain_position: float = 20.0, gain_orientation: float = 20.0,
                 orientation_weight: float = 1.0, posture_gain: float = 1.0, eps: float = 1e-6,
                 fast_path: bool = True) -> None:
        self._pin = pinocchio()
        self.robot = robot
        self.dt = number(dt, "dt", positive=True, unit="s")
        self.damping = number(damping, "damping", positive=True)
        w_o = number(orientation_weight, "orientation_weight", positive=True)
        self.k_p = number(gain_position, "gain_position", nonneg=True, unit="(1/s)")
        self.k_o = number(gain_orientation, "gain_orientation", nonneg=True, unit="(1/s)")
        self.k_post = number(posture_gain, "posture_gain", nonneg=True, unit="(1/s)")
        if self.k_p * self.dt >= 1 or self.k_o * self.dt >= 1:
            raise InvalidParameterError(
                f"feedback gains times dt must be < 1 (else the discrete loop overshoots): "
                f"{gain_position} * {self.dt}, {gain_orientation} * {self.dt}; lower the gains or dt")
        limits = Limits() if limits is None else limits
        if not isinstance(limits, Limits):
            raise InvalidParameterError(f"limits must be a cdmp.Limits, got {type(limits).__name__}")
        self.limits = limits
        self.v_max = limits.linear_velocity
        self.w_max = limits.angular_velocity
        self.fast_path = bool(fast_path)
        self.n = n = robot.n
        self.w = TWIST.pack(linear=np.ones(3), angular=np.full(3, w_o))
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
        self._eye = np.eye(n)
        self._setup_osqp(eps)
        self.info = StepInfo()
        self.n_steps = 0
        self.n_active = 0
        self.n_fallbacks = 0

    def _setup_osqp(self, eps: float):
        """The polytope QP's constraint rows (box, then 13 slabs per Cartesian ball) and OSQP."""
        import osqp
        import scipy.sparse as sp
        n = self.n
        self.D = sphere_directions()
        m = self.D.shape[0]
        self.n_rows = n + m * sum(c is not None for c in (self.v_max, self.w_max))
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
        self._solver = osqp.OSQP()
        self._solver.setup(P=sp.csc_matrix(np.triu(np.ones((n, n)))), q=np.zeros(n),
                           A=sp.csc_matrix(np.ones((self.n_rows, n))), l=self._l, u=self._u,
                           verbose=False, eps_abs=number(eps, "eps", positive=True),
                           eps_rel=number(eps, "eps", positive=True), polishing=False,
                           warm_starting=True, max_iter=4000)

    # ------------------------------------------------------------------ one step
    def bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box ``(lower, upper)`` (n,) on ``q'``: velocity limits and the joint limits over the
        next step; always contains 0 (standing still is feasible)."""
        qs = q * self._inv_dt
        lb = np.maximum(self._neg_qd_max, self._lo_dt - qs)
        ub = np.minimum(self.qd_max, self._hi_dt - qs)
        return np.minimum(lb, 0.0, out=lb), np.maximum(ub, 0.0, out=ub)

    def command(self, p: np.ndarray, R: np.ndarray, twist_ref: ArrayLike, pose_ref: tuple | None) -> np.ndarray:
        """``t_cmd`` (6,): the reference twist plus the pose-error feedback."""
        t = np.array(twist_ref, dtype=float).reshape(TWIST.size)
        if pose_ref is not None:
            p_ref, q_ref = pose_ref
            t[_LIN] += self.k_p * (p_ref - p)
            if q_ref is not None:
                R_ref = self._quat(Q.to_xyzw(q_ref)).toRotationMatrix()
                t[_ANG] += self.k_o * self._log3(R_ref @ R.T)
        return t

    def step(self, q: ArrayLike, twist_ref: ArrayLike, pose_ref: tuple | None = None) -> np.ndarray:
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

    def _in_balls(self, tw) -> bool:
        """Whether the twist ``tw`` (6,) meets both Cartesian bounds."""
        v, w = tw[_LIN], tw[_ANG]
        return ((self.v_max is None or float(v @ v) <= self._v2) and
                (self.w_max is None or float(w @ w) <= self._w2))

    def _done(self, x, tw, active: bool, scale: float, status: str):
        info = self.info
        info.active, info.scale, info.status, info.twist = active, scale, status, tw
        return x

    def _solve(self, q, J, t):
        """The QP's solution by the cheapest exact route (see the module docstring)."""
        lam = self.damping
        JW = J.T if self._unit_w else J.T * self.w          # (n, 6)
        H = JW @ J
        H.flat[::self.n + 1] += lam
        g = JW @ t
        if self.k_post:
            g += (lam * self.k_post) * (self.home - q)
        lb, ub = self.bounds(q)
        self.n_steps += 1
        x = self._unconstrained(H, g)
        box_ok = bool((x >= lb).all() and (x <= ub).all())
        tw = J @ x
        ok = box_ok and self._in_balls(tw)
        if ok and self.fast_path:
            return self._done(x, tw, False, 1.0, "unconstrained")
        if not ok:
            self.n_active += 1
        if not box_ok and self.fast_path:
            # only the box violated so far: solve the box-constrained QP exactly (active set);
            # if that point meets both balls it is the optimum of the whole QP (its feasible set
            # lies inside the box), with no OSQP call
            xb = box_qp(H, g, lb, ub)
            if xb is not None:
                tb = J @ xb
                if self._in_balls(tb):
                    return self._done(xb, tb, True, 1.0, "box")
        self._fill_polytope(J, lb, ub)
        if box_ok and self.fast_path:
            # inside the box, outside a ball: if it is also inside the outer polytope it is the
            # polytope-QP's optimum already (no OSQP call); only the final scaling remains
            n, A, l, u = self.n, self._A, self._l, self._u
            r = A[n:] @ x
            if (r >= l[n:]).all() and (r <= u[n:]).all():
                x, sc = self._feasible_point(x, lb, ub, J[_LIN], J[_ANG])
                return self._done(x, J @ x, True, sc, "scaled")
        return self._polytope_qp(H, g, lb, ub, J, x, not ok)

    def _unconstrained(self, H, g):
        """``H^-1 g`` (zero if that fails)."""
        try:
            x = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            x = np.zeros(self.n)
        if not np.isfinite(x).all():
            x = np.zeros(self.n)
        return x

    def _fill_polytope(self, J, lb, ub):
        """The box rows' bounds and the slab rows ``D J_v``, ``D J_omega`` of the polytope QP."""
        n = self.n
        self._l[:n], self._u[:n] = lb, ub
        if "lin" in self._rows:
            self._A[self._rows["lin"]] = self.D @ J[_LIN]
        if "ang" in self._rows:
            self._A[self._rows["ang"]] = self.D @ J[_ANG]

    def _polytope_qp(self, H, g, lb, ub, J, x, active):
        """OSQP on the polytope QP, then clipped and scaled into every bound; a solver failure
        falls back to the best feasible candidate (standing still always is one)."""
        s, y = self._solver, None
        try:
            s.update(q=-g, l=self._l, u=self._u, Px=H[self._iu], Ax=self._A.ravel(order="F"))
            res = s.solve(raise_error=False)
            status = str(res.info.status)
            y = np.asarray(res.x, dtype=float)
            solved = res.info.status_val in (1, 2) and np.isfinite(y).all()  # solved (inaccurate)
        except Exception as e:  # noqa: BLE001 - any solver trouble: use the safe candidates
            status, solved = f"{type(e).__name__}: {e}", False
        Jl, Ja = J[_LIN], J[_ANG]
        if solved:
            best, best_sc = self._feasible_point(y, lb, ub, Jl, Ja)
            return self._done(best, J @ best, active, best_sc, status)
        # never fail: the best (by the QP's objective) of the projected candidates, where
        # 0 (standing still) is always feasible
        self.n_fallbacks += 1
        cands = ([y] if y is not None and np.isfinite(y).all() else []) + [x, np.zeros(self.n)]
        best, best_val, best_sc = None, np.inf, 1.0
        for c in cands:
            c, sc = self._feasible_point(c, lb, ub, Jl, Ja)
            val = 0.5 * float(c @ (H @ c)) - float(g @ c)
            if best is None or val < best_val:
                best, best_val, best_sc = c, val, sc
        return self._done(best, J @ best, active, best_sc, "fallback: " + status)

