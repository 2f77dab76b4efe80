"""The obstacle QP solved in closed form on guessed active sets, with a proof of optimality.

The per-step problem of :mod:`cdmp.online.obstacle_filter` has three variables::

    minimise |v - t|²  subject to  G v <= h (m barrier rows),  |v - c_k| <= r_k (k = 0, 1, 2: the
                                   velocity, acceleration and jerk balls)

with ``t`` the target (the DMP's secant plus the tangential term). It is strictly convex, so a
point that is feasible and meets the KKT conditions is *the* minimiser. For an active set of at
most two barrier rows (as equalities) and at most one ball (on its sphere) the KKT point is in
closed form:

- rows only: ``v`` = the projection of ``t`` onto the affine set ``L`` of the rows; the
  multipliers are the projection's coefficients;
- rows and ball ``k``: ``L`` meets the sphere in a circle (a plane), two points (a line) or a
  sphere (no row): ``v = c_L + rho (t_L - c_L) / |t_L - c_L|`` with ``c_L, t_L`` the projections
  of ``c_k, t`` onto ``L`` and ``rho² = r_k² - |c_k - c_L|²``; the multipliers solve
  ``t - v = sum lam_i a_i + mu (v - c_k) / r_k`` (3 x 3);
- two balls and at most one row: the two spheres meet in a circle, that of one sphere and their
  radical plane (``2 (c_j - c_i) . v = r_i² - r_j² + |c_j|² - |c_i|²``), so it is the case above
  with the radical plane as a row, and both balls' multipliers in the KKT system.

:func:`active_function` tries the subsets of size <= 2 of three row indices -- two guessed
(the previous step's active rows) and the row ``v0`` violates most, or comes nearest to (why
the fast path failed) -- each with no ball and with each ball, and each subset of at most one
row with each pair of balls: 40 candidates in one compiled call (25 without the jerk ball). It
returns the first that is feasible (every row and ball, with the exact checks' rounding
allowance) and has nonnegative multipliers: the QP's exact minimiser, without the cutting-plane
rounds (which converge linearly when the answer lies on a ball and a row: 4-8 DAQP rounds). On
the rows it allows :data:`ROW_ROUNDING` ``|t|`` more (a row at clearance ~0 has ``h`` ~ 0, and
the exact checks' allowance is relative to ``|h| + |g v|``: rounding alone would fail it); the
emitted velocity still passes the strict exact check, or goes through the exact segment step (as
the cutting-plane answer did there). When no candidate qualifies (three rows, a conic problem
with no solution, a wrong guess) the filter runs the cutting-plane QP as before. Either way the
emitted velocity passes the same exact check (:func:`cdmp.online.obstacle_qp.feasible_sx`) or
goes through the exact segment step: nothing here weakens a bound.

The same call computes the QP's data (:func:`cdmp.online.obstacle_qp.prepare_sx`) and the exact
check of the candidate, so that the common QP step is one compiled call.
"""

from __future__ import annotations

from functools import lru_cache
from itertools import combinations

import casadi as ca

from .obstacle_qp import ABSENT, CHECK_TOL, QP_RADII, balls_sx, feasible_sx, prepare_sx

__all__ = ["active_function", "candidate_sx", "two_ball_candidate_sx", "KKT_TOL", "N_GUESS", "ROW_ROUNDING"]

#: a multiplier counts as nonnegative down to this fraction of ``|t - v|`` (rounding)
KKT_TOL = 1e-12
#: guessed row indices passed in (the previous step's active rows)
N_GUESS = 2
#: smallest determinant of the (unit-vector) Gram matrices: nearly parallel rows are left to the QP
_DET_MIN = 1e-10
#: a candidate on a row is accepted as the minimiser with this much rounding, relative to |t|
#: (a row at clearance ~0 has h ~ 0, and the exact checks' allowance is relative to |h| + |g v|:
#: the exact check of the emitted velocity stays as strict, so such a candidate goes through the
#: exact segment step, as the cutting-plane answer did)
ROW_ROUNDING = 1e-15
_TINY = 1e-300


def _pick(idx, Gt, h):
    """Row ``idx`` of ``G v <= h`` as ``(a (3,), b, present)``; ``idx < 0``: absent (zeros)."""
    a, b = ca.SX.zeros(3), ca.SX(0.0)
    for i in range(Gt.shape[1]):
        on = idx == i
        a = a + on * Gt[:, i]
        b = b + on * h[i]
    return a, b, idx >= 0


def _nrm(v):
    return ca.sqrt(ca.dot(v, v))


