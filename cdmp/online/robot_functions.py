"""Compiled pieces of the joint stage (:mod:`cdmp.online.robot_step`), as CasADi functions.

Built once per number of joints and compiled to C like the planner's other helpers (the same
arithmetic in NumPy cost ~70 µs per step, mostly call overhead on 7-vectors):

- :func:`solve_function`: the joint box (velocity, position over the next step, joint
  acceleration, the braking bound), the QP's Hessian and gradient, its unconstrained
  minimiser, whether that lies in the box, and the joint position after the step;
- :func:`braking_rates` (NumPy, once per planner): the deceleration of each joint's braking bound;
- :func:`check_function`: the executed secant of a step from the forward kinematics before and
  after it, its largest relative excess over the Cartesian balls, the orientation after the step
  as a quaternion in the hemisphere of the current one, and the deviation from the DMP's pose.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..model.layout import Layout

__all__ = ["solve_function", "check_function", "braking_rates", "ROBOT_COLUMNS", "SOLVE_CONSTANTS"]

#: Columns of the ``rb`` input of :func:`solve_function` (one row per joint).
ROBOT_COLUMNS = ("home", "qd_max", "lower", "upper", "a_joint", "brake")
#: ``c`` input of :func:`solve_function`.
SOLVE_CONSTANTS = Layout([("damping", 1), ("posture_gain", 1), ("orientation_weight", 1), ("dt", 1)])


@lru_cache(maxsize=8)
def solve_function(n: int) -> ca.Function:
    """``(J (6, n), t (6), r (6), q (n), x_prev (n), rb (n, 6), c) -> (x, lb, ub, in_box, q_next, H, g)``.

    ``H = J^T W J + lambda I``, ``g = J^T W (t - r) + lambda k_post (home - q)``, ``x = H^-1 g``;
    ``a_joint`` 0 means no joint acceleration bound (``|x - x_prev| <= a_joint dt``), ``brake`` 0
    no braking bound (``dt x + x² / (2 brake) <= upper - q`` and its mirror; ``brake <= a_joint``);
    ``q_next = clip(q + dt x, lower, upper)``.
    """
    J, t, r = ca.SX.sym("J", 6, n), ca.SX.sym("t", 6), ca.SX.sym("r", 6)
    q, xp, rb, c = ca.SX.sym("q", n), ca.SX.sym("x_prev", n), ca.SX.sym("rb", n, 6), ca.SX.sym("c", 4)
    home, qd, lo, hi, a, b = (rb[:, i] for i in range(6))
    C = SOLVE_CONSTANTS.split(c)
    lam, kp, wo, dt = C["damping"], C["posture_gain"], C["orientation_weight"], C["dt"]
    w = ca.vertcat(1.0, 1.0, 1.0, wo, wo, wo)
    JW = (J * ca.repmat(w, 1, n)).T
    H = JW @ J + lam * ca.SX.eye(n)
    g = JW @ (t - r) + lam * kp * (home - q)
    x = ca.solve(H, g)
    lb = ca.fmax(-qd, (lo - q) / dt)
    ub = ca.fmin(qd, (hi - q) / dt)
    lb0, ub0 = ca.fmin(lb, 0.0), ca.fmax(ub, 0.0)
    bb = ca.fmax(b, 1e-300)
    up = b * (ca.sqrt(dt * dt + 2.0 * ca.fmax(hi - q, 0.0) / bb) - dt)
    dn = b * (ca.sqrt(dt * dt + 2.0 * ca.fmax(q - lo, 0.0) / bb) - dt)
    big = 1e300
    has_a, has_b = a > 0, b > 0
    lb2 = ca.fmax(ca.fmax(lb, ca.if_else(has_b, -dn, -big)), ca.if_else(has_a, xp - a * dt, -big))
    ub2 = ca.fmin(ca.fmin(ub, ca.if_else(has_b, up, big)), ca.if_else(has_a, xp + a * dt, big))
    bad = lb2 > ub2                 # only from a start outside the braking set: position, velocity
    lbf = ca.if_else(bad, lb0, lb2)
    ubf = ca.if_else(bad, ub0, ub2)
    inside = 1
    for i in range(n):
        inside = ca.logic_and(inside, ca.logic_and(x[i] >= lbf[i], x[i] <= ubf[i]))
    qn = ca.fmin(ca.fmax(q + dt * x, lo), hi)
    return ca.Function(f"cdmp_joint_solve_{n}", [J, t, r, q, xp, rb, c], [x, lbf, ubf, inside, qn, H, g],
                       ["J", "t", "r", "q", "x_prev", "rb", "c"], ["x", "lb", "ub", "in_box", "q_next", "H", "g"])


def braking_rates(robot, limits) -> np.ndarray | None:
    """Per joint, the deceleration ``b_i`` (rad/s²) of the braking bound near its position limits:
    the joint acceleration bound, and with a Cartesian acceleration bound also
    ``a_lin / l_i`` and ``alpha / w_i`` (``l_i``, ``w_i`` of :meth:`cdmp.Robot.column_bounds`:
    bounds on the column norms at every configuration), whichever is smallest; None if no bound
    is set. So a joint that brakes for its position limit at ``b_i`` moves the tool by at most
    ``a_lin`` / ``alpha`` of Cartesian acceleration on its own, at every configuration."""
    n = robot.n
    a = limits.joint_acceleration_array(n)
    b = np.full(n, np.inf) if a is None else a.astype(float).copy()
    lin, ang = robot.column_bounds()
    for bound, col in ((limits.linear_acceleration, lin), (limits.angular_acceleration, ang)):
        if bound is not None:
            # a zero column moves nothing; an unknown one (inf: a joint type without a column
            # bound) gives no Cartesian braking rate, and keeps its joint acceleration bound's
            known = (col > 0) & np.isfinite(col)
            b = np.minimum(b, np.where(known, bound / np.where(known, col, 1.0), np.inf))
    if not np.isfinite(b).any():
        return None
    return np.where(np.isfinite(b), b, 0.0)      # 0: no braking bound on that joint


def _quaternion(R):
    """wxyz of a rotation matrix (Shepperd's method: the largest of the four candidates)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    d21, d02, d10 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    s01, s02, s12 = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]

    def root(v):
        return 2.0 * ca.sqrt(ca.fmax(1.0 + v, 1e-300))
    s0, s1 = root(tr), root(R[0, 0] - R[1, 1] - R[2, 2])
    s2, s3 = root(R[1, 1] - R[0, 0] - R[2, 2]), root(R[2, 2] - R[0, 0] - R[1, 1])
    cands = [(tr, ca.vertcat(0.25 * s0, d21 / s0, d02 / s0, d10 / s0)),
             (R[0, 0], ca.vertcat(d21 / s1, 0.25 * s1, s01 / s1, s02 / s1)),
             (R[1, 1], ca.vertcat(d02 / s2, s01 / s2, 0.25 * s2, s12 / s2)),
             (R[2, 2], ca.vertcat(d10 / s3, s02 / s3, s12 / s3, 0.25 * s3))]
    best_v, best = cands[0]
    for v, qc in cands[1:]:
        take = v > best_v
        best = ca.if_else(take, qc, best)
        best_v = ca.fmax(best_v, v)
    return best / ca.norm_2(best)


def _log_relative(M):
    """Rotation vector of a rotation matrix ``M`` (angle below pi; series near 0)."""
    a = 0.5 * ca.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])
    sa = ca.norm_2(a)
    cth = 0.5 * (M[0, 0] + M[1, 1] + M[2, 2] - 1.0)
    th = ca.atan2(sa, cth)
    k = ca.if_else(sa > 1e-6, th / ca.fmax(sa, 1e-300), 1.0 + sa * sa / 6.0)
    return k * a


