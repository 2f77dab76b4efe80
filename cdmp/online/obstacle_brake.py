"""The jerk-compatible barrier of the obstacle stage: keep the braking distance to every shape.

With a jerk bound the braking step of docs/obstacles.md (``v_prev (1 - a_max dt/|v_prev|)``) jumps
the acceleration, so it is no anchor. Instead a fixed **braking law** ``beta`` -- a feedback law of
the executed velocity ``v`` and its last change ``d`` that turns the change toward
``-v/|v| min(a_max dt, d_allow(|v|), |v|)`` by at most ``j_max dt²`` per step, with
``d_allow(s) = (sqrt(r3² + 8 r3 s) - r3) / 2`` the largest deceleration step that can still be
ramped down to zero before the speed is -- is simulated in compiled code for ``n`` steps. The
condition on the executed ``v_k``

    C(v_k):  p_k + dt v_k and every position of the braking continuation from (v_k, v_k - v_k-1)
             after it have clearance >= DELTA to every shape; that braking reaches rest within
             ``n`` steps and stays in |v| <= v_max

is kept by the braking law's own step: its continuation is the tail of the same sequence (the same
future positions), so ``C(v_k) => C(beta step)`` and, by induction from rest outside the shapes, the
anchor ``v_prev + beta(v_prev, d_prev)`` is always feasible: every velocity, acceleration and jerk
bound and the keep-out hold at every step, for static shapes. The step emitted is the point nearest
the QP's answer on the segment from that anchor which stays in the balls and meets ``C`` (closed
form for the balls, bisection on ``C``). ``C`` looks along the braking path, not only at the
distance: sliding along a surface is allowed when braking would not enter the shape.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..model.compiled import compile_function
from .obstacles import Box, Capsule, HalfSpace, Sphere

__all__ = ["BrakingCheck", "BrakingStage", "beta_function", "braking_function", "points_clearance", "DELTA",
           "BISECTIONS"]

#: clearance allowance (m) of the condition, covering the rounding of the positions summed twice
DELTA = 1e-12
#: bisection steps on the segment from the anchor
BISECTIONS = 12
_TINY = 1e-300


def points_clearance(shapes, P: np.ndarray) -> np.ndarray:
    """Clearance (m) of the points ``P`` (N, 3) to the nearest of ``shapes`` (where they are now):
    distance to the core minus radius and margin (a keep-in box: to its faces, inside). NumPy,
    without touching the planner's barrier buffers."""
    out = np.full(P.shape[0], np.inf)
    for s in shapes:
        if isinstance(s, Sphere):
            d = np.sqrt(np.einsum("ij,ij->i", P - s.center, P - s.center)) - s.radius
        elif isinstance(s, Capsule):
            ab = s.b - s.a
            L2 = float(ab @ ab)
            u = np.zeros(len(P)) if L2 == 0.0 else np.clip((P - s.a) @ ab / L2, 0.0, 1.0)
            e = P - (s.a + u[:, None] * ab)
            d = np.sqrt(np.einsum("ij,ij->i", e, e)) - s.radius
        elif isinstance(s, Box) and s.keep == "out":
            q = np.maximum(np.maximum(s.lower - P, P - s.upper), 0.0)
            inside = np.all((P > s.lower) & (P < s.upper), axis=1)
            d = np.sqrt(np.einsum("ij,ij->i", q, q))
            d[inside] = -np.min(np.minimum(P[inside] - s.lower, s.upper - P[inside]), axis=1)
        elif isinstance(s, Box):
            d = np.min(np.minimum(P - s.lower, s.upper - P), axis=1)
        elif isinstance(s, HalfSpace):
            d = s.offset - P @ s.normal
        else:  # pragma: no cover - as_obstacles admits these four only
            raise TypeError(f"not a shape: {s!r}")
        np.minimum(out, d - s.margin, out=out)
    return out


def _beta(v, d, r):
    """One step of the braking law: ``(v, d) -> (v', d')`` (SX)."""
    r2, r3 = r[1], r[2]
    s = ca.norm_2(v)
    u = v / ca.fmax(s, _TINY)
    allow = (ca.sqrt(r3 * r3 + 8.0 * r3 * s) - r3) / 2.0
    target = -u * ca.fmin(ca.fmin(r2, allow), s)
    e = target - d
    ne = ca.norm_2(e)
    d2 = d + e * ca.fmin(1.0, r3 / ca.fmax(ne, _TINY))
    return v + d2, d2