def _project(x, L):
    """The projection of ``x`` onto the affine set ``L`` of two rows (absent: zero) and its
    coefficients ``y1, y2`` (``x - proj = y1 a1 + y2 a2``)."""
    a1, b1, a2, b2, m11, m22, m12, inv = L
    r1, r2 = ca.dot(a1, x) - b1, ca.dot(a2, x) - b2
    y1, y2 = (m22 * r1 - m12 * r2) * inv, (m11 * r2 - m12 * r1) * inv
    return x - y1 * a1 - y2 * a2, y1, y2


def _affine(a1, b1, f1, a2, b2, f2):
    """The affine set of two rows (absent: zero, ``f`` 0) for :func:`_project`, and whether
    its Gram determinant is safely nonzero."""
    m11 = ca.dot(a1, a1) + 1 - f1
    m22 = ca.dot(a2, a2) + 1 - f2
    m12 = ca.dot(a1, a2)
    det = m11 * m22 - m12 * m12
    return (a1, b1, a2, b2, m11, m22, m12, 1.0 / ca.fmax(det, _TINY)), det > _DET_MIN


def _on_sphere(tL, L, c, rad):
    """The point of the sphere ``|v - c| = rad`` in the affine set ``L`` nearest ``tL`` (the
    target's projection onto ``L``), and whether it exists (``L`` cuts the sphere, ``tL`` is off
    the circle's centre)."""
    cL = _project(c, L)[0]
    e = c - cL
    rho2 = rad * rad - ca.dot(e, e)
    w = tL - cL
    nw = ca.sqrt(ca.dot(w, w))
    v = cL + ca.sqrt(ca.fmax(rho2, 0.0)) / ca.fmax(nw, _TINY) * w
    return v, ca.logic_and(rad < 0.5 * ABSENT, ca.logic_and(rho2 > 0, nw > 1e-15 * rad))


def _kkt(g, cols, present):
    """``g = sum y_i cols_i`` with every present ``y_i >= -KKT_TOL |g|`` (absent columns: zero,
    unit diagonal), a safely nonsingular system and a vanishing residual."""
    U = ca.horzcat(*cols)
    N = U.T @ U + ca.diag(ca.vertcat(*[1 - f for f in present]))
    y = ca.solve(N, U.T @ g)
    res = g - U @ y
    ng2 = ca.dot(g, g)
    tol = -KKT_TOL * ca.sqrt(ng2)
    ok = ca.logic_and(ca.det(N) > _DET_MIN, ca.dot(res, res) <= 1e-16 * ng2 + _TINY)
    for k, f in enumerate(present):
        ok = ca.logic_and(ok, ca.logic_or(1 - f, y[k] >= tol))
    return ok


def candidate_sx(t, Gt, h, balls, rows):
    """The KKT candidates of the active sets ``rows`` (each two ``(a, b, present)``) with no
    ball and with each ball: a list of ``(v, kkt_ok, row_set_index, ball)`` (``ball`` -1: none).
    ``kkt_ok``: the closed form exists and the multipliers are nonnegative (feasibility is
    checked by the caller)."""
    out = []
    for s, ((a1, b1, f1), (a2, b2, f2)) in enumerate(rows):
        L, good = _affine(a1, b1, f1, a2, b2, f2)
        tL, y1, y2 = _project(t, L)
        tol = -KKT_TOL * _nrm(t - tL)
        ok = ca.logic_and(good, ca.logic_and(ca.logic_or(1 - f1, y1 >= tol), ca.logic_or(1 - f2, y2 >= tol)))
        out.append((tL, ok, s, -1))
        for k, (c, rad) in enumerate(balls):
            v, exists = _on_sphere(tL, L, c, rad)
            # t - v = lam1 a1 + lam2 a2 + mu (v - c) / rad
            ok = ca.logic_and(ca.logic_and(good, exists), _kkt(t - v, [a1, a2, (v - c) / rad], [f1, f2, 1.0]))
            out.append((v, ok, s, k))
    return out


def two_ball_candidate_sx(t, balls, rows):
    """The KKT candidates on two spheres at once (their circle: one sphere and the radical plane)
    and at most one row, for each pair of balls and each ``rows`` entry (one ``(a, b, present)``):
    a list of ``(v, kkt_ok, row_set_index, (i, j))``."""
    out = []
    for i, j in combinations(range(len(balls)), 2):
        (ci, ri), (cj, rj) = balls[i], balls[j]
        d = cj - ci
        nd = _nrm(d)
        ar = d / ca.fmax(nd, _TINY)
        br = (ri * ri - rj * rj + ca.dot(cj, cj) - ca.dot(ci, ci)) / (2.0 * ca.fmax(nd, _TINY))
        pair = ca.logic_and(nd > 1e-12 * (ri + rj), ca.logic_and(ri < 0.5 * ABSENT, rj < 0.5 * ABSENT))
        for s, (a1, b1, f1) in enumerate(rows):
            L, good = _affine(a1, b1, f1, ar, br, ca.SX(1.0))
            tL = _project(t, L)[0]
            v, exists = _on_sphere(tL, L, ci, ri)
            ok = ca.logic_and(ca.logic_and(pair, ca.logic_and(good, exists)),
                              _kkt(t - v, [a1, (v - ci) / ri, (v - cj) / rj], [f1, 1.0, 1.0]))
            out.append((v, ok, s, (i, j)))
    return out