@lru_cache(maxsize=2)
def check_function() -> ca.Function:
    """``(p, R, p_next, R_next, prev (6), dprev (6), radii (6), y_pos, y_quat, q_now, idt, t, r) ->
    (s (6), violation, q_next (4), deviation (2), acceleration (6), r_next (6), stall (2))``.

    ``s = [(p_next - p) idt; log(R_next R^T) idt]``; ``radii = [v_max, a_max dt, j_max dt²,
    w_max, alpha_max dt, wj_max dt²]`` (1e30 for an absent bound); ``violation`` the largest
    ``|d| / radius - 1`` over the six balls; ``deviation`` = distance and angle of the pose after
    the step from the DMP's (``y_pos``, ``y_quat``); ``acceleration = (s - prev) idt``;
    ``r_next = s - t + r`` (the next step's prediction of the miss, ``t`` the target and ``r`` this
    step's prediction); ``stall = [|t - prev|², (t - prev) . (s - prev)]``.
    """
    p, pn, yp = ca.SX.sym("p", 3), ca.SX.sym("p_next", 3), ca.SX.sym("y_pos", 3)
    R, Rn = ca.SX.sym("R", 3, 3), ca.SX.sym("R_next", 3, 3)
    prev, dprev, rad = ca.SX.sym("prev", 6), ca.SX.sym("dprev", 6), ca.SX.sym("radii", 6)
    yq, qnow, idt = ca.SX.sym("y_quat", 4), ca.SX.sym("q_now", 4), ca.SX.sym("idt")
    t, r = ca.SX.sym("t", 6), ca.SX.sym("r", 6)
    v = (pn - p) * idt
    w = _log_relative(Rn @ R.T) * idt
    s = ca.vertcat(v, w)
    viol = ca.SX(-1.0)
    for part, u in ((0, v), (1, w)):
        c1 = prev[3 * part:3 * part + 3]
        c2 = c1 + dprev[3 * part:3 * part + 3]
        for k, d in enumerate((u, u - c1, u - c2)):
            viol = ca.fmax(viol, ca.norm_2(d) / rad[3 * part + k] - 1.0)
    qn = _quaternion(Rn)
    qn = ca.if_else(ca.dot(qn, qnow) < 0, -qn, qn)
    # vector part of y_quat * conj(qn)
    aw, av = yq[0], yq[1:4]
    bw, bv = qn[0], qn[1:4]
    vec = -aw * bv + bw * av - ca.cross(av, bv)
    ww = aw * bw + ca.dot(av, bv)
    dev = ca.vertcat(ca.norm_2(pn - yp), 2.0 * ca.atan2(ca.norm_2(vec), ca.fabs(ww)))
    asked = t - prev
    stall = ca.vertcat(ca.dot(asked, asked), ca.dot(asked, s - prev))
    return ca.Function("cdmp_joint_check", [p, R, pn, Rn, prev, dprev, rad, yp, yq, qnow, idt, t, r],
                       [s, viol, qn, dev, (s - prev) * idt, s - t + r, stall],
                       ["p", "R", "p_next", "R_next", "prev", "dprev", "radii", "y_pos", "y_quat", "q_now", "idt",
                        "t", "r"],
                       ["s", "violation", "q_next", "deviation", "acceleration", "r_next", "stall"])
