"""Look-ahead of ``filter="temporal"``: the largest speed the DMP's path allows, planned ahead.

With a still goal the DMP's motion from its current state is known in advance: it is the path
``p(θ)``, ``q(θ)`` the model traces in its own time ``θ`` (one rollout at ``sigma = 1``).
``filter="temporal"`` moves along that path at the rate ``μ = dθ/dt = 1/sigma <= 1`` (up to
the planner's ``speed_up`` when it may run faster than its time scale): the
executed velocity is ``v(θ) μ`` and the acceleration ``a(θ) μ² + v(θ) μ dμ/dθ`` (``v``, ``a`` the
DMP's own, likewise ``ω``, ``α``). A rate chosen one step at a time cannot see a curve or the
braking toward the goal coming, and when the bounds can no longer all be met by slowing down the
exact filter has to leave the path. The look-ahead computes, once, the largest rate
``μ_max(θ)`` from which the rest of the path can still be followed within the velocity and
acceleration bounds (the backward pass of time-optimal path parameterisation, Bobrow et al.
1985, in ``x = μ²``; Pham 2014's "controllable sets" for this scalar case), and the planner then
never raises the rate above it: ``sigma >= 1 / μ_max(θ)`` at the current phase.

The backward pass, on samples ``θ_i = i h`` with ``x = μ²`` and ``u = dx/dθ / 2`` (so that the
acceleration is ``c x + d u`` with ``c = a(θ_i)``, ``d = v(θ_i)``): first a cap per sample,
``min(speed_up², (V/|d|)², |d| A / |c × d|)`` per part and the largest ``x`` at which one ``u``
meets the linear and the angular ball together (a vectorised bisection); then, from the end,
``X_i = min(cap_i, cap_{i+1}, max{x : x + 2 h u_lo(x) <= X_{i+1}})``, where ``u_lo(x)`` is the
strongest deceleration within the ball ``|c x + d u| <= A`` -- a quadratic in ``x`` with a
closed-form largest root -- taken with the ``c``, ``d`` of both ends of the step (the path's
acceleration changes within a sample; with one end only, the exact filter had to act on pouring,
measured). The bounds used are inside the planner's by :data:`ACCEL_MARGIN` /
:data:`VELOCITY_MARGIN` (the sampling of the path and the discrete steps; 3 % and 5 % both kept
the three RoboTasks9 paths exactly, 5 % is the default); the exact filter stays behind the
choice, so the bounds never depend on this module -- only how well the path is kept does.

Jerk bounds are not part of the plan (left to the exact filter, as before).
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from ..model.primitive import SHORT_CHUNK

__all__ = ["speed_profile", "LookAhead", "ACCEL_MARGIN", "VELOCITY_MARGIN", "BACK_PER_STEP"]

#: the plan uses the acceleration bounds times ``1 - ACCEL_MARGIN`` ...
ACCEL_MARGIN = 0.05
#: ... and the velocity bounds times ``1 - VELOCITY_MARGIN``
VELOCITY_MARGIN = 2e-3
#: samples of the plan: ``h`` is the planner's ``dt`` times an integer, about this long (s) ...
SAMPLE = 0.004
#: ... over at most this many nominal τ (the DMP is at its goal long before)
HORIZON_TAUS = 2.5
#: a plan made inside the control loop (:meth:`LookAhead.advance`) does, per control step,
#: ``SHORT_CHUNK`` samples of its rollout (one compiled call), one part of the caps, one round of
#: the curve limit's bisection, or this many samples of the backward pass
BACK_PER_STEP = 64


def _part_limits(d: np.ndarray, c: np.ndarray, V: float | None, A: float | None):
    """Per sample, the velocity and curve limits on ``x`` and the pieces of the braking root."""
    n = len(d)
    nd2 = np.einsum("ij,ij->i", d, d)
    x_v = np.full(n, np.inf) if V is None else np.where(nd2 > 0, V * V / np.maximum(nd2, 1e-300), np.inf)
    if A is None:
        return x_v, np.full(n, np.inf), None
    cd = np.einsum("ij,ij->i", c, d)
    k = np.maximum(np.einsum("ij,ij->i", c, c) * nd2 - cd * cd, 0.0)      # |c x d|²
    nc = np.sqrt(np.einsum("ij,ij->i", c, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        x_c = np.where(k > 0, np.sqrt(nd2) * A / np.sqrt(k), np.inf)
        # at rest (|d| ~ 0) the path does not move: only |c| x <= A
        x_c = np.where(nd2 > 1e-24, x_c, np.where(nc > 0, A / nc, np.inf))
    return x_v, x_c, (nd2, cd, k, A)


def _u_interval(x, nd2, cd, k, A):
    """The rates ``u`` at which ``|c x + d u| <= A`` (per sample): ``(lo, hi)``, ``lo > hi`` if none."""
    D = nd2 * A * A - x * x * k
    root = np.sqrt(np.maximum(D, 0.0))
    moving = nd2 > 1e-24
    safe = np.where(moving, nd2, 1.0)
    lo = np.where(moving, (-cd * x - root) / safe, -np.inf)
    hi = np.where(moving, (-cd * x + root) / safe, np.inf)
    bad = np.where(moving, D < 0, False)
    return np.where(bad, np.inf, lo), np.where(bad, -np.inf, hi)


def _joint_curve_limit(cap: np.ndarray, brakes, iters: int = 40):
    """Largest ``x <= cap`` (per sample) at which one rate ``u`` meets every part's acceleration
    ball at once (the parts' intervals intersect). The pairs ``(x, u)`` that meet a ball form a
    convex set containing ``(0, 0)``, so the ``x`` that have a common ``u`` form an interval
    ``[0, x*]``: bisection, vectorised over the samples. A generator that yields after each
    round; its value is the limit."""
    if len(brakes) < 2:
        return cap
    def ok(x):
        lo, hi = np.full(len(x), -np.inf), np.full(len(x), np.inf)
        for b in brakes:
            l, u = _u_interval(x, *b)
            lo, hi = np.maximum(lo, l), np.minimum(hi, u)
        return lo <= hi
    good = ok(cap)
    a, b = np.zeros_like(cap), cap.copy()
    for _ in range(iters):
        yield
        m = 0.5 * (a + b)
        f = ok(m)
        a, b = np.where(f, m, a), np.where(f, b, m)
    return np.where(good, cap, a)


def speed_profile(h: float, parts, x_max: float = 1.0) -> np.ndarray:
    """``X_i`` (the largest ``μ² <= x_max``) on samples ``h`` apart; ``parts``: ``(v, a, V, A)``
    per part with ``v``, ``a`` (n, 3) the DMP's own velocity and acceleration at ``sigma = 1``
    and ``V``, ``A`` the bounds (None: absent), already reduced by the margins."""
    job = _profile(h, parts, x_max, len(parts[0][0]))
    while True:
        try:
            next(job)
        except StopIteration as done:
            return np.asarray(done.value)


def _profile(h: float, parts, x_max: float, per_yield: int):
    """:func:`speed_profile` as a generator: it yields after each round of the curve limit's
    bisection and after every ``per_yield`` samples of the backward pass; its value is ``X`` (a list)."""
    n = len(parts[0][0])
    cap = np.full(n, float(x_max))
    brakes = []
    for v, a, V, A in parts:
        x_v, x_c, brake = _part_limits(v, a, V, A)
        cap = np.minimum(cap, np.minimum(x_v, x_c))
        if brake is not None:
            brakes.append(brake)
        yield
    cap = yield from _joint_curve_limit(cap, brakes)
    cap = np.minimum(cap, np.append(cap[1:], cap[-1]))       # and the next sample's
    X = cap.tolist()
    # each step from sample i to i + 1 brakes within the balls of both ends
    ahead = [tuple(np.append(b[1:], b[-1:]) for b in brake[:3]) + (brake[3],) for brake in brakes]
    yield
    lists = []
    for brake in brakes + ahead:               # plain floats for the loop below, one part per share
        lists.append([b.tolist() if isinstance(b, np.ndarray) else b for b in brake])
        yield
    brakes, lists = lists, None
    nxt = X[-1]
    for i in range(n - 2, -1, -1):
        x = X[i]
        for nd2, cd, k, A in brakes:
            if nd2[i] <= 1e-24:
                continue
            beta = 2.0 * h / nd2[i]
            b = 1.0 - beta * cd[i]
            if b <= 0.0:
                continue
            q = b * b + beta * beta * k[i]
            disc = (b * nxt) ** 2 - q * (nxt * nxt - beta * beta * nd2[i] * A * A)
            r = nxt / b if disc < 0.0 else max(nxt / b, (b * nxt + math.sqrt(disc)) / q)
            if r < x:
                x = r
        X[i] = nxt = x
        if i % per_yield == 0:
            yield
    while brakes:                               # freeing ~10^4 floats takes ~0.1 ms: one part per share
        brakes.pop()
        yield
    return X


class LookAhead:
    """The plan of one still goal: ``sigma_min`` by phase (see the module docstring).

    :meth:`start` begins the plan from a state -- a compiled rollout at ``sigma = 1`` toward the
    still goal ``u`` (the model's RK4 steps, :data:`SHORT_CHUNK` per call), then the profile --
    and :meth:`advance` does one bounded share of it per control step (one rollout call, one part of
    the caps, one bisection round or :data:`BACK_PER_STEP` samples of the backward pass), so that a plan made inside the
    control loop never costs one step more than a fraction of a millisecond (until it is
    done the plan is not ``valid`` and the planner runs without it); :meth:`plan` does every
    share at once. :meth:`sigma_min` looks the current phase up (``bisect``, linear
    interpolation)."""

    def __init__(self, model, dt: float, limits, orientation: bool, speed_up: float = 1.0):
        self.model, self.orientation = model, orientation
        self.speed_up = float(speed_up)
        self.stride = max(1, int(round(SAMPLE / dt)))
        self.h = self.stride * dt
        s = lambda b, m: None if b is None else b * (1.0 - m)  # noqa: E731
        self.bounds = [(s(limits.linear_velocity, VELOCITY_MARGIN), s(limits.linear_acceleration, ACCEL_MARGIN))]
        if orientation:
            self.bounds.append((s(limits.angular_velocity, VELOCITY_MARGIN),
                                s(limits.angular_acceleration, ACCEL_MARGIN)))
        self._roll = model.compiled("roll_short")
        self.valid = False
        self._job = None
        self._neg_phase: list = []
        self._x: list = []
        self.plans = 0

    @property
    def pending(self) -> bool:
        """A plan begun by :meth:`start` is not finished yet."""
        return self._job is not None

    def _samples(self, tau: float) -> int:
        return max(2, int(math.ceil(HORIZON_TAUS * tau / self.h)))

    def plan(self, s, u, P, tau: float) -> None:
        """Plan from the state ``s`` (τ at its nominal value ``tau``) toward the still goal ``u``,
        in one call (every share of :meth:`start` at once)."""
        self.start(s, u, P, tau)
        while self._job is not None:
            self.advance()

    def start(self, s, u, P, tau: float) -> None:
        """Begin the plan of :meth:`plan` (same arguments); :meth:`advance` carries it out."""
        self.valid = False
        self._job = self._planning(np.array(s, dtype=float), np.array(u, dtype=float),
                                   np.array(P, dtype=float), self._samples(tau))

    def advance(self) -> None:
        """One share of the plan begun by :meth:`start` (nothing if none is pending)."""
        if self._job is not None:
            try:
                next(self._job)
            except StopIteration:
                self._job = None

    def cancel(self) -> None:
        """Drop the plan and a pending one (the goal moved)."""
        self.valid, self._job = False, None

    def _planning(self, s, u, P, n: int):
        st = self.model.structure
        K = SHORT_CHUNK
        U = np.repeat(u.reshape(-1, 1), K, axis=1).copy(order="F")
        S, Yk = np.empty((st.n_state, K), order="F"), np.empty((st.n_out, K), order="F")
        call = self._roll.bind([s, U, np.array([self.h]), P], [S, Yk])
        Y = np.empty((st.n_out, -(-n // K) * K))
        for a in range(0, n, K):               # K RK4 steps per share (as model.roll, in shorter calls)
            call()
            Y[:, a:a + K] = Yk
            s[:] = S[:, -1]
            yield
        yield from self._profile_of(Y[:, :n])

    def _profile_of(self, Y):
        O = self.model.structure.output
        parts = [(Y[O["velocity"]].T, Y[O["acceleration"]].T) + self.bounds[0]]
        if self.orientation:
            parts.append((Y[O["angular_velocity"]].T, Y[O["angular_acceleration"]].T) + self.bounds[1])
        self._x = yield from _profile(self.h, parts, self.speed_up ** 2, BACK_PER_STEP)
        self._neg_phase = (-Y[O.index("phase")]).tolist()
        self.valid = True
        self.plans += 1

    def sigma_min(self, phase: float) -> float:
        """The smallest ``sigma`` the plan allows at this phase: ``1/sqrt(X)`` with ``X``
        interpolated linearly between the samples (a step in it would ask for a change of
        speed faster than the bounds allow), ``1 / speed_up`` after the plan's end."""
        neg, X, p = self._neg_phase, self._x, -phase
        i = bisect.bisect_right(neg, p) - 1
        if i < 0:
            return 1.0 / math.sqrt(max(X[0], 1e-12))
        if i >= len(X) - 1:
            return 1.0 / self.speed_up
        a, b = neg[i], neg[i + 1]
        x = X[i] + (X[i + 1] - X[i]) * ((p - a) / (b - a) if b > a else 0.0)
        return 1.0 / math.sqrt(max(x, 1e-12))