def _qp_feasible(v, Gt, h, balls, t):
    """``v`` meets every row and ball with the rounding allowance of the exact checks, plus
    :data:`ROW_ROUNDING` ``|t|`` on the rows (the closed form's own rounding on an active row)."""
    gv = Gt.T @ v
    ok = 1
    extra = ROW_ROUNDING * ca.sqrt(ca.dot(t, t))
    for i in range(Gt.shape[1]):
        ok = ca.logic_and(ok, gv[i] <= h[i] + CHECK_TOL * (ca.fabs(h[i]) + ca.fabs(gv[i])) + extra)
    for c, rad in balls:
        e = v - c
        ok = ca.logic_and(ok, ca.dot(e, e) <= (rad * (1 + CHECK_TOL)) ** 2)
    return ok


@lru_cache(maxsize=16)
def active_function(m: int, jerk: bool = True) -> ca.Function:
    """``(Gt, h, keep, vd, prev, dprev, r, v0, guess) -> (q, At, b, vd_esc, v, found, v_ok, sel)``.

    ``jerk`` False: no candidates on the jerk ball (15 of 40; for limits without a jerk bound, where
    its radius is :data:`ABSENT` and they never qualify).

    The first four outputs are :func:`cdmp.online.obstacle_qp.prepare_function`'s. ``v``: the QP's
    minimiser when ``found`` (module docstring), else ``v0``; ``v_ok``: ``v`` passes the exact check
    of the segment step (rows, balls, braking-safe set: :func:`feasible_sx` with both flags on);
    ``sel`` (2,): the rows of the active set found (-1: none), the next step's ``guess``.
    """
    Gt, h, keep = ca.SX.sym("Gt", 3, m), ca.SX.sym("h", m), ca.SX.sym("keep", m)
    vd, prev, dprev = ca.SX.sym("vd", 3), ca.SX.sym("prev", 3), ca.SX.sym("dprev", 3)
    r, v0, guess = ca.SX.sym("r", QP_RADII.size), ca.SX.sym("v0", 3), ca.SX.sym("guess", N_GUESS)
    q, At, b, t = prepare_sx(Gt, h, keep, vd, prev, dprev, r)
    balls = balls_sx(prev, dprev, r)
    on = balls if jerk else balls[:2]      # the balls candidates may lie on
    viol = Gt.T @ v0 - h                  # the row v0 violates most (or is nearest to: jerk bound)
    best, worst = viol[0], ca.SX(0.0)
    for i in range(1, m):
        worse = viol[i] > best
        worst = ca.if_else(worse, i, worst)
        best = ca.fmax(best, viol[i])
    idx = [guess[0], guess[1], worst]
    picked = [_pick(i, Gt, h) for i in idx]
    none = (ca.SX.zeros(3), ca.SX(0.0), ca.SX(0.0))
    subsets = [()] + [(i,) for i in range(3)] + list(combinations(range(3), 2))
    rows = [tuple(picked[i] for i in s) + (none,) * (2 - len(s)) for s in subsets]
    found, v, sel = ca.SX(0.0), v0, ca.vertcat(-1.0, -1.0)
    # (the first four subsets hold at most one row: the two-ball candidates' rows)
    cands = candidate_sx(t, Gt, h, on, rows) + two_ball_candidate_sx(t, on, [r[0] for r in rows[:4]])
    for c, ok, s, _ in cands:
        take = ca.logic_and(1 - found, ca.logic_and(ok, _qp_feasible(c, Gt, h, on, t)))
        v = ca.if_else(take, c, v)
        ids = [idx[i] for i in subsets[s]] + [-1.0] * (2 - len(subsets[s]))
        sel = ca.if_else(take, ca.vertcat(*ids), sel)
        found = ca.logic_or(found, take)
    one = ca.SX(1.0)
    v_ok = ca.logic_and(found, feasible_sx(v, Gt, h, balls, prev, r, one, one))
    return ca.Function(f"cdmp_obstacle_active_{m}{'' if jerk else '_nj'}", [Gt, h, keep, vd, prev, dprev, r, v0, guess],
                       [q, At, b, t, v, found, v_ok, sel],
                       ["Gt", "h", "keep", "vd", "prev", "dprev", "r", "v0", "guess"],
                       ["q", "At", "b", "vd_esc", "v", "found", "v_ok", "sel"])
