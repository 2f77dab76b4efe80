"""Compiled pieces of the obstacle QP (:mod:`cdmp.online.obstacle_filter`), as CasADi functions.

Built once per number of barrier rows ``m`` and compiled to C like the planner's other helpers
(a NumPy version of the same arithmetic cost 60-120 µs per step on 3-vectors):

- :func:`prepare_function`: the tangential term and the QP's first rows (barrier rows plus one
  tangent plane per ball, toward the target);
- :func:`cut_function`: the tangent planes of the balls at the QP's answer, and whether it meets
  every ball (to :data:`CUT_TOL`);
- :func:`segment_function`: the exact-feasibility step -- is the answer feasible as it is, and
  if not, the point nearest it on the segment from a feasible anchor that meets every
  constraint (closed form for half-spaces and balls, bisection for the braking-safe set).

The radii vector ``r`` is :data:`QP_RADII` (:data:`ABSENT` for an absent bound).
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from ..model.layout import Layout
from .filter import braking_end

__all__ = ["prepare_function", "prepare_sx", "feasible_sx", "balls_sx", "cut_function", "segment_function",
           "QP_RADII", "ABSENT", "CUT_TOL", "CHECK_TOL", "ESCAPE_GAIN", "N_BALLS", "SEGMENT_BISECTIONS"]

#: ``r`` input: velocity bound, ``a_max dt``, ``j_max dt²``, escape gain (0: no tangential term)
QP_RADII = Layout([("v_max", 1), ("a_max_dt", 1), ("j_max_dt2", 1), ("escape", 1)])
#: radius of an absent ball (its tangent planes never bind)
ABSENT = 1e30
#: the cut rounds stop when every ball holds to this relative error
CUT_TOL = 1e-10
#: relative rounding allowance of the exact checks (the constraint forms are evaluated in floats)
CHECK_TOL = 1e-12
#: tangential term: the removed normal push, times this, is added along the obstacle's surface
ESCAPE_GAIN = 1.0
#: the three balls: ``B(0, v_max)``, ``B(prev, a_max dt)``, ``B(prev + dprev, j_max dt²)``
N_BALLS = 3
#: bisection steps toward the answer on the braking-safe set (jerk bound)
SEGMENT_BISECTIONS = 30


def _nrm(v):
    return ca.sqrt(ca.dot(v, v))


def _unit(v, fallback):
    n = _nrm(v)
    return ca.if_else(n > 1e-300, v / ca.fmax(n, 1e-300), fallback)


def balls_sx(prev, dprev, r):
    """The three balls ``[(centre, radius)]`` (SX): velocity, acceleration, jerk."""
    R = QP_RADII.split(r)
    return [(ca.SX.zeros(3), R["v_max"]), (prev, R["a_max_dt"]), (prev + dprev, R["j_max_dt2"])]


def _planes(v, balls):
    """Tangent planes ``x^T v <= b`` of each ball at the radial projection of ``v``."""
    rows, rhs = [], []
    for c, rad in balls:
        x = _unit(v - c, ca.vertcat(0.0, 0.0, 1.0))
        rows.append(x.T)
        rhs.append(rad + ca.dot(x, c))
    return ca.vertcat(*rows), ca.vertcat(*rhs)


@lru_cache(maxsize=16)
def prepare_function(m: int) -> ca.Function:
    """``(Gt, h, keep, vd, prev, dprev, r) -> (q, At, b, vd_esc)``.

    ``vd_esc`` is the target ``vd`` plus the tangential term of the keep-out row (``keep`` 1) it
    violates most: the violation (the normal push removed by the barrier) times
    ``r.escape`` along the surface, in the direction of ``vd``'s tangential part, or when
    ``vd`` is nearly normal (head on) the previous velocity's, or else a fixed perpendicular.
    ``q = -vd_esc``; ``At`` (3, m + 3) and ``b``: the barrier rows and one tangent plane per ball.
    """
    Gt, h, keep = ca.SX.sym("Gt", 3, m), ca.SX.sym("h", m), ca.SX.sym("keep", m)
    vd, prev, dprev, r = ca.SX.sym("vd", 3), ca.SX.sym("prev", 3), ca.SX.sym("dprev", 3), ca.SX.sym("r", QP_RADII.size)
    return ca.Function(f"cdmp_obstacle_prepare_{m}", [Gt, h, keep, vd, prev, dprev, r],
                       list(prepare_sx(Gt, h, keep, vd, prev, dprev, r)),
                       ["Gt", "h", "keep", "vd", "prev", "dprev", "r"], ["q", "At", "b", "vd_esc"])


def prepare_sx(Gt, h, keep, vd, prev, dprev, r) -> tuple:
    """The expressions of :func:`prepare_function`: ``(q, At, b, vd_esc)``."""
    m = Gt.shape[1]
    viol = Gt.T @ vd - h
    best, n = ca.SX(-1e300), ca.vertcat(0.0, 0.0, 1.0)
    for i in range(m):
        vi = ca.if_else(keep[i] > 0, viol[i], -1e300)
        better = vi > best
        n = ca.if_else(better, -Gt[:, i], n)
        best = ca.fmax(best, vi)
    nvd = _nrm(vd)
    t = vd - ca.dot(vd, n) * n
    tp = prev - ca.dot(prev, n) * n
    e = ca.if_else(ca.fabs(n[2]) < 0.9, ca.vertcat(0.0, 0.0, 1.0), ca.vertcat(1.0, 0.0, 0.0))
    te = e - ca.dot(e, n) * n
    t = ca.if_else(_nrm(t) > 0.1 * nvd, t, ca.if_else(_nrm(tp) > 1e-9 * (nvd + 1e-300), tp, te))
    esc = QP_RADII.split(r)["escape"]
    vd_esc = vd + ca.if_else(best > 0, esc * best, 0.0) * _unit(t, te)
    A, b = _planes(vd_esc, balls_sx(prev, dprev, r))
    return -vd_esc, ca.horzcat(Gt, A.T), ca.vertcat(h, b), vd_esc


@lru_cache(maxsize=2)
def cut_function() -> ca.Function:
    """``(v, prev, dprev, r) -> (At, b, converged)``: the balls' tangent planes at ``v`` (3 rows)
    and whether ``v`` meets every ball to :data:`CUT_TOL`."""
    v, prev, dprev, r = ca.SX.sym("v", 3), ca.SX.sym("prev", 3), ca.SX.sym("dprev", 3), ca.SX.sym("r", QP_RADII.size)
    balls = balls_sx(prev, dprev, r)
    A, b = _planes(v, balls)
    conv = 1
    for c, rad in balls:
        conv = ca.logic_and(conv, _nrm(v - c) <= rad * (1 + CUT_TOL))
    return ca.Function("cdmp_obstacle_cuts", [v, prev, dprev, r], [A.T, b, conv],
                       ["v", "prev", "dprev", "r"], ["At", "b", "converged"])


def feasible_sx(v, Gt, h, balls, prev, r, rows_on, jerk_on):
    """Every constraint in its exact form (rows when ``rows_on``, the jerk ball and the
    braking-safe set when ``jerk_on``), with the rounding allowance :data:`CHECK_TOL`."""
    g = Gt.T @ v
    ok = 1
    for i in range(g.shape[0]):
        ok = ca.logic_and(ok, ca.logic_or(rows_on == 0, g[i] <= h[i] + CHECK_TOL * (ca.fabs(h[i]) + ca.fabs(g[i]))))
    for k, (c, rad) in enumerate(balls):
        okb = _nrm(v - c) <= rad * (1 + CHECK_TOL)
        ok = ca.logic_and(ok, ca.logic_or(okb, jerk_on == 0) if k == 2 else okb)
    R = QP_RADII.split(r)
    r3 = R["j_max_dt2"]
    safe = _nrm(braking_end(v, v - prev, r3)) <= R["v_max"] * (1 + CHECK_TOL)
    has_jerk = ca.logic_and(jerk_on > 0, r3 < ABSENT)
    return ca.logic_and(ok, ca.logic_or(1 - has_jerk, safe))


@lru_cache(maxsize=16)
def segment_function(m: int) -> ca.Function:
    """``(Gt, h, va, vq, prev, dprev, r, flags) -> (v, va_ok, vq_ok)``, ``flags = [rows_on, jerk_on]``.

    ``vq_ok``: ``vq`` meets every constraint (then ``v = vq``). Otherwise ``v = va + lam (vq - va)``
    with the largest ``lam`` in [0, 1] at which the half-spaces and balls hold (closed form),
    reduced by bisection (keeping the feasible end, :data:`SEGMENT_BISECTIONS` halvings) until the
    exact checks, braking-safe set included, pass; ``v = va`` if none does. ``va_ok``: ``va``
    meets every constraint (the anchor is usable).
    """
    Gt, h = ca.SX.sym("Gt", 3, m), ca.SX.sym("h", m)
    va, vq, prev, dprev = (ca.SX.sym(n, 3) for n in ("va", "vq", "prev", "dprev"))
    r, flags = ca.SX.sym("r", QP_RADII.size), ca.SX.sym("flags", 2)
    rows_on, jerk_on = flags[0], flags[1]
    balls = balls_sx(prev, dprev, r)
    ok = lambda v: feasible_sx(v, Gt, h, balls, prev, r, rows_on, jerk_on)  # noqa: E731
    D = vq - va
    lam = ca.SX(1.0)
    gD, slack = Gt.T @ D, h - Gt.T @ va
    for i in range(m):
        lim = ca.fmax(slack[i], 0.0) / ca.fmax(gD[i], 1e-300)
        lam = ca.if_else(ca.logic_and(rows_on > 0, gD[i] > 0), ca.fmin(lam, lim), lam)
    a = ca.fmax(ca.dot(D, D), 1e-300)
    for k, (c, rad) in enumerate(balls):
        e0 = va - c
        bq = ca.dot(e0, D)
        disc = bq * bq - a * (ca.dot(e0, e0) - rad * rad)
        lim = ca.fmax(0.0, (-bq + ca.sqrt(ca.fmax(disc, 0.0))) / a)
        lam = ca.if_else(ca.logic_or(k < 2, jerk_on > 0), ca.fmin(lam, lim), lam)
    lam = ca.fmax(0.0, lam * (1 - 1e-12))
    ok_hi = ok(va + lam * D)
    lo, hi = ca.SX(0.0), lam
    for _ in range(SEGMENT_BISECTIONS):
        mid = 0.5 * (lo + hi)
        s = ok(va + mid * D)
        lo, hi = ca.if_else(s, mid, lo), ca.if_else(s, hi, mid)
    lam = ca.if_else(ok_hi, lam, lo)
    vs = va + lam * D
    vs = ca.if_else(ok(vs), vs, va)
    vq_ok = ok(vq)
    v = ca.if_else(vq_ok, vq, vs)
    return ca.Function(f"cdmp_obstacle_segment_{m}", [Gt, h, va, vq, prev, dprev, r, flags],
                       [v, ok(va), vq_ok], ["Gt", "h", "va", "vq", "prev", "dprev", "r", "flags"],
                       ["v", "va_ok", "vq_ok"])