def beta_function() -> ca.Function:
    """``(v (3), d (3), r) -> v'``: one step of the braking law (the anchor)."""
    v, d, r = ca.SX.sym("v", 3), ca.SX.sym("d", 3), ca.SX.sym("r", 3)
    return ca.Function("cdmp_brake_beta", [v, d, r], [_beta(v, d, r)[0]], ["v", "d", "r"], ["v_next"])


def braking_function(n: int) -> ca.Function:
    """``(v (3), d (3), r = [v_max, a_max dt, j_max dt²], dt) -> X (8, n)``: per step of the braking
    law from ``(v, d)`` the velocity, its change, the path length so far and the top speed so far
    (a compiled loop, not unrolled)."""
    x, r, dt = ca.SX.sym("x", 8), ca.SX.sym("r", 3), ca.SX.sym("dt")
    v1, d1 = _beta(x[0:3], x[3:6], r)
    nv = ca.norm_2(v1)
    step = ca.Function("cdmp_brake_step", [x, r, dt], [ca.vertcat(v1, d1, x[6] + dt * nv, ca.fmax(x[7], nv))])
    roll = step.mapaccum(n)
    v, d = ca.SX.sym("v", 3), ca.SX.sym("d", 3)
    X = roll(ca.vertcat(v, d, 0.0, ca.norm_2(v)), ca.repmat(r, 1, n), ca.repmat(dt, 1, n))
    return ca.Function(f"cdmp_brake_{n}", [v, d, r, dt], [X], ["v", "d", "r", "dt"], ["X"])


class BrakingCheck:
    """:math:`C` of the module docstring for fixed limits and shapes: :meth:`slack`, :meth:`anchor`.

    ``shapes`` (of :meth:`slack`): the shapes where they are now."""

    def __init__(self, v_max: float, a_max_dt: float | None, j_max_dt2: float, dt: float,
                 compile: bool | None = None) -> None:
        self.v_max, self.dt = float(v_max), float(dt)
        r2 = 1e30 if a_max_dt is None else float(a_max_dt)
        r3 = float(j_max_dt2)
        r2e = min(r2, math.sqrt(8.0 * r3 * self.v_max))
        self.n = int(min(50_000, math.ceil(2.0 * r2e / r3 + self.v_max / r2e
                                           + 3.0 * math.sqrt(2.0 * self.v_max / r3)) + 20))
        self.r = np.array([self.v_max, r2, r3])
        self._r2, self._r3 = r2, r3
        self._v, self._d = np.zeros(3), np.zeros(3)
        self._compile = compile
        self._sizes = [m for m in (2 ** k for k in range(6, 17)) if m < self.n] + [self.n]
        self._calls: dict = {}            # steps -> (bound call, its output buffer), built on first use
        self._P = np.zeros((self.n + 1, 3))
        self._av, self._ad, self._a = np.zeros(3), np.zeros(3), np.zeros(3)
        self._call_beta = compile_function(beta_function(), compile=compile).bind(
            [self._av, self._ad, self.r], [self._a])
        #: beyond this clearance (m) the condition holds for any state: the longest braking path
        self.far = self.v_max * self.dt * (self.n + 1) + DELTA

    def slack(self, v: np.ndarray, prev: np.ndarray, p: np.ndarray, shapes) -> float:
        """The smallest clearance (m) of ``p + dt v`` and of every position of the braking from
        ``(v, v - prev)`` after it, minus ``DELTA`` (>= 0: ``C`` holds); ``-inf`` when that
        braking leaves ``|v| <= v_max`` or does not reach rest within ``n`` steps."""
        self._v[:] = v
        np.subtract(v, prev, out=self._d)
        s, nd = math.sqrt(float(v @ v)), math.sqrt(float(self._d @ self._d))
        est = 2.0 * nd / self._r3 + s / min(self._r2, 1e300) + 3.0 * math.sqrt(2.0 * s / self._r3) + 16
        for m in self._sizes:                 # the shortest simulation that reaches rest (exact either way)
            if m < est and m != self.n:
                continue
            X = self._run(m)
            end = X[:, -1]
            if float(end[0:3] @ end[0:3]) <= 1e-24 and float(end[3:6] @ end[3:6]) <= self._r3 ** 2:
                break
        else:
            return -math.inf
        if end[7] > self.v_max * (1 + 1e-12):
            return -math.inf
        self._X = X
        P = self._P
        P[0] = p + self.dt * v
        c0 = float(points_clearance(shapes, P[:1])[0])
        L = float(end[6]) * (1 + 1e-9)
        if c0 - L >= DELTA:         # every braking position lies within L of P[0]: clearance 1-Lipschitz
            return c0 - L - DELTA
        m = X.shape[1]
        np.cumsum(self.dt * X[0:3].T, axis=0, out=P[1:m + 1])
        P[1:m + 1] += P[0]
        return float(np.min(points_clearance(shapes, P[:m + 1]))) - DELTA

    def _run(self, m: int) -> np.ndarray:
        """The ``m``-step braking from ``(self._v, self._d)`` (compiled once per ``m``)."""
        if m not in self._calls:
            X = np.zeros((8, m), order="F")
            f = compile_function(braking_function(m), compile=self._compile)
            self._calls[m] = (f.bind([self._v, self._d, self.r, np.array([self.dt])], [X]), X)
        call, X = self._calls[m]
        call()
        return X

    def anchor(self, prev: np.ndarray, dprev: np.ndarray) -> np.ndarray:
        """The braking law's step from ``(prev, dprev)``: ``prev + beta(prev, dprev)`` (the same
        compiled law as the simulation's first step)."""
        self._av[:], self._ad[:] = prev, dprev
        self._call_beta()
        return self._a.copy()


