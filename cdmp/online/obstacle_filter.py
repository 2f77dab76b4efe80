"""The obstacle stage of the safety filter: one QP per step, made exactly feasible.

Given the executed position ``p``, the previous executed velocities and the DMP's desired
linear twist (its secant ``v_d``), :meth:`ObstacleFilter.step` returns the executed linear
velocity ``v`` of the problem (docs/obstacles.md)::

    minimise    |v - v_d|²
    subject to  G v <= h                         (barrier rows, :mod:`cdmp.online.obstacles`)
                |v| <= v_max,  |v - v_prev| <= a_max dt,
                |v - v_prev - dv_prev| <= j_max dt², braking-safe (jerk bound)

1. **Fast path.** The planner's exact two-ball filter already returned ``v0``, the projection of
   ``v_d`` onto the ball constraints. If ``G v0 <= h`` it is also the projection onto the
   intersection with the barrier half-spaces: it is returned unchanged (no QP).
2. **QP.** Otherwise the balls (second-order cones) are replaced by tangent half-spaces, added
   where the iterate leaves them (a cutting-plane / outer polyhedral approximation that converges
   to the conic problem): the polyhedral QP is solved by DAQP (dual active set, warm-started from
   the previous step's solution) or another backend of ``qpsolvers``, up to :data:`MAX_CUTS` times.
3. **Exact step.** The QP's answer is checked against every constraint in its exact form. If it
   fails any (solver tolerance, unconverged cuts), the answer is the point nearest it on the
   segment from a known-feasible *anchor* that stays feasible (closed form for half-spaces and
   balls, bisection for the braking-safe set). The anchor is the braking step
   ``v_b = v_prev (1 - a_max dt / |v_prev|)^+`` (or the planner's jerk-braking step): with the
   barrier horizon ``H >= v_max / a_max`` it meets every static barrier row whenever the previous
   step met them (proof in docs/obstacles.md), so the feasible set is never empty for static shapes.
4. **Fallbacks.** If no anchor meets every constraint (moving shapes, shapes set onto the point, a
   jerk bound), the jerk bound is dropped first (the keep-out and the velocity and acceleration
   bounds kept exactly), then the barrier rows become soft: the least-violating velocity within
   the velocity and acceleration bounds (``feasible`` False; never NaN).

A keep-out row that the DMP pushes into gets a tangential term (``escape``), and a point that
the obstacles hold still while the DMP pushes is reported ``blocked``.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ..errors import InvalidInputError, InvalidParameterError, SolverError
from ..limits import Limits
from ..validate import number
from .obstacles import ObstacleSet, as_obstacles

__all__ = ["ObstacleFilter", "QPBackend", "barrier_horizon", "braking_end", "MAX_CUTS", "MIN_HORIZON",
           "ESCAPE_GAIN", "BLOCKED_SPEED", "BLOCKED_AFTER", "CHECK_TOL"]

#: cutting-plane rounds of the QP (each adds a tangent plane per ball the iterate leaves)
MAX_CUTS = 8
#: the cut rounds stop when every ball holds to this relative error
CUT_TOL = 1e-10
#: smallest barrier horizon ``T`` (s) beyond the step (without an acceleration bound)
MIN_HORIZON = 0.02
#: tangential term: the removed normal push, times this, is added along the obstacle's surface
ESCAPE_GAIN = 1.0
#: a step is "held" when the executed speed is below this fraction of the DMP's ...
BLOCKED_SPEED = 0.1
#: ... and the point is ``blocked`` after being held this long (s)
BLOCKED_AFTER = 0.1
#: relative rounding allowance of the exact checks (the constraint forms are evaluated in floats)
CHECK_TOL = 1e-12
_BIG = 1e30


def barrier_horizon(limits: Limits, dt: float, horizon: float | None = None) -> float:
    """``H = dt + T``, the barrier horizon: ``T = max(MIN_HORIZON, v_max / a_max - dt)`` (plus
    ``a_max / j_max`` with a jerk bound), or ``horizon`` when given (it must not be shorter).

    Raises
    ------
    InvalidParameterError : an acceleration bound without a velocity bound (the braking
        horizon needs ``v_max``), or a ``horizon`` shorter than the braking-safe one.
    """
    a, v, j = limits.linear_acceleration, limits.linear_velocity, limits.linear_jerk
    T = MIN_HORIZON
    if a is not None:
        if v is None:
            raise InvalidParameterError("obstacles with a linear_acceleration bound need a linear_velocity "
                                        "bound too (the braking horizon is v_max / a_max); set "
                                        "Limits(linear_velocity=...)")
        T = max(T, v / a - dt) + (0.0 if j is None else a / j)
    if horizon is not None:
        horizon = number(horizon, "obstacle_horizon", positive=True, unit="s")
        if horizon < T:
            raise InvalidParameterError(f"obstacle_horizon = {horizon:g} s is shorter than the braking "
                                        f"horizon {T:.4g} s of these limits; give at least that, or None")
        T = horizon
    return dt + T


def braking_end(v: np.ndarray, dv: np.ndarray, r3: float) -> np.ndarray:
    """NumPy twin of :func:`cdmp.online.filter.braking_end`: where braking the acceleration
    ``dv / dt`` at the jerk bound (``r3 = j_max dt²``) ends, starting at ``v``."""
    ratio = float(np.sqrt(dv @ dv)) / r3
    m = np.floor(ratio)
    s = m - m * (m + 1) / (2.0 * max(ratio, 1e-300)) if m >= 1 else 0.0
    return v + dv * s


class QPBackend:
    """``min 1/2 x' diag(P) x + q' x  s.t.  A x <= b`` for small dense problems.

    ``"daqp"`` calls DAQP's C interface directly (the default: 5 µs against 14 µs through
    ``qpsolvers.solve_qp`` for the planner's problems, docs/obstacles.md); any other name is a
    ``qpsolvers`` backend (``"proxqp"``, ``"osqp"``, ...), imported on first use.
    """

    def __init__(self, name: str = "daqp") -> None:
        self.name = str(name)
        if self.name == "daqp":
            try:
                import daqp
            except ImportError as e:  # pragma: no cover - a declared dependency
                raise InvalidParameterError("qp_solver='daqp' needs the daqp package: pip install daqp") from e
            self._daqp = daqp
        else:
            import qpsolvers
            if self.name not in qpsolvers.available_solvers:
                raise InvalidParameterError(f"qp_solver {self.name!r} is not installed; available: "
                                            f"{', '.join(qpsolvers.available_solvers)}")
            self._qps = qpsolvers

    def solve(self, P: np.ndarray, q: np.ndarray, A: np.ndarray, b: np.ndarray,
              x0: np.ndarray | None = None) -> np.ndarray | None:
        """The minimiser, or None when the solver reports no solution (infeasible, failure)."""
        if self.name == "daqp":
            m = b.shape[0]
            x, _, flag, _ = self._daqp.solve(np.diag(P), q, np.ascontiguousarray(A), np.ascontiguousarray(b),
                                             np.full(m, -_BIG), np.zeros(m, dtype=ctypes.c_int),
                                             primal_start=x0)
            return np.asarray(x, float) if flag > 0 else None
        kw = {"eps_abs": 1e-12, "eps_rel": 0.0} if self.name in ("proxqp", "osqp") else {}
        if self.name == "osqp":
            kw.update(max_iter=100000, polish=True)
        try:
            x = self._qps.solve_qp(np.diag(P), q, A, b, solver=self.name, initvals=x0, **kw)
        except Exception as e:  # noqa: BLE001 - any backend failure is a SolverError
            raise SolverError(f"qpsolvers backend {self.name!r} failed: {e}") from e
        return None if x is None else np.asarray(x, float)


class ObstacleFilter:
    """Barrier constraints of obstacles on the executed linear velocity (module docstring).

    Parameters
    ----------
    obstacles : list of cdmp.Sphere, Capsule, Box, HalfSpace
    limits : cdmp.Limits (linear velocity, acceleration and jerk bounds are used)
    dt : s
    qp_solver : ``"daqp"`` (default) or a ``qpsolvers`` backend name
    escape : add the tangential term when the DMP pushes into a keep-out shape
    horizon : barrier horizon beyond the step, s (default :func:`barrier_horizon`)
    blocked_after : s held still before ``blocked`` is reported
    """

    def __init__(self, obstacles, limits: Limits, dt: float, qp_solver: str = "daqp", escape: bool = True,
                 horizon: float | None = None, blocked_after: float = BLOCKED_AFTER) -> None:
        self.dt = number(dt, "dt", positive=True, unit="s")
        self.H = barrier_horizon(limits, self.dt, horizon)
        L = limits
        self.v_max = L.linear_velocity
        self.r2 = None if L.linear_acceleration is None else L.linear_acceleration * self.dt
        self.r3 = None if L.linear_jerk is None else L.linear_jerk * self.dt ** 2
        self.qp = QPBackend(qp_solver)
        self.escape = bool(escape)
        self.blocked_after = number(blocked_after, "blocked_after", nonneg=True, unit="s")
        self.set_obstacles(obstacles)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def set_obstacles(self, obstacles) -> None:
        """Replace the shapes (from the next step on)."""
        self.set = ObstacleSet(as_obstacles(obstacles))

    def reset(self) -> None:
        """Clear the per-motion state (warm start, counters)."""
        self._x0 = None
        self._held = 0
        self.blocked = False
        self.clearance = np.inf
        self.level = 0            # 0 fast path, 1 QP, 2 jerk dropped, 3 barrier soft
        self.steps = self.qp_steps = self.relaxed_steps = self.infeasible_steps = self.blocked_steps = 0
        self.cut_rounds = 0

    def check_start(self, p: np.ndarray) -> None:
        """Raise :class:`InvalidInputError` if ``p`` is inside a shape (clearance < 0)."""
        if not self.set.size:
            return
        _, _, clr = self.set.constraints(p, self.H)
        i = int(np.argmin(clr))
        if clr[i] < 0:
            raise InvalidInputError(f"the start position {np.round(p, 6).tolist()} is inside "
                                    f"{self.set.describe(i)} by {-clr[i]:.4g} m; move the start or the obstacle")

    # ------------------------------------------------------------------ checks
    def _balls(self, prev, dprev, jerk=True):
        """``[(centre, radius)]`` of the ball constraints that are set."""
        out = []
        if self.v_max is not None:
            out.append((np.zeros(3), self.v_max))
        if self.r2 is not None:
            out.append((prev, self.r2))
        if jerk and self.r3 is not None:
            out.append((prev + dprev, self.r3))
        return out

    @staticmethod
    def _rows_ok(G, h, v):
        g = G @ v
        return bool(np.all(g <= h + CHECK_TOL * (np.abs(h) + np.abs(g) + 1e-300)))

    def _braking_ok(self, v, prev):
        if self.r3 is None or self.v_max is None:
            return True
        e = braking_end(v, v - prev, self.r3)
        return float(np.sqrt(e @ e)) <= self.v_max * (1 + CHECK_TOL)

    def _feasible(self, v, G, h, balls, prev, jerk=True, rows=True):
        if not np.isfinite(v).all():
            return False
        if rows and not self._rows_ok(G, h, v):
            return False
        for c, r in balls:
            d = v - c
            if np.sqrt(d @ d) > r * (1 + CHECK_TOL):
                return False
        return not jerk or self._braking_ok(v, prev)

    # ------------------------------------------------------------------ QP
    def _solve(self, vd, G, h, balls, soft=False):
        """Cutting-plane QP: the minimiser of ``|v - vd|²`` over the rows and the balls (as cuts).
        ``soft``: the rows get one shared slack ``s >= 0`` and ``s²`` is minimised first."""
        n = 4 if soft else 3
        if soft:
            P = np.array([1e-6, 1e-6, 1e-6, 1.0])
            q = np.concatenate([-1e-6 * vd, [0.0]])
            A = np.hstack([G, -np.ones((G.shape[0], 1))])
            A = np.vstack([A, [[0.0, 0.0, 0.0, -1.0]]])
            b = np.concatenate([h, [0.0]])
        else:
            P, q, A, b = np.ones(3), -vd, G, h
        cuts_A, cuts_b = [], []
        for c, r in balls:                    # first cuts: toward the target from each centre
            d = vd - c
            nd = np.sqrt(d @ d)
            if nd > r:
                cuts_A.append(d / nd)
                cuts_b.append(r + cuts_A[-1] @ c)
        x0 = None if self._x0 is None or soft else self._x0
        x = None
        for _ in range(MAX_CUTS):
            AA = np.vstack([A, np.hstack([np.array(cuts_A), np.zeros((len(cuts_A), n - 3))])]) if cuts_A else A
            bb = np.concatenate([b, cuts_b]) if cuts_b else b
            x = self.qp.solve(P, q, AA, bb, x0)
            self.cut_rounds += 1
            if x is None:
                return None
            v = x[:3]
            added = False
            for c, r in balls:
                d = v - c
                nd = np.sqrt(d @ d)
                if nd > r * (1 + CUT_TOL):
                    cuts_A.append(d / nd)
                    cuts_b.append(r + cuts_A[-1] @ c)
                    added = True
            if not added:
                break
            x0 = x
        return x[:3]

    # ------------------------------------------------------------------ exact step
    def _segment(self, va, vq, G, h, balls, prev, jerk, rows=True):
        """The point of the segment ``[va, vq]`` nearest ``vq`` that meets every constraint
        (``va`` must); ``va + lam (vq - va)``."""
        D = vq - va
        lam = 1.0
        if rows:
            gD = G @ D
            slack = h - G @ va
            pos = gD > 0
            if pos.any():
                lam = min(lam, float(np.min(np.maximum(slack[pos], 0.0) / gD[pos])))
        a = D @ D
        if a <= 0:
            return va.copy()
        for c, r in balls:
            e0 = va - c
            bq = e0 @ D
            disc = bq * bq - a * (e0 @ e0 - r * r)
            lam = min(lam, max(0.0, (-bq + np.sqrt(max(disc, 0.0))) / a))
        lam = max(lam, 0.0)
        for _ in range(60):
            v = va + lam * D
            if self._feasible(v, G, h, balls, prev, jerk, rows):
                break
            lam *= 0.5 if (jerk and self.r3 is not None and lam > 1e-3) else (1 - 1e-9)
            if lam < 1e-12:
                lam = 0.0
        else:
            lam = 0.0
        if jerk and self.r3 is not None and lam < 1.0:      # bisect up toward vq (braking-safe set)
            lo, hi = lam, min(1.0, 2 * lam + 1e-3)
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                if self._feasible(va + mid * D, G, h, balls, prev, jerk, rows):
                    lo = mid
                else:
                    hi = mid
            lam = lo
        return va + lam * D

    def _anchors(self, prev, dprev, v0):
        """Candidate feasible points: the velocity-braking step, the jerk-braking step, zero."""
        out = []
        npv = np.sqrt(prev @ prev)
        if self.r2 is None:
            out.append(np.zeros(3))
        else:
            out.append(prev * max(0.0, 1.0 - self.r2 * (1 - 1e-9) / max(npv, 1e-300)))
        if self.r3 is not None:
            nd = np.sqrt(dprev @ dprev)
            out.append(prev + dprev * max(0.0, 1.0 - self.r3 / max(nd, 1e-300)))
        out.append(v0)
        return out

    # ------------------------------------------------------------------ the step
    def step(self, p: np.ndarray, v0: np.ndarray, prev: np.ndarray, dprev: np.ndarray, secant) -> tuple:
        """The executed linear velocity at the executed position ``p``.

        Parameters
        ----------
        p : (3,) m; v0 : (3,) the planner's filtered velocity (meets every ball constraint)
        prev, dprev : (3,) the previous executed velocity and its change over the step before
        secant : callable returning the DMP's desired velocity (3,) (called on the QP path only)

        Returns
        -------
        (v (3,), changed: bool, feasible: bool)
        """
        self.steps += 1
        S = self.set
        if not S.size:
            self.level, self.clearance = 0, np.inf
            return v0, False, True
        ok = S.evaluate(p, v0, self.H)
        self.clearance = float(S.clr.min())
        if ok:
            self.level = 0
            self._hold(False)
            return v0, False, True
        self.qp_steps += 1
        r = S.real
        G, h = S.G[r], S.h[r]
        vd = np.asarray(secant(), float)
        nvd = float(np.sqrt(vd @ vd))
        if self.escape:
            vd = self._tangential(vd, G, h, prev, S.keep_out[r])
        v, feasible = self._filtered(vd, G, h, prev, dprev, v0)
        self._x0 = v.copy()
        V = self.v_max if self.v_max is not None else max(nvd, 1e-9)
        held = nvd > 1e-3 * V and float(np.sqrt(v @ v)) < BLOCKED_SPEED * min(nvd, V)
        self._hold(held)
        return v, True, feasible

    def _filtered(self, vd, G, h, prev, dprev, v0):
        """Levels 1-3 of the module docstring: ``(v, feasible)``."""
        balls = self._balls(prev, dprev)
        vq = self._solve(vd, G, h, balls)
        if vq is not None and self._feasible(vq, G, h, balls, prev):
            self.level = 1
            return vq, True
        anchors = self._anchors(prev, dprev, v0)
        for jerk in ((True, False) if self.r3 is not None else (True,)):
            bl = balls if jerk else self._balls(prev, dprev, jerk=False)
            for va in anchors:
                if self._feasible(va, G, h, bl, prev, jerk):
                    if not jerk:
                        vq2 = self._solve(vd, G, h, bl)
                        vq = vq2 if vq2 is not None else vq
                    self.level = 1 if jerk else 2
                    if not jerk:
                        self.relaxed_steps += 1
                    return (va.copy() if vq is None else self._segment(va, vq, G, h, bl, prev, jerk)), jerk
        # no anchor meets the barrier rows: the least-violating velocity within the v and a bounds
        self.level = 3
        self.infeasible_steps += 1
        bl = self._balls(prev, dprev, jerk=False)
        vs = self._solve(vd, G, h, bl, soft=True)
        va = anchors[0]
        if not self._feasible(va, G, h, bl, prev, jerk=False, rows=False):
            va = v0                       # the ball filter's output meets the balls by construction
        if vs is None:
            return va.copy(), False
        return self._segment(va, vs, G, h, bl, prev, jerk=False, rows=False), False

    def _tangential(self, vd, G, h, prev, keep_out):
        """``vd`` plus the tangential term of the keep-out row it violates most (docs/obstacles.md)."""
        viol = G @ vd - h
        viol[~keep_out] = -np.inf
        i = int(np.argmax(viol))
        if not viol[i] > 0:
            return vd
        n = -G[i]
        t = vd - (vd @ n) * n
        nvd = np.sqrt(vd @ vd)
        if np.sqrt(t @ t) <= 0.1 * nvd:                 # head on: keep sliding the way it went
            t = prev - (prev @ n) * n
            if np.sqrt(t @ t) <= 1e-9 * (nvd + 1e-300):
                e = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
                t = e - (e @ n) * n
        return vd + ESCAPE_GAIN * viol[i] * t / np.sqrt(t @ t)

    def _hold(self, held: bool) -> None:
        self._held = self._held + 1 if held else 0
        self.blocked = self._held * self.dt >= self.blocked_after and self._held > 0
        if self.blocked:
            self.blocked_steps += 1

    def advance(self) -> None:
        """Move the moving shapes one step on."""
        self.set.advance(self.dt)
