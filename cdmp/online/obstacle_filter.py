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
2. **Closed form.** Otherwise one compiled call (:mod:`cdmp.online.obstacle_active`) builds the
   QP's data and tries the KKT points of guessed small active sets (<= 2 rows with <= 1 ball, or
   two balls with <= 1 row): one that is feasible with nonnegative multipliers is the minimiser,
   and when it passes the exact check of 4 it is emitted without a QP solve (almost every QP step).
3. **QP.** Otherwise the balls (second-order cones) are replaced by tangent half-spaces, added
   where the iterate leaves them (a cutting-plane / outer polyhedral approximation that converges
   to the conic problem): the polyhedral QP is solved by DAQP (dual active set, warm-started from
   the previous step's solution) or another backend of ``qpsolvers``, up to :data:`MAX_CUTS` times.
4. **Exact step.** The QP's answer is checked against every constraint in its exact form. If it
   fails any (solver tolerance, unconverged cuts), the answer is the point nearest it on the
   segment from a known-feasible *anchor* that stays feasible (closed form for half-spaces and
   balls, bisection for the braking-safe set). The anchor is the braking step
   ``v_b = v_prev (1 - a_max dt / |v_prev|)^+`` (or the planner's jerk-braking step): with the
   barrier horizon ``H >= v_max / a_max`` it meets every static barrier row whenever the previous
   step met them (proof in docs/obstacles.md), so the feasible set is never empty for static shapes.
5. **Fallbacks.** If no anchor meets every constraint (moving shapes, shapes set onto the point, a
   jerk bound), the jerk bound is dropped first (the keep-out and the velocity and acceleration
   bounds kept exactly), then the barrier rows become soft: the least-violating velocity within
   the velocity and acceleration bounds (``feasible`` False; never NaN).

A keep-out row that the DMP pushes into gets a tangential term (``escape``), and a point that
the obstacles hold still while the DMP pushes is reported ``blocked``.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InvalidInputError, InvalidParameterError
from ..limits import Limits
from ..model.compiled import compile_function
from ..validate import number
from .obstacle_active import active_function
from .obstacle_brake import BrakingCheck, BrakingStage
from .obstacle_qp import (
    ABSENT,
    CHECK_TOL,
    CUT_TOL,
    ESCAPE_GAIN,
    QP_RADII,
    cut_function,
    segment_function,
)
from .obstacle_solver import QPBackend
from .obstacles import ObstacleSet, as_obstacles

__all__ = ["ObstacleFilter", "QPBackend", "barrier_horizon", "MAX_CUTS", "MIN_HORIZON",
           "ESCAPE_GAIN", "BLOCKED_SPEED", "BLOCKED_AFTER", "CHECK_TOL", "CUT_TOL"]

#: cutting-plane rounds of the QP (each adds a tangent plane per ball the iterate leaves)
MAX_CUTS = 8
#: smallest barrier horizon ``T`` (s) beyond the step (without an acceleration bound)
MIN_HORIZON = 0.02
#: the braking horizon ``v_max / a_max`` is lengthened by this fraction, so that the braking anchor
#: meets the barrier rows with room for rounding (the argument of docs/obstacles.md is tight at
#: ``|v_prev| = v_max`` otherwise)
HORIZON_SLACK = 1e-6
#: near a shape, the point is "held" when, over the last ``BLOCKED_AFTER`` s, the executed velocity's
#: component toward the goal sums to less than this fraction of the DMP's desired speed (capped at
#: ``v_max``) ...
BLOCKED_SPEED = 0.1
#: ... that window (s); a held point is ``blocked`` and the tangential term is off
#: while blocked (a goal inside an obstacle is not circled forever)
BLOCKED_AFTER = 0.3


def barrier_horizon(limits: Limits, dt: float, horizon: float | None = None) -> float:
    """``H = dt + T``, the barrier horizon: ``T = max(MIN_HORIZON, v_max / a_max (1 + 1e-6) - dt)`` (plus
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
        T = max(T, v / a * (1 + HORIZON_SLACK) - dt) + (0.0 if j is None else a / j)
    if horizon is not None:
        horizon = number(horizon, "obstacle_horizon", positive=True, unit="s")
        if horizon < T:
            raise InvalidParameterError(f"obstacle_horizon = {horizon:g} s is shorter than the braking "
                                        f"horizon {T:.4g} s of these limits; give at least that, or None")
        T = horizon
    return dt + T


class ObstacleFilter(BrakingStage):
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
    warm_start : pass the previous step's answer to the solver as its start
    active_set : try the closed-form active-set candidates first (:mod:`cdmp.online.obstacle_active`);
        False runs the cutting-plane QP on every QP step (the reference the candidates are tested against)
    compile : passed to :func:`cdmp.model.compiled.compile_function`
    inflate, aim : m added to every shape's margin, and the fraction the velocity, acceleration and
        jerk radii are shrunk by: this stage then aims inside a later stage that checks the true
        shapes and bounds exactly (the arm in the loop, :mod:`cdmp.online.robot_obstacles`)
    """

    def __init__(self, obstacles, limits: Limits, dt: float, qp_solver: str = "daqp", escape: bool = True,
                 horizon: float | None = None, blocked_after: float = BLOCKED_AFTER, warm_start: bool = False,
                 active_set: bool = True, compile: bool | None = None, inflate: float = 0.0,
                 aim: float = 0.0) -> None:
        self.dt = number(dt, "dt", positive=True, unit="s")
        self.H = barrier_horizon(limits, self.dt, horizon)
        L, k = limits, 1.0 - number(aim, "aim", nonneg=True)
        self.inflate = number(inflate, "inflate", nonneg=True, unit="m")
        self.v_max = None if L.linear_velocity is None else L.linear_velocity * k
        self.r2 = None if L.linear_acceleration is None else L.linear_acceleration * self.dt * k
        self.r3 = None if L.linear_jerk is None else L.linear_jerk * self.dt ** 2 * k
        self.qp = QPBackend(qp_solver)
        self.escape, self.warm_start, self._compile = bool(escape), bool(warm_start), compile
        self.active_set = bool(active_set)
        self.blocked_after = number(blocked_after, "blocked_after", nonneg=True, unit="s")
        # within this clearance the barrier can bind (h < H |v|): progress is watched (blocked)
        self._near = 2.0 * self.H * (self.v_max if self.v_max is not None else 1.0)
        # a jerk bound: keep the braking distance of a jerk-limited braking law (docs/obstacles.md)
        self._brake, self._now, self._now_step = None, [], -1
        if self.r3 is not None and self.v_max is not None:
            self._brake = BrakingCheck(self.v_max, self.r2, self.r3, self.dt, compile=compile)
        rad = lambda b: ABSENT if b is None else b  # noqa: E731
        self._r = QP_RADII.pack(v_max=rad(self.v_max), a_max_dt=rad(self.r2), j_max_dt2=rad(self.r3),
                                escape=ESCAPE_GAIN if self.escape else 0.0)
        self._i_esc = QP_RADII.index("escape")
        self._cuts = compile_function(cut_function(), compile=compile)
        self.set_obstacles(obstacles)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def set_obstacles(self, obstacles) -> None:
        """Replace the shapes (from the next step on)."""
        self.set = S = ObstacleSet(as_obstacles(obstacles), compile=self._compile, inflate=self.inflate)
        m = S.size
        if not m:
            return
        z = np.zeros
        self._vd, self._prev, self._dprev, self._va, self._vq = (z(3) for _ in range(5))
        self._keep = S.keep_out.astype(float)
        self._q, self._vesc = z(3), z(3)
        nmax = m + 3 * (1 + MAX_CUTS)
        self._A, self._b = z(3 * nmax), z(nmax)            # the QP's rows (row-major), growing with the cuts
        self._A2 = self._A.reshape(nmax, 3)
        self._flags, self._v, self._va_ok, self._vq_ok = z(2), z(3), z(1), z(1)
        self._conv, self._cA, self._cb = z(1), z(9), z(3)
        self._guess, self._sel, self._vc, self._found, self._vc_ok = z(2), z(2), z(3), z(1), z(1)
        self._v0 = S._v0                                      # v0, as S.evaluate left it
        self._guess[:] = -1.0
        Gt = S._G                                             # G row-major = Gt column-major
        act = compile_function(active_function(m, jerk=self.r3 is not None), compile=self._compile)
        seg = compile_function(segment_function(m), compile=self._compile)
        # the QP's data and the closed-form active-set candidates (cdmp.online.obstacle_active), one call
        self._call_act = act.bind([Gt, S.h, self._keep, self._vd, self._prev, self._dprev, self._r, self._v0,
                                   self._guess],
                                  [self._q, self._A[:3 * (m + 3)], self._b[:m + 3], self._vesc, self._vc,
                                   self._found, self._vc_ok, self._sel])
        self._call_seg = seg.bind([Gt, S.h, self._va, self._vq, self._prev, self._dprev, self._r, self._flags],
                                  [self._v, self._va_ok, self._vq_ok])
        self._call_cuts = self._cuts.bind([self._vq, self._prev, self._dprev, self._r],
                                          [self._cA, self._cb, self._conv])

    def reset(self) -> None:
        """Clear the per-motion state (warm start, counters)."""
        self._x0 = None
        self._W = W = max(1, int(round(self.blocked_after / self.dt)))
        self._want, self._made = [0.0] * W, [0.0] * W
        self._want_sum = self._made_sum = 0.0
        self._w_i = self._w_n = 0
        self.blocked = False
        self.clearance = np.inf
        self.level = 0            # 0 fast path, 1 QP, 2 jerk dropped, 3 barrier soft
        self.steps = self.qp_steps = self.relaxed_steps = self.infeasible_steps = self.blocked_steps = 0
        self.braked_steps = 0
        self.cut_rounds = 0
        self.active_steps = 0         # QP steps answered by an active-set candidate (no QP solve)
        if self.set.size:
            self._guess[:] = -1.0

    def check_start(self, p: np.ndarray) -> None:
        """Raise :class:`InvalidInputError` if ``p`` is inside a shape (clearance < 0)."""
        if not self.set.size:
            return
        _, _, clr = self.set.constraints(p, self.H)
        clr = clr + self.inflate                  # inside the shapes as given (not the aim's layer)
        i = int(np.argmin(clr))
        if clr[i] < 0:
            raise InvalidInputError(f"the start position {np.round(p, 6).tolist()} is inside "
                                    f"{self.set.describe(i)} by {-clr[i]:.4g} m; move the start or the obstacle")

    # ------------------------------------------------------------------ the step
    def step(self, p: np.ndarray, v0: np.ndarray, prev: np.ndarray, dprev: np.ndarray, secant,
             goal: np.ndarray | None = None) -> tuple:
        """The executed linear velocity at the executed position ``p``.

        Parameters
        ----------
        p : (3,) m; v0 : (3,) the planner's filtered velocity (meets every ball constraint)
        prev, dprev : (3,) the previous executed velocity and its change over the step before
        secant : callable returning the DMP's desired velocity (3,) (called on the QP path only)
        goal : (3,) the goal position (for ``blocked``: progress toward it; default: along ``v_d``)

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
        self.clearance = S.min_clearance
        brake = self._brake is not None and self.clearance < self._brake.far
        if ok and brake:       # with a jerk bound: the braking distance too (cdmp.online.obstacle_brake)
            ok = self._balls_hold(v0, prev, dprev) and self._brake.slack(v0, prev, p, self._shapes_now()) >= 0.0
        if ok:
            self.level = 0
            if self.clearance < self._near:    # near a shape: is the point still making progress?
                # (what the DMP asks for is v0 here, its secant through the balls: no secant call)
                self._progress(p, v0, v0, goal)
            else:
                self._clear_window()
            return v0, False, True
        self.qp_steps += 1
        vd = secant()
        self._vd[:], self._prev[:], self._dprev[:] = vd, prev, dprev
        # the tangential term: off while blocked if the goal is inside a shape (not circled forever)
        off = not self.escape or (self.blocked and (goal is None or self._goal_inside(goal)))
        self._r[self._i_esc] = 0.0 if off else ESCAPE_GAIN
        self._call_act()            # the QP's data and, when one qualifies, its exact minimiser
        if self.active_set and self._found[0] != 0.0:
            self.active_steps += 1
            self._guess[:] = self._sel
            if self._vc_ok[0] != 0.0:           # it passes the exact check: emitted as it is
                self.level, v, feasible = 1, self._vc.copy(), True
            else:
                v, feasible = self._filtered(v0, self._vc)
        else:
            v, feasible = self._filtered(v0)
        if brake:
            v, feasible = self._braked(p, v, prev, dprev)
        self.relaxed_steps += self.level == 2
        self.infeasible_steps += self.level == 3
        if self.warm_start:
            self._x0 = v.copy()
        self._progress(p, v, vd, goal)
        return v, True, feasible

    def _goal_inside(self, goal: np.ndarray) -> bool:
        """The goal is inside (or on) a shape, where the point cannot get."""
        return self.set.clearance_at(goal, padded=True) <= 0.0

    def _shapes_now(self) -> list:
        """The shapes where they are at this step (cached per step)."""
        if self._now_step != self.steps:
            self._now, self._now_step = self.set.current(), self.steps
        return self._now

    def _qp(self) -> bool:
        """Cutting-plane rounds of the polyhedral QP; the answer in ``_vq``; False if none.

        With DAQP's multipliers, the rows active in a round are the guess of the active-set
        candidates (:mod:`cdmp.online.obstacle_active`): when one qualifies it is the conic
        minimiser and the rounds stop."""
        m = self.set.size
        k = m + 3
        for _ in range(MAX_CUTS):
            x = self.qp.solve(np.ones(3), self._q, self._A2[:k], self._b[:k], self._x0)
            self.cut_rounds += 1
            if x is None:
                return False
            self._vq[:] = x
            self._call_cuts()
            lam = self.qp.lam
            if self.active_set and lam is not None:
                self._guess_from(lam[:m])
                if self._conv[0] != 0.0:
                    break
                self._call_act()
                if self._found[0] != 0.0:
                    self._vq[:] = self._vc
                    self._guess[:] = self._sel
                    break
            elif self._conv[0] != 0.0:
                break
            self._A[3 * k:3 * k + 9] = self._cA
            self._b[k:k + 3] = self._cb
            k += 3
        return True

    def _guess_from(self, lam) -> None:
        """The next active-set guess: the (at most two) rows with the largest positive multipliers."""
        top = sorted(((x, i) for i, x in enumerate(lam.tolist()) if x > 0.0), reverse=True)[:2]
        g = self._guess
        g[:] = -1.0
        for j, (_, i) in enumerate(top):
            g[j] = i

    def _segment(self, va, rows, jerk) -> tuple[bool, bool]:
        self._va[:] = va
        self._flags[0], self._flags[1] = float(rows), float(jerk)
        self._call_seg()
        return self._va_ok[0] != 0.0, self._vq_ok[0] != 0.0

    def _filtered(self, v0, vq=None):
        """Levels 1-3 of the module docstring: ``(v, feasible)``; ``vq``: the QP's answer when known
        (an active-set candidate), else the cutting-plane QP is solved."""
        if vq is None:
            solved = self._qp()
        else:
            solved, self._vq[:] = True, vq
        anchors = self._anchors(self._prev, self._dprev, v0)
        if not solved:
            self._vq[:] = anchors[0]
        for jerk in ((True, False) if self.r3 is not None else (True,)):
            for va in anchors:
                va_ok, vq_ok = self._segment(va, True, jerk)
                if vq_ok or va_ok:
                    self.level = 1 if jerk else 2
                    return self._v.copy(), jerk
        # no anchor meets the barrier rows: the least-violating velocity within the v and a bounds
        self.level = 3
        S = self.set
        vs = self._soft_qp(self._vesc, S.G, S.h, self._balls(self._prev, self._dprev, jerk=False))
        self._vq[:] = anchors[0] if vs is None else vs
        va_ok, _ = self._segment(anchors[0], False, False)
        if not va_ok:
            self._segment(v0, False, False)           # v0 meets the balls by construction
        return self._v.copy(), False

    def _anchors(self, prev, dprev, v0):
        """Candidate feasible points: the velocity-braking step, the jerk-braking step, ``v0``."""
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

    def _soft_qp(self, vd, G, h, balls):
        """The least-violating velocity: one shared slack ``s >= 0`` on the barrier rows, ``s²``
        minimised first (weight 1e6 against ``|v - vd|²``), the balls as cutting planes."""
        P = np.array([1e-6, 1e-6, 1e-6, 1.0])
        q = np.concatenate([-1e-6 * vd, [0.0]])
        A = np.vstack([np.hstack([G, -np.ones((G.shape[0], 1))]), [[0.0, 0.0, 0.0, -1.0]]])
        b = np.concatenate([h, [0.0]])
        cuts_A, cuts_b = [], []
        x = None
        for _ in range(MAX_CUTS):
            AA = np.vstack([A, np.hstack([np.array(cuts_A), np.zeros((len(cuts_A), 1))])]) if cuts_A else A
            bb = np.concatenate([b, cuts_b]) if cuts_b else b
            x = self.qp.solve(P, q, np.ascontiguousarray(AA), np.ascontiguousarray(bb))
            if x is None:
                return None
            added = False
            for c, r in balls:
                d = x[:3] - c
                nd = np.sqrt(d @ d)
                if nd > r * (1 + CUT_TOL):
                    cuts_A.append(d / nd)
                    cuts_b.append(r + cuts_A[-1] @ c)
                    added = True
            if not added:
                break
        return x[:3]

    def _progress(self, p, v, vd, goal) -> None:
        """Window of the last ``blocked_after`` s near the shapes: the speed the DMP asks for
        (``min(|v_d|, v_max)``) and the executed speed toward the goal (along ``v_d`` without a
        goal). ``blocked`` when the window is full and the progress made is below
        ``BLOCKED_SPEED`` times the progress asked for -- a point that oscillates at a shape
        (e.g. under a tight jerk bound) is blocked as well as one held still."""
        dx, dy, dz = d = vd.tolist()                  # plain floats: this runs every step near a shape
        nvd = math.sqrt(dx * dx + dy * dy + dz * dz)
        V = self.v_max if self.v_max is not None else max(nvd, 1e-9)
        if goal is None:
            tx, ty, tz = dx, dy, dz
        else:
            (gx, gy, gz), (px, py, pz) = goal.tolist(), p.tolist()
            tx, ty, tz = gx - px, gy - py, gz - pz
        nto = math.sqrt(tx * tx + ty * ty + tz * tz)
        want = min(nvd, V) if (nvd > 1e-3 * V and nto > 0) else 0.0
        vx, vy, vz = d if v is vd else v.tolist()
        made = (vx * tx + vy * ty + vz * tz) / nto if nto > 0 else 0.0
        i, W = self._w_i, self._W
        wl, ml = self._want, self._made
        self._want_sum += want - wl[i]
        self._made_sum += made - ml[i]
        wl[i], ml[i] = want, made
        self._w_i, self._w_n = (i + 1) % W, min(self._w_n + 1, W)
        self.blocked = (self._w_n == W and self._want_sum > 1e-12 * W * V
                        and self._made_sum < BLOCKED_SPEED * self._want_sum)
        if self.blocked:
            self.blocked_steps += 1

    def _clear_window(self) -> None:
        """Far from every shape: nothing holds the point."""
        if self._w_n:
            self._want, self._made = [0.0] * self._W, [0.0] * self._W
            self._want_sum = self._made_sum = 0.0
            self._w_i = self._w_n = 0
        self.blocked = False

    def advance(self) -> None:
        """Move the moving shapes one step on."""
        self.set.advance(self.dt)