class BrakingStage:
    """The braking-distance stage of :class:`cdmp.online.obstacle_filter.ObstacleFilter` (a mixin:
    it uses the filter's limits, balls and shapes); :meth:`_braked` after the QP stage."""

    def _coast_ok(self, v, prev) -> bool:
        """The planner's braking-safe set: bringing the acceleration ``v - prev`` to zero at the
        jerk bound ends within ``v_max`` (:func:`cdmp.online.filter.braking_end`)."""
        dv = v - prev
        ratio = math.sqrt(float(dv @ dv)) / self.r3
        m = math.floor(ratio)
        s = m - m * (m + 1) / (2.0 * ratio) if m >= 1 else 0.0
        e = v + dv * s
        return float(e @ e) <= (self.v_max * (1 + 1e-12)) ** 2

    def _balls_hold(self, v, prev, dprev) -> bool:
        """``v`` in the velocity, acceleration and jerk balls (1e-12 relative rounding allowance)."""
        for c, r in self._balls(prev, dprev):
            e = v - c
            if float(e @ e) > (r * (1 + 1e-12)) ** 2:
                return False
        return True

    def _braked(self, p, v, prev, dprev):
        """With a jerk bound: ``v`` if it is in the balls and keeps the braking distance
        (:mod:`cdmp.online.obstacle_brake`), else the point nearest it on the segment from the braking
        law's step that does. The braking distance alone keeps every emitted pose outside the
        shapes (``h(p_k+1) >= h(p_k) - dt |v_k| > 0``); the barrier rows then only shape the motion
        (the QP's target). ``(v, feasible)``."""
        bc, clr = self._brake, self._shapes_now()
        if self._balls_hold(v, prev, dprev) and self._coast_ok(v, prev) and bc.slack(v, prev, p, clr) >= 0.0:
            self.level = min(self.level, 1)      # (a step the QP stage relaxed that meets every bound after all)
            return v, True
        a = bc.anchor(prev, dprev)
        if not self._balls_hold(a, prev, dprev) or bc.slack(a, prev, p, clr) < 0.0:
            return v, False            # no braking-safe anchor (a moving shape, a start inside the zone)
        coast = self._coast_ok(a, prev)        # keep the planner's own braking-safe set where the anchor is in it
        ok = lambda u: bc.slack(u, prev, p, clr) >= 0.0 and (not coast or self._coast_ok(u, prev))  # noqa: E731
        D = v - a
        lam = 1.0
        dd = max(float(D @ D), 1e-300)
        for c, r in self._balls(prev, dprev):
            e0 = a - c
            b = float(e0 @ D)
            disc = b * b - dd * (float(e0 @ e0) - r * r)
            lam = min(lam, max(0.0, (-b + np.sqrt(max(disc, 0.0))) / dd))
        lam *= 1.0 - 1e-12
        if not ok(a + lam * D):
            lo, hi = 0.0, lam
            for _ in range(BISECTIONS):
                mid = 0.5 * (lo + hi)
                if ok(a + mid * D):
                    lo = mid
                else:
                    hi = mid
            lam = lo
        self.braked_steps += 1
        self.level = 1
        return a + lam * D, True
